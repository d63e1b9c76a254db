"""Figures (drawn on the Agg canvas, never through pyplot, like t1d_ap.plots)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import numpy as np

from ap_controller.tf_model import bode
from t1d_ap.paper.identification import TF_VARIANTS, TFRow
from t1d_ap.paper.published import PAPER_TF_ESTIMATES
from t1d_ap.paper.signals import ExerciseStates
from t1d_common.units import MIN_PER_H


#: Bode frequencies, rad/min.
BODE_W_RAD_PER_MIN = np.logspace(-4.0, 0.0, 241)


def _figure(nrows: int, ncols: int = 1,
            sharex: Literal['none', 'all', 'row', 'col'] | bool = True):
    """Return a figure of the paper's kind (twin axes, columns): its margins computed."""
    from t1d_ap.plots import new_figure
    return new_figure(nrows, ncols, sharex, layout='constrained')


def _save(fig, path) -> str:
    from t1d_ap.plots import save_png
    return save_png(fig, path)


def exercise_states_figure(path, states: ExerciseStates) -> str:
    """Draw h, theta and w against time in hours, as the paper's figure, with their factors.

    Each panel's right axis shows the factor the signal puts on the model: 1 + beta h on Vm0,
    1 + gamma theta on Vmx, 1 - eps w on Km0.

    Parameters
    ----------
    path : str or os.PathLike
        Output PNG.
    states : ExerciseStates
        The signals (:func:`exercise_states`).

    Returns
    -------
    str
        ``path``.
    """
    from t1d_ap.plots import EXERCISE_END_COLOR, EXERCISE_START_COLOR
    ex = states.params
    th = states.t_min / MIN_PER_H
    fig, axes = _figure(3)
    panels = (
        (states.h_bpm, 'h (bpm)', lambda v: 1.0 + ex.beta_per_bpm * v, 'Vm0 factor 1 + beta h'),
        (states.theta, 'theta (-)', lambda v: 1.0 + ex.gamma * v, 'Vmx factor 1 + gamma theta'),
        (states.w_bpm, 'w (bpm)', lambda v: 1.0 - ex.eps_per_bpm * v, 'Km0 factor 1 - eps w'),
    )
    for ax, (values, label, factor, flabel) in zip(axes[:, 0], panels):
        ax.plot(th, values, color='tab:blue', lw=1.8)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.axvline(0.0, color=EXERCISE_START_COLOR, ls='--', lw=1.2)
        ax.axvline(states.duration_min / MIN_PER_H, color=EXERCISE_END_COLOR, ls='--', lw=1.2)
        twin = ax.twinx()
        lo, hi = ax.get_ylim()
        twin.set_ylim(factor(lo), factor(hi))
        twin.set_ylabel(flabel, fontsize=8, color='grey')
        twin.tick_params(axis='y', labelsize=8, colors='grey')
    axes[-1, 0].set_xlabel('time (h)')
    axes[-1, 0].set_xlim(th[0], th[-1])
    fig.suptitle(f'Exercise signals for a {states.rise_bpm:g} bpm step of '
                 f'{states.duration_min:g} min\nbeta = {ex.beta_per_bpm:g} 1/bpm, gamma = '
                 f'{ex.gamma:g}, eps = {ex.eps_per_bpm:g} 1/bpm, tau_h = {ex.tau_h_min:g} min, '
                 f'kappa = {ex.kappa_per_min:g} 1/min, tau_theta = {ex.tau_theta_min:g} min',
                 fontsize=10)
    return _save(fig, path)


def bode_data(rows: list[TFRow], w=BODE_W_RAD_PER_MIN) -> list[tuple]:
    """Return Bode rows (source, patient, w, magnitude dB, phase deg) of ours and the paper's.

    Parameters
    ----------
    rows : list of TFRow
        Our identified transfer functions.
    w : array_like
        Frequencies, rad/min.

    Returns
    -------
    list of tuple
        ``(source, patient, w rad/min, magnitude dB, phase deg)``; ``source`` is a variant key
        or ``paper``.
    """
    out: list[tuple[str, str, float, float, float]] = []
    for r in rows:
        mag, ph = bode(r.K_mgdl_per_bpm, r.T_min, r.tau_min, w)
        out.extend((r.variant, r.patient, float(a), float(b), float(c))
                   for a, b, c in zip(w, mag, ph))
    for pid, (tau, K, T) in PAPER_TF_ESTIMATES.items():
        mag, ph = bode(K, T, tau, w)
        out.extend(('paper', f'paper#{pid}', float(a), float(b), float(c))
                   for a, b, c in zip(w, mag, ph))
    return out


def bode_figure(path, rows: list[TFRow], w=BODE_W_RAD_PER_MIN) -> str:
    """Draw the Bode diagrams of our transfer functions per variant, the paper's nine in grey.

    Parameters
    ----------
    path : str or os.PathLike
        Output PNG.
    rows : list of TFRow
        Our identified transfer functions (all variants).
    w : array_like
        Frequencies, rad/min.

    Returns
    -------
    str
        ``path``.
    """
    variants = [v for v in TF_VARIANTS if any(r.variant == v for r in rows)]
    fig, axes = _figure(2, len(variants), sharex=True)
    paper = [bode(K, T, tau, w) for tau, K, T in PAPER_TF_ESTIMATES.values()]
    colors = [f'C{i}' for i in range(10)]
    for j, v in enumerate(variants):
        ax_m, ax_p = axes[0, j], axes[1, j]
        for k, (mag, ph) in enumerate(paper):
            lab = 'paper (9 patients)' if k == 0 else None
            ax_m.semilogx(w, mag, color='grey', ls='--', lw=1.0, label=lab)
            ax_p.semilogx(w, ph, color='grey', ls='--', lw=1.0)
        mine = [r for r in rows if r.variant == v]
        for k, r in enumerate(mine):
            mag, ph = bode(r.K_mgdl_per_bpm, r.T_min, r.tau_min, w)
            lab = r.patient.replace('adult', 'a') + (' *' if r.at_bound else '')
            ax_m.semilogx(w, mag, color=colors[k % 10], lw=1.3, label=lab)
            ax_p.semilogx(w, ph, color=colors[k % 10], lw=1.3)
        ax_m.set_title(TF_VARIANTS[v][0], fontsize=10)
        ax_p.set_xlabel('frequency (rad/min)')
        for ax in (ax_m, ax_p):
            ax.grid(True, alpha=0.3)
        ax_m.legend(fontsize=6, ncols=2, loc='lower left')
    axes[0, 0].set_ylabel('magnitude (dB of mg/dL per bpm)')
    axes[1, 0].set_ylabel('phase (deg)')
    fig.suptitle('Bode diagrams of G(s) = -K exp(-s tau)/(T s + 1): ours (colour; * = K, T at a '
                 'search bound) and the paper\'s (grey dashed)', fontsize=10)
    return _save(fig, path)


def arm_figures(out_dir: Path, arms: dict, arms_bench: dict) -> list[str]:
    """Draw the population figure of every arm with both exercise models, on one glucose axis.

    Parameters
    ----------
    out_dir : pathlib.Path
        Output directory.
    arms : dict
        Arm key -> ArmResult with the paper's exercise model.
    arms_bench : dict
        Arm key -> ArmResult of the same protocol with the bench model.

    Returns
    -------
    list of str
        The PNG paths.
    """
    from t1d_ap.plots import population_figure
    traces = [a.bg_mgdl for a in arms.values()] + [a.bg_mgdl for a in arms_bench.values()]
    lo = min(float(np.percentile(x, 25, axis=0).min()) for x in traces)
    hi = max(float(np.percentile(x, 75, axis=0).max()) for x in traces)
    ylim = (10.0 * math.floor(min(lo, 70.0) / 10.0) - 10.0, 10.0 * math.ceil(hi / 10.0) + 10.0)
    paths = []
    for key, arm in arms.items():
        n = len(arm.patients)
        paths.append(population_figure(
            out_dir / arm.arm.figure, arm.t_min, arm.bg_mgdl, 'plasma glucose (mg/dL)',
            title=f'{arm.arm.short}: {n} virtual adults from {arm.bg_mgdl[0, 0]:g} mg/dL '
                  'fasting (simulated)',
            markers={'exercise': arm.trial.exercise_windows, 'meals': list(arm.trial.meals)},
            traces2=arms_bench[key].bg_mgdl, label='paper exercise model',
            label2='bench exercise model', hlines=(70, 180), ylim=ylim))
    return paths
