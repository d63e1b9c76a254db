"""The batch simulator: scenario inputs -> per-minute input arrays -> one compiled batch run.

Input semantics (README, "Simulator inputs"):

- a meal ``Meal(T, G, D)`` is eaten at G/D g/min during minutes [T, T+D); the gastric-emptying
  D of Dalla Man is the size of the eating episode (a run of consecutive minutes with intake),
  held until the next episode starts;
- dextrose ``Meal(T, G, D)`` is fast-acting glucose swallowed over [T, T+D) (default 1 min): it
  is absorbed through its own two compartments, not the mixed-meal stomach (model.py);
- a bolus ``Bolus(T, U)`` is delivered during [T, T+1) on top of basal; glucagon likewise;
- an exercise step ``Exercise(T, D, DHR)`` sets u_hr = DHR and marks exercise during [T, T+D);
- a recorded heart rate gives u_hr = max(0, HR - HR_b), exercise where u_hr > threshold (the
  paper model's w; the bench model needs no exercise flag);
- ``exercise_model`` selects the physiology the heart rate drives: ``bench`` (default),
  ``paper``, or ``none`` (heart rate ignored: plain UVA/Padova);
- row t of the result is the state at the start of minute t, t = 0..M; the inputs reported on
  row t are those of minute t.

The records are :mod:`t1d_common.records`'; meals, dextrose and glucagon become per-minute inputs
in :mod:`virtual_patient.intake`, as they do for the node's session.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field

import numpy as np

from hr_publisher.profiles import exercising as bout_exercising, HeartRateTrace, schedule_hr
from t1d_common.records import Bout
from t1d_common.units import MIN_PER_H
from virtual_patient.exercise import DEFAULT_EXERCISE_MODEL, EXERCISE_MODELS, u_hr_from_hr
from virtual_patient.intake import intake_schedule, meal_size_input
from virtual_patient.model import (
    DEFAULT_SUBSTEPS, initial_state, N_INPUTS, parameter_matrix, plasma_glucose_mgdl, S,
    sensor_glucose_mgdl, simulate_batch, U)
from virtual_patient.params import get_patient, P, Patient
from virtual_patient.sensor import CGM, noise_seed, SensorParams

CSV_COLUMNS = ('patient', 't_min', 'bg_mgdl', 'cgm_mgdl', 'hr_bpm', 'h', 'theta', 'w',
               'insulin_u_per_h')


class InputError(ValueError):
    """A scenario input that cannot be simulated; the message names the input."""


@dataclass(frozen=True)
class Scenario:
    """Open-loop inputs of a batch simulation (the same for every patient).

    Attributes
    ----------
    minutes : int
        Simulated minutes M; the result has rows 0..M.
    meals : tuple of Meal
        Meals (g, min).
    boluses : tuple of Dose
        Insulin boluses, U.
    basal_u_per_h : float or None
        Basal rate, U/h; None: each patient's own basal.
    bouts : tuple of Bout
        Heart-rate schedule (a step bout has no ramps).
    hr_trace : HeartRateTrace or None
        A recorded heart rate instead of bouts.
    dextrose : tuple of Meal
        Rescue glucose, g, each eaten within one minute.
    glucagon : tuple of Dose
        Subcutaneous glucagon, ug.
    exercise_model : str
        ``bench`` (default), ``paper``, or ``none`` (the heart rate does not act on the model:
        plain UVA/Padova). True and False are accepted for ``bench`` and ``none``.
    """

    minutes: int
    meals: tuple = ()
    boluses: tuple = ()
    basal_u_per_h: float | None = None
    bouts: tuple = ()
    hr_trace: HeartRateTrace | None = None
    dextrose: tuple = ()
    glucagon: tuple = ()
    exercise_model: str = DEFAULT_EXERCISE_MODEL

    def __post_init__(self):
        model = self.exercise_model
        if model is True or model is False:
            object.__setattr__(self, 'exercise_model', DEFAULT_EXERCISE_MODEL if model else 'none')
        elif model not in EXERCISE_MODELS + ('none',):
            raise InputError(f'--exercise-model must be one of {", ".join(EXERCISE_MODELS)} '
                             f'(or none), got {model!r}')
        if not isinstance(self.minutes, int) or self.minutes < 1:
            raise InputError(f'--minutes must be a whole number >= 1, got {self.minutes!r}')
        if self.basal_u_per_h is not None and not (
                math.isfinite(self.basal_u_per_h) and self.basal_u_per_h >= 0):
            raise InputError(f'--basal must be a finite rate >= 0 U/h, got {self.basal_u_per_h}')
        for label, items in (('meal', self.meals), ('dextrose', self.dextrose),
                             ('bolus', self.boluses), ('glucagon', self.glucagon)):
            for item in items:
                if not 0 <= item.t_min < self.minutes:
                    raise InputError(f'--{label} at minute {item.t_min} is outside the '
                                     f'simulation (0..{self.minutes - 1})')
        for bout in self.bouts:
            if bout.start_min >= self.minutes:
                raise InputError(f'--exercise at minute {bout.start_min:g} is outside the '
                                 f'simulation (0..{self.minutes - 1})')
        if self.bouts and self.hr_trace is not None:
            raise InputError('--exercise and --hr-csv cannot be combined: give the heart rate '
                             'one way')


@dataclass
class Result:
    """Per-minute traces of a batch run; arrays have shape (n_patients, M + 1).

    ``states`` has shape (n_patients, M + 1, N_STATES), or (n_patients, M + 1, 0) when the run
    kept only glucose (``simulate(..., full_states=False)``). ``km0_saturated_min`` counts the
    minutes where (1 - eps w) hit its floor; ``hr_gaps_filled`` the heart-rate minutes that were
    gaps.
    """

    patients: list
    t_min: np.ndarray
    states: np.ndarray
    bg_mgdl: np.ndarray
    cgm_mgdl: np.ndarray
    hr_bpm: np.ndarray
    insulin_u_per_h: np.ndarray
    km0_saturated_min: np.ndarray
    hr_gaps_filled: int = 0
    warnings: list = field(default_factory=list)

    def write_csv(self, path_or_file) -> None:
        """Write one row per minute per patient with the columns of :data:`CSV_COLUMNS`."""
        if not self.states.shape[2]:
            raise ValueError('write_csv needs the exercise states: simulate with '
                             'full_states=True')
        own = isinstance(path_or_file, str)
        f = open(path_or_file, 'w', newline='') if own else path_or_file
        try:
            writer = csv.writer(f)
            writer.writerow(CSV_COLUMNS)
            h = self.states[:, :, S.H]
            th = self.states[:, :, S.THETA]
            w = self.states[:, :, S.W]
            for k, patient in enumerate(self.patients):
                for t in range(len(self.t_min)):
                    writer.writerow((patient.name, int(self.t_min[t]),
                                     f'{self.bg_mgdl[k, t]:.6f}', f'{self.cgm_mgdl[k, t]:.4f}',
                                     f'{self.hr_bpm[k, t]:.3f}', f'{h[k, t]:.9g}',
                                     f'{th[k, t]:.9g}', f'{w[k, t]:.9g}',
                                     f'{self.insulin_u_per_h[k, t]:.6f}'))
        finally:
            if own:
                f.close()


def scenario_inputs(scenario: Scenario) -> np.ndarray:
    """Return the patient-independent input columns (M+1, N_INPUTS): intake and meal size D.

    Carbohydrate, dextrose (mg/min), glucagon (ug/min) and D (mg) are the same for every
    patient of a scenario; :func:`simulate` builds them once for the whole batch.
    """
    n = scenario.minutes + 1
    u = np.zeros((n, N_INPUTS))
    for minute, intake in intake_schedule(scenario.meals, scenario.dextrose,
                                          scenario.glucagon).items():
        if minute < n:
            u[minute, U.CHO] = intake.carbs_mg
            u[minute, U.DEXTROSE] = intake.dextrose_mg
            u[minute, U.GLUCAGON] = intake.glucagon_ug
    u[:, U.MEAL_SIZE] = meal_size_input(u[:, U.CHO])
    return u


def build_inputs(patient: Patient, scenario: Scenario, columns: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, int]:
    """Return (inputs (M+1, N_INPUTS), heart rate (M+1,) bpm, gap minutes filled).

    Row t holds the inputs of minute t; the simulation uses rows 0..M-1. ``columns`` is
    :func:`scenario_inputs` of ``scenario`` when the caller has it already.
    """
    n = scenario.minutes + 1
    u = (scenario_inputs(scenario) if columns is None else columns).copy()
    basal = patient.basal_u_per_h if scenario.basal_u_per_h is None else scenario.basal_u_per_h
    u[:, U.INSULIN] = basal / MIN_PER_H
    for bolus in scenario.boluses:
        u[bolus.t_min, U.INSULIN] += bolus.amount
    minutes = np.arange(n, dtype=float)
    hr_b = patient.hr_b_bpm
    filled = 0
    if scenario.hr_trace is not None:
        hr, filled = scenario.hr_trace.per_minute(n)
        u_hr = u_hr_from_hr(hr, hr_b)
        active = u_hr > patient.exercise.threshold_bpm
    else:
        hr = schedule_hr(minutes, hr_b, scenario.bouts)
        u_hr = u_hr_from_hr(hr, hr_b)
        active = bout_exercising(minutes, scenario.bouts)
    if scenario.exercise_model != 'none':
        u[:, U.U_HR] = u_hr
        u[:, U.EXERCISING] = active
    return u, hr, filled


def model_name(scenario: Scenario) -> str:
    """Return the exercise model whose parameters the run uses (``none`` runs either)."""
    return DEFAULT_EXERCISE_MODEL if scenario.exercise_model == 'none' else scenario.exercise_model


def simulate(patient_names, scenario: Scenario, sensor_noise: bool = True, seed: int = 0,
             sensor: SensorParams = SensorParams(), n_sub: int = DEFAULT_SUBSTEPS,
             patients: list | None = None, full_states: bool = True) -> Result:
    """Simulate every patient in ``patient_names`` under ``scenario`` in one batch call.

    ``patients`` may give :class:`Patient` records directly (e.g. with a changed beta).
    ``full_states=False`` keeps only glucose (``Result.states`` has no columns; BG, CGM, heart
    rate and insulin as always): 1000 patient-days of every state are 334 MB to write and read.
    """
    if patients is None:
        patients = [get_patient(name) for name in patient_names]
    # Inputs, parameters and initial state once per distinct patient record: a population that
    # repeats patients (1000 = 100 x the 10 adults) pays the Python side 10 times, not 1000,
    # and the kernel reads each distinct input set through ``index``.
    rows: dict[int, int] = {}
    index = np.array([rows.setdefault(id(p), len(rows)) for p in patients], dtype=np.intp)
    distinct = list({id(p): p for p in patients}.values())
    columns = scenario_inputs(scenario)
    built = [build_inputs(p, scenario, columns) for p in distinct]
    inputs = np.stack([b[0] for b in built])
    hrs = np.stack([b[1] for b in built])[index]
    filled = built[0][2]
    x0 = np.stack([initial_state(p) for p in distinct])[index]
    params = parameter_matrix(distinct, model_name(scenario))[index]
    record = None if full_states else (S.GP, S.GS)
    out, saturated = simulate_batch(x0, params, np.ascontiguousarray(inputs[:, :-1]), n_sub,
                                    record=record, input_rows=index)
    if full_states:
        states = out
        if model_name(scenario) == 'paper':
            # w is u_hr itself while exercising: report it so on row t (minute t's value), as
            # the paper defines it; the integrator never reads the stored w of an exercising
            # minute.
            exercising = inputs[index, :, U.EXERCISING] > 0.5
            states[:, :, S.W] = np.where(exercising, inputs[index, :, U.U_HR],
                                         states[:, :, S.W])
        bg = plasma_glucose_mgdl(states, params[:, None, :])
        gs = sensor_glucose_mgdl(states, params[:, None, :])
    else:
        states = np.empty(out.shape[:2] + (0,))  # not a view: out is freed
        vg = params[:, None, P.VG]   # as plasma_glucose_mgdl and sensor_glucose_mgdl divide
        bg = out[:, :, 0] / vg
        gs = out[:, :, 1] / vg
    if sensor_noise:
        cgm = np.stack([CGM(sensor, noise_seed(seed, p.name)).trace(gs[k])
                        for k, p in enumerate(patients)])
    else:
        cgm = CGM(sensor, noise=False).trace(gs)
    insulin = (inputs[:, :, U.INSULIN] * MIN_PER_H)[index]
    result = Result(patients=list(patients), t_min=np.arange(scenario.minutes + 1),
                    states=states, bg_mgdl=bg, cgm_mgdl=cgm, hr_bpm=hrs,
                    insulin_u_per_h=insulin, km0_saturated_min=saturated,
                    hr_gaps_filled=int(filled))
    if result.hr_gaps_filled:
        result.warnings.append(
            f'heart-rate CSV: {result.hr_gaps_filled} minute(s) without a sample were filled '
            'by linear interpolation')
    for k, p in enumerate(patients):
        if saturated[k]:
            w_max = (1 - p.exercise.km0_factor_min) / p.exercise.eps_per_bpm
            result.warnings.append(
                f'{p.name}: Km0 (1 - eps w) saturated at {p.exercise.km0_factor_min:g} for '
                f'{int(saturated[k])} min (w above {w_max:g} bpm)')
    return result


def default_bout(t_min: int, duration_min: int, rise_bpm: float) -> Bout:
    """Return the step bout of ``--exercise T:D:DHR``."""
    return Bout(float(t_min), float(duration_min), float(rise_bpm))
