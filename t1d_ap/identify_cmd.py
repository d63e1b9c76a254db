"""Identify the exercise transfer function G(s) = -K exp(-s tau)/(T s + 1) from a CSV or a bag.

PATH is a CSV in the ``t1d-ap simulate`` format (columns patient,t_min,bg_mgdl,cgm_mgdl,hr_bpm,...;
one result per patient) or a rosbag2 (directory or .mcap/.db3 file) of a trial (topics bg, cgm,
heart_rate in any namespace: /bg or /p1/bg; a bag whose recorder was killed is read through a
repaired copy, with a note on stderr). The
exercise session is found from the heart rate (the longest run of HR - HR_b above --threshold,
HR_b by default the median HR before it) or given by --window; the input is the paper's step of
amplitude max(HR - HR_b) over the session. tau is searched over --tau-grid; K and T minimise the
paper's PEM cost (mean squared error) of the exact zero-order-hold discretisation over the fit
window (the session, plus --post minutes). FIT and RMSE are the paper's.

A held CGM column (one reading every 5 min repeated on every minute) is reduced to its sample
instants. --fit-beta PATIENT also estimates the metabolic model's beta for PATIENT by PEM: the
full model is simulated fasting, with the recorded heart rate and (from a CSV) the recorded
insulin, and its BG fitted to the glucose over the session.

--json prints one JSON object per patient per line with the keys patient, K [mg/dL/bpm],
T [min], tau [min], fit, rmse [mg/dL] (and beta [1/bpm] with --fit-beta).
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys

from t1d_ap.simulate_cmd import parse_numbers

HELP = 'identify the exercise transfer function (K, T, tau, FIT, RMSE) and beta from a CSV or bag'

GLUCOSE_COLUMNS = ('bg_mgdl', 'cgm_mgdl')
_BAG_TOPICS = {'bg_mgdl': 'bg', 'cgm_mgdl': 'cgm'}
#: Frequencies of the --bode output, rad/min: 1e-4..1 (corners 1/T and the delay's phase).
BODE_W_DECADES = (-4.0, 0.0)
BODE_POINTS = 81


def add_arguments(p) -> None:
    """Add the identify flags (SPEC section 6)."""
    p.add_argument('path', metavar='PATH', help='t1d-ap simulate CSV, or a rosbag2 directory')
    p.add_argument('--glucose', choices=GLUCOSE_COLUMNS,
                   help='glucose signal (default bg_mgdl if present, else cgm_mgdl)')
    p.add_argument('--hr-baseline', type=float, metavar='BPM',
                   help='resting heart rate HR_b (default: median heart rate before exercise)')
    p.add_argument('--threshold', type=float, default=10.0, metavar='BPM',
                   help='HR - HR_b above this is exercise (default 10)')
    p.add_argument('--window', metavar='START:END',
                   help='exercise session, min (default: found from the heart rate)')
    p.add_argument('--post', type=float, default=0.0, metavar='MIN',
                   help='minutes after the session added to the fit window (default 0, the '
                        "paper's window)")
    p.add_argument('--tau-grid', metavar='MIN:MAX:STEP',
                   help='delays searched, min, whole samples (default 0:30:sample period)')
    p.add_argument('--fit-offset', action='store_true',
                   help='estimate the starting glucose too (noisy data)')
    p.add_argument('--fit-beta', metavar='PATIENT',
                   help="also estimate the metabolic model's beta for this virtual patient")
    p.add_argument('--json', action='store_true',
                   help='one JSON object per patient per line (keys patient, K, T, tau, fit, '
                        'rmse[, beta])')
    p.add_argument('--bode', metavar='FILE.csv',
                   help='write Bode data: patient,w_rad_per_min,magnitude_db,phase_deg')


def parse_window(text: str) -> tuple[float, float]:
    """Parse ``START:END`` (min)."""
    start, end = parse_numbers(text, '--window', ('START', 'END'))
    if not end > start:
        raise ValueError(f'--window {text!r}: END must be after START')
    return start, end


def parse_tau_grid(text: str) -> list[float]:
    """Parse ``MIN:MAX:STEP`` (min) into the list of delays."""
    lo, hi, step = parse_numbers(text, '--tau-grid', ('MIN', 'MAX', 'STEP'))
    if not step > 0:
        raise ValueError(f'--tau-grid {text!r}: STEP must be > 0')
    if hi < lo:
        raise ValueError(f'--tau-grid {text!r}: MAX must be >= MIN')
    n = int(math.floor((hi - lo) / step + 1e-9))
    return [lo + k * step for k in range(n + 1)]


# --------------------------------------------------------------------------------------------
# Inputs

class Series:
    """One recording: glucose and heart rate on their own clocks (min)."""

    def __init__(self, name, t_glucose, glucose, t_hr, hr, insulin_u_per_h=None):
        self.name = name
        self.t_glucose = t_glucose
        self.glucose = glucose
        self.t_hr = t_hr
        self.hr = hr
        self.insulin_u_per_h = insulin_u_per_h


def _held_samples(t, g):
    """Return the rows of a held signal (a reading repeated until the next) at its samples."""
    import numpy as np
    finite = np.isfinite(g)
    change = np.flatnonzero(finite & np.concatenate(([True], g[1:] != g[:-1])))
    if len(change) < 3 or len(change) > 0.6 * len(g):
        return np.arange(len(g))  # not held: every row is a sample
    period = float(np.median(np.diff(t[change])))
    anchor = float(t[change[1]])  # row 0 may be the middle of a hold; a change is a sample
    k = (t - anchor) / period
    return np.flatnonzero(np.abs(k - np.round(k)) < 1e-6)


def read_csv_series(path: str, glucose: str | None) -> list[Series]:
    """Read a ``t1d-ap simulate`` CSV into one :class:`Series` per patient.

    Rows are streamed by :class:`t1d_common.csv_rows.CsvRows`; only the numbers are kept.
    """
    import numpy as np

    from t1d_common.csv_rows import CsvRows, parse_number
    with CsvRows(path, error=ValueError) as source:
        rows = source.filled_rows()
        first = next(rows, None)
        if first is None:
            raise ValueError(f'{path} is empty')
        header = first[1]
        if glucose is None:
            glucose = next((c for c in GLUCOSE_COLUMNS if c in header), 'bg_mgdl')
        missing = [c for c in ('t_min', glucose, 'hr_bpm') if c not in header]
        if missing:
            raise ValueError(f'{path}: missing column(s) {", ".join(missing)} (header: '
                             f'{",".join(header)})')
        col = {c: header.index(c) for c in header}
        groups: dict[str, list] = {}
        default_name = os.path.splitext(os.path.basename(path))[0]
        delimiter = source.delimiter
        for line_no, row in rows:
            if len(row) < len(header):
                raise ValueError(f'{path} line {line_no}: expected {len(header)} columns, '
                                 f'got {len(row)}')
            try:
                values = (parse_number(row[col['t_min']], delimiter),
                          parse_number(row[col[glucose]], delimiter),
                          parse_number(row[col['hr_bpm']], delimiter),
                          parse_number(row[col['insulin_u_per_h']], delimiter)
                          if 'insulin_u_per_h' in col else math.nan)
            except ValueError:
                raise ValueError(f'{path} line {line_no}: a value of t_min, {glucose}, hr_bpm '
                                 'is not a number') from None
            name = row[col['patient']] if 'patient' in col else default_name
            groups.setdefault(name, []).append(values)
    series = []
    for name, rows in groups.items():
        a = np.array(rows, dtype=float)
        t, g, hr, ins = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
        if np.any(np.diff(t) <= 0):
            raise ValueError(f'{path}: {name}: t_min does not increase')
        keep = _held_samples(t, g) if glucose == 'cgm_mgdl' else np.arange(len(t))
        insulin = ins if np.all(np.isfinite(ins)) else None
        series.append(Series(name, t[keep], g[keep], t, hr, insulin))
    return series


def read_bag_series(path: str, glucose: str | None) -> list[Series]:
    """Read a trial rosbag2 (through :func:`t1d_ap.bag.read_trial_bag`) into one Series.

    The topics are found in any namespace (``bg``, ``/bg``, ``/p1/bg``).
    """
    import numpy as np

    from t1d_ap.bag import find_topic, read_trial_bag
    from t1d_common.units import NS_PER_MIN
    topics = read_trial_bag(path, note=lambda text: print(f't1d-ap identify: note: {text}',
                                                          file=sys.stderr, flush=True))
    found = {name: find_topic(topics, name) for name in ('bg', 'cgm', 'heart_rate')}
    if glucose is None:
        glucose = 'bg_mgdl' if found['bg'] is not None else 'cgm_mgdl'
    topic = _BAG_TOPICS[glucose]
    in_bag: dict[str, str] = {}
    for needed in (topic, 'heart_rate'):
        bag_topic = found[needed]
        if bag_topic is None or len(topics[bag_topic][0]) == 0:
            listed = ', '.join(sorted(topics)) or 'none'
            raise ValueError(f'{path}: the bag has no {needed!r} messages (topics with '
                             f'messages: {listed})')
        in_bag[needed] = bag_topic
    t_g, g = topics[in_bag[topic]]
    t_h, hr = topics[in_bag['heart_rate']]
    t0 = min(int(t_g[0]), int(t_h[0]))
    tg = (np.asarray(t_g, dtype=np.int64) - t0) / NS_PER_MIN
    th = (np.asarray(t_h, dtype=np.int64) - t0) / NS_PER_MIN
    g = np.asarray(g, dtype=float)
    if len(tg) < 2:
        raise ValueError(f'{path}: too few {topic!r} messages ({len(tg)})')
    # Message stamps jitter; the exact discretisation needs a uniform grid: resample on the
    # median period (linear interpolation between neighbouring readings).
    dt = float(np.median(np.diff(tg)))
    n = int(math.floor((tg[-1] - tg[0]) / dt + 0.5)) + 1
    grid = tg[0] + dt * np.arange(n)
    name = os.path.basename(os.path.normpath(path))
    return [Series(name, grid, np.interp(grid, tg, g), th, np.asarray(hr, dtype=float))]


def _is_bag_file(path: str) -> bool:
    """Tell whether ``path`` is a storage file of a bag (.mcap/.db3 or MCAP magic), not a CSV."""
    if path.endswith(('.mcap', '.db3')):
        return True
    try:
        with open(path, 'rb') as f:
            return f.read(5) == b'\x89MCAP'
    except OSError:
        return False


# --------------------------------------------------------------------------------------------
# beta

def _beta_scenario(series: Series):
    """Return the fasting scenario of a recording: its heart rate and, if known, its insulin."""
    import numpy as np

    from hr_publisher.profiles import HeartRateTrace
    from t1d_common.records import Dose
    from t1d_common.units import MIN_PER_H
    from virtual_patient.simulator import Scenario
    minutes = int(math.ceil(max(series.t_glucose[-1], series.t_hr[-1])))
    boluses: tuple[Dose, ...] = ()
    basal = None
    if series.insulin_u_per_h is not None:
        # The CSV's row t is minute t's insulin rate: deliver it minute by minute as "boluses"
        # on a zero basal, which reproduces any closed-loop insulin exactly.
        minute = np.floor(series.t_hr).astype(int)
        ok = (minute >= 0) & (minute < minutes)
        boluses = tuple(Dose(int(m), float(r) / MIN_PER_H)
                        for m, r in zip(minute[ok], series.insulin_u_per_h[ok]) if r > 0)
        basal = 0.0
    return Scenario(minutes=minutes, basal_u_per_h=basal, boluses=boluses,
                    hr_trace=HeartRateTrace(series.t_hr, series.hr))


def _pick_beta_series(series: list[Series], patient_name: str) -> Series:
    named = [s for s in series if s.name == patient_name]
    if named:
        return named[0]
    if len(series) == 1:
        return series[0]
    raise ValueError(f'--fit-beta {patient_name}: the input holds {len(series)} patients and '
                     f'none is called {patient_name}')


# --------------------------------------------------------------------------------------------

def run(args) -> int:
    """Identify every patient of PATH and print the table (or JSON lines)."""
    import numpy as np

    from virtual_patient.params import get_patient

    window = parse_window(args.window) if args.window else None
    tau_grid = parse_tau_grid(args.tau_grid) if args.tau_grid else None
    if not (math.isfinite(args.post) and args.post >= 0):
        raise ValueError(f'--post {args.post}: must be a number of minutes >= 0')
    if args.hr_baseline is not None and not (math.isfinite(args.hr_baseline)
                                             and 0 < args.hr_baseline < 250):
        raise ValueError(f'--hr-baseline {args.hr_baseline}: expected a heart rate in bpm')
    beta_patient = get_patient(args.fit_beta) if args.fit_beta else None
    if os.path.isdir(args.path) or _is_bag_file(args.path):
        series = read_bag_series(args.path, args.glucose)
    elif os.path.exists(args.path):
        series = read_csv_series(args.path, args.glucose)
    else:
        raise ValueError(f'{args.path}: no such file or directory')
    beta_series = _pick_beta_series(series, beta_patient.name) if beta_patient else None
    # Only now, with the input read: scipy (and, for beta, the model's numba) take 2-3 s to
    # import, which a bad file's one-line error should not wait for.
    from ap_controller.identification import identify
    from ap_controller.tf_model import bode
    if beta_series is not None:
        from virtual_patient.beta_fit import fit_beta

    results = []
    for s in series:
        try:
            ident = identify(s.t_glucose, s.glucose, s.t_hr, s.hr, hr_b_bpm=args.hr_baseline,
                             window=window, threshold_bpm=args.threshold, post_min=args.post,
                             tau_grid_min=tau_grid, fit_offset=args.fit_offset)
            beta = None
            if s is beta_series:
                beta = fit_beta(beta_patient, _beta_scenario(s), s.t_glucose,
                                s.glucose, ident.window)
        except ValueError as exc:
            raise ValueError(f'{s.name}: {exc}') from None
        for warning in ident.tf.warnings:
            print(f't1d-ap identify: warning: {s.name}: {warning}', file=sys.stderr)
        results.append((s.name, ident, beta))

    if args.bode:
        w = np.logspace(*BODE_W_DECADES, BODE_POINTS)
        try:
            with open(args.bode, 'w', newline='') as f:
                writer = csv.writer(f)
                writer.writerow(('patient', 'w_rad_per_min', 'magnitude_db', 'phase_deg'))
                for name, ident, _ in results:
                    tf = ident.tf
                    mag, phase = bode(tf.K_mgdl_per_bpm, tf.T_min, tf.tau_min, w)
                    for row in zip(w, mag, phase):
                        writer.writerow((name,) + tuple(f'{v:.9g}' for v in row))
        except OSError as exc:
            raise ValueError(f'cannot write {args.bode}: {exc.strerror}') from None

    if args.json:
        for name, ident, beta in results:
            tf = ident.tf
            obj = {'patient': name, 'K': tf.K_mgdl_per_bpm, 'T': tf.T_min, 'tau': tf.tau_min,
                   'fit': tf.fit, 'rmse': tf.rmse_mgdl}
            if beta is not None:
                obj['beta'] = beta.beta_per_bpm
            print(json.dumps(obj))
    else:
        _print_table(results, beta_patient is not None)
    return 0


def _print_table(results, with_beta: bool) -> None:
    head = (f'{"patient":<14}{"K [mg/dL/bpm]":>14}{"T [min]":>10}{"tau [min]":>10}'
            f'{"FIT":>8}{"RMSE [mg/dL]":>14}')
    head += f'{"beta [1/bpm]":>14}' if with_beta else ''
    head += f'{"session [min]":>16}{"HR_b [bpm]":>12}{"step [bpm]":>12}{"n":>6}'
    print(head)
    for name, ident, beta in results:
        tf, win = ident.tf, ident.window
        line = (f'{name:<14}{tf.K_mgdl_per_bpm:>14.4g}{tf.T_min:>10.4g}{tf.tau_min:>10.4g}'
                f'{tf.fit:>8.4f}{tf.rmse_mgdl:>14.4g}')
        if with_beta:
            line += f'{beta.beta_per_bpm:>14.5g}' if beta is not None else f'{"-":>14}'
        session = f'{win.start_min:g}-{win.end_min:g}'
        line += (f'{session:>16}{win.hr_b_bpm:>12.4g}{win.amplitude_bpm:>12.4g}'
                 f'{tf.n:>6d}')
        print(line)
