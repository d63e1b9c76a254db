"""``t1d_ap/ExercisePatient-v0``: one virtual patient who eats and exercises, as a gymnasium Env.

Each step is ``step_min`` simulated minutes (default 5, one CGM sample) of the node's
:class:`~virtual_patient.session.PatientSession` through :class:`t1d_ap.closed_loop.ClosedLoop`:
the action is applied at the first minute (basal held over the step, bolus delivered in that
minute, both through the pump's limits and increments), then the model advances minute by
minute with the heart rate of the drawn day.

Reward (``reward``):

- ``'risk'`` (default): minus the Kovatchev risk index of the step's per-minute true BG,
  ``-mean(r(BG))`` with ``r(BG) = 10 f(BG)^2``, ``f(BG) = 1.509 (ln(BG)^1.084 - 5.381)``
  (Kovatchev BP et al., Diabetes Care 1997;20:1655-1658; the risk index LBGI + HBGI, Kovatchev
  et al., Diabetes Technol Ther 2005;7:849-862), from :func:`t1d_ap.metrics.risk_function`;
- ``'risk_diff'``: r(BG) at the start of the step minus r(BG) at its end (simglucose's
  default reward, risk before minus risk after);
- ``'tir'``: the fraction of the step's minutes with BG in 70-180 mg/dL;
- a callable ``reward(bg_mgdl) -> float`` of the step's per-minute BG (mg/dL, ndarray).

An episode terminates when BG leaves ``terminate_outside_mgdl`` (default 40-400 mg/dL) and is
truncated at ``minutes``.
"""

from __future__ import annotations

import math

import gymnasium
import numpy as np
from gymnasium import spaces

from hr_publisher.profiles import HeartRateNoise, schedule_hr
from t1d_ap.closed_loop import Action, ClosedLoop
from t1d_ap.gym.day import draw_day, EXERCISE_PROBABILITY, RandomDay
from t1d_ap.metrics import risk_function
from t1d_common.heart_rate import HR_MAX_BPM, HR_MIN_BPM
from virtual_patient.model import S
from virtual_patient.params import get_patient, P, Patient, PMOL_PER_U, resolve_patients
from virtual_patient.pump import pump_params
from virtual_patient.sensor import sensor_params
from virtual_patient.session import PatientSession, SessionConfig

#: Observation bounds: CGM mg/dL, HR bpm, IOB U (negative while basal is below steady state).
OBS_LOW = np.array([0.0, 0.0, -100.0], dtype=np.float32)
OBS_HIGH = np.array([1000.0, 300.0, 500.0], dtype=np.float32)
REWARDS = ('risk', 'risk_diff', 'tir')


def risk_index(bg_mgdl) -> float:
    """Return Kovatchev's risk index LBGI + HBGI, the mean of r(BG) over ``bg_mgdl`` (mg/dL)."""
    return float(np.mean(risk_function(bg_mgdl)[1]))


def reward_function(reward):
    """Return ``fn(bg) -> float`` for a reward name or callable (module docstring).

    ``bg`` holds the true BG at the start of the step and at each of its minutes (mg/dL); a
    callable reward gets the step's minutes only (``bg[1:]``).
    """
    if callable(reward):
        return lambda bg: reward(bg[1:])
    if reward == 'risk':
        return lambda bg: -risk_index(bg[1:])
    if reward == 'risk_diff':
        return lambda bg: float(risk_function(bg[0])[1] - risk_function(bg[-1])[1])
    if reward == 'tir':
        return lambda bg: float(np.mean((bg[1:] >= 70.0) & (bg[1:] <= 180.0)))
    raise ValueError(f'reward {reward!r}: use one of {", ".join(REWARDS)} or a callable')


def batch_reward_function(reward):
    """Return ``fn(bg (n, k+1)) -> (n,)`` for a reward name, or None for a callable."""
    if callable(reward):
        return None
    if reward == 'risk':
        return lambda bg: -np.mean(risk_function(bg[:, 1:])[1], axis=1)
    if reward == 'risk_diff':
        return lambda bg: risk_function(bg[:, 0])[1] - risk_function(bg[:, -1])[1]
    if reward == 'tir':
        return lambda bg: np.mean((bg[:, 1:] >= 70.0) & (bg[:, 1:] <= 180.0), axis=1)
    raise ValueError(f'reward {reward!r}: use one of {", ".join(REWARDS)} or a callable')


def patient_list(patient) -> list[Patient]:
    """Return the patients of ``patient``: a name, a group (``adults``), a Patient or a list."""
    if isinstance(patient, Patient):
        return [patient]
    names = resolve_patients(patient) if isinstance(patient, str) else None
    if names is None:
        return [p if isinstance(p, Patient) else get_patient(p) for p in patient]
    return [get_patient(n) for n in names]


def spaces_for(pump, include_iob: bool, bolus: bool) -> tuple[spaces.Box, spaces.Box]:
    """Return the single-patient (observation, action) spaces."""
    n_obs = 3 if include_iob else 2
    observation = spaces.Box(OBS_LOW[:n_obs], OBS_HIGH[:n_obs], dtype=np.float32)
    high = [pump.max_basal_u_per_h] + ([pump.max_bolus_u] if bolus else [])
    action = spaces.Box(np.zeros(len(high), dtype=np.float32),
                        np.array(high, dtype=np.float32), dtype=np.float32)
    return observation, action


def iob_from_state(x, params_bw, isc_basal) -> np.ndarray:
    """Insulin in the subcutaneous depot above its basal steady state, U.

    The model's own insulin on board ((Isc1 + Isc2) BW / 6000 pmol/U), not a pump's estimate.
    """
    return (x[..., S.ISC1] + x[..., S.ISC2] - isc_basal) * params_bw / PMOL_PER_U


def heart_rate_trace(patient: Patient, day: RandomDay, minutes: int, noise_sd_bpm: float,
                     noise_seed: int) -> np.ndarray:
    """Return the heart rate of minutes 0..minutes (bpm), clipped to 30-230 bpm."""
    hr = schedule_hr(np.arange(minutes + 1, dtype=float), patient.hr_b_bpm, day.bouts)
    if noise_sd_bpm > 0:
        noise = HeartRateNoise(noise_sd_bpm, noise_seed)
        hr = hr + np.array([noise.at_minute(t) for t in range(minutes + 1)])
    return np.clip(hr, HR_MIN_BPM, HR_MAX_BPM)


class ExercisePatientEnv(gymnasium.Env):
    """One virtual patient; meals and exercise drawn at each reset.

    Parameters
    ----------
    patient : str, Patient or list
        A patient, a group (``adults``) or a list: one is drawn at each reset.
    minutes : int
        Episode length, min (truncation).
    step_min : int
        Simulated minutes per step.
    include_iob : bool
        Add insulin on board (U, :func:`iob_from_state`) to the observation.
    bolus : bool
        Action ``[basal U/h, bolus U]``; False: ``[basal U/h]``.
    reward : str or callable
        See the module docstring.
    terminate_outside_mgdl : (float, float) or None
        Terminate when the true BG leaves this range; None: never.
    sensor_noise : bool
        CGM noise (seeded from the reset seed).
    exercise_probability : float
        Chance of an exercise bout in an episode.
    hr_noise_sd_bpm : float
        Heart-rate noise, bpm.
    day : RandomDay or None
        A fixed day instead of one drawn per reset.
    sensor, pump : str
        CGM and pump models.
    """

    metadata = {'render_modes': []}
    # Boxes (spaces_for), whose bounds clip observations and actions.
    observation_space: spaces.Box
    action_space: spaces.Box

    def __init__(self, patient='adult#001', minutes: int = 1440, step_min: int = 5,
                 include_iob: bool = False, bolus: bool = True, reward='risk',
                 terminate_outside_mgdl=(40.0, 400.0), sensor_noise: bool = True,
                 exercise_probability: float = EXERCISE_PROBABILITY,
                 hr_noise_sd_bpm: float = 0.0, day: RandomDay | None = None,
                 sensor: str = 'GuardianRT', pump: str = 'tslim_x2'):
        if not isinstance(minutes, int) or minutes < 1:
            raise ValueError(f'minutes must be a whole number >= 1, got {minutes!r}')
        if not isinstance(step_min, int) or not 1 <= step_min <= minutes:
            raise ValueError(f'step_min must be a whole number in 1..minutes, got {step_min!r}')
        self.patients = patient_list(patient)
        self.minutes, self.step_min = minutes, step_min
        self.include_iob, self.bolus = include_iob, bolus
        self._reward = reward_function(reward)
        self.limits = terminate_outside_mgdl
        self.sensor_noise, self.exercise_probability = sensor_noise, exercise_probability
        self.hr_noise_sd_bpm, self.fixed_day = float(hr_noise_sd_bpm), day
        self.sensor, self.pump = sensor_params(sensor), pump_params(pump)
        self.observation_space, self.action_space = spaces_for(self.pump, include_iob, bolus)
        self.loop: ClosedLoop | None = None

    # -- helpers shared in spirit with the vector env -------------------------------------
    def _draw(self):
        """Draw the episode from ``self.np_random``: patient, day, CGM and HR noise seeds."""
        rng = self.np_random
        patient = self.patients[int(rng.integers(len(self.patients)))]
        day = draw_day(rng, self.minutes, self.exercise_probability)
        if self.fixed_day is not None:
            day = self.fixed_day
        cgm_seed, hr_seed = (int(s) for s in rng.integers(0, 2**31 - 1, size=2))
        return patient, day, cgm_seed, hr_seed

    def _observation(self, obs, session: PatientSession) -> np.ndarray:
        values = [obs.last_cgm_mgdl, obs.hr_bpm]
        if self.include_iob:
            values.append(float(iob_from_state(session.x, self._bw, self._isc0)))
        return np.clip(np.array(values, dtype=np.float32), self.observation_space.low,
                       self.observation_space.high)

    # -- gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        """Start an episode: draw the patient, meals and exercise from the seed."""
        super().reset(seed=seed)
        patient, day, cgm_seed, hr_seed = self._draw()
        config = SessionConfig(meals=day.meals, seed=cgm_seed, sensor_noise=self.sensor_noise,
                               sensor=self.sensor, pump=self.pump)
        session = PatientSession(patient, config)
        hr = heart_rate_trace(patient, day, self.minutes, self.hr_noise_sd_bpm, hr_seed)
        self.loop = ClosedLoop(patient, hr=hr, session=session)
        self.day = day
        self._bw = float(session.params[P.BW])
        self._isc0 = float(session.x[S.ISC1] + session.x[S.ISC2])
        self._obs = self.loop.observe()
        self._bg = session.bg_mgdl
        return (self._observation(self._obs, session),
                self._info(session, self._obs.announced_meals_g))

    def _info(self, s: PatientSession, announced) -> dict:
        return {'t_min': s.minute, 'bg_mgdl': s.bg_mgdl, 'patient': s.patient.name,
                'announced_meals_g': tuple(announced),
                'exercising': bool(s.hr_bpm - s.patient.hr_b_bpm
                                   > s.patient.exercise.threshold_bpm)}

    def step(self, action):
        """Apply ``action`` (clipped to the action space) and advance ``step_min`` minutes."""
        if self.loop is None:
            raise RuntimeError('call reset() before step()')
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        a = np.clip(a, self.action_space.low, self.action_space.high)
        self.loop.apply(Action(basal_u_per_h=float(a[0]),
                               bolus_u=float(a[1]) if self.bolus else 0.0))
        s = self.loop.session
        steps = min(self.step_min, self.minutes - s.minute)
        bg = np.empty(steps + 1)
        bg[0] = self._bg
        announced: list[float] = []
        for k in range(steps):
            self.loop.advance()
            bg[k + 1] = s.bg_mgdl
            self._obs = self.loop.observe()
            announced += self._obs.announced_meals_g
        self._bg = bg[-1]
        reward = float(self._reward(bg))
        terminated = bool(self.limits is not None and (
            np.min(bg[1:]) < self.limits[0] or np.max(bg[1:]) > self.limits[1]))
        truncated = s.minute >= self.minutes and not terminated
        if not math.isfinite(reward):
            raise FloatingPointError(f'reward {reward} at minute {s.minute}')
        return (self._observation(self._obs, s), reward, terminated, truncated,
                self._info(s, announced))
