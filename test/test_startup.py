"""Fixed costs of a trial: what each entry point imports, the report's warm-up, the IQR band.

Every interpreter a trial starts (the command line, four node processes) pays for its imports
before it does anything; these tests fail when an entry point starts pulling a heavy package it
does not use (each checked in a fresh interpreter, so nothing imported by the suite counts).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import warnings

from hypothesis import example, given, strategies as st
from hypothesis.extra.numpy import arrays
import numpy as np
import pytest

from t1d_ap.plots import nan_percentiles

HEAVY = ('matplotlib', 'scipy', 'pandas', 'rosbags', 'dask', 'distributed', 'numba', 'rclpy',
         'mcap', 'PIL')


def _imported(code: str) -> set:
    """Return the top-level packages of HEAVY imported by ``code`` run in a fresh interpreter."""
    script = textwrap.dedent(code) + textwrap.dedent(f'''
        import json, sys
        print(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))))
    ''')
    out = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    return set(json.loads(out.splitlines()[-1]))


def test_the_command_line_parser_imports_no_heavy_package():
    # `t1d-ap --help` and every subcommand's parser: argparse glue only.
    assert _imported('''
        from t1d_ap.cli import build_parser, _modules
        build_parser(_modules())
    ''') == set()


def test_the_trial_command_defers_the_report_and_cluster_packages():
    # What `t1d-ap trial` imports before its nodes start: no plotting, no bag reader, no Dask
    # (the report's modules come in a thread once simulated time runs), no model kernels.
    assert _imported('''
        import t1d_ap.trial_cmd, t1d_ap.trial, t1d_ap.processes
        from virtual_patient.params import resolve_patients
    ''') & {'matplotlib', 'rosbags', 'dask', 'distributed', 'pandas', 'PIL', 'mcap',
            'numba', 'scipy'} == set()


@pytest.mark.parametrize('module, allowed', [
    ('t1d_ap.recorder', {'rclpy', 'rosbags'}),
    ('hr_publisher.node', {'rclpy'}),
    # Only the plant steps the model, and it imports numba (and, through it, scipy) in its
    # constructor, once its endpoints exist and discovery runs.
    ('ap_controller.node', {'rclpy'}),
    ('virtual_patient.node', {'rclpy'}),
])
def test_each_node_process_imports_only_what_it_runs(module, allowed):
    assert _imported(f'import {module}') <= allowed


def test_the_report_warm_up_waits_for_simulated_time_and_gives_up_when_finished(tmp_path):
    # Run in a fresh interpreter, so matplotlib is not already there.
    code = f'''
        import threading, sys
        from pathlib import Path
        from t1d_ap.trial_cmd import _warm_up_report
        out = Path({str(tmp_path)!r})
        finished = threading.Event()
        patients = ['adult#001', 'adult#004']
        t = threading.Thread(target=_warm_up_report, args=(out, patients, finished))
        t.start()
        finished.set()   # no trial's time started: the thread can only return by noticing
        t.join(60)
        assert not t.is_alive() and 'matplotlib' not in sys.modules, 'warmed up without a trial'
        # The second patient's time starts first.
        (out / 'adult004').mkdir()
        (out / 'adult004' / 'progress').write_text('0\\n')
        t = threading.Thread(target=_warm_up_report, args=(out, patients, threading.Event()))
        t.start(); t.join(120)
        assert not t.is_alive()
    '''
    assert 'matplotlib' in _imported(code)


_finite_or_nan = st.one_of(st.floats(-500.0, 500.0), st.just(float('nan')),
                           st.sampled_from([float('inf'), -float('inf'), 0.0]))


@given(arrays(np.float64, st.tuples(st.integers(1, 12), st.integers(1, 30)),
              elements=_finite_or_nan),
       st.lists(st.floats(0.0, 100.0), min_size=1, max_size=4))
@example(np.array([[np.nan, 1.0], [np.nan, 2.0]]), [25.0, 50.0, 75.0])
@example(np.array([[np.inf, 1.0], [-np.inf, np.nan], [3.0, 2.0]]), [25.0, 50.0, 75.0])
def test_nan_percentiles_equal_numpys_nanpercentile_value_for_value(x, q):
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)   # all-NaN columns
        expected = np.nanpercentile(x, q, axis=0)
    with np.errstate(invalid='ignore'):   # inf - inf, as in numpy's
        got = nan_percentiles(x, q, axis=0)
    assert got.shape == expected.shape
    assert np.array_equal(got, expected, equal_nan=True)


def test_nan_percentiles_of_other_axes_and_shapes():
    rng = np.random.default_rng(3)
    x = rng.normal(120.0, 30.0, (4, 6, 5))
    x[rng.random(x.shape) < 0.3] = np.nan
    for axis in range(3):
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', RuntimeWarning)
            expected = np.nanpercentile(x, [10, 50], axis=axis)
        got = nan_percentiles(x, [10, 50], axis=axis)
        assert np.array_equal(got, expected, equal_nan=True)
    assert np.isnan(nan_percentiles(np.full((3, 2), np.nan), 50)).all()
