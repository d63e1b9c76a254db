"""Benchmark: lockstep closed-loop trials through the ROS 2 processes, from command to report.

Each case is the command a user types, ``t1d-ap trial scenarios/day_24h.yaml --patients ...``,
timed from start to exit (the report and plots included):

1. one patient-day (adult#004), ``--repeat`` times;
2. the 10 adults with ``--jobs 2`` (``--population-repeat`` times; ``--skip-population``).

``--baseline DIR`` (repeatable) runs the same commands in another tree of this project too (for
example ``git archive HEAD | tar -x -C DIR``: the code before a change), alternating the trees
run by run, so all see the same load on a shared machine; the figures to compare are the
medians and their ratios to the first tree. ``--single-process`` runs each tree's commands with
``--single-process`` as well (our nodes in one process, :mod:`t1d_ap.single_process`), alternated
with the four-process ones, so the ratio of the two modes comes from the same load. Besides wall
time each run reports the CPU time
of all its processes (user + sys, from the children's rusage) and, from the logs, its phases:
start-up (command to the patient node up), graph wait (to "time starts"), simulated time (to
"done"), teardown (to the recorder's bag closed) and report (to the exit: metrics, plots).

Usage::

    .venv/bin/python bench/bench_trial.py [--repeat 5] [--baseline DIR] [--skip-population]
        [--single-process]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = 'scenarios/day_24h.yaml'
_STAMP = re.compile(r'^\[\w+\] \[([\d.]+)\] \[(virtual_patient|recorder.close)\]: (.*)$')


def _cpu_children() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_command(tree: Path, patients: str, jobs: int = 1, extra=()) -> dict:
    """Run ``t1d-ap trial`` of the day in ``tree``; return wall and CPU time, s, and phases."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with tempfile.TemporaryDirectory() as out:
        cpu = _cpu_children()
        start_epoch, start = time.time(), time.perf_counter()
        proc = subprocess.run([sys.executable, '-m', 't1d_ap.cli', 'trial', SCENARIO,
                               '--patients', patients, '--jobs', str(jobs), '--out', out, *extra],
                              cwd=tree, env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
        wall = time.perf_counter() - start
        if proc.returncode != 0:
            failures = Path(out, 'failures.json')
            raise RuntimeError(f'{tree}: trial exited {proc.returncode}: {proc.stderr[-2000:]}'
                               + (failures.read_text() if failures.exists() else ''))
        result = {'wall_s': wall, 'cpu_s': _cpu_children() - cpu}
        logs = sorted(Path(out).glob('*/logs/virtual_patient.log'))
        single = sorted(Path(out).glob('*/logs/nodes.log'))   # --single-process: one log
        if len(logs) == 1:
            result.update(_phases(logs[0], logs[0].with_name('recorder.log'), start_epoch,
                                  start_epoch + wall))
        elif len(single) == 1:
            result.update(_phases(single[0], None, start_epoch, start_epoch + wall))
    return result


def _phases(log: Path, recorder_log: Path | None, start: float, end: float) -> dict:
    """Return the phases of one trial from the patient's and recorder's log stamps (epoch s).

    ``recorder_log`` None: ``log`` has both (a single-process trial).
    """
    stamps = {}
    text = log.read_text() + (recorder_log.read_text() if recorder_log is not None
                              and recorder_log.exists() else '')
    for line in text.splitlines():
        m = _STAMP.match(line)
        if not m:
            continue
        t, text = float(m.group(1)), m.group(3)
        for key, needle in (('up', 'lockstep mode'), ('time', 'time starts'),
                            ('done', 'done at minute'), ('closed', 'closed ')):
            if needle in text:
                stamps[key] = t
    if not {'up', 'done'} <= set(stamps):
        return {}
    up, done = stamps['up'], stamps['done']
    began = stamps.get('time', up)   # a tree without the "time starts" line: graph wait in 0
    closed = stamps.get('closed', done)
    return {'startup_s': up - start, 'graph_s': began - up, 'stepping_s': done - began,
            'teardown_s': closed - done, 'report_s': end - closed}


def _median(runs, key):
    values = [r[key] for r in runs if key in r]
    return statistics.median(values) if values else float('nan')


def compare(cases: dict, patients: str, jobs: int, repeat: int) -> dict:
    """Run every case ``repeat`` times, alternating; return {case: runs and medians}."""
    runs = {name: [] for name in cases}
    for _ in range(repeat):
        for name, (tree, extra) in cases.items():
            runs[name].append(run_command(tree, patients, jobs, extra))
    keys = ('wall_s', 'cpu_s', 'startup_s', 'graph_s', 'stepping_s', 'teardown_s', 'report_s')
    return {name: {'runs': r, **{f'{k}_median': _median(r, k) for k in keys}}
            for name, r in runs.items()}


def _print(title: str, result: dict) -> None:
    print(title)
    for name, r in result.items():
        phases = ''
        if r['stepping_s_median'] == r['stepping_s_median']:   # not NaN: one patient
            phases = (f'; start-up {r["startup_s_median"]:.2f}, graph {r["graph_s_median"]:.2f}'
                      f', simulated time {r["stepping_s_median"]:.2f}, teardown '
                      f'{r["teardown_s_median"]:.2f}, report {r["report_s_median"]:.2f}')
        walls = ', '.join(f'{x["wall_s"]:.1f}' for x in r['runs'])
        print(f'  {name:>16}: wall {r["wall_s_median"]:.2f} s median ({walls}), CPU '
              f'{r["cpu_s_median"]:.2f} s{phases}')
    names = list(result)
    if len(names) > 1:
        base = result[names[0]]
        for name in names[1:]:
            r = result[name]
            print(f'  {name} / {names[0]}: wall x{r["wall_s_median"] / base["wall_s_median"]:.2f}'
                  f', CPU x{r["cpu_s_median"] / base["cpu_s_median"]:.2f}')


def main(argv=None) -> int:
    """Run and print the figures (and one JSON line)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--repeat', type=int, default=3, help='runs of the one-patient day per case')
    p.add_argument('--population-repeat', type=int, default=1)
    p.add_argument('--baseline', type=Path, action='append', default=[],
                   help='another tree of this project to compare (repeatable; the first is the '
                   'reference of the ratios)')
    p.add_argument('--skip-population', action='store_true')
    p.add_argument('--skip-current', action='store_true',
                   help='only the --baseline trees (this tree may hold unfinished work)')
    p.add_argument('--patient', default='adult#004')
    p.add_argument('--single-process', action='store_true',
                   help='each tree also with --single-process (alternated; "NAME single")')
    args = p.parse_args(argv)
    trees = {tree.resolve().name: tree.resolve() for tree in args.baseline}
    if not args.skip_current:
        trees['current'] = ROOT
    cases = {}
    for name, tree in trees.items():
        cases[name] = (tree, ())
        if args.single_process:
            cases[f'{name} single'] = (tree, ('--single-process',))
    # Warm-up: numba's cache and the page cache, once per tree, not timed. A changed model
    # compiles in the first trial (tens of seconds on a loaded machine: it can trip the
    # trial's 30-s stall limit), so a failed warm-up is said and tried once more.
    for tree, extra in cases.values():
        for attempt in (1, 2):
            try:
                run_command(tree, args.patient, 1, extra)
                break
            except RuntimeError as exc:
                print(f'warm-up {attempt} failed: {exc}', file=sys.stderr)
    uptime = os.getloadavg()
    day = compare(cases, args.patient, 1, args.repeat)
    _print(f'one patient-day ({args.patient}, lockstep), command to report '
           f'(load average {uptime[0]:.1f} at start):', day)
    result = {'one_day': day, 'load_average': uptime}
    if not args.skip_population:
        uptime = os.getloadavg()
        pop = compare(cases, 'adults', 2, args.population_repeat)
        _print(f'10 adults x 24 h, --jobs 2 (load average {uptime[0]:.1f} at start):', pop)
        result['population'] = pop
        result['population_load_average'] = uptime
    print(json.dumps(result))
    return 0


if __name__ == '__main__':
    sys.exit(main())
