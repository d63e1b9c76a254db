"""Closed loop without ROS: a controller callback drives the patient session minute by minute.

The same :class:`virtual_patient.session.PatientSession` the ``virtual_patient`` node runs,
stepped here in the order of the lockstep protocol (docs/nodes.md), so a policy sees what a ROS
controller sees and the patient gets the same inputs at the same minutes. Per minute t:

1. the heart rate of minute t is taken (the ``hr_publisher`` schedule and noise of the
   scenario, or a trace you give);
2. the CGM reading (every 5 min) and the meal announcements due at t are read;
3. when there is a reading or an announcement (or every minute with ``every_minute=True``) the
   policy is called with an :class:`Observation` and answers an :class:`Action`;
4. the action goes through the pump (limits, increments) and the model advances one minute.

Like simglucose's ``Controller.policy(observation, reward, done, **info)``, but the observation
carries the heart rate and the announced meals, and the action is a basal rate in U/h plus a
bolus in U (simglucose's are U/min). See docs/python_api.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypedDict

import numpy as np

from hr_publisher.profiles import HeartRateNoise, load_hr_csv, schedule_hr
from t1d_common.insulin import delivered_bolus_iob
from t1d_common.records import Meal
from virtual_patient.params import get_patient, Patient
from virtual_patient.pump import pump_params
from virtual_patient.sensor import sensor_params
from virtual_patient.session import PatientSession, SessionConfig
from virtual_patient.simulator import Scenario


@dataclass(frozen=True)
class Observation:
    """What a controller knows at minute ``t_min``.

    Attributes
    ----------
    t_min : int
        Simulated time, min since the start.
    cgm_mgdl : float or None
        The CGM reading sampled this minute, mg/dL; None between samples (every 5 min).
    hr_bpm : float
        Heart rate of this minute, bpm.
    announced_meals_g : tuple of float
        Meals announced this minute (a lead time before they are eaten), g.
    last_cgm_mgdl : float or None
        The most recent CGM reading, mg/dL (None before the first).
    """

    t_min: int
    cgm_mgdl: float | None
    hr_bpm: float
    announced_meals_g: tuple = ()
    last_cgm_mgdl: float | None = None


@dataclass(frozen=True)
class Action:
    """A controller's answer.

    Attributes
    ----------
    basal_u_per_h : float or None
        Basal rate, U/h, held until replaced (it expires to the programmed basal after the
        session's ``command_timeout_min``); None keeps the basal in force.
    bolus_u : float
        Bolus delivered during this minute, U.
    carbs_g : float
        Carbohydrate eaten this minute (rescue carbs), g.
    glucagon_ug : float
        Subcutaneous glucagon given this minute, ug.
    """

    basal_u_per_h: float | None = None
    bolus_u: float = 0.0
    carbs_g: float = 0.0
    glucagon_ug: float = 0.0


@dataclass
class ClosedLoopResult:
    """Per-minute traces of one closed-loop run; arrays have length ``minutes + 1``.

    ``cgm_mgdl`` holds the last reading (NaN before the first); ``insulin_u_per_h`` is what the
    pump delivered over minute t (basal + bolus, U/h; the last row is 0: no minute after it);
    ``actions`` lists ``(t_min, Action)`` for every policy call.
    """

    patient: Patient
    t_min: np.ndarray
    bg_mgdl: np.ndarray
    cgm_mgdl: np.ndarray
    hr_bpm: np.ndarray
    insulin_u_per_h: np.ndarray
    actions: list = field(default_factory=list)
    counts: dict = field(default_factory=dict)


def _patient(patient) -> Patient:
    return patient if isinstance(patient, Patient) else get_patient(patient)


def as_scenario(scenario):
    """Return a TrialScenario from a path, a mapping, a TrialScenario or None."""
    if scenario is None or not isinstance(scenario, (str, Path, dict)):
        return scenario
    from t1d_ap.scenario import load_scenario, parse_scenario
    if isinstance(scenario, dict):
        return parse_scenario(scenario)
    return load_scenario(scenario)


class _Noise(TypedDict, total=False):
    """The CGM noise settings a caller gives instead of the scenario's."""

    seed: int
    sensor_noise: bool


def session_for(patient, scenario=None, seed: int | None = None,
                sensor_noise: bool | None = None) -> PatientSession:
    """Return the patient session the ``virtual_patient`` node builds for a trial scenario.

    Parameters
    ----------
    patient : str or Patient
        Virtual patient.
    scenario : TrialScenario, Scenario, path, mapping or None
        The trial scenario (meals, rescue, sensor, pump, seed, HR_b), or a batch-simulator
        :class:`~virtual_patient.simulator.Scenario` (meals, rescue, programmed basal; no
        boluses: those are the policy's); None: no inputs.
    seed : int or None
        CGM noise seed instead of the scenario's (default 0 without a trial scenario).
    sensor_noise : bool or None
        CGM noise on or off instead of the scenario's (default on).
    """
    patient = _patient(patient)
    sc = as_scenario(scenario)
    noise: _Noise = {}
    if seed is not None:
        noise['seed'] = int(seed)
    if sensor_noise is not None:
        noise['sensor_noise'] = bool(sensor_noise)
    if sc is None:
        return PatientSession(patient, SessionConfig(**noise))
    if isinstance(sc, Scenario):
        if sc.boluses:
            raise ValueError('a closed loop takes its boluses from the policy: the batch '
                             'scenario must have none')
        return PatientSession(patient, SessionConfig(
            meals=sc.meals, dextrose=sc.dextrose, glucagon=sc.glucagon,
            programmed_basal_u_per_h=sc.basal_u_per_h, **noise))
    if sc.hr_b_bpm is not None:
        patient = patient.with_exercise(hr_b_bpm=float(sc.hr_b_bpm))
    leads = {m.announce_lead_min for m in sc.meals}
    if len(leads) > 1:
        raise ValueError(f'meals: announce_lead_min must be the same for every meal, got '
                         f'{sorted(leads)}')
    limits = {k: float(sc.pump[k]) for k in ('max_basal_u_per_h', 'max_bolus_u', 'max_iob_u')
              if sc.pump.get(k)}
    config = SessionConfig(
        meals=tuple(Meal(m.t_min, m.grams, m.duration_min) for m in sc.meals if m.grams > 0),
        dextrose=tuple(d for d in sc.dextrose if d.grams > 0),
        glucagon=tuple(g for g in sc.glucagon if g.amount > 0),
        announce_lead_min=sc.meals[0].announce_lead_min if sc.meals else 5,
        seed=noise.get('seed', sc.seed),
        sensor_noise=noise.get('sensor_noise', bool(sc.sensor['noise'])),
        sensor=sensor_params(sc.sensor['model']), pump=pump_params(sc.pump['model'], **limits))
    return PatientSession(patient, config,
                          iob_fn=delivered_bolus_iob if limits.get('max_iob_u') else None)


def heart_rate_source(patient, scenario=None):
    """Return ``hr(minute) -> bpm``: what ``hr_publisher`` publishes for this scenario.

    Bouts over the resting HR_b with seeded AR(1) noise, or the scenario's CSV trace; for a
    batch :class:`~virtual_patient.simulator.Scenario`, its bouts over the patient's HR_b or
    its trace, as :func:`virtual_patient.simulator.build_inputs` builds them.
    """
    patient = _patient(patient)
    sc = as_scenario(scenario)
    if sc is None:
        return lambda minute: patient.hr_b_bpm
    if isinstance(sc, Scenario):
        if sc.hr_trace is not None:
            values, _ = sc.hr_trace.per_minute(sc.minutes + 1)
        else:
            values = schedule_hr(np.arange(sc.minutes + 1, dtype=float), patient.hr_b_bpm,
                                 sc.bouts)
        return lambda minute: float(values[min(minute, len(values) - 1)])
    hr_b = float(sc.hr_b_bpm if sc.hr_b_bpm is not None else 70.0)
    noise = HeartRateNoise(sc.hr_noise_sd_bpm, sc.seed) if sc.hr_noise_sd_bpm > 0 else None
    trace = None
    if sc.hr_file:
        hr_trace = load_hr_csv(sc.hr_file)
        trace, _ = hr_trace.per_minute(int(math.floor(hr_trace.t_min[-1])) + 1)
    bouts = list(sc.bouts)

    def hr(minute: int) -> float:
        if trace is not None:
            value = float(trace[min(minute, len(trace) - 1)])
        else:
            value = float(schedule_hr([float(minute)], hr_b, bouts)[0])
        return value + (noise.at_minute(minute) if noise is not None else 0.0)
    return hr


class ClosedLoop:
    """One patient stepped minute by minute; :meth:`observe`, :meth:`apply`, :meth:`advance`.

    Parameters
    ----------
    patient : str or Patient
        Virtual patient, e.g. ``adult#001``.
    scenario : TrialScenario, Scenario, path, mapping or None
        Meals, rescue, sensor, pump, seed and heart rate, as a trial would run them (see
        :func:`session_for`).
    hr : callable, array_like or None
        Heart rate per minute (bpm) instead of the scenario's: ``hr(minute)`` or an array
        indexed by minute (held at its last value).
    session : PatientSession or None
        A ready-made session (then ``scenario`` only gives the heart rate).
    seed, sensor_noise : int, bool or None
        CGM noise seed and switch instead of the scenario's (:func:`session_for`).
    """

    def __init__(self, patient, scenario=None, hr=None, session: PatientSession | None = None,
                 seed: int | None = None, sensor_noise: bool | None = None):
        sc = as_scenario(scenario)
        self.session = (session if session is not None
                        else session_for(patient, sc, seed=seed, sensor_noise=sensor_noise))
        self.patient = self.session.patient
        if hr is None:
            self._hr = heart_rate_source(self.patient, sc)
        elif callable(hr):
            self._hr = hr
        else:
            values = np.asarray(hr, dtype=float)
            self._hr = lambda minute: float(values[min(minute, len(values) - 1)])
        self.last_cgm_mgdl: float | None = None
        self._observed = -1

    @property
    def minute(self) -> int:
        """Return the current minute (the model state is the one at its start)."""
        return self.session.minute

    def observe(self) -> Observation:
        """Take this minute's heart rate and return what a controller sees (once a minute)."""
        s = self.session
        if self._observed == s.minute:
            raise RuntimeError(f'observe() called twice in minute {s.minute}')
        self._observed = s.minute
        hr = float(self._hr(s.minute))
        s.set_heart_rate(hr)
        reading = s.cgm_reading()
        if reading is not None:
            self.last_cgm_mgdl = reading
        return Observation(t_min=s.minute, cgm_mgdl=reading, hr_bpm=hr,
                           announced_meals_g=tuple(float(g) for g in s.announcements_due()),
                           last_cgm_mgdl=self.last_cgm_mgdl)

    def apply(self, action: Action | None) -> None:
        """Send an action to the pump and the patient (bolus first, basal last, as on ROS)."""
        if action is None:
            return
        s = self.session
        if action.bolus_u:
            s.command_bolus(action.bolus_u)
        if action.glucagon_ug:
            s.add_glucagon(action.glucagon_ug)
        if action.carbs_g:
            s.add_carbs(action.carbs_g)
        if action.basal_u_per_h is not None:
            s.command_basal(action.basal_u_per_h)

    def advance(self) -> float:
        """Advance one minute; return the insulin delivered over it, U/h."""
        if self._observed != self.session.minute:
            self.observe()  # the heart rate of every minute is taken, as on ROS
        return self.session.advance()


def run_closed_loop(patient, policy, scenario=None, minutes: int | None = None,
                    every_minute: bool = False, hr=None, seed: int | None = None,
                    sensor_noise: bool | None = None) -> ClosedLoopResult:
    """Run ``policy`` in closed loop with one virtual patient; return the per-minute traces.

    Parameters
    ----------
    patient : str or Patient
        Virtual patient.
    policy : callable
        ``policy(Observation) -> Action or None``, called on each CGM sample and meal
        announcement (the minutes a ROS controller must answer in lockstep), or every minute.
    scenario : TrialScenario, Scenario, path, mapping or None
        Trial or batch scenario (its duration unless ``minutes`` is given).
    minutes : int or None
        Simulated minutes M; the traces have rows 0..M.
    every_minute : bool
        Call the policy every minute (``cgm_mgdl`` is None between samples).
    hr : callable, array_like or None
        Heart rate per minute, bpm (default: the scenario's ``hr_publisher`` profile).
    seed, sensor_noise : int, bool or None
        CGM noise seed and switch instead of the scenario's.
    """
    sc = as_scenario(scenario)
    if minutes is None:
        if sc is None:
            raise ValueError('give minutes or a scenario with duration_min')
        minutes = sc.minutes if isinstance(sc, Scenario) else sc.duration_min
    if not isinstance(minutes, int) or minutes < 1:
        raise ValueError(f'minutes must be a whole number >= 1, got {minutes!r}')
    loop = ClosedLoop(patient, sc, hr=hr, seed=seed, sensor_noise=sensor_noise)
    n = minutes + 1
    bg, cgm, hrs, insulin = (np.full(n, np.nan) for _ in range(4))
    insulin[-1] = 0.0
    actions = []
    for t in range(n):
        bg[t] = loop.session.bg_mgdl
        obs = loop.observe()
        hrs[t] = obs.hr_bpm
        cgm[t] = np.nan if obs.last_cgm_mgdl is None else obs.last_cgm_mgdl
        if t == minutes:
            break
        if every_minute or obs.cgm_mgdl is not None or obs.announced_meals_g:
            action = policy(obs)
            if action is not None and not isinstance(action, Action):
                raise TypeError(f'policy returned {type(action).__name__}, not an Action')
            actions.append((t, action))
            loop.apply(action)
        insulin[t] = loop.advance()
    s = loop.session
    return ClosedLoopResult(patient=loop.patient, t_min=np.arange(n), bg_mgdl=bg, cgm_mgdl=cgm,
                            hr_bpm=hrs, insulin_u_per_h=insulin, actions=actions,
                            counts=dict(s.counts, **s.pump.counts))


class ApControllerPolicy:
    """Our ``ap_controller`` core as a policy (what the node computes, without ROS).

    ``params`` are :class:`ap_controller.controller.ControllerParams` fields (e.g.
    ``exercise_strategy='basal_reduction'``); the patient's CR, CF, basal and HR_b fill the rest.
    Call with ``every_minute=True`` so the controller gets every heart-rate sample, as the node
    does; it answers only on CGM samples and announcements.
    """

    def __init__(self, patient, **params):
        from ap_controller.controller import Controller
        from t1d_ap.therapy import params_for_patient
        self.controller = Controller(params_for_patient(_patient(patient).name, **params))

    def __call__(self, obs: Observation) -> Action | None:
        """Answer one observation like the node: heart rate first, then cgm, then meals."""
        c = self.controller
        c.on_heart_rate(float(obs.t_min), obs.hr_bpm)
        commands = []
        if obs.cgm_mgdl is not None:
            commands.append(c.on_cgm(float(obs.t_min), obs.cgm_mgdl))
        commands += [c.on_meal_announcement(float(obs.t_min), g) for g in obs.announced_meals_g]
        if not commands:
            return None
        return Action(basal_u_per_h=commands[-1].basal_u_per_h,
                      bolus_u=sum(cmd.bolus_u for cmd in commands),
                      glucagon_ug=sum(cmd.glucagon_ug for cmd in commands))
