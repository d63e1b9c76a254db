"""The paper's clinical arms: their definitions, open-loop simulation and numeric summary."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from t1d_ap.scenario import TrialScenario
from t1d_common.units import MIN_PER_H
from virtual_patient.model import (
    DEFAULT_SUBSTEPS, initial_state, parameter_matrix, plasma_glucose_mgdl,
    sensor_glucose_mgdl, simulate_batch, U)
from virtual_patient.sensor import CGM, noise_seed, sensor_params
from virtual_patient.simulator import build_inputs


@dataclass(frozen=True)
class Arm:
    """One clinical arm of the paper.

    Attributes
    ----------
    key : str
        Short name (file names: ``fig_{key}_arm.png`` or ``fig_basal_reduction.png``).
    scenario_file : str
        Shipped scenario, relative to the scenario directory.
    title : str
        The paper's name of the arm and its intervention.
    figure : str
        Output figure file name.
    short : str
        Short name for the figure's title.
    """

    key: str
    scenario_file: str
    title: str
    figure: str
    short: str


ARMS = (
    Arm('control', 'paper_control.yaml', 'Control arm (no intervention)', 'fig_control_arm.png',
        'Control arm'),
    Arm('basal_reduction', 'paper_basal_reduction.yaml',
        'Strategy 1: basal insulin -50 % from 60 min before exercise to its end',
        'fig_basal_reduction.png', 'Strategy 1 (basal -50 %, -60 min to end)'),
    Arm('dextrose', 'paper_dextrose.yaml',
        'Strategy 2: 20 g glucose tablets 5 min before and 30 min into exercise',
        'fig_dextrose_arm.png', 'Strategy 2 (2 x 20 g glucose tablets)'),
    Arm('glucagon', 'paper_glucagon.yaml', 'Strategy 3: 150 ug glucagon sc 5 min before exercise',
        'fig_glucagon_arm.png', 'Strategy 3 (150 ug glucagon)'),
)


@dataclass(frozen=True, eq=False)
class ArmResult:
    """A simulated arm: per-minute traces of every patient, shape (n_patients, M + 1).

    Attributes
    ----------
    arm : Arm
        Which arm.
    trial : TrialScenario
        Its scenario.
    patients : list of str
        Patient names.
    t_min : ndarray
        Minutes 0..M.
    bg_mgdl : ndarray
        Plasma glucose, mg/dL.
    sensor_mgdl : ndarray
        Subcutaneous glucose Gs/Vg (the noise-free CGM signal), mg/dL.
    cgm_mgdl : ndarray
        CGM readings as the scenario's sensor gives them (noise, seed), held between samples.
    hr_bpm : ndarray
        Heart rate, bpm.
    insulin_u_per_h : ndarray
        Insulin delivered over minute t, U/h.
    warnings : list of str
        Model warnings (Km0 saturation).
    exercise_model : str
        ``paper``, ``bench`` or ``none`` (heart rate ignored).
    """

    arm: Arm
    trial: TrialScenario
    patients: list
    t_min: np.ndarray
    bg_mgdl: np.ndarray
    sensor_mgdl: np.ndarray
    cgm_mgdl: np.ndarray
    hr_bpm: np.ndarray
    insulin_u_per_h: np.ndarray
    warnings: list = field(default_factory=list)
    exercise_model: str = 'paper'


def basal_reduction_fraction(trial: TrialScenario) -> float:
    """Return the fraction of basal cut during exercise in ``trial`` (0 without the strategy).

    Parameters
    ----------
    trial : TrialScenario
        The scenario.

    Returns
    -------
    float
        Fraction, dimensionless in [0, 1] (the controller's default 0.5 if not given).
    """
    if trial.strategy != 'basal_reduction':
        return 0.0
    return float(trial.controller_params.get('basal_reduction_fraction', 0.5))


def basal_reduction_window(trial: TrialScenario, start: float, end: float) -> tuple:
    """Return the minutes [from, to) of strategy 1's cut around the bout [start, end).

    The registered protocol (NCT02660242) starts the 50 % reduction 60 min before exercise and
    keeps it to the end of exercise: the scenario says so with the controller's
    ``reduction_lead_min`` (and ``reduction_extend_min`` after the end), as ap_controller reads
    them.
    """
    lead = float(trial.controller_params.get('reduction_lead_min', 0.0))
    extend = float(trial.controller_params.get('reduction_extend_min', 0.0))
    return max(start - lead, 0.0), end + extend


def simulate_arm(arm: Arm, trial: TrialScenario, patients: list,
                 exercise_model: str = 'paper') -> ArmResult:
    """Simulate one arm open loop for ``patients`` (each at its own basal) in one batch call.

    Each patient gets the scenario's meals with a bolus of carbs/CR (its own CR), its basal, and
    for strategy 1 the basal cut by the scenario's fraction over :func:`basal_reduction_window`
    of every exercise window; the tablets of strategy 2 are fast-acting glucose (the
    simulator's dextrose path, not the mixed-meal stomach).

    Parameters
    ----------
    arm : Arm
        The arm.
    trial : TrialScenario
        Its scenario.
    patients : list of Patient
        Patients, e.g. from :func:`fasting_population` (their basal and initial state are used).
    exercise_model : str
        ``paper`` (default: the reproduction), ``bench``, or ``none`` (plain UVA/Padova).

    Returns
    -------
    ArmResult
        The traces.
    """
    fraction = basal_reduction_fraction(trial)
    per_patient: list[np.ndarray] = []
    hrs = []
    for p in patients:
        scenario = replace(trial.open_loop_scenario(p.cr_g_per_u), exercise_model=exercise_model)
        u, hr, _ = build_inputs(p, scenario)
        for start, end in trial.exercise_windows:
            lo, hi = basal_reduction_window(trial, start, end)
            rows = slice(int(math.ceil(lo)), int(math.ceil(hi)))
            # Cut the programmed basal, not a bolus that may fall in the window.
            u[rows, U.INSULIN] -= fraction * p.basal_u_per_min
        per_patient.append(u)
        hrs.append(hr)
    inputs = np.stack(per_patient)
    x0 = np.stack([initial_state(p) for p in patients])
    params = parameter_matrix(patients, 'paper' if exercise_model == 'none' else exercise_model)
    states, saturated = simulate_batch(x0, params, np.ascontiguousarray(inputs[:, :-1]),
                                       DEFAULT_SUBSTEPS)
    bg = plasma_glucose_mgdl(states, params[:, None, :])
    gs = sensor_glucose_mgdl(states, params[:, None, :])
    sensor = sensor_params(trial.sensor['model'])
    cgm = np.stack([CGM(sensor, noise_seed(trial.seed, p.name), noise=trial.sensor['noise'])
                    .trace(gs[k]) for k, p in enumerate(patients)])
    warnings = [f'{arm.key} ({exercise_model}): {p.name}: Km0 factor saturated for '
                f'{int(saturated[k])} min' for k, p in enumerate(patients) if saturated[k]]
    return ArmResult(arm=arm, trial=trial, patients=[p.name for p in patients],
                     t_min=np.arange(trial.duration_min + 1), bg_mgdl=bg, sensor_mgdl=gs,
                     cgm_mgdl=cgm, hr_bpm=np.stack(hrs),
                     insulin_u_per_h=inputs[:, :, U.INSULIN] * MIN_PER_H, warnings=warnings,
                     exercise_model=exercise_model)


#: Per-patient quantities of an arm summary: key -> (column title, unit).
ARM_QUANTITIES = {
    'bg_start': ('BG at exercise start', 'mg/dL'),
    'drop': ('drop during exercise', 'mg/dL'),
    'bg_end_exercise': ('BG at exercise end', 'mg/dL'),
    'bg_end_plus_30': ('BG 30 min after exercise', 'mg/dL'),
    'nadir': ('nadir before the meal', 'mg/dL'),
    'nadir_time': ('time of nadir', 'min'),
    'bg_meal': ('BG at the meal', 'mg/dL'),
    'peak_after_meal': ('peak after the meal', 'mg/dL'),
    'bg_end': ('BG at the end', 'mg/dL'),
}


def summarize_arm(arm: ArmResult) -> dict:
    """Return the numeric summary of an arm, per patient and for the population median trace.

    The nadir is the lowest BG from the start of exercise to the meal (the exercise nadir the
    paper discusses); the drop during exercise is BG at its start minus BG at its end.

    Parameters
    ----------
    arm : ArmResult
        The simulated arm.

    Returns
    -------
    dict
        ``per_patient``: key of :data:`ARM_QUANTITIES` -> list over patients (mg/dL or min);
        ``median_trace``: the same quantities of the population median trace; ``below_70``:
        patients whose BG went under 70 mg/dL at any time; ``min_bg``: lowest BG per patient.
    """
    start, end = (int(round(v)) for v in arm.trial.exercise_windows[0])
    meal = int(arm.trial.meals[0].t_min) if arm.trial.meals else arm.bg_mgdl.shape[1] - 1

    def quantities(bg):
        seg = bg[..., start:meal + 1]
        k = np.argmin(seg, axis=-1)
        return {'bg_start': bg[..., start], 'drop': bg[..., start] - bg[..., end],
                'bg_end_exercise': bg[..., end],
                'bg_end_plus_30': bg[..., min(end + 30, bg.shape[-1] - 1)],
                'nadir': np.min(seg, axis=-1),
                'nadir_time': (start + k).astype(float), 'bg_meal': bg[..., meal],
                'peak_after_meal': np.max(bg[..., meal:], axis=-1), 'bg_end': bg[..., -1]}

    per = quantities(arm.bg_mgdl)
    med = quantities(np.median(arm.bg_mgdl, axis=0))
    return {'arm': arm.arm.key, 'title': arm.arm.title, 'exercise_model': arm.exercise_model,
            'patients': list(arm.patients),
            'exercise_min': [start, end], 'meal_min': meal,
            'per_patient': {k: [float(v) for v in per[k]] for k in ARM_QUANTITIES},
            'median_trace': {k: float(med[k]) for k in ARM_QUANTITIES},
            'median_trace_start': float(np.median(arm.bg_mgdl[:, 0])),
            'min_bg': [float(v) for v in arm.bg_mgdl.min(axis=1)],
            'below_70': int(np.sum(arm.bg_mgdl.min(axis=1) < 70.0))}
