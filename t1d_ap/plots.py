"""PNG figures of trials: one patient's traces, and population median / IQR bands.

The figures are drawn on matplotlib's Agg canvas directly (``Figure`` + ``FigureCanvasAgg``),
never through ``pyplot``: so nothing needs a display, the process-wide backend of whoever
imports this module is left alone, and no figure is kept in pyplot's registry (each figure is
released when the function returns; there is nothing to close).

Every figure is ``FIGSIZE_IN`` at ``DPI`` (10 x 7 in at 100 dpi = 1000 x 700 px) whatever its
content (never ``bbox_inches='tight'``, which would change the size): a trial's or a
population's panels have fixed margins (:func:`new_figure`), which save the second draw a
computed layout costs at every save. Times are given in minutes and drawn in hours.

Markers follow the paper's figures: exercise start a dashed red line, exercise end a dashed
yellow line, a meal a dashed purple line.

``events`` / ``markers`` dicts accept the keys

- ``exercise``: ``(start_min, end_min)`` or a list of such pairs;
- ``meals``: a list of meal times (min), ``(t_min, grams)`` pairs or objects with ``t_min`` and
  ``grams`` (e.g. :class:`t1d_common.records.Meal`);
- ``boluses`` (trial figure only): a list of bolus times, ``(t_min, units)`` pairs or objects
  with ``t_min`` and ``amount`` (e.g. :class:`t1d_common.records.Dose`).
"""

from __future__ import annotations

import os
from typing import Literal

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from t1d_common.units import MIN_PER_H

FIGSIZE_IN = (10.0, 7.0)
DPI = 100

EXERCISE_START_COLOR = 'red'
EXERCISE_END_COLOR = '#e6c000'  # yellow, a little darker than pure yellow to show on white
MEAL_COLOR = 'purple'
POPULATION_COLORS = ('tab:blue', 'tab:green')
BG_COLOR = 'tab:blue'
CGM_COLOR = 'tab:orange'
HR_COLOR = 'tab:pink'
INSULIN_COLOR = 'tab:blue'
BOLUS_COLOR = 'navy'
BAND_ALPHA = 0.3
# PNGs carry no matplotlib version, so the same figure gives the same bytes after an upgrade.
_PNG_METADATA = {'Software': None}
#: Figure fractions of the fixed layout: room for a tick label of 4 digits and its axis label
#: on the left, the time axis's ticks and label at the bottom.
FIXED_MARGINS = {'left': 0.08, 'right': 0.985, 'bottom': 0.075, 'top': 0.975, 'hspace': 0.1}
#: Top of the axes when the figure or its single axes carries a title.
TITLED_TOP = 0.935


# --------------------------------------------------------------------------- helpers

def new_figure(nrows: int, ncols: int = 1,
               sharex: Literal['none', 'all', 'row', 'col'] | bool = True,
               layout: Literal['fixed', 'constrained'] = 'fixed'):
    """Return a ``FIGSIZE_IN`` figure on the Agg canvas and its (nrows, ncols) axes.

    ``layout='fixed'``: the margins of :data:`FIXED_MARGINS`, for figures of stacked panels
    with a shared time axis (a trial, a population), whose labels fit them. 'constrained'
    computes the margins at every save from the drawn labels: figures with twin axes or
    columns need it, at the cost of a second draw (0.16-0.27 s a figure here, BENCHMARKS.md).
    """
    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI,
                 layout='constrained' if layout == 'constrained' else None)
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False)
    if layout == 'fixed':
        fig.subplots_adjust(**FIXED_MARGINS)
    return fig, axes


def _with_title_room(fig) -> None:
    """Lower the top margin of a fixed-layout figure for its suptitle or axes title."""
    fig.subplots_adjust(top=TITLED_TOP)


def save_png(fig, path) -> str:
    """Write ``fig`` to ``path`` as a PNG without a software tag; return the path."""
    path = os.fspath(path)
    fig.savefig(path, format='png', dpi=DPI, metadata=_PNG_METADATA)
    return path


def _time_amount(item, amount_attr):
    """(t_min, amount or None) of a marker given as a number, a pair or an object."""
    if hasattr(item, 't_min'):
        return float(item.t_min), getattr(item, amount_attr, None)
    if isinstance(item, (tuple, list)):
        return float(item[0]), (item[1] if len(item) > 1 else None)
    return float(item), None


def _exercise_bouts(markers):
    bouts = markers.get('exercise')
    if not bouts:
        return []
    if len(bouts) == 2 and np.isscalar(bouts[0]):
        bouts = (bouts,)
    return [(float(s), float(e)) for s, e in bouts]


def _draw_markers(axes, markers, label_axis=None):
    """Exercise and meal lines on every axis; legend entries and meal sizes on ``label_axis``."""
    bouts = _exercise_bouts(markers)
    meals = [_time_amount(m, 'grams') for m in markers.get('meals') or ()]
    for ax in axes:
        first = ax is label_axis
        for k, (s, e) in enumerate(bouts):
            lab = first and k == 0
            ax.axvspan(s / MIN_PER_H, e / MIN_PER_H, color=EXERCISE_START_COLOR, alpha=0.06, lw=0)
            ax.axvline(s / MIN_PER_H, color=EXERCISE_START_COLOR, ls='--', lw=1.2,
                       label='exercise start' if lab else None)
            ax.axvline(e / MIN_PER_H, color=EXERCISE_END_COLOR, ls='--', lw=1.2,
                       label='exercise end' if lab else None)
        for k, (t, grams) in enumerate(meals):
            ax.axvline(t / MIN_PER_H, color=MEAL_COLOR, ls='--', lw=1.2,
                       label='meal' if first and k == 0 else None)
            if first and grams is not None:
                ax.annotate(f'{float(grams):g} g', (t / MIN_PER_H, 1.0),
                            xycoords=('data', 'axes fraction'), xytext=(2, -2),
                            textcoords='offset points', ha='left', va='top', fontsize=8,
                            color=MEAL_COLOR)


def _series(t_min, values, name):
    if values is None:
        return None
    v = np.asarray(values, dtype=float)
    if v.shape != t_min.shape:
        raise ValueError(f'{name} must have the shape of t_min {t_min.shape}, got {v.shape}')
    return v


def _clock_axis(ax, clock_start_min) -> None:
    """Label the x axis in hours since t = 0, or in times of day from ``clock_start_min``.

    ``clock_start_min``: minutes after midnight at t = 0, min (None: hours since t = 0).
    """
    if clock_start_min is None:
        ax.set_xlabel('time (h)')
        return
    from matplotlib.ticker import FuncFormatter, MultipleLocator

    def clock(x_h, _pos):
        minute = int(round(x_h * MIN_PER_H + clock_start_min)) % 1440
        return f'{minute // 60:02d}:{minute % 60:02d}'
    span_h = max(abs(x) for x in ax.get_xlim())
    ax.xaxis.set_major_locator(MultipleLocator(1.0 if span_h <= 12 else 3.0 if span_h <= 48
                                               else 12.0))
    ax.xaxis.set_major_formatter(FuncFormatter(clock))
    ax.set_xlabel('time of day (hh:mm)')


def _time_axis(t_min):
    t = np.asarray(t_min, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f't_min must be a non-empty 1-D array, got shape {t.shape}')
    return t


# --------------------------------------------------------------------------- public API

def trial_figure(path, t_min, bg, cgm, hr, insulin_u_per_h, events: dict | None = None,
                 title: str | None = None, cgm_t_min=None, clock_start_min=None) -> str:
    """Draw one patient's trial (BG and CGM, heart rate, insulin delivery) as a PNG.

    Parameters
    ----------
    path : str or os.PathLike
        Output PNG file.
    t_min : array_like, shape (T,)
        Sample times, min (drawn in h).
    bg : array_like, shape (T,), or None
        Plasma glucose, mg/dL.
    cgm : array_like or None
        Sensor glucose, mg/dL, at ``t_min`` or at ``cgm_t_min``; NaN samples are skipped, so a
        per-minute array holding a reading every 5 min draws as a connected line.
    hr : array_like, shape (T,), or None
        Heart rate, bpm.
    insulin_u_per_h : array_like, shape (T,), or None
        Insulin delivered, U/h; row t is the rate over [t, t + 1) (drawn as steps), so a bolus
        of B U given in one minute is a spike of 60 B U/h.
    events : dict, optional
        ``exercise``, ``meals``, ``boluses`` (module docstring). Boluses are marked by
        triangles on top of the insulin panel, labelled in U when the amount is known.
    title : str, optional
        Figure title.
    cgm_t_min : array_like, optional
        Times of ``cgm``, min, when they differ from ``t_min``.
    clock_start_min : int, optional
        Time of day at t = 0, minutes after midnight: the time axis is labelled HH:MM.

    Returns
    -------
    str
        ``path``. The PNG is 1000 x 700 px.

    Notes
    -----
    The insulin axis is scaled to the basal part of the trace (up to 1.5 x its 99th
    percentile) when boluses would otherwise flatten it; readings above the axis are marked by
    small triangles at its top edge, so no delivery is hidden.
    """
    events = events or {}
    t = _time_axis(t_min)
    th = t / MIN_PER_H
    bg = _series(t, bg, 'bg')
    hr = _series(t, hr, 'hr')
    ins = _series(t, insulin_u_per_h, 'insulin_u_per_h')
    if cgm is not None:
        ct = t if cgm_t_min is None else _time_axis(cgm_t_min)
        cgm = _series(ct, cgm, 'cgm')
    fig, axes = new_figure(3)
    ax_g, ax_hr, ax_i = axes[:, 0]

    ax_g.axhspan(70, 180, color='tab:green', alpha=0.06, lw=0)
    ax_g.axhline(70, color='grey', ls=':', lw=1, label='70 / 180 mg/dL')
    ax_g.axhline(180, color='grey', ls=':', lw=1)
    if bg is not None:
        ax_g.plot(th, bg, color=BG_COLOR, lw=1.4, label='BG')
    if cgm is not None:
        ok = np.isfinite(cgm)
        ax_g.plot(ct[ok] / MIN_PER_H, cgm[ok], color=CGM_COLOR, lw=1, marker='.', ms=3,
                  label='CGM')
    ax_g.set_ylabel('glucose (mg/dL)')

    if hr is not None:
        ax_hr.plot(th, hr, color=HR_COLOR, lw=1.2, label='heart rate')
    ax_hr.set_ylabel('heart rate (bpm)')

    if ins is not None:
        ax_i.step(th, ins, where='post', color=INSULIN_COLOR, lw=1.2, label='insulin')
        finite = ins[np.isfinite(ins)]
        if finite.size:
            top_val = float(np.max(finite))
            p99 = float(np.percentile(finite, 99))
            # Boluses are one-minute spikes 60 x their size: scale to the basal unless the
            # whole trace is about that high anyway.
            top = 1.1 * top_val if top_val <= 3.0 * p99 or p99 <= 0 else 1.5 * p99
            top = top if top > 0 else 1.0
            ax_i.set_ylim(0.0, top)
            over = np.isfinite(ins) & (ins > top)
            if np.any(over):
                ax_i.plot(th[over], np.full(np.count_nonzero(over), top), ls='none',
                          marker='^', ms=4, color=INSULIN_COLOR, clip_on=False,
                          label='off scale')
    boluses = [_time_amount(b, 'amount') for b in events.get('boluses') or ()]
    for k, (tb, units) in enumerate(boluses):
        ax_i.plot([tb / MIN_PER_H], [1.0], transform=ax_i.get_xaxis_transform(), ls='none',
                  marker='v', ms=8, color=BOLUS_COLOR, clip_on=False,
                  label='bolus' if k == 0 else None)
        if units is not None:
            ax_i.annotate(f'{float(units):g} U', (tb / MIN_PER_H, 1.0),
                          xycoords=('data', 'axes fraction'), xytext=(5, -3),
                          textcoords='offset points', ha='left', va='top', fontsize=8,
                          color=BOLUS_COLOR)
    ax_i.set_ylabel('insulin (U/h)')
    ax_i.set_xlim(th[0], th[-1] if th.size > 1 else th[0] + 1 / MIN_PER_H)
    _clock_axis(ax_i, clock_start_min)

    _draw_markers((ax_g, ax_hr, ax_i), events, label_axis=ax_g)
    for ax in (ax_g, ax_hr, ax_i):
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc='upper right', fontsize=8, ncols=2)
    if title:
        fig.suptitle(title)
        _with_title_room(fig)
    return save_png(fig, path)


def nan_percentiles(x, q, axis: int = 0):
    """Return ``np.nanpercentile(x, q, axis=axis)``, value for value, in a few vectorised calls.

    numpy's nanpercentile along an axis runs a 1-D percentile per column (1,441 calls for one
    day, most of a population figure's time); here the columns are sorted once (NaN last) and
    the columns with the same number of values go through one vectorised ``np.percentile`` on
    those values: the same order statistics and the same interpolation, so the same numbers.
    A column without values gives NaN (no warning).
    """
    x = np.moveaxis(np.asarray(x, dtype=float), axis, 0)
    q = np.asarray(q, dtype=float)
    rest = x.shape[1:]
    x = x.reshape(x.shape[0], -1)
    out = np.full((q.size, x.shape[1]), np.nan)
    if x.shape[0]:
        ordered = np.sort(x, axis=0)
        counts = np.sum(~np.isnan(x), axis=0)
        for n in np.unique(counts[counts > 0]):
            columns = counts == n
            out[:, columns] = np.percentile(ordered[:n][:, columns], q.ravel(), axis=0)
    return out.reshape(q.shape + rest)


def _band(traces):
    """Median, 25th and 75th percentiles over patients (axis 0), NaN-aware.

    An all-NaN minute gives NaN (a gap in the line), which is what we want.
    """
    with np.errstate(invalid='ignore'):   # inf - inf between two infinite samples: NaN
        q25, med, q75 = nan_percentiles(traces, [25, 50, 75], axis=0)
    return med, q25, q75


def _population(t, traces, name):
    x = np.asarray(traces, dtype=float)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.shape[1] != t.size:
        raise ValueError(f'{name} must have shape (n_patients, {t.size}), got {x.shape}')
    return x


def population_figure(path, t_min, traces, ylabel: str, title: str | None = None,
                      markers: dict | None = None, traces2=None, label: str = 'population',
                      label2: str = 'second population', hlines=(), ylim=None,
                      clock_start_min=None) -> str:
    """Draw a population median with its 25th-75th percentile band over time as a PNG.

    Parameters
    ----------
    path : str or os.PathLike
        Output PNG file.
    t_min : array_like, shape (T,)
        Sample times, min (drawn in h).
    traces : array_like, shape (n, T)
        One row per patient, in the unit of ``ylabel`` (e.g. BG in mg/dL from
        ``Result.bg_mgdl``). NaNs are ignored per time point.
    ylabel : str
        Y-axis label with unit, e.g. ``'BG (mg/dL)'``.
    title : str, optional
        Axes title.
    markers : dict, optional
        ``exercise`` and ``meals`` (module docstring): dashed red exercise start, dashed
        yellow exercise end, dashed purple meals.
    traces2 : array_like, shape (n2, T), optional
        A second population (e.g. the other arm) drawn the same way in another colour.
    label, label2 : str
        Legend names of the two populations.
    hlines : sequence of float
        Reference levels drawn as dotted grey lines (e.g. ``(70, 180)`` for glucose).
    ylim : (float, float), optional
        Fixed y range, so figures of several trials compare at a glance; default automatic.
    clock_start_min : int, optional
        Time of day at t = 0, minutes after midnight: the time axis is labelled HH:MM.

    Returns
    -------
    str
        ``path``. The PNG is 1000 x 700 px.

    Notes
    -----
    Percentiles are numpy's linear interpolation between order statistics at each time point,
    as in the paper's figures (median line, interquartile band).
    """
    t = _time_axis(t_min)
    th = t / MIN_PER_H
    pops = [(label, _population(t, traces, 'traces'))]
    if traces2 is not None:
        pops.append((label2, _population(t, traces2, 'traces2')))
    fig, axes = new_figure(1)
    ax = axes[0, 0]
    for level in hlines:
        ax.axhline(float(level), color='grey', ls=':', lw=1)
    for (name, x), color in zip(pops, POPULATION_COLORS):
        med, q25, q75 = _band(x)
        ax.fill_between(th, q25, q75, color=color, alpha=BAND_ALPHA, lw=0,
                        label=f'{name} 25th-75th percentile')
        ax.plot(th, med, color=color, lw=2, label=f'{name} median (n={x.shape[0]})')
    _draw_markers((ax,), markers or {}, label_axis=ax)
    ax.set_ylabel(ylabel)
    ax.set_xlim(th[0], th[-1] if th.size > 1 else th[0] + 1 / MIN_PER_H)
    _clock_axis(ax, clock_start_min)
    if ylim is not None:
        ax.set_ylim(*ylim)
    ax.grid(True, alpha=0.3)
    # A fixed place: 'best' is slow on long traces and moves with the data.
    ax.legend(loc='upper right', fontsize=9)
    if title:
        ax.set_title(title)
        _with_title_room(fig)
    return save_png(fig, path)
