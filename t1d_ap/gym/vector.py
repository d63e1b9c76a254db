"""Many virtual patients stepped together on the batch core, as a gymnasium VectorEnv.

One step is one compiled :func:`virtual_patient.model.simulate_batch` call over ``step_min``
minutes for every patient; the scenario inputs of each episode (meals, heart rate) are built
once at its reset by :func:`virtual_patient.simulator.build_inputs`, and each step writes only
the insulin column. The pump's limits and increments are applied as
:class:`virtual_patient.pump.Pump` applies them, vectorised, so with the same seed and actions
sub-environment i reproduces :class:`~t1d_ap.gym.env.ExercisePatientEnv` seeded ``seed + i``.

Autoreset follows gymnasium's default (``AutoresetMode.NEXT_STEP``): the step after a
sub-environment terminated or was truncated resets it and returns its first observation with
reward 0 (the action given for it is ignored).
"""

from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding
from gymnasium.spaces import Box
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from t1d_ap.gym.day import draw_day, EXERCISE_PROBABILITY
from t1d_ap.gym.env import (
    batch_reward_function, heart_rate_trace, iob_from_state, patient_list, reward_function,
    spaces_for)
from hr_publisher.profiles import HeartRateTrace
from virtual_patient.model import (
    DEFAULT_SUBSTEPS, initial_state, N_INPUTS, parameter_matrix, S, simulate_batch, U)
from virtual_patient.params import P, patient_names
from virtual_patient.pump import pump_params
from virtual_patient.sensor import CGM, noise_seed, sensor_params
from virtual_patient.simulator import build_inputs, Scenario


class ExercisePatientVectorEnv(VectorEnv):
    """``num_envs`` patients in one batch; keyword arguments as ExercisePatientEnv.

    Parameters
    ----------
    num_envs : int or None
        Number of sub-environments (default: one per patient given).
    patients : str, list or None
        Patients of the sub-environments, cycled to ``num_envs`` (default: the ten adults).
    """

    metadata = {'autoreset_mode': AutoresetMode.NEXT_STEP, 'render_modes': []}
    # Boxes (spaces_for), whose bounds clip observations and actions.
    single_observation_space: Box
    single_action_space: Box

    def __init__(self, num_envs: int | None = None, patients=None, minutes: int = 1440,
                 step_min: int = 5, include_iob: bool = False, bolus: bool = True,
                 reward='risk', terminate_outside_mgdl=(40.0, 400.0), sensor_noise: bool = True,
                 exercise_probability: float = EXERCISE_PROBABILITY,
                 hr_noise_sd_bpm: float = 0.0, day=None, sensor: str = 'GuardianRT',
                 pump: str = 'tslim_x2', patient=None):
        pool = patient_list(patients if patients is not None
                            else patient if patient is not None else patient_names('adults'))
        num_envs = len(pool) if num_envs is None else int(num_envs)
        if num_envs < 1:
            raise ValueError(f'num_envs must be >= 1, got {num_envs}')
        if not isinstance(step_min, int) or not 1 <= step_min <= minutes:
            raise ValueError(f'step_min must be a whole number in 1..minutes, got {step_min!r}')
        self.num_envs = num_envs
        self.patients = [pool[i % len(pool)] for i in range(num_envs)]
        self.minutes, self.step_min = int(minutes), step_min
        self.include_iob, self.bolus = include_iob, bolus
        self._reward = reward_function(reward)
        self._batch_reward = batch_reward_function(reward)
        self.limits = terminate_outside_mgdl
        self.sensor_noise, self.exercise_probability = sensor_noise, exercise_probability
        self.hr_noise_sd_bpm, self.fixed_day = float(hr_noise_sd_bpm), day
        self.sensor, self.pump = sensor_params(sensor), pump_params(pump)
        self.single_observation_space, self.single_action_space = spaces_for(
            self.pump, include_iob, bolus)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        n = num_envs
        self.params = parameter_matrix(self.patients)
        self._x0 = np.stack([initial_state(p) for p in self.patients])
        self._isc0 = self._x0[:, S.ISC1] + self._x0[:, S.ISC2]
        self.x = self._x0.copy()
        # Scenario inputs of the running episode per patient, padded by one step past the end.
        self._inputs = np.zeros((n, self.minutes + 1 + step_min, N_INPUTS))
        self._hr = np.zeros((n, self.minutes + 1 + step_min))
        self.minute = np.zeros(n, dtype=np.int64)
        self._basal = np.array([p.basal_u_per_h for p in self.patients])
        self._cgm = np.zeros(n)
        self._bg = np.zeros(n)
        self._sensors: list = [None] * n
        self._rngs: list = [None] * n
        self._autoreset = np.zeros(n, dtype=bool)
        self.days: list = [None] * n

    # -- episodes --------------------------------------------------------------------------
    def _reset_one(self, i: int) -> None:
        """Start sub-environment i's next episode, drawn from its own generator."""
        rng = self._rngs[i]
        p = self.patients[i]
        rng.integers(1)   # the single env draws its patient here: keep the streams aligned
        day = draw_day(rng, self.minutes, self.exercise_probability)
        if self.fixed_day is not None:
            day = self.fixed_day
        cgm_seed, hr_seed = (int(s) for s in rng.integers(0, 2**31 - 1, size=2))
        hr = heart_rate_trace(p, day, self.minutes, self.hr_noise_sd_bpm, hr_seed)
        # The batch simulator's own input builder, fed the heart rate as a per-minute trace:
        # the session derives its inputs from that heart rate the same way.
        rows = self.minutes + 1
        trace = HeartRateTrace(np.arange(rows, dtype=float), hr)
        u, hr_used, _ = build_inputs(p, Scenario(minutes=self.minutes, meals=day.meals,
                                                 hr_trace=trace))
        self._inputs[i, :rows] = u
        self._inputs[i, rows:] = u[-1]
        self._hr[i, :rows] = hr_used
        self._hr[i, rows:] = hr_used[-1]
        self.x[i] = self._x0[i]
        self.minute[i] = 0
        self._basal[i] = p.basal_u_per_h
        self._sensors[i] = CGM(self.sensor, noise_seed(cgm_seed, p.name), noise=self.sensor_noise)
        self._bg[i] = self.x[i, S.GP] / self.params[i, P.VG]
        self._cgm[i] = self._sensors[i].read(0, self.x[i, S.GS] / self.params[i, P.VG])
        self.days[i] = day

    def _observations(self) -> np.ndarray:
        rows = np.arange(self.num_envs)
        columns = [self._cgm, self._hr[rows, self.minute]]
        if self.include_iob:
            columns.append(iob_from_state(self.x, self.params[:, P.BW], self._isc0))
        obs = np.stack(columns, axis=1).astype(np.float32)
        return np.clip(obs, self.single_observation_space.low, self.single_observation_space.high)

    def reset(self, *, seed=None, options=None):
        """Reset every sub-environment; an int ``seed`` seeds sub-environment i with seed + i."""
        if seed is None or isinstance(seed, int):
            seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
        for i, s in enumerate(seeds):
            if s is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(s)
            self._reset_one(i)
        self._autoreset[:] = False
        return self._observations(), {'t_min': self.minute.copy(), 'bg_mgdl': self._bg.copy()}

    # -- stepping --------------------------------------------------------------------------
    def _pump(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return (basal U/h, bolus U) after the pump: Pump.basal and Pump.bolus, vectorised."""
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)
        a = np.clip(a, self.single_action_space.low, self.single_action_space.high)
        p = self.pump
        basal = a[:, 0]
        # A refused (NaN) basal keeps the running one; an accepted one is floored to the step.
        basal = np.where(np.isfinite(basal),
                         np.floor(basal / p.inc_basal_u_per_h + 1e-9) * p.inc_basal_u_per_h,
                         self._basal)
        bolus = np.zeros(self.num_envs)
        if self.bolus:
            b = np.where(np.isfinite(a[:, 1]), a[:, 1], 0.0)
            bolus = np.floor(b / p.inc_bolus_u + 1e-9) * p.inc_bolus_u
        return basal, bolus

    def step(self, actions):
        """Advance every sub-environment ``step_min`` minutes (autoresetting finished ones)."""
        n, k = self.num_envs, self.step_min
        basal, bolus = self._pump(actions)
        self._basal = basal
        rows = np.arange(n)
        window = self.minute[:, None] + np.arange(k)[None, :]
        u = self._inputs[rows[:, None], window]
        u[:, :, U.INSULIN] = basal[:, None] / 60.0
        u[:, 0, U.INSULIN] += bolus
        u = np.ascontiguousarray(u)
        # Blocks of 16 patients (one block, one thread, below 17): the same numbers as stepping
        # each patient through the session's advance (a test in test_batch_kernel).
        states, _ = simulate_batch(self.x, self.params, u, DEFAULT_SUBSTEPS)
        # The last step of an episode may be shorter than step_min.
        steps = np.minimum(k, self.minutes - self.minute)
        bg = states[:, :, S.GP] / self.params[:, P.VG, None]
        gs = states[:, :, S.GS] / self.params[:, P.VG, None]
        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        # Whole steps of every running patient at once; a last, shorter step one by one.
        whole = ~self._autoreset & (steps == k)
        if self._batch_reward is not None and whole.any():
            rewards[whole] = self._batch_reward(bg[whole])
        if self.limits is not None:
            terminated[whole] = ((bg[whole, 1:].min(axis=1) < self.limits[0])
                                 | (bg[whole, 1:].max(axis=1) > self.limits[1]))
        for i in range(n):
            if self._autoreset[i]:
                self._reset_one(i)
                continue
            m = int(steps[i])
            self.x[i] = states[i, m]
            start = int(self.minute[i])
            sensor = self._sensors[i]
            for j in range(1, m + 1):
                if sensor.is_sample_time(start + j):
                    self._cgm[i] = sensor.read(start + j, gs[i, j])
            self.minute[i] = start + m
            self._bg[i] = bg[i, m]
            if not whole[i] or self._batch_reward is None:
                trace = bg[i, :m + 1]
                rewards[i] = self._reward(trace)
                if self.limits is not None and not whole[i]:
                    terminated[i] = (trace[1:].min() < self.limits[0]
                                     or trace[1:].max() > self.limits[1])
            truncated[i] = self.minute[i] >= self.minutes and not terminated[i]
        self._autoreset = terminated | truncated
        info = {'t_min': self.minute.copy(), 'bg_mgdl': self._bg.copy()}
        return self._observations(), rewards, terminated, truncated, info
