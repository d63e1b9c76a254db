"""Simulate patients with the ROS-free batch simulator and write one CSV row per minute.

Columns: patient,t_min,bg_mgdl,cgm_mgdl,hr_bpm,h,theta,w,insulin_u_per_h. Row t is the state at
the start of minute t (t = 0..M); bg_mgdl is plasma glucose Gp/Vg; cgm_mgdl is the last CGM
reading (every 5 min, held between samples); hr_bpm and insulin_u_per_h are minute t's inputs.
Every amount has the bounds of a scenario file (t1d_ap.limits, docs/scenarios.md).

Sweeps: --repeat R (each patient R times, each copy with its own CGM noise) and --vary
FIELD=V1,V2,... (exercise parameters, every combination) multiply the subjects; --metrics FILE
writes one row of BG metrics per subject instead of the per-minute CSV; --scheduler runs the
subjects in chunks of --chunk on a Dask distributed cluster (t1d_ap.cluster, docs/scale.md).
"""

from __future__ import annotations

import sys

from t1d_ap import limits as L
from t1d_ap.sweep import CHUNK_MAX, DEFAULT_CHUNK, SWEEP_COLUMNS

HELP = 'batch-simulate patients (ROS-free, vectorised) and write a per-minute CSV'
REPEAT_MAX = 1_000_000
#: Most subjects of one run (a million patient-days is 71,429 subjects of 14 days).
SUBJECTS_MAX = 2_000_000
#: Most patient-minutes of a per-minute CSV (its arrays are held in memory: about 1 GB).
CSV_PATIENT_MINUTES_MAX = 5_000_000
#: Most warnings printed by a sweep (the rest are counted).
WARNINGS_SHOWN = 20


def parse_numbers(text: str, flag: str, names: tuple, required: int | None = None,
                  highs: tuple = (), units: tuple = ()) -> list:
    """Parse ``A:B[:C]`` of finite numbers >= 0 named ``names`` (the first ``required``).

    ``highs`` (aligned with ``names``, None for none) bounds each part above, in ``units``.
    Every problem raises ValueError naming the flag and the part.
    """
    required = len(names) if required is None else required
    parts = text.split(':')
    if not required <= len(parts) <= len(names):
        form = ':'.join(names[:required]) + ''.join(f'[:{n}]' for n in names[required:])
        raise ValueError(f'{flag} {text!r}: expected {form}')
    values = []
    for k, (name, part) in enumerate(zip(names, parts)):
        try:
            value = float(part)
        except ValueError:
            raise ValueError(f'{flag} {text!r}: {name} {part!r} is not a number') from None
        if value != value or value in (float('inf'), float('-inf')):
            raise ValueError(f'{flag} {text!r}: {name} must be finite')
        if value < 0:
            raise ValueError(f'{flag} {text!r}: {name} must be >= 0, got {part}')
        high = highs[k] if k < len(highs) else None
        if high is not None and value > high:
            unit = f' {units[k]}' if k < len(units) and units[k] else ''
            raise ValueError(f'{flag} {text!r}: {name} must be <= {high:g}{unit}, got {part}')
        values.append(value)
    return values


def parse_bounded(text: str, flag: str, low: float, high: float, unit: str,
                  whole: bool = False):
    """Parse one number of ``flag`` in [low, high] ``unit`` (an int when ``whole``)."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise ValueError(f'{flag} {text!r}: not a number') from None
    if value != value or value in (float('inf'), float('-inf')):
        raise ValueError(f'{flag} {text!r}: must be finite')
    if whole and value != int(value):
        raise ValueError(f'{flag} {text!r}: must be a whole number')
    if not low <= value <= high:
        shown = (f'{int(low)}, {int(high)}' if whole else f'{low:g}, {high:g}')
        raise ValueError(f'{flag} {text!r}: must be in [{shown}] {unit}'.rstrip())
    return int(value) if whole else value


def _minute(value: float, flag: str, text: str, name: str) -> int:
    if value != int(value):
        raise ValueError(f'{flag} {text!r}: {name} must be a whole minute, got {value:g}')
    return int(value)


def parse_meal(text: str, flag: str = '--meal'):
    """Parse ``T:G[:D]`` (minute, grams, minutes of eating, default 1)."""
    from t1d_common.records import Meal
    values = parse_numbers(text, flag, ('T', 'G', 'D'), 2,
                           (None, L.CARBS_MAX_G, L.MEAL_DURATION_MAX_MIN), ('', 'g', 'min'))
    t = _minute(values[0], flag, text, 'T')
    d = _minute(values[2], flag, text, 'D') if len(values) > 2 else 1
    if values[1] <= 0:
        raise ValueError(f'{flag} {text!r}: G must be > 0 grams')
    if d < 1:
        raise ValueError(f'{flag} {text!r}: D must be >= 1 minute')
    return Meal(t, values[1], d)


def parse_dose(text: str, flag: str, name: str, high: float | None = None, unit: str = ''):
    """Parse ``T:NAME`` (minute, amount; at most ``high`` ``unit``)."""
    from t1d_common.records import Dose
    values = parse_numbers(text, flag, ('T', name), 2, (None, high), ('', unit))
    if len(values) != 2:
        raise ValueError(f'{flag} {text!r}: expected T:{name}')
    return Dose(_minute(values[0], flag, text, 'T'), values[1])


def parse_exercise(text: str):
    """Parse ``T:D:DHR`` (start minute, duration minutes, heart-rate rise bpm)."""
    from virtual_patient.simulator import default_bout
    values = parse_numbers(text, '--exercise', ('T', 'D', 'DHR'), 3,
                           (None, L.BOUT_DURATION_MAX_MIN, L.HR_RISE_MAX_BPM),
                           ('', 'min', 'bpm'))
    t = _minute(values[0], '--exercise', text, 'T')
    d = _minute(values[1], '--exercise', text, 'D')
    if d < 1:
        raise ValueError(f'--exercise {text!r}: D must be >= 1 minute')
    return default_bout(t, d, values[2])


def add_arguments(p) -> None:
    """Add the simulate flags (SPEC section 6)."""
    p.add_argument('--patient', action='append', metavar='NAME',
                   help='patient name (repeatable), or adults/adolescents/children/all '
                        '(default adult#001)')
    p.add_argument('--minutes', default='1440', metavar='M',
                   help=f'minutes to simulate, 1..{L.MINUTES_MAX} (default 1440)')
    p.add_argument('--meal', action='append', default=[], metavar='T:G[:D]',
                   help='G grams of carbohydrate from minute T, eaten over D minutes (default '
                        f'1); G <= {L.CARBS_MAX_G:g} g, D <= {L.MEAL_DURATION_MAX_MIN} min')
    p.add_argument('--bolus', action='append', default=[], metavar='T:U',
                   help=f'insulin bolus of U units during minute T (U <= {L.BOLUS_MAX_U:g} U '
                        'in one minute)')
    p.add_argument('--basal', metavar='U_PER_H',
                   help=f"basal rate in U/h, 0..{L.BASAL_MAX_U_PER_H:g} (default: each "
                        "patient's own)")
    p.add_argument('--exercise', action='append', default=[], metavar='T:D:DHR',
                   help='heart rate DHR bpm above rest from minute T for D minutes (rest + '
                        f'DHR <= {L.HR_PEAK_MAX_BPM:g} bpm)')
    p.add_argument('--hr-csv', metavar='FILE', help='recorded heart rate: CSV of time (min), bpm')
    p.add_argument('--dextrose', action='append', default=[], metavar='T:G',
                   help=f'G grams of oral dextrose (fast-acting glucose) at minute T (G <= '
                        f'{L.CARBS_MAX_G:g} g)')
    p.add_argument('--glucagon', action='append', default=[], metavar='T:UG',
                   help='UG micrograms of subcutaneous glucagon at minute T (UG <= '
                        f'{L.GLUCAGON_MAX_UG:g} ug in one minute)')
    p.add_argument('--exercise-model', choices=('bench', 'paper'), default='bench',
                   help='exercise physiology the heart rate drives: bench (default; ignores '
                        'resting fluctuation, never raises BG) or paper (the published '
                        'equations)')
    p.add_argument('--no-exercise-model', action='store_true',
                   help='heart rate does not act on glucose (plain UVA/Padova)')
    p.add_argument('--sensor-noise', dest='sensor_noise', action='store_true', default=True,
                   help='CGM with noise (default)')
    p.add_argument('--no-sensor-noise', dest='sensor_noise', action='store_false',
                   help='noise-free CGM')
    p.add_argument('--seed', default='0', help=f'seed of the CGM noise, 0..{L.SEED_MAX} '
                                               '(default 0)')
    p.add_argument('--csv', metavar='FILE', help='output CSV (default: standard output)')
    p.add_argument('--repeat', default='1', metavar='R',
                   help=f'simulate each patient R times (1..{REPEAT_MAX}); copy r > 0 is named '
                        'NAME~rR and has its own CGM noise (default 1)')
    p.add_argument('--vary', action='append', default=[], metavar='FIELD=V1,V2,...',
                   help='exercise parameter FIELD (e.g. beta_per_bpm) takes each value; '
                        'repeatable: every combination, subjects named NAME~FIELD=V')
    p.add_argument('--metrics', metavar='FILE',
                   help='write one row of BG metrics per subject to this CSV (patient, base, '
                        f'{", ".join(SWEEP_COLUMNS)}) instead of the per-minute CSV')
    p.add_argument('--scheduler', metavar='ADDRESS|local:N',
                   help='run in chunks on a Dask distributed cluster: a scheduler address '
                        '(tcp://host:8786) or local:N (N worker processes here)')
    p.add_argument('--chunk', default=str(DEFAULT_CHUNK), metavar='N',
                   help=f'subjects per task on the cluster, 1..{CHUNK_MAX} (default '
                        f'{DEFAULT_CHUNK})')


def _check_totals(items, amount, flag: str, high: float, unit: str) -> None:
    """Refuse more than ``high`` of one kind in one minute (the pump caps a minute likewise)."""
    for t, total in sorted(L.per_minute_totals(items, amount).items()):
        if total > high:
            raise ValueError(f'{flag}: {total:g} {unit} in minute {t}, more than the {high:g} '
                             f'{unit} allowed in one minute')


def scenario_from_args(args):
    """Build the :class:`virtual_patient.simulator.Scenario` of parsed arguments."""
    from hr_publisher.profiles import load_hr_csv
    from t1d_common.records import Meal
    from virtual_patient.simulator import Scenario
    for flag in ('meal', 'bolus', 'exercise', 'dextrose', 'glucagon'):
        if len(getattr(args, flag)) > L.EVENTS_MAX:
            raise ValueError(f'--{flag}: at most {L.EVENTS_MAX} given, got '
                             f'{len(getattr(args, flag))}')
    minutes = parse_bounded(args.minutes, '--minutes', 1, L.MINUTES_MAX, 'min', whole=True)
    basal = (None if args.basal is None else
             parse_bounded(args.basal, '--basal', 0.0, L.BASAL_MAX_U_PER_H, 'U/h'))
    meals = tuple(parse_meal(t) for t in args.meal)
    dextrose = tuple(Meal(d.t_min, d.amount, 1)
                     for d in (parse_dose(t, '--dextrose', 'G', L.CARBS_MAX_G, 'g')
                               for t in args.dextrose))
    boluses = tuple(parse_dose(t, '--bolus', 'U', L.BOLUS_MAX_U, 'U') for t in args.bolus)
    glucagon = tuple(parse_dose(t, '--glucagon', 'UG', L.GLUCAGON_MAX_UG, 'ug')
                     for t in args.glucagon)
    _check_totals(meals + dextrose, lambda m: m.grams, '--meal/--dextrose', L.CARBS_MAX_G, 'g')
    _check_totals(boluses, lambda d: d.amount, '--bolus', L.BOLUS_MAX_U, 'U')
    _check_totals(glucagon, lambda d: d.amount, '--glucagon', L.GLUCAGON_MAX_UG, 'ug')
    return Scenario(
        minutes=minutes, meals=meals, boluses=boluses, basal_u_per_h=basal,
        bouts=tuple(parse_exercise(t) for t in args.exercise),
        hr_trace=load_hr_csv(args.hr_csv) if args.hr_csv else None,
        dextrose=dextrose, glucagon=glucagon,
        exercise_model='none' if args.no_exercise_model else args.exercise_model,
    )


def check_heart_rate(patients, bouts) -> None:
    """Refuse bouts that would take any patient's heart rate above the nodes' range."""
    for p in patients:
        peak = L.peak_hr_bpm(p.hr_b_bpm, bouts)
        if peak > L.HR_PEAK_MAX_BPM:
            raise ValueError(f'--exercise: {p.name} (HR_b {p.hr_b_bpm:g} bpm) would reach '
                             f'{peak:g} bpm; at most {L.HR_PEAK_MAX_BPM:g} bpm')


def parse_vary(text: str):
    """Parse ``FIELD=V1,V2,...`` of an exercise parameter; return (field, values)."""
    from t1d_ap.cluster import exercise_fields
    name, sep, values = text.partition('=')
    name = name.strip()
    if not sep or not values.strip():
        raise ValueError(f'--vary {text!r}: expected FIELD=V1,V2,...')
    known = exercise_fields()
    if name not in known:
        raise ValueError(f'--vary {text!r}: unknown exercise parameter {name!r}; one of '
                         f'{", ".join(known)}')
    parsed = [parse_bounded(v.strip(), f'--vary {name}', 0.0, 1e9, '') for v in
              values.split(',')]
    if len(set(parsed)) != len(parsed):
        raise ValueError(f'--vary {text!r}: a value is given twice')
    return name, tuple(parsed)


def _sweep_specs(args, names):
    """Return the sweep's subjects, or None for a plain run (one subject per patient)."""
    from t1d_ap.cluster import sweep_specs
    repeat = parse_bounded(args.repeat, '--repeat', 1, REPEAT_MAX, '', whole=True)
    vary = [parse_vary(t) for t in args.vary]
    fields = [f for f, _ in vary]
    if len(set(fields)) != len(fields):
        raise ValueError('--vary: a parameter is given twice')
    count = len(names) * repeat
    for _f, values in vary:
        count *= len(values)
    if count > SUBJECTS_MAX:
        raise ValueError(f'--repeat/--vary: {count} subjects, at most {SUBJECTS_MAX} (simulate '
                         'longer --minutes instead)')
    if repeat == 1 and not vary:
        return None
    return sweep_specs(names, repeat, vary)


def _print_warnings(warnings, limit=None) -> None:
    shown = warnings if limit is None else warnings[:limit]
    for warning in shown:
        print(f't1d-ap simulate: warning: {warning}', file=sys.stderr)
    if len(warnings) > len(shown):
        print(f't1d-ap simulate: warning: {len(warnings) - len(shown)} more warning(s)',
              file=sys.stderr)


def write_metrics_csv(path: str, names, bases, metrics: dict) -> None:
    """Write one row per subject: patient, base, then :data:`SWEEP_COLUMNS`."""
    import csv
    with open(path, 'w', newline='') as f:
        writer = csv.writer(f)
        writer.writerow(('patient', 'base') + SWEEP_COLUMNS)
        columns = [metrics[k] for k in SWEEP_COLUMNS]
        for k, (name, base) in enumerate(zip(names, bases)):
            writer.writerow((name, base) + tuple(f'{c[k]:.4f}' for c in columns))


def run(args) -> int:
    """Simulate and write the CSV; warnings (filled gaps, saturation) go to stderr."""
    import contextlib

    from virtual_patient.params import get_patient, resolve_patients
    from virtual_patient.simulator import simulate
    names = resolve_patients(args.patient or ['adult#001'])
    scenario = scenario_from_args(args)
    seed = parse_bounded(args.seed, '--seed', 0, L.SEED_MAX, '', whole=True)
    chunk = parse_bounded(args.chunk, '--chunk', 1, CHUNK_MAX, '', whole=True)
    specs = _sweep_specs(args, names)
    if args.scheduler is not None:
        from t1d_ap.cluster import parse_scheduler
        parse_scheduler(args.scheduler)
    if specs is None:
        patients = [get_patient(name) for name in names]
    else:
        # One record per distinct parameter set: replicates only differ in their noise.
        unique = {(s.base, s.exercise): s for s in specs}
        patients = [s.build() for s in unique.values()]
    check_heart_rate(patients, scenario.bouts)
    n_subjects = len(names) if specs is None else len(specs)
    if args.metrics is None and n_subjects * (scenario.minutes + 1) > CSV_PATIENT_MINUTES_MAX:
        raise ValueError(f'{n_subjects} subjects x {scenario.minutes + 1} rows is more than '
                         f'{CSV_PATIENT_MINUTES_MAX} rows of per-minute CSV: write --metrics '
                         'FILE instead')
    if specs is None and args.scheduler is None and args.metrics is None:
        result = simulate(names, scenario, sensor_noise=args.sensor_noise, seed=seed,
                          patients=patients)
        _print_warnings(result.warnings)
        result.write_csv(args.csv or sys.stdout)
        return 0
    from t1d_ap import cluster
    subjects = names if specs is None else specs
    connection = (cluster.connect(args.scheduler) if args.scheduler is not None
                  else contextlib.nullcontext(None))
    with connection as client:
        if args.metrics is not None:
            out_names, metrics, warnings = cluster.sweep_metrics(
                subjects, scenario, client, args.sensor_noise, seed, chunk)
            bases = names if specs is None else [s.base for s in specs]
            write_metrics_csv(args.metrics, out_names, bases, metrics)
            _print_warnings(warnings, WARNINGS_SHOWN)
            return 0
        result = cluster.simulate_on_cluster(subjects, scenario, client, args.sensor_noise,
                                             seed, chunk)
    _print_warnings(result.warnings)
    result.write_csv(args.csv or sys.stdout)
    return 0
