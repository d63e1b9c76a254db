"""Identification: the transfer-function variants, and beta re-estimated by the paper's PEM."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ap_controller.identification import identify
from ap_controller.pem import K_BOUNDS_MGDL_PER_BPM, T_BOUNDS_MIN
from t1d_ap.paper.arms import ArmResult
from t1d_ap.paper.published import PAPER_TF_ACCURACY, PAPER_TF_ESTIMATES
from t1d_ap.paper.signals import STATES_RISE_BPM
from t1d_common.records import Bout
from virtual_patient.beta_fit import fit_beta
from virtual_patient.exercise import PAPER_BETA_PER_BPM
from virtual_patient.simulator import Scenario, simulate


#: A long heart-rate step that identifies K and T (the 45-min session shows only a ramp), min.
LONG_STEP_MIN = 240
LONG_STEP_START_MIN = 60


#: Transfer-function identification variants: key -> (column title, description).
TF_VARIANTS = {
    'cgm45': ('CGM 5-min, 45-min session',
              "the paper's procedure on the noise-free CGM signal (subcutaneous glucose sampled "
              'every 5 min) over the 45-min session: the kind of data the paper fitted'),
    'bg45': ('BG 1-min, 45-min session',
             "the paper's procedure on the model's plasma BG (every minute) over the session"),
    'bg240': (f'BG 1-min, {LONG_STEP_MIN}-min step',
              f'a {LONG_STEP_MIN}-min step of the same 52 bpm from the same fasting state, '
              'fitted over the whole step (an experiment the clinic could not run)'),
}


@dataclass(frozen=True)
class TFRow:
    """One identified transfer function.

    Attributes
    ----------
    patient : str
        Virtual patient.
    variant : str
        Key of :data:`TF_VARIANTS`.
    tau_min, K_mgdl_per_bpm, T_min : float
        Delay (min), gain (mg/dL per bpm), time constant (min).
    fit : float
        The paper's FIT, dimensionless.
    rmse_mgdl : float
        The paper's RMSE, mg/dL.
    n : int
        Glucose samples fitted.
    at_bound : bool
        T or K reached a bound of the search (only the slope K/T is identified).
    """

    patient: str
    variant: str
    tau_min: float
    K_mgdl_per_bpm: float
    T_min: float
    fit: float
    rmse_mgdl: float
    n: int
    at_bound: bool

    @property
    def slope(self) -> float:
        """Return the initial slope K/T, mg/dL/min per bpm (identified even when K, T are not)."""
        return self.K_mgdl_per_bpm / self.T_min


def _tf_row(name: str, variant: str, ident) -> TFRow:
    tf = ident.tf
    at_bound = (tf.T_min >= T_BOUNDS_MIN[1] * (1 - 1e-6)
                or tf.K_mgdl_per_bpm >= K_BOUNDS_MGDL_PER_BPM[1] * (1 - 1e-6))
    return TFRow(patient=name, variant=variant, tau_min=tf.tau_min,
                 K_mgdl_per_bpm=tf.K_mgdl_per_bpm, T_min=tf.T_min, fit=tf.fit,
                 rmse_mgdl=tf.rmse_mgdl, n=tf.n, at_bound=at_bound)


def long_step(patients: list, minutes: int = LONG_STEP_MIN, rise_bpm: float = STATES_RISE_BPM,
              control_model: str = 'paper'):
    """Simulate a long heart-rate step from the fasting steady state (the identifiable test).

    Parameters
    ----------
    patients : list of Patient
        Patients at their fasting steady state.
    minutes : int
        Step duration, min.
    rise_bpm : float
        Step amplitude, bpm.
    control_model : str
        Exercise model (the reproduction: ``paper``).

    Returns
    -------
    virtual_patient.simulator.Result
        The batch result (no sensor noise), step from minute :data:`LONG_STEP_START_MIN`.
    """
    scenario = Scenario(minutes=LONG_STEP_START_MIN + int(minutes),
                        bouts=(Bout(float(LONG_STEP_START_MIN), float(minutes), rise_bpm),),
                        exercise_model=control_model)
    return simulate([], scenario, sensor_noise=False, patients=patients)


def identify_population(control: ArmResult, long_result) -> list[TFRow]:
    """Identify the transfer function of every patient in each variant of :data:`TF_VARIANTS`.

    Parameters
    ----------
    control : ArmResult
        The control arm (its exercise session is fitted).
    long_result : virtual_patient.simulator.Result
        The long step (:func:`long_step`).

    Returns
    -------
    list of TFRow
        Rows ordered by variant, then patient.
    """
    t = control.t_min.astype(float)
    cgm_t = t[::5]  # the CGM's sample instants (every 5 min from 0)
    lt = long_result.t_min.astype(float)
    rows: dict[str, list[TFRow]] = {'cgm45': [], 'bg45': [], 'bg240': []}
    for k, name in enumerate(control.patients):
        rows['cgm45'].append(_tf_row(name, 'cgm45', identify(
            cgm_t, control.sensor_mgdl[k, ::5], t, control.hr_bpm[k])))
        rows['bg45'].append(_tf_row(name, 'bg45', identify(
            t, control.bg_mgdl[k], t, control.hr_bpm[k])))
        rows['bg240'].append(_tf_row(name, 'bg240', identify(
            lt, long_result.bg_mgdl[k], lt, long_result.hr_bpm[k])))
    return [r for v in TF_VARIANTS for r in rows[v]]


@dataclass(frozen=True)
class BetaRow:
    """beta of one patient: the paper's, the model's, and re-estimated by the paper's PEM.

    Attributes
    ----------
    patient : str
        Virtual patient.
    paper_id : int or None
        The paper's patient number this virtual adult takes beta from (None: the median).
    paper_beta : float
        The paper's value, 1/bpm (NaN for none).
    model_beta : float
        beta the simulation used, 1/bpm.
    beta_bg, beta_cgm, beta_cgm_noisy : float
        Re-estimated from the plasma BG, from the noise-free CGM signal, from the noisy CGM
        readings (the scenario's sensor and seed), 1/bpm.
    rmse_bg, rmse_cgm, rmse_cgm_noisy : float
        RMSE of the simulated BG to those observations at the estimate, mg/dL.
    """

    patient: str
    paper_id: int | None
    paper_beta: float
    model_beta: float
    beta_bg: float
    beta_cgm: float
    beta_cgm_noisy: float
    rmse_bg: float
    rmse_cgm: float
    rmse_cgm_noisy: float


def _paper_id(name: str) -> int | None:
    group, number_text = name.split('#')
    number = int(number_text)
    return number if group == 'adult' and 1 <= number <= len(PAPER_BETA_PER_BPM) else None


def _paper_tf(pid: int | None) -> tuple[tuple[float | None, float | None, float | None],
                                        tuple[float | None, float | None]]:
    """Return the paper's (tau min, K, T min) and (FIT, RMSE) of its patient ``pid``.

    All None for a patient the paper does not print (``pid`` None: not one of its adults).
    """
    if pid is None:
        return (None, None, None), (None, None)
    return (PAPER_TF_ESTIMATES.get(pid, (None, None, None)),
            PAPER_TF_ACCURACY.get(pid, (None, None)))


def estimate_betas(control: ArmResult, patients: list) -> list[BetaRow]:
    """Re-estimate beta per patient by the paper's PEM from the control arm's session.

    The paper fitted the full model's BG, started at 125 mg/dL, to the patient's glucose over
    the exercise session, beta from 0.005. Here the observations are this model's own output, so
    the plasma BG must return the beta used (a check of the procedure), while the CGM (lagged by
    the subcutaneous compartment, and noisy) shows what the paper's data could give.

    Parameters
    ----------
    control : ArmResult
        The control arm.
    patients : list of Patient
        The same patients (at their fasting steady state).

    Returns
    -------
    list of BetaRow
        One row per patient.
    """
    start, end = control.trial.exercise_windows[0]
    # The protocol up to the end of the session (the meal and its bolus come later).
    scenario = Scenario(minutes=int(math.ceil(end)) + 1, bouts=control.trial.bouts,
                        exercise_model='paper')
    t = control.t_min.astype(float)
    cgm_t = np.arange(0, len(t), 5)
    out = []
    for k, p in enumerate(patients):
        fits = [fit_beta(p, scenario, t, control.bg_mgdl[k], (start, end)),
                fit_beta(p, scenario, t[cgm_t], control.sensor_mgdl[k, cgm_t], (start, end)),
                fit_beta(p, scenario, t[cgm_t], control.cgm_mgdl[k, cgm_t], (start, end))]
        pid = _paper_id(p.name)
        out.append(BetaRow(
            patient=p.name, paper_id=pid,
            paper_beta=PAPER_BETA_PER_BPM[pid - 1] if pid else float('nan'),
            model_beta=p.exercise.beta_per_bpm, beta_bg=fits[0].beta_per_bpm,
            beta_cgm=fits[1].beta_per_bpm, beta_cgm_noisy=fits[2].beta_per_bpm,
            rmse_bg=fits[0].rmse_mgdl, rmse_cgm=fits[1].rmse_mgdl,
            rmse_cgm_noisy=fits[2].rmse_mgdl))
    return out
