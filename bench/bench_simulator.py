"""Benchmark: the batch simulator against simglucose 0.2.11 on the same 24 h scenario.

Scenario: 24 h, meals 50 g at 07:00, 70 g at 12:00, 60 g at 18:00 (1-min meals, bolus CHO/CR
at the meal minute), one exercise bout of 45 min at +50 bpm from 16:00 (absent for simglucose,
which has no exercise model). Prints medians over repeats and ratios measured in the same run.

Each size runs today's kernel through ``simulate`` keeping glucose only (``current``:
``full_states=False``, RK4 with ``DEFAULT_SUBSTEPS`` sub-steps, patients side by side in SIMD
blocks), the same keeping every state (``full``), the code this round started from (``base``:
``virtual_patient/model.py`` and ``simulator.py`` of ``--base-rev`` taken from git, the old
``simulate`` with the old kernel) and the baseline kept from before issue 13
(``simulate_batch_v1``, RK4 with 4 sub-steps, the Python side built per patient), alternating
call by call so that all see the same load; ``--kernel`` times one of them alone.

Usage::

    .venv/bin/python bench/bench_simulator.py --peer-python .venv-peer/bin/python
    .venv/bin/python bench/bench_simulator.py --sizes 1000 --repeat 5
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from t1d_common.records import Bout, Dose, Meal
from virtual_patient import model, simulator
from virtual_patient.params import get_patient, patient_names
from virtual_patient.simulator import Scenario, simulate

KERNELS = ('current', 'full', 'base', 'v1')
#: The commit this round (issue 13, round 4) started from: round 2's kernel, all states kept.
BASE_REV = 'c9f0627'
ROOT = Path(__file__).resolve().parents[1]
_base = {}

MEALS = ((420, 50.0), (720, 70.0), (1080, 60.0))


def scenario_for(cr_g_per_u: float) -> Scenario:
    """Return the benchmark day with boluses for a carbohydrate ratio (g/U)."""
    return Scenario(minutes=1440, meals=tuple(Meal(t, g) for t, g in MEALS),
                    boluses=tuple(Dose(t, round(g / cr_g_per_u, 2)) for t, g in MEALS),
                    bouts=(Bout(960.0, 45.0, 50.0),))


def simulate_v1(names, scenario: Scenario) -> np.ndarray:
    """Run the pre-issue-13 batch path: inputs built patient by patient, RK4-4 v1 kernel.

    Returns plasma glucose (n, M + 1) mg/dL; noise-free, so the CGM is left out (its cost
    was the per-minute Python loop this issue replaced).
    """
    patients = [get_patient(name) for name in names]
    built = [simulator.build_inputs(p, scenario) for p in patients]
    inputs = np.stack([b[0] for b in built])
    x0 = np.stack([model.initial_state(p) for p in patients])
    params = model.parameter_matrix(patients, simulator.model_name(scenario))
    states, _ = model.simulate_batch_v1(x0, params, np.ascontiguousarray(inputs[:, :-1]), 4)
    return model.plasma_glucose_mgdl(states, params[:, None, :])


def load_base(rev: str = BASE_REV):
    """Return ``simulate`` of git revision ``rev``: its simulator.py running its model.py.

    Both are written to /tmp under names of their own (so numba caches the old kernels there)
    and the old simulator's ``virtual_patient.model`` import is pointed at the old model.
    """
    if rev not in _base:
        folder = Path(os.environ.get('TMPDIR', '/tmp')) / 't1d_bench_kernels'
        folder.mkdir(exist_ok=True)
        tag = subprocess.run(['git', 'rev-parse', '--short=12', rev], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout.strip()
        modules = {}
        for name in ('model', 'simulator'):
            text = subprocess.run(['git', 'show', f'{rev}:virtual_patient/{name}.py'], cwd=ROOT,
                                  check=True, capture_output=True, text=True).stdout
            text = text.replace('from virtual_patient.model import',
                                f'from model_{tag} import')
            path = folder / f'{name}_{tag}.py'
            if not path.exists() or path.read_text() != text:
                path.write_text(text)
            spec = importlib.util.spec_from_file_location(f'{name}_{tag}', path)
            module = importlib.util.module_from_spec(spec)
            # Registered before it runs, so numba's disk cache can find it again (else it
            # records the functions of an unnamed module and fails to load them next run).
            sys.modules[spec.name] = module
            spec.loader.exec_module(module)
            modules[name] = module
        _base[rev] = modules['simulator'].simulate
    return _base[rev]


def _call(kernel: str, names, scenario: Scenario):
    if kernel == 'v1':
        return simulate_v1(names, scenario)
    if kernel == 'base':
        return _base['base'](names, scenario, sensor_noise=False).bg_mgdl
    return simulate(names, scenario, sensor_noise=False,
                    full_states=kernel == 'full').bg_mgdl


def time_ours(n_patients: int, repeat: int, kernels=KERNELS) -> dict:
    """Time one batch call of ``n_patients`` (cycling the 10 adults) x 24 h; median of repeats.

    The kernels alternate call by call; returns per kernel the median wall time of a call,
    patient-days per second from it, the CPU time of the process over the call (both cores
    count: on a loaded machine wall time includes waiting for a core), and the largest BG
    difference of each kernel from the first (mg/dL).
    """
    adults = patient_names('adults')
    names = [adults[i % len(adults)] for i in range(n_patients)]
    # One scenario for all (the simulator takes one input set per call); CR of adult#001.
    scenario = scenario_for(get_patient('adult#001').cr_g_per_u)
    for kernel in kernels:
        _call(kernel, names[:1], scenario)  # compile (cached on disk) and warm up
    wall = {k: [] for k in kernels}
    cpu = {k: [] for k in kernels}
    bg = {}
    for _ in range(repeat):
        for kernel in kernels:
            c0, w0 = time.process_time(), time.perf_counter()
            bg[kernel] = _call(kernel, names, scenario)
            wall[kernel].append(time.perf_counter() - w0)
            cpu[kernel].append(time.process_time() - c0)
    row = {'patients': n_patients, 'repeats': repeat}
    for kernel in kernels:
        median = statistics.median(wall[kernel])
        row[kernel] = {'median_s': median, 'median_s_per_patient_day': median / n_patients,
                       'patient_days_per_s': n_patients / median,
                       'median_cpu_s': statistics.median(cpu[kernel]), 'calls_s': wall[kernel],
                       'max_abs_dbg_mgdl': float(np.max(np.abs(bg[kernel] - bg[kernels[0]])))}
    for kernel in kernels[1:]:
        row[f'speedup_vs_{kernel}'] = row[kernel]['median_s'] / row[kernels[0]]['median_s']
    return row


def time_peer(peer_python: str, n_patients: int) -> dict:
    """Run bench/simglucose_peer.py with simglucose's interpreter; return its JSON."""
    script = Path(__file__).with_name('simglucose_peer.py')
    out = subprocess.run([peer_python, str(script), '--patients', str(n_patients)],
                         check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def main(argv=None) -> int:
    """Run the benchmark and print one table and a JSON line."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--peer-python', help='python with simglucose 0.2.11 (skip peer if absent)')
    p.add_argument('--peer-patients', type=int, default=10)
    p.add_argument('--repeat', type=int, default=7)
    p.add_argument('--sizes', default='1,10,100,1000',
                   help='comma-separated batch sizes (default 1,10,100,1000)')
    p.add_argument('--kernel', default='all',
                   help=f'comma-separated kernels of {",".join(KERNELS)} to time alternating '
                        '(default all; the first is the one the others are compared with)')
    p.add_argument('--base-rev', default=BASE_REV,
                   help='git revision whose simulator.py and model.py are the base kernel '
                        f'(default {BASE_REV}, this round\'s start)')
    args = p.parse_args(argv)
    load0 = os.getloadavg()
    try:
        sizes = [int(v) for v in args.sizes.split(',')]
        if not sizes or min(sizes) < 1 or args.repeat < 1:
            raise ValueError
    except ValueError:
        print(f'bench_simulator: --sizes must be whole numbers >= 1 and --repeat >= 1, got '
              f'{args.sizes!r} / {args.repeat}', file=sys.stderr)
        return 2
    kernels = KERNELS if args.kernel == 'all' else tuple(args.kernel.split(','))
    if not set(kernels) <= set(KERNELS):
        print(f'bench_simulator: --kernel takes {",".join(KERNELS)} or all, got '
              f'{args.kernel!r}', file=sys.stderr)
        return 2
    if 'base' in kernels:
        try:
            _base['base'] = load_base(args.base_rev)
        except (OSError, subprocess.CalledProcessError) as exc:
            print(f'bench_simulator: cannot read the base kernel from git ({args.base_rev}): '
                  f'{exc}; timing without it', file=sys.stderr)
            kernels = tuple(k for k in kernels if k != 'base')
    rows = [time_ours(n, args.repeat if n < 1000 else min(args.repeat, 3), kernels)
            for n in sizes]
    print(f'batch simulator, 24 h, 3 meals + 1 exercise bout (median of repeats); current: '
          f'RK4-{model.DEFAULT_SUBSTEPS} in blocks of {model.LANES}, glucose kept; full: the '
          f'same, every state kept; base: {args.base_rev}; v1: RK4-4; load average '
          f'{load0[0]:.1f} at the start, {os.getloadavg()[0]:.1f} at the end')
    print(f'{"patients":>9} {"kernel":>8} {"call s":>9} {"ms / patient-day":>17} '
          f'{"patient-days/s":>15} {"cpu s":>8} {"max |dBG|":>10}')
    for r in rows:
        for kernel in kernels:
            k = r[kernel]
            print(f'{r["patients"]:>9} {kernel:>8} {k["median_s"]:>9.4f} '
                  f'{1000 * k["median_s_per_patient_day"]:>17.3f} '
                  f'{k["patient_days_per_s"]:>15,.0f} {k["median_cpu_s"]:>8.3f} '
                  f'{k["max_abs_dbg_mgdl"]:>10.4f}')
        for kernel in kernels[1:]:
            print(f'{r["patients"]:>9} {kernels[0]} vs {kernel}: '
                  f'{r[f"speedup_vs_{kernel}"]:.2f}x faster')
    result = {'ours': rows}
    if args.peer_python and 10 in sizes:
        peer = time_peer(args.peer_python, args.peer_patients)
        ours10 = next(r for r in rows if r['patients'] == 10)[kernels[0]]
        ratio = peer['seconds_per_patient_day'] / ours10['median_s_per_patient_day']
        print(f'simglucose {peer["version"]}: {peer["seconds_per_patient_day"]:.2f} s per '
              f'patient-day ({peer["patients"]} patients); ours (10 patients) '
              f'{1000 * ours10["median_s_per_patient_day"]:.3f} ms: {ratio:,.0f}x faster')
        result['simglucose'] = peer
        result['speedup_10_patients'] = ratio
    print(json.dumps(result))
    return 0


if __name__ == '__main__':
    sys.exit(main())
