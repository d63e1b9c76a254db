"""Run a scenario through the real ROS 2 nodes for one patient or a population, and report.

Per patient: DIR/<patient>/bag (rosbag2, MCAP), metrics.json, trial.png, logs/. Per run:
DIR/summary.json, DIR/failures.json, DIR/population_bg.png (median and IQR), and a summary table
on the terminal. A DIR that holds an earlier run's outputs, or that another run is writing to,
is refused (nothing is overwritten). --controller-cmd runs any executable as the controller
(docs/controllers.md). --scheduler runs the trials as tasks on a Dask distributed cluster
(t1d_ap.cluster, docs/scale.md): the same outputs, plus retries.json and DIR/attempts/ when a
trial was retried. Exit status: 0 when every trial finished, 1 when one failed, 2 for bad input
(a refused DIR), 130/143 when interrupted.
"""

from __future__ import annotations

import json
import shlex
import signal
import sys
import threading
from concurrent.futures import as_completed, ThreadPoolExecutor
from pathlib import Path

#: How often the report warm-up looks for the first trial's progress file, s.
WARM_UP_POLL_S = 0.05
HELP = ('run a scenario through the ROS 2 nodes (a process per node, or one: --single-process), '
        'record, report')


def add_arguments(p) -> None:
    """Add the trial flags (SPEC section 6)."""
    p.add_argument('scenario', metavar='SCENARIO.yaml', help='scenario file (see scenarios/)')
    p.add_argument('--patients', metavar='NAME[,NAME...]|adults|all',
                   help="patients (default: the scenario's)")
    p.add_argument('--speed', default='max', metavar='max|N',
                   help='max: lockstep, deterministic, as fast as possible (default); '
                        'N: accelerated, N x real time')
    p.add_argument('--seed', type=int, help="seed of sensor and heart-rate noise (default: the "
                                            "scenario's)")
    p.add_argument('--out', default='out/trial', metavar='DIR', help='output directory')
    p.add_argument('--jobs', type=int, default=1, metavar='N',
                   help='trials in parallel, each in its own ROS domain (default 1)')
    p.add_argument('--controller-cmd', metavar='"CMD ARGS"',
                   help="run this executable as the controller instead of ap_controller (split "
                        "like a shell; overrides the scenario's controller.command; see "
                        'docs/controllers.md)')
    p.add_argument('--single-process', action='store_true',
                   help='run our nodes of each trial in one process, on one executor (the '
                        'same topics, parameters and bag; an external controller still runs '
                        'in its own); see docs/scale.md')
    p.add_argument('--scheduler', metavar='ADDRESS|local:N',
                   help='run the trials as tasks on a Dask distributed cluster: a scheduler '
                        'address (tcp://host:8786; --out must be on a filesystem every worker '
                        'shares) or local:N (N worker processes here); see docs/scale.md')


#: What a run writes at the top of its output directory.
RUN_OUTPUTS = ('summary.json', 'failures.json', 'population_bg.png', 'retries.json',
               'attempts')


def earlier_outputs(out: Path, patients) -> list[str]:
    """Return the outputs of an earlier run in ``out`` that this run would write over."""
    from t1d_ap.trial import _patient_slug
    names = list(RUN_OUTPUTS) + [_patient_slug(p) for p in patients]
    return [n for n in names if (out / n).exists()]


def parse_speed(text: str):
    """Return 'max' or a positive float."""
    if text == 'max':
        return 'max'
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f'--speed {text!r}: expected max or a number') from None
    if not 0 < value <= 10000:
        raise ValueError(f'--speed {text!r}: must be in (0, 10000]')
    return value


def run(args) -> int:
    """Run the trials and write the reports."""
    if getattr(args, 'scheduler', None) is None and not getattr(args, 'single_process', False):
        from t1d_ap import forkserver
        # First: the nodes' imports and kernels (2 s) load while this process imports its own
        # modules and reads the scenario.
        forkserver.shared()
    from dataclasses import replace

    from t1d_ap.processes import OutputLock
    from t1d_ap.scenario import load_scenario
    from t1d_ap.trial import controller_argv
    from virtual_patient.params import resolve_patients

    scenario = load_scenario(args.scenario)
    if args.seed is not None:
        scenario = replace(scenario, seed=args.seed)
    if args.controller_cmd is not None:
        try:
            command = tuple(shlex.split(args.controller_cmd))
        except ValueError as exc:
            raise ValueError(f'--controller-cmd: {exc}') from None
        scenario = replace(scenario, controller_command=command)
    if scenario.controller_command:
        controller_argv(scenario.controller_command)  # an unknown program: exit 2 now
    speed = parse_speed(args.speed)
    patients = resolve_patients(args.patients or scenario.patients)
    if args.jobs < 1:
        raise ValueError('--jobs must be >= 1')
    scheduler = getattr(args, 'scheduler', None)
    if scheduler is not None:
        from t1d_ap.cluster import parse_scheduler
        parse_scheduler(scheduler)
        if args.jobs != 1:
            raise ValueError('--jobs and --scheduler: give one (the cluster has its workers)')
        if getattr(args, 'single_process', False):
            raise ValueError('--single-process and --scheduler: not supported together yet')
    out = Path(args.out)
    with OutputLock(out):
        earlier = earlier_outputs(out, patients)
        if earlier:
            raise ValueError(f'{out} holds an earlier run ({", ".join(earlier)}): choose another '
                             '--out directory (nothing is overwritten)')
        if scheduler is not None:
            return _run_on_cluster(scheduler, scenario, speed, patients, out)
        return _run_all(args, scenario, speed, patients, out)


def _run_all(args, scenario, speed, patients, out: Path) -> int:
    """Run the trials into a held output directory without earlier outputs; report."""
    from tqdm import tqdm

    from t1d_ap.trial import run_trial, STOP, TrialFailed
    received = []
    finished = threading.Event()
    threading.Thread(target=_warm_up_report, args=(out, patients, finished), daemon=True,
                     name='report warm-up').start()

    def on_signal(signum, _frame):
        received.append(signum)
        STOP.set()
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    results, failures = {}, {}
    try:
        with ThreadPoolExecutor(max_workers=args.jobs) as pool, \
                tqdm(total=len(patients), desc=scenario.name, unit='patient',
                     file=sys.stderr, disable=len(patients) < 2) as bar:
            single = getattr(args, 'single_process', False)
            futures = {pool.submit(run_trial, scenario, name, out, speed,
                                   single_process=single): name
                       for name in patients}
            for future in as_completed(futures):
                name = futures[future]
                try:
                    trial = future.result()
                    from t1d_ap import report
                    for reason in trial.skipped_domains:
                        bar.write(f't1d-ap trial: {name}: skipped {reason}')
                    results[name] = report.trial_report(trial, scenario)
                except TrialFailed as exc:
                    failures[name] = str(exc)
                    bar.write(f't1d-ap trial: {name}: {exc}')
                bar.update(1)
    finally:
        finished.set()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return _finish(out, scenario, results, failures, received)


def _warm_up_report(out: Path, patients, finished) -> None:
    """Import the report's modules (matplotlib, the bag reader) once a trial's time starts.

    The nodes' start-up keeps both cores busy and the orchestrator waits during simulated time:
    then, not before, this thread imports what the first report needs, about a second off the
    end of a trial. It watches the patients' progress files (written from the first minute);
    it gives up when ``finished`` is set first.
    """
    from t1d_ap.trial import _patient_slug
    progress = [out / _patient_slug(p) / 'progress' for p in patients]
    while not any(p.exists() for p in progress):
        if finished.wait(WARM_UP_POLL_S):
            return
    try:
        from t1d_ap import report
        report.warm_up()
    except Exception:  # noqa: BLE001  (the report's own import, later, says what is wrong)
        return


def _finish(out: Path, scenario, results: dict, failures: dict, received: list) -> int:
    """Write the population report and failures.json; return the exit status."""
    if results:
        # Not before: an interrupted run has nothing to report, and importing matplotlib
        # (1-2 s of CPU on a loaded machine) would delay its exit.
        from t1d_ap import report
        summary = report.population_report(out, scenario, results)
        print(report.summary_table(summary, failures))
    (out / 'failures.json').write_text(json.dumps(failures, indent=2))
    if received:
        print(f't1d-ap trial: interrupted by signal {received[0]}; bags are closed',
              file=sys.stderr)
        return 128 + received[0]
    return 1 if failures else 0


def _run_on_cluster(scheduler: str, scenario, speed, patients, out: Path) -> int:
    """Run the trials on a Dask cluster into a held ``out``; report like :func:`_run_all`."""
    from tqdm import tqdm

    from t1d_ap import cluster
    received = []
    stop_file = out / cluster.STOP_FILE

    def on_signal(signum, _frame):
        received.append(signum)
        # The workers' trials stop when they see it; no retry starts after it.
        stop_file.touch()
    results, failures, retried = {}, {}, {}
    with cluster.connect(scheduler) as client:
        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            with tqdm(total=len(patients), desc=scenario.name, unit='patient', file=sys.stderr,
                      disable=len(patients) < 2) as bar:
                def on_outcome(outcome):
                    for reason in outcome.skipped_domains:
                        bar.write(f't1d-ap trial: {outcome.patient}: skipped {reason}')
                    for line in outcome.retries:
                        bar.write(f't1d-ap trial: {outcome.patient}: {line}')
                    if outcome.retries:
                        retried[outcome.patient] = outcome.retries
                    if outcome.failure is not None:
                        failures[outcome.patient] = outcome.failure
                        bar.write(f't1d-ap trial: {outcome.patient}: {outcome.failure}')
                    else:
                        results[outcome.patient] = outcome.report
                    bar.update(1)
                cluster.run_trials(client, scenario, patients, out, speed, on_outcome,
                                   stopping=lambda: bool(received))
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
            stop_file.unlink(missing_ok=True)
    if retried:
        (out / 'retries.json').write_text(json.dumps(retried, indent=2))
    return _finish(out, scenario, results, failures, received)
