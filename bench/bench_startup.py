"""Benchmark: the fixed costs of a lockstep trial (imports, DDS discovery, the report).

Three measurements, each repeated and alternated between its variants so they see the same load
on a shared machine (compare medians):

1. ``imports``: wall time of a fresh interpreter importing each entry point of a trial (the
   command line, the four node modules, the report), minus an interpreter that imports nothing.
2. ``discovery``: ``--processes`` node processes (4, like a trial), each with 4 publishers and
   a subscription to every topic of the others; the time from creating the nodes to every
   endpoint matched (graph ready), with the default environment and with each ``--profile``
   (a Fast DDS XML file, given to the processes as ``FASTRTPS_DEFAULT_PROFILES_FILE``, the
   name Fast DDS 2.14 reads). Imports and ``rclpy.init`` are done before the clock starts.
3. ``report`` (with ``--bag``, a trial's bag directory): writing metrics.json, trial.png and
   population_bg.png of one patient, as ``t1d-ap trial`` does at its end; the IQR band by
   :func:`t1d_ap.plots.nan_percentiles` against numpy's ``nanpercentile`` (what it replaced).

Usage::

    .venv/bin/python bench/bench_startup.py [--repeat 5] [--only imports,discovery,report]
        [--bag out/trial/adult004/bag] [--profile FILE.xml ...]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENTRY_POINTS = ('t1d_ap.cli', 't1d_ap.trial_cmd', 't1d_ap.trial', 't1d_ap.recorder',
                'hr_publisher.node', 'ap_controller.node', 'virtual_patient.node',
                't1d_ap.report', 't1d_ap.plots')
TOPICS_PER_PROCESS = 4

_DISCOVERY_CHILD = textwrap.dedent('''
    import sys, time
    from pathlib import Path
    me, n, go = int(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])
    import rclpy
    from std_msgs.msg import Float64
    rclpy.init()
    print('ready', flush=True)
    while not go.exists():
        time.sleep(0.001)
    created = time.perf_counter()
    node = rclpy.create_node(f'n{me}')
    pubs = [node.create_publisher(Float64, f'/p{me}_{k}', 10) for k in range(TOPICS)]
    subs = [node.create_subscription(Float64, f'/p{j}_{k}', lambda m: None, 10)
            for j in range(n) if j != me for k in range(TOPICS)]
    deadline = created + 30.0
    while time.perf_counter() < deadline and not (
            all(p.get_subscription_count() >= n - 1 for p in pubs)
            and all(s.get_publisher_count() >= 1 for s in subs)):
        rclpy.spin_once(node, timeout_sec=0.001)
    print(f'{time.perf_counter() - created:.6f}', flush=True)
    # Stay until every process has matched: a node leaving early would unmatch the others.
    while not go.with_name('done').exists():
        time.sleep(0.001)
    node.destroy_node()
    rclpy.shutdown()
''').replace('TOPICS', str(TOPICS_PER_PROCESS))


def _env(**extra) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), **extra)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return env


def import_seconds(module: str | None) -> float:
    """Return the wall time of a fresh interpreter importing ``module`` (None: nothing), s."""
    code = 'pass' if module is None else f'import {module}'
    start = time.perf_counter()
    subprocess.run([sys.executable, '-c', code], env=_env(), check=True, cwd=ROOT)
    return time.perf_counter() - start


def bench_imports(repeat: int) -> dict:
    """Return {module: median import s above a bare interpreter}, alternating the modules."""
    runs: dict = {m: [] for m in (None, *ENTRY_POINTS)}
    for _ in range(repeat):
        for module in runs:
            runs[module].append(import_seconds(module))
    bare = statistics.median(runs.pop(None))
    return {'bare_interpreter_s': bare,
            **{m: statistics.median(r) - bare for m, r in runs.items()}}


def graph_ready_seconds(env: dict, processes: int) -> float:
    """Return the time from node creation to every endpoint matched, s (slowest process)."""
    with tempfile.TemporaryDirectory() as tmp:
        go = Path(tmp, 'go')
        children = [subprocess.Popen([sys.executable, '-c', _DISCOVERY_CHILD, str(i),
                                      str(processes), str(go)], env=env, cwd=ROOT,
                                     stdout=subprocess.PIPE, text=True)
                    for i in range(processes)]
        try:
            for child in children:
                if child.stdout.readline().strip() != 'ready':
                    raise RuntimeError('a discovery process failed to start')
            go.touch()
            return max([float(child.stdout.readline()) for child in children])
        finally:
            go.with_name('done').touch()
            for child in children:
                child.wait(timeout=60)


def bench_discovery(repeat: int, processes: int, profiles, domain_id: int) -> dict:
    """Return {variant: {median_s, runs}} of the graph-ready time, variants alternated."""
    variants = {'default': {}}
    for profile in profiles:
        variants[Path(profile).name] = {'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile)}
    runs: dict = {name: [] for name in variants}
    for _ in range(repeat):
        for name, extra in variants.items():
            env = _env(ROS_DOMAIN_ID=str(domain_id), **extra)
            runs[name].append(graph_ready_seconds(env, processes))
    return {name: {'median_s': statistics.median(r), 'runs': r} for name, r in runs.items()}


def _numpy_band(traces):
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        q25, med, q75 = __import__('numpy').nanpercentile(traces, [25, 50, 75], axis=0)
    return med, q25, q75


def bench_report(repeat: int, bag: Path) -> dict:
    """Return {variant: median s} of one patient's report (metrics, trial.png, population)."""
    from types import SimpleNamespace

    from t1d_ap import plots, report
    from t1d_ap.scenario import load_scenario
    scenario = load_scenario(ROOT / 'scenarios' / 'day_24h.yaml')
    variants = {'nan_percentiles': plots._band, 'numpy nanpercentile': _numpy_band}
    runs: dict = {name: [] for name in variants}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(repeat + 1):   # the first round warms up, not counted
            for name, band in variants.items():
                plots._band = band
                out = Path(tmp, f'{k}-{len(runs[name])}-{name.split()[0]}')
                run = SimpleNamespace(patient='adult#004', bag_path=bag, out_dir=out,
                                      wall_s=0.0, domain_id=0)
                start = time.perf_counter()
                result = report.trial_report(run, scenario)
                report.population_report(out, scenario, {'adult#004': result})
                if k:
                    runs[name].append(time.perf_counter() - start)
    plots._band = variants['nan_percentiles']
    return {name: statistics.median(r) for name, r in runs.items()}


def main(argv=None) -> int:
    """Run and print the figures (and one JSON line)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--repeat', type=int, default=5)
    p.add_argument('--only', default='imports,discovery,report')
    p.add_argument('--bag', type=Path, help="a trial's bag directory (for the report)")
    p.add_argument('--profile', type=Path, action='append', default=[],
                   help='a Fast DDS XML profile to compare (repeatable)')
    p.add_argument('--processes', type=int, default=4)
    p.add_argument('--domain-id', type=int, default=151)
    args = p.parse_args(argv)
    only = set(args.only.split(','))
    result = {'load_average': os.getloadavg()}
    print(f'load average {result["load_average"][0]:.1f} at start')
    if 'imports' in only:
        result['imports'] = bench_imports(args.repeat)
        print('imports, fresh interpreter, median s above a bare one '
              f'({result["imports"]["bare_interpreter_s"]:.2f} s):')
        for module in ENTRY_POINTS:
            print(f'  {module:>22}: {result["imports"][module]:.2f}')
    if 'discovery' in only:
        result['discovery'] = bench_discovery(args.repeat, args.processes, args.profile,
                                              args.domain_id)
        print(f'graph ready, {args.processes} processes, median s:')
        for name, r in result['discovery'].items():
            runs = ', '.join(f'{x:.2f}' for x in r['runs'])
            print(f'  {name:>22}: {r["median_s"]:.3f} ({runs})')
    if 'report' in only and args.bag is not None:
        result['report'] = bench_report(args.repeat, args.bag)
        print('one patient\'s report (metrics, trial.png, population_bg.png), median s:')
        for name, s in result['report'].items():
            print(f'  {name:>22}: {s:.2f}')
    print(json.dumps(result))
    return 0


if __name__ == '__main__':
    sys.exit(main())
