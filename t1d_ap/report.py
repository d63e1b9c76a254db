"""Reports of trials: per-patient metrics.json and trial.png from the bag; population summary.

Times come from the bag's sim-time stamps (ns), rounded to the simulated minute. A wall-clock
recording (stamps since the Unix epoch) is timed from its first message instead. Topics are
found in any namespace (``bg``, ``/bg`` or ``/p1/bg``). A bag whose recorder was killed is read
through a repaired copy (:func:`t1d_ap.bag.open_bag`), which ``note`` is told about.

Exercise windows not given are found in the bag's heart rate (:func:`exercise_from_heart_rate`):
the heart rate above the resting level HR_b by a threshold for at least a number of minutes,
HR_b from the patient's ``patient/profile`` message when recorded, else estimated from the
heart rate itself.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import numpy as np

from t1d_ap.bag import find_topic, read_trial_bag
from t1d_ap.metrics import exercise_metrics, glucose_metrics, population_summary
from t1d_common.units import MIN_PER_H, NS_PER_MIN

#: Stamps from this instant on (2001-09-09, 1e18 ns since the epoch) are wall-clock time: no
#: simulated trial lasts 31 years.
WALL_CLOCK_NS = 10**18
#: Longest per-minute grid of a report (366 days, min): memory and plot stay bounded.
MAX_GRID_MIN = 366 * 1440
TRACE_TOPICS = ('bg', 'cgm', 'heart_rate', 'pump/delivered', 'insulin/bolus',
                'insulin/basal_rate', 'meal/announcement', 'glucagon/bolus', 'carbs',
                'hypo/alert', 'carbs/recommendation')
SUMMARY_KEYS = (('tir_pct', 'TIR %'), ('tbr70_pct', '<70 %'), ('tbr54_pct', '<54 %'),
                ('tar180_pct', '>180 %'), ('mean_mgdl', 'mean'), ('cv_pct', 'CV %'),
                ('hypo_l1_events', 'hypos'))


#: Glucose traces, whose metrics need strictly increasing times.
GLUCOSE_TOPICS = ('bg', 'cgm')
#: Exercise from the heart rate: this far above HR_b (bpm) for at least this long (min). A
#: 15-bpm margin is 5 SD of the nodes' heart-rate noise (3 bpm) and below any moderate bout
#: (the paper's protocol: +52 bpm); 10 min leaves out a flight of stairs.
EXERCISE_HR_THRESHOLD_BPM = 15.0
EXERCISE_MIN_DURATION_MIN = 10
#: Without a recorded HR_b, rest is this percentile of the heart-rate samples: rest while at
#: least a quarter of the recording is at rest, however long the exercise.
HR_REST_PERCENTILE = 25.0


def exercise_from_heart_rate(t_min, hr_bpm, hr_b_bpm: float | None = None,
                             threshold_bpm: float = EXERCISE_HR_THRESHOLD_BPM,
                             min_duration_min: float = EXERCISE_MIN_DURATION_MIN):
    """Return the exercise windows of a heart-rate trace, and the HR_b they were found against.

    Parameters
    ----------
    t_min : array_like
        Sample times, min (increasing).
    hr_bpm : array_like
        Heart rate, bpm.
    hr_b_bpm : float, optional
        Resting heart rate, bpm; default the ``HR_REST_PERCENTILE``-th percentile of the
        finite samples.
    threshold_bpm : float
        A minute is exercise when its heart rate (the last sample at or before it) is above
        HR_b + threshold, bpm.
    min_duration_min : float
        Shortest run of such minutes kept, min.

    Returns
    -------
    (list of (start_min, end_min), float or None)
        Windows [first minute above, last minute above + 1), and HR_b (None: no heart rate).
    """
    t = np.asarray(t_min, dtype=float)
    hr = np.asarray(hr_bpm, dtype=float)
    ok = np.isfinite(t) & np.isfinite(hr)
    t, hr = t[ok], hr[ok]
    if not t.size:
        return [], hr_b_bpm
    if hr_b_bpm is None:
        hr_b_bpm = float(np.percentile(hr, HR_REST_PERCENTILE))
    first = int(np.floor(t[0]))
    grid = per_minute(t - first, hr, int(np.ceil(t[-1])) - first)
    above = np.concatenate(([False], grid > hr_b_bpm + threshold_bpm, [False]))
    edges = np.flatnonzero(np.diff(above.astype(np.int8)))
    windows = [(float(first + a), float(first + b)) for a, b in zip(edges[::2], edges[1::2])
               if b - a >= min_duration_min]
    return windows, float(hr_b_bpm)


def _minutes(t_ns, wall_clock: bool) -> np.ndarray:
    """Return ns as min: sim time rounded to 1e-3 min, a wall clock not rounded.

    Sim-time minutes are exact; on a wall clock two samples 50 ms apart must not fall on one
    time.
    """
    t_min = np.asarray(t_ns, dtype=float) / NS_PER_MIN
    return t_min if wall_clock else np.round(t_min, 3)


def _last_per_time(t_min, values, topic, note=None):
    """Return the trace with one sample per time, the last received (stable order).

    A wall-clock bag can hold two glucose samples with one receive time; glucose metrics need
    strictly increasing times. ``note`` is told how many were merged.
    """
    order = np.argsort(t_min, kind='stable')
    t_min, values = t_min[order], values[order]
    keep = np.append(np.diff(t_min) > 0, True)
    if not keep.all() and note is not None:
        note(f'{topic}: {int(np.sum(~keep))} sample(s) sharing a time with a later one; '
             'the last of each time kept')
    return t_min[keep], values[keep]


def _traces(bag_path, note=None) -> tuple[dict, int]:
    """Return ({name: (t_min, values)}, origin of the times in ns); see :func:`bag_traces`."""
    topics = read_trial_bag(bag_path, note=note)
    names = {name: find_topic(topics, name)
             for name in TRACE_TOPICS + ('diagnostics', 'patient/profile')}
    firsts = [int(t_ns[0]) for t_ns, _ in topics.values() if len(t_ns)]
    origin = min(firsts) if firsts and min(firsts) >= WALL_CLOCK_NS else 0
    out = {}
    for topic in TRACE_TOPICS:
        name = names[topic]
        if name is not None:
            t_ns, values = topics[name]
            trace = (_minutes(np.asarray(t_ns, dtype=np.int64) - origin, origin > 0),
                     np.asarray(values, dtype=float))
            out[topic] = _last_per_time(*trace, topic, note) if topic in GLUCOSE_TOPICS \
                else trace
    if names['diagnostics'] is not None:
        out['diagnostics'] = topics[names['diagnostics']]
    if names['patient/profile'] is not None:
        out['profile'] = _profile(topics[names['patient/profile']][1], note)
    return out, origin


def _profile(texts, note=None) -> dict:
    """Return the last ``patient/profile`` message (JSON) as a dict; {} when it does not parse."""
    try:
        profile = json.loads(texts[-1])
    except (ValueError, TypeError, IndexError):
        profile = None
    if not isinstance(profile, dict):
        if note is not None:
            note('patient/profile: not a JSON object; ignored')
        return {}
    return profile


def bag_traces(bag_path, note=None) -> dict:
    """Return the trial's signals from a bag as {name: (t_min, values)}.

    ``t_min`` is sim time (min), or for a wall-clock bag the minutes since its first message;
    names are relative (``bg``, ``pump/delivered``, ``diagnostics``). ``note`` as in
    :func:`t1d_ap.bag.read_trial_bag`.
    """
    return _traces(bag_path, note)[0]


def per_minute(t_min, values, minutes: int) -> np.ndarray:
    """Return values on the grid 0..minutes (last sample at or before each minute; NaN before)."""
    grid = np.arange(minutes + 1, dtype=float)
    out = np.full(grid.shape, np.nan)
    if len(t_min):
        index = np.searchsorted(t_min, grid + 1e-6, side='right') - 1
        ok = index >= 0
        out[ok] = np.asarray(values)[index[ok]]
    return out


def bag_report(bag_path, out_dir, title: str, exercise_windows=None, meals=(),
               minutes: int | None = None, extra: dict | None = None, note=None,
               hr_threshold_bpm: float = EXERCISE_HR_THRESHOLD_BPM,
               min_exercise_min: float = EXERCISE_MIN_DURATION_MIN,
               start_min_of_day: int | None = None) -> dict:
    """Write metrics.json and trial.png of a bag into ``out_dir``; return the metrics.

    ``exercise_windows`` are (start, end) in min; None: found in the bag's heart rate
    (:func:`exercise_from_heart_rate` with ``hr_threshold_bpm`` and ``min_exercise_min``; HR_b
    from ``patient/profile`` when recorded). ``meals`` are (t_min, grams); ``minutes`` the
    length of the per-minute grid (default: the last bg or cgm sample, at most
    ``MAX_GRID_MIN``). Glucose metrics use ``bg`` (true plasma glucose) when recorded, and
    ``cgm`` as well. ``extra`` entries (the patient's name, the scenario...) go into
    metrics.json first; ``start_ns`` is the origin of its times (0: sim time). ``note`` is
    told when the bag had to be repaired to be read. ``start_min_of_day`` (minutes after
    midnight at t = 0) labels the plot's time axis with times of day and goes into
    metrics.json as ``start_time``.
    """
    from t1d_ap.plots import trial_figure
    traces, origin = _traces(bag_path, note)
    empty = (np.array([]), np.array([]))
    exercise_info: dict[str, object] = {'exercise_source': 'given'}
    if exercise_windows is None:
        hr_t, hr = traces.get('heart_rate', empty)
        profile_hr_b = traces.get('profile', {}).get('hr_b_bpm')
        if isinstance(profile_hr_b, bool) or not isinstance(profile_hr_b, (int, float)) \
                or not np.isfinite(profile_hr_b):
            profile_hr_b = None
        exercise_windows, hr_b = exercise_from_heart_rate(
            hr_t, hr, profile_hr_b, hr_threshold_bpm, min_exercise_min)
        exercise_info = {'exercise_source': 'heart_rate' if len(hr_t) else 'none',
                         'hr_b_bpm': hr_b,
                         'hr_b_source': 'patient/profile' if profile_hr_b is not None else
                         f'{HR_REST_PERCENTILE:g}th percentile of heart_rate' if len(hr_t)
                         else 'none',
                         'hr_threshold_bpm': float(hr_threshold_bpm),
                         'min_exercise_min': float(min_exercise_min)}
    exercise_windows = [(float(s), float(e)) for s, e in exercise_windows]
    t_cgm, cgm = traces.get('cgm', empty)
    t_bg, bg = traces.get('bg', (t_cgm, cgm))
    if not len(t_bg):
        raise ValueError(f'{bag_path}: no bg or cgm messages in the bag')
    if minutes is None:
        minutes = max(0, int(np.ceil(t_bg[-1])))
    if minutes > MAX_GRID_MIN:
        raise ValueError(f'{bag_path}: the bag spans {minutes} min; a report covers at most '
                         f'{MAX_GRID_MIN} min (366 days)')
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = {**(extra or {}), 'bg_source': 'bg' if 'bg' in traces else 'cgm',
               'start_ns': origin}
    if start_min_of_day is not None:
        metrics['start_time'] = f'{start_min_of_day // 60:02d}:{start_min_of_day % 60:02d}'
    metrics['bg'] = glucose_metrics(t_bg, bg)
    if len(t_cgm):
        metrics['cgm'] = glucose_metrics(t_cgm, cgm)
    metrics['exercise_windows'] = [[s, e] for s, e in exercise_windows]
    metrics.update(exercise_info)
    metrics['exercise'] = [exercise_metrics(t_bg, bg, s, e) for s, e in exercise_windows]
    bolus_t, bolus_u = traces.get('insulin/bolus', empty)
    delivered_t, delivered = traces.get('pump/delivered', empty)
    metrics['insulin'] = {
        'boluses_u': float(np.sum(bolus_u)),
        # pump/delivered of minute k is published at k+1 and is the mean rate over that minute.
        'total_delivered_u': float(np.sum(delivered) / MIN_PER_H),
    }
    metrics['diagnostics'] = _diagnostic_counts(traces.get('diagnostics', (None, []))[1])
    (out_dir / 'metrics.json').write_text(json.dumps(metrics, indent=2))
    hr_t, hr = traces.get('heart_rate', empty)
    grid = np.arange(minutes + 1, dtype=float)
    trial_figure(out_dir / 'trial.png', grid, per_minute(t_bg, bg, minutes),
                 per_minute(t_cgm, cgm, minutes), per_minute(hr_t, hr, minutes),
                 per_minute(delivered_t - 1.0, delivered, minutes),
                 events={'exercise': list(exercise_windows), 'meals': list(meals),
                         'boluses': list(zip(bolus_t, bolus_u))},
                 title=title, clock_start_min=start_min_of_day)
    metrics['bg_grid'] = per_minute(t_bg, bg, minutes)
    return metrics


def warm_up() -> None:
    """Import what writing a report draws with (matplotlib's Agg canvas) ahead of the report.

    The orchestrator calls it in a thread while its trials run (:mod:`t1d_ap.trial_cmd`);
    importing this module has already loaded the bag reader.
    """
    import t1d_ap.plots  # noqa: F401  (loading matplotlib is the point)


def controller_name(run, scenario) -> str:
    """Return the name of a trial's controller: the external command, or ours with its settings.

    ``ap_controller closed_loop/basal_reduction`` (mode/strategy) for ours; the command line
    as run (``run.controller``) for any other.
    """
    name = getattr(run, 'controller', 'ap_controller') or 'ap_controller'
    if name == 'ap_controller':
        return f'ap_controller {scenario.controller_mode}/{scenario.strategy}'
    return name if isinstance(name, str) else shlex.join(name)


def trial_report(run, scenario) -> dict:
    """Write metrics.json and trial.png of one trial; return its metrics and BG grid.

    metrics.json names the controller (:func:`controller_name`); the exercise windows are the
    scenario's bouts; times of day follow the scenario's ``start_time``.
    """
    extra = {'patient': run.patient, 'scenario': scenario.name,
             'controller': controller_name(run, scenario),
             'wall_s': round(run.wall_s, 3), 'domain_id': run.domain_id}
    if getattr(scenario, 'random_seed', None) is not None:
        extra['random_seed'] = scenario.random_seed
    return bag_report(run.bag_path, run.out_dir, f'{run.patient}: {scenario.name}',
                      scenario.exercise_windows, [(m.t_min, m.grams) for m in scenario.meals],
                      scenario.duration_min, extra=extra,
                      start_min_of_day=getattr(scenario, 'start_min_of_day', None))


def _diagnostic_counts(diagnostics) -> dict:
    """Return {status name: reports} of (level, name, message, values) diagnostics."""
    counts: dict = {}
    for _level, name, _message, _values in diagnostics:
        counts[name] = counts.get(name, 0) + 1
    return counts


def population_report(out: Path, scenario, results: dict) -> dict:
    """Write summary.json and population_bg.png; return the summary."""
    from t1d_ap.plots import population_figure
    names = sorted(results)
    bg = np.stack([results[n]['bg_grid'] for n in names])
    population_figure(out / 'population_bg.png', np.arange(bg.shape[1], dtype=float), bg,
                      'BG [mg/dL]', title=f'{scenario.name}: {len(names)} patient(s), median '
                      'and 25th-75th percentiles',
                      markers={'exercise': scenario.exercise_windows,
                               'meals': [m.t_min for m in scenario.meals]},
                      hlines=(70, 180),
                      clock_start_min=getattr(scenario, 'start_min_of_day', None))
    controllers = sorted({results[n].get('controller', '') for n in names} - {''})
    summary = {
        'scenario': scenario.name,
        # One trial runs one controller for every patient; several would be named apart.
        'controller': ', '.join(controllers),
        'patients': {n: {k: v for k, v in results[n].items() if k != 'bg_grid'} for n in names},
        'population_bg': population_summary([results[n]['bg'] for n in names]),
    }
    if scenario.exercise_windows:
        summary['population_exercise'] = population_summary(
            [results[n]['exercise'][0] for n in names])
    (out / 'summary.json').write_text(json.dumps(summary, indent=2, default=float))
    return summary


def summary_table(summary: dict, failures: dict | None = None) -> str:
    """Return a one-screen table: one row per patient, then median [IQR]."""
    header = f'{"patient":<16}' + ''.join(f'{label:>9}' for _, label in SUMMARY_KEYS)
    header += f'{"nadir":>8}{"wall s":>8}'
    first = f'scenario {summary["scenario"]}'
    if summary.get('controller'):
        first += f', controller {summary["controller"]}'
    lines = [first, header, '-' * len(header)]
    for name, m in summary['patients'].items():
        row = f'{name:<16}' + ''.join(f'{m["bg"][k]:>9.1f}' for k, _ in SUMMARY_KEYS)
        nadir = m['exercise'][0]['nadir_mgdl'] if m.get('exercise') else float('nan')
        lines.append(row + f'{nadir:>8.1f}{m["wall_s"]:>8.1f}')
    pop = summary['population_bg']
    lines.append('-' * len(header))
    lines.append(f'{"median":<16}' + ''.join(f'{pop[k]["median"]:>9.1f}' for k, _ in SUMMARY_KEYS))
    lines.append(f'{"IQR":<16}' + ''.join(f'{pop[k]["iqr"]:>9.1f}' for k, _ in SUMMARY_KEYS))
    for name, reason in (failures or {}).items():
        lines.append(f'{name:<16} FAILED: {reason.splitlines()[0]}')
    return '\n'.join(lines)
