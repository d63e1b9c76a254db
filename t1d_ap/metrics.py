"""Consensus CGM metrics of one glucose trace, of an exercise window, and of a population.

ROS-free and numpy-only, so reports can be computed anywhere (no rclpy, no matplotlib).

Every function takes sample times in minutes and glucose in mg/dL and returns a dict of plain
Python floats, ints, bools, lists and None, so the result goes straight into ``json.dump``.

Time weighting
--------------
The samples may be irregular (BG every minute, CGM every 5 min, dropped readings). Each sample
stands for the time until the next sample, ``dt = t[i+1] - t[i]``, as long as ``dt`` is at most
``max_gap_min`` (default 15 min). A longer interval is a data gap: the sample before it stands
for one nominal sampling interval only (the median interval of the trace, at most
``max_gap_min``), and the rest of the gap counts as no time at all. The last sample also stands
for one nominal interval. A sample whose value is missing (NaN, +-inf or <= 0 mg/dL) keeps its
interval, and that interval is missing time: it is not given to the neighbouring samples. So a
per-minute trace of M + 1 rows with no missing value covers exactly M + 1 minutes, and a 5-min
CGM trace with one lost reading covers 5 min less than a complete one.

Percentages of time are of the valid (non-missing) time; ``coverage_pct`` says how much of the
recording that is (the consensus asks for >= 70 % of the intended CGM data).

References
----------
- Battelino T et al. Clinical targets for continuous glucose monitoring data interpretation:
  recommendations from the international consensus on time in range. Diabetes Care
  2019;42:1593-1603 (time in ranges, hypoglycaemia levels and events).
- Danne T et al. International consensus on use of continuous glucose monitoring. Diabetes
  Care 2017;40:1631-1640 (CV, target <= 36 %; CGM event definitions).
- Bergenstal RM et al. Glucose management indicator (GMI): a new term for estimating A1C from
  continuous glucose monitoring. Diabetes Care 2018;41:2275-2280.
- Kovatchev BP et al. Symmetrization of the blood glucose measurement scale and its
  applications. Diabetes Care 1997;20:1655-1658; Kovatchev BP et al. Diabetes Technol Ther
  2005;7:849-862 (LBGI, HBGI).
"""

from __future__ import annotations

import math

import numpy as np

#: Default longest interval (min) between two samples that still counts as continuous data.
MAX_GAP_MIN = 15.0
#: Minimum duration (min) below a threshold that starts an event, and at or above it that ends
#: one (Danne 2017; Battelino 2019).
EVENT_MIN_DURATION_MIN = 15.0
#: Event thresholds (mg/dL): level 1 hypoglycaemia < 70, level 2 < 54 (Battelino 2019).
HYPO_L1_MGDL = 70.0
HYPO_L2_MGDL = 54.0

#: One hypoglycaemic event (see :func:`glucose_metrics`): times in min, nadir in mg/dL.
Event = dict[str, float | bool | None]
#: A value of a :func:`glucose_metrics` dict: a count, a metric (None: no valid data) or the
#: list of events.
MetricValue = int | float | None | list[Event]


# --------------------------------------------------------------------------- helpers

def _as_trace(t_min, glucose_mgdl):
    """Validate a trace; return float arrays (t, g) and the mask of valid glucose samples."""
    t = np.asarray(t_min, dtype=float)
    g = np.asarray(glucose_mgdl, dtype=float)
    if t.ndim != 1 or g.ndim != 1 or t.shape != g.shape:
        raise ValueError(f't_min and glucose_mgdl must be 1-D of the same length, got shapes '
                         f'{t.shape} and {g.shape}')
    if t.size == 0:
        raise ValueError('empty trace: t_min has no samples')
    if not np.all(np.isfinite(t)):
        raise ValueError('t_min must be finite')
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise ValueError('t_min must be strictly increasing')
    # A glucose <= 0 mg/dL is not a measurement (and has no logarithm for the risk index).
    with np.errstate(invalid='ignore'):
        valid = np.isfinite(g) & (g > 0)
    return t, g, valid


def sample_weights(t_min, max_gap_min: float = MAX_GAP_MIN) -> np.ndarray:
    """Minutes each sample stands for (see the module docstring, "Time weighting").

    Parameters
    ----------
    t_min : array_like, shape (N,)
        Strictly increasing sample times, min.
    max_gap_min : float
        Longest interval (min) that still counts as continuous data.

    Returns
    -------
    numpy.ndarray, shape (N,)
        Weight of each sample, min. A lone sample gets 1 min (there is no interval to learn
        the sampling period from).
    """
    t = np.asarray(t_min, dtype=float)
    if not max_gap_min > 0:
        raise ValueError(f'max_gap_min must be > 0, got {max_gap_min}')
    if t.size == 1:
        return np.ones(1)
    dt = np.diff(t)
    nominal = min(float(np.median(dt)), float(max_gap_min))
    # Why not cap at max_gap_min: a lone reading before an hour's gap would then count as
    # 15 min, enough on its own to make a hypoglycaemic event.
    w = np.where(dt <= max_gap_min, dt, nominal)
    return np.append(w, nominal)


def _weighted_fraction_pct(mask, w) -> float:
    return float(100.0 * np.sum(w[mask]) / np.sum(w))


def risk_function(glucose_mgdl):
    """Kovatchev's symmetrised BG scale f(BG) and risk r(BG) (dimensionless).

    ``f(BG) = 1.509 * (ln(BG) ** 1.084 - 5.381)`` with BG in mg/dL, zero at about 112.5 mg/dL,
    negative below; ``r(BG) = 10 * f(BG) ** 2`` (0 to about 100 over 20-600 mg/dL).

    Parameters
    ----------
    glucose_mgdl : array_like
        Glucose, mg/dL, > 0.

    Returns
    -------
    f, r : numpy.ndarray
        Symmetrised value and risk, same shape as the input.
    """
    g = np.asarray(glucose_mgdl, dtype=float)
    # ln(BG) ** 1.084 needs ln(BG) >= 0: below 1 mg/dL use 1 mg/dL (far off any real scale).
    f = 1.509 * (np.log(np.maximum(g, 1.0)) ** 1.084 - 5.381)
    return f, 10.0 * f * f


def _events(t, g, w, valid, threshold, max_gap_min) -> list[Event]:
    """Hypoglycaemic events below ``threshold`` (see :func:`glucose_metrics`)."""
    events: list[Event] = []
    idx = np.flatnonzero(valid)
    in_event = False
    below_min = above_min = 0.0
    run_start: float | None = None
    above_start: float | None = None
    ev_start: float | None = None
    run_nadir = ev_nadir = math.inf
    prev_t = None
    for i in idx:
        ti, gi, wi = float(t[i]), float(g[i]), float(w[i])
        if prev_t is not None and ti - prev_t > max_gap_min:
            # Missing data breaks "consecutive": neither run may bridge a gap.
            below_min = above_min = 0.0
        prev_t = ti
        if gi < threshold:
            above_min = 0.0
            if below_min == 0.0:
                run_start, run_nadir = ti, gi
            below_min += wi
            run_nadir = min(run_nadir, gi)
            if in_event:
                ev_nadir = min(ev_nadir, gi)
            elif below_min >= EVENT_MIN_DURATION_MIN:
                in_event = True
                ev_start, ev_nadir = run_start, run_nadir
        else:
            below_min = 0.0
            if in_event:
                if above_min == 0.0:
                    above_start = ti
                above_min += wi
                if above_min >= EVENT_MIN_DURATION_MIN:
                    # Set on entering the event and on its first reading at or above.
                    assert ev_start is not None and above_start is not None
                    events.append(dict(start_min=ev_start, end_min=above_start,
                                       duration_min=above_start - ev_start,
                                       nadir_mgdl=ev_nadir, ended=True))
                    in_event = False
    if in_event:
        last = idx[-1]
        end = float(t[last] + w[last])
        assert ev_start is not None  # set on entering the event
        events.append(dict(start_min=ev_start, end_min=None, duration_min=end - ev_start,
                           nadir_mgdl=ev_nadir, ended=False))
    return events


# --------------------------------------------------------------------------- public API

def glucose_metrics(t_min, glucose_mgdl, max_gap_min: float = MAX_GAP_MIN) -> dict:
    """International consensus CGM metrics of one glucose trace.

    Parameters
    ----------
    t_min : array_like, shape (N,)
        Strictly increasing sample times, min (regular or not).
    glucose_mgdl : array_like, shape (N,)
        Glucose (CGM or plasma BG), mg/dL. NaN, +-inf and values <= 0 are missing: they are
        ignored and counted in ``n_missing``.
    max_gap_min : float
        Longest interval between samples, min, that still counts as continuous data.

    Returns
    -------
    dict
        Time-weighted (see the module docstring) metrics; a metric of a trace without valid
        data is None.

        - ``n_samples``, ``n_missing`` : int, samples given and samples missing.
        - ``minutes_valid`` : float, min of valid data; ``coverage_pct`` : float, % of the
          recording's span (first sample to last plus one interval, gaps included) that is
          valid.
        - ``tir_pct`` : % of time 70 <= G <= 180 mg/dL (Battelino 2019).
        - ``tbr70_pct``, ``tbr54_pct`` : % of time G < 70 and G < 54 mg/dL. Cumulative, as the
          consensus targets are: ``tbr70_pct`` includes ``tbr54_pct``.
        - ``tar180_pct``, ``tar250_pct`` : % of time G > 180 and G > 250 mg/dL, cumulative;
          ``tir_pct + tbr70_pct + tar180_pct == 100``.
        - ``mean_mgdl``, ``sd_mgdl`` : time-weighted mean and SD (population form,
          divisor = total weight), mg/dL.
        - ``cv_pct`` : 100 SD / mean, % (Danne 2017; stable glycaemia <= 36 %).
        - ``gmi_pct`` : 3.31 + 0.02392 mean_mgdl, % (Bergenstal 2018).
        - ``lbgi``, ``hbgi`` : Kovatchev low/high BG indices: the time-weighted mean over all
          valid samples of rl = r(G) where f(G) < 0 (else 0) and of rh = r(G) where f(G) > 0
          (else 0), with f, r from :func:`risk_function`. Readings on the other side count as
          zero risk, so a trace half at 50 and half at 300 mg/dL has LBGI = 22.5 / 2.
        - ``hypo_l1_events``, ``hypo_l2_events`` : int, hypoglycaemic events below 70 and
          below 54 mg/dL; ``hypo_l1``, ``hypo_l2`` : the events, each a dict with
          ``start_min``, ``end_min`` (None if the trace ends first), ``duration_min``,
          ``nadir_mgdl`` and ``ended``.

    Notes
    -----
    Event (Danne 2017; Battelino 2019): it starts when readings stay below the threshold for at
    least 15 consecutive minutes, at the first of those readings, and it ends when readings
    stay at or above the threshold for at least 15 consecutive minutes, at the first of those
    readings. Durations are sums of sample weights, so per-minute data needs 15 readings and
    5-min CGM 3 readings. A gap longer than ``max_gap_min`` interrupts both runs (an event in
    progress stays open until 15 min of recovery are seen). A level-2 event is also inside a
    level-1 event; both are counted.
    """
    t, g, valid = _as_trace(t_min, glucose_mgdl)
    w = sample_weights(t, max_gap_min)
    n_missing = int(np.count_nonzero(~valid))
    out: dict[str, MetricValue] = dict(n_samples=int(t.size), n_missing=n_missing)
    gv, wv = g[valid], w[valid]
    minutes_valid = float(np.sum(wv))
    out['minutes_valid'] = minutes_valid
    # The recording spans first sample to last plus its interval, gaps included.
    out['coverage_pct'] = float(100.0 * minutes_valid / (t[-1] - t[0] + w[-1]))
    keys = ('tir_pct', 'tbr70_pct', 'tbr54_pct', 'tar180_pct', 'tar250_pct', 'mean_mgdl',
            'sd_mgdl', 'cv_pct', 'gmi_pct', 'lbgi', 'hbgi')
    if gv.size == 0:
        out.update(dict.fromkeys(keys))
    else:
        mean = float(np.average(gv, weights=wv))
        sd = float(math.sqrt(np.average((gv - mean) ** 2, weights=wv)))
        f, r = risk_function(gv)
        out.update(
            tir_pct=_weighted_fraction_pct((gv >= 70.0) & (gv <= 180.0), wv),
            tbr70_pct=_weighted_fraction_pct(gv < 70.0, wv),
            tbr54_pct=_weighted_fraction_pct(gv < 54.0, wv),
            tar180_pct=_weighted_fraction_pct(gv > 180.0, wv),
            tar250_pct=_weighted_fraction_pct(gv > 250.0, wv),
            mean_mgdl=mean,
            sd_mgdl=sd,
            cv_pct=100.0 * sd / mean,
            gmi_pct=3.31 + 0.02392 * mean,
            lbgi=float(np.average(np.where(f < 0, r, 0.0), weights=wv)),
            hbgi=float(np.average(np.where(f > 0, r, 0.0), weights=wv)),
        )
    for level, threshold in (('l1', HYPO_L1_MGDL), ('l2', HYPO_L2_MGDL)):
        events = _events(t, g, w, valid, threshold, max_gap_min) if gv.size else []
        out[f'hypo_{level}_events'] = len(events)
        out[f'hypo_{level}'] = events
    return out


def _overlap_min(t, w, a, b):
    """Minutes of each sample's interval [t, t + w) that fall inside [a, b)."""
    return np.clip(np.minimum(t + w, b) - np.maximum(t, a), 0.0, None)


def _value_at(t, g, w, valid, when):
    """Return the valid reading whose interval [t, t + w) contains ``when``, or None."""
    hit = valid & (t <= when) & (when < t + w)
    return float(g[hit][-1]) if np.any(hit) else None


def exercise_metrics(t_min, glucose_mgdl, start_min: float, end_min: float,
                     after_min: float = 120.0, max_gap_min: float = MAX_GAP_MIN) -> dict:
    """Glucose during an exercise bout [start, end) and the ``after_min`` that follow.

    Parameters
    ----------
    t_min : array_like, shape (N,)
        Strictly increasing sample times, min.
    glucose_mgdl : array_like, shape (N,)
        Glucose, mg/dL; NaN, +-inf and values <= 0 are missing.
    start_min, end_min : float
        Exercise start and end, min (end > start; the bout is the half-open [start, end), as a
        scenario's ``Exercise(T, D)`` is [T, T + D)).
    after_min : float
        Recovery period after the end, min (>= 0); the window is [start, end + after_min).
    max_gap_min : float
        Longest interval between samples, min, that still counts as continuous data.

    Returns
    -------
    dict
        - ``start_min``, ``end_min``, ``window_end_min`` : float, min.
        - ``glucose_start_mgdl``, ``glucose_end_mgdl`` : the reading that stands for the start
          (end) instant, i.e. whose weighted interval contains it; None if that is missing.
        - ``nadir_mgdl``, ``nadir_t_min`` : lowest reading whose interval overlaps the window,
          and its time. ``nadir_exercise_mgdl`` : the same over [start, end).
        - ``drop_mgdl`` : ``glucose_start_mgdl - nadir_mgdl`` (>= 0: the start reading is in
          the window); None when either is missing.
        - ``tbr70_exercise_min``, ``tbr70_after_min``, ``tbr70_window_min`` : min below
          70 mg/dL during [start, end), [end, end + after_min) and both.
        - ``tbr54_window_min`` : min below 54 mg/dL in the window.
        - ``minutes_valid`` : min of valid data in the window; ``tbr70_window_pct`` : % of it
          below 70 mg/dL.

        Minutes are sample weights cut to the window, so a 5-min CGM reading at 28 min counts
        3 min into a bout starting at 30 min. A window that runs past the data is cut short
        (compare ``minutes_valid`` with ``window_end_min - start_min``).
    """
    t, g, valid = _as_trace(t_min, glucose_mgdl)
    start, end, after = float(start_min), float(end_min), float(after_min)
    if not (math.isfinite(start) and math.isfinite(end) and end > start):
        raise ValueError(f'exercise must have finite start < end, got [{start_min}, {end_min})')
    if not (math.isfinite(after) and after >= 0):
        raise ValueError(f'after_min must be finite and >= 0, got {after_min}')
    w = sample_weights(t, max_gap_min)
    stop = end + after
    in_ex = np.where(valid, _overlap_min(t, w, start, end), 0.0)
    in_after = np.where(valid, _overlap_min(t, w, end, stop), 0.0)
    in_win = in_ex + in_after
    below70, below54 = valid & (g < 70.0), valid & (g < 54.0)
    out: dict[str, float | None] = dict(start_min=start, end_min=end, window_end_min=stop)
    g0 = _value_at(t, g, w, valid, start)
    out['glucose_start_mgdl'] = g0
    out['glucose_end_mgdl'] = _value_at(t, g, w, valid, end)
    win = in_win > 0
    nadir: float | None = None
    nadir_t: float | None = None
    if np.any(win):
        k = int(np.argmin(np.where(win, g, np.inf)))
        nadir, nadir_t = float(g[k]), float(t[k])
    out['nadir_mgdl'], out['nadir_t_min'] = nadir, nadir_t
    ex = in_ex > 0
    out['nadir_exercise_mgdl'] = float(np.min(g[ex])) if np.any(ex) else None
    out['drop_mgdl'] = g0 - nadir if g0 is not None and nadir is not None else None
    out['tbr70_exercise_min'] = float(np.sum(in_ex[below70]))
    out['tbr70_after_min'] = float(np.sum(in_after[below70]))
    out['tbr70_window_min'] = tbr70_window = float(np.sum(in_win[below70]))
    out['tbr54_window_min'] = float(np.sum(in_win[below54]))
    minutes_valid = float(np.sum(in_win))
    out['minutes_valid'] = minutes_valid
    out['tbr70_window_pct'] = (100.0 * tbr70_window / minutes_valid
                               if minutes_valid > 0 else None)
    return out


def population_summary(metrics: list) -> dict:
    """Median and interquartile range of each numeric metric over a population.

    Parameters
    ----------
    metrics : list of dict
        One dict per patient (e.g. from :func:`glucose_metrics` or :func:`exercise_metrics`).

    Returns
    -------
    dict
        For every key whose value is a number (int or float, not bool) in at least one dict,
        in order of first appearance: ``{'n', 'median', 'q25', 'q75', 'iqr'}``, where ``n``
        counts the finite values used (None, NaN and absent keys are left out), the
        quartiles are numpy's linear-interpolation percentiles (25th, 50th, 75th) and
        ``iqr = q75 - q25``; all None when ``n == 0``. Lists (event lists), strings, bools
        and None-only keys are skipped.
    """
    keys = []
    for d in metrics:
        for key, value in d.items():
            if (isinstance(value, (int, float, np.integer, np.floating))
                    and not isinstance(value, (bool, np.bool_)) and key not in keys):
                keys.append(key)
    out: dict[str, dict[str, int | float | None]] = {}
    for key in keys:
        vals = []
        for d in metrics:
            v = d.get(key)
            if (isinstance(v, (int, float, np.integer, np.floating))
                    and not isinstance(v, (bool, np.bool_)) and math.isfinite(v)):
                vals.append(float(v))
        if vals:
            q25, med, q75 = (float(q) for q in np.percentile(vals, [25, 50, 75]))
            out[key] = dict(n=len(vals), median=med, q25=q25, q75=q75, iqr=q75 - q25)
        else:
            out[key] = dict(n=0, median=None, q25=None, q75=None, iqr=None)
    return out
