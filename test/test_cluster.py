"""Populations and batch sweeps on a real Dask distributed cluster (t1d_ap.cluster).

One LocalCluster of two worker processes serves the module. The trials are real ROS trials:
two short ones on the cluster beside the same two with --jobs, one worker killed mid-run.
"""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from t1d_ap import cluster
from t1d_ap.cli import main
from t1d_ap.metrics import glucose_metrics
from t1d_ap.simulate_cmd import scenario_from_args
from t1d_ap.testing.processes import parent_pid
from virtual_patient.params import patient_names
from virtual_patient.simulator import simulate

PATIENTS = 'adult#001,adult#002'
SCENARIO = """version: 1
name: cluster_test
patients: adults
duration_min: 120
seed: 1
meals:
  - {t_min: 20, grams: 40}
exercise:
  noise_sd_bpm: 3.0
  bouts:
    - {start_min: 60, duration_min: 30, rise_bpm: 50, ramp_up_min: 5, ramp_down_min: 5}
controller:
  mode: closed_loop
  strategy: basal_reduction
  params: {basal_reduction_fraction: 0.5}
sensor: {model: GuardianRT, noise: true}
pump: {model: tslim_x2}
"""
#: Run-dependent fields of a patient's metrics (how long it took, which domain it had).
RUN_FIELDS = ('wall_s', 'domain_id')


@pytest.fixture(scope='module')
def client():
    """Two single-threaded worker processes on this machine."""
    with cluster.connect('local:2') as c:
        c.wait_for_workers(2, timeout=120)
        yield c


def _cli(*args, **kw):
    return subprocess.Popen([sys.executable, '-m', 't1d_ap.cli', *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _wait(condition, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f'timed out after {timeout_s} s waiting for {what}')


def _worker_running(params_file: Path, workers) -> int | None:
    """Return the worker process a node with ``params_file`` runs under, or None.

    The node's parent is the worker's fork server (t1d_ap.forkserver), or the worker itself.
    """
    needle = str(params_file).encode()
    for proc in Path('/proc').glob('[0-9]*'):
        try:
            if needle not in (proc / 'cmdline').read_bytes():
                continue
            pid = int(proc.name)
            while pid > 1 and pid not in workers:
                pid = parent_pid(pid)
        except (OSError, ValueError, IndexError):
            continue
        if pid in workers:
            return pid
    return None


def _without_run_fields(summary):
    for metrics in summary['patients'].values():
        for key in RUN_FIELDS:
            metrics.pop(key)
    return summary


def test_cluster_trials_equal_jobs_and_survive_a_lost_worker(tmp_path, client):
    """summary.json as with --jobs 2, after the worker running adult#001 is SIGKILLed."""
    scenario = tmp_path / 'short.yaml'
    scenario.write_text(SCENARIO)
    jobs = _cli('trial', str(scenario), '--patients', PATIENTS, '--seed', '5', '--jobs', '2',
                '--out', str(tmp_path / 'jobs'))
    out = tmp_path / 'dask'
    run = _cli('trial', str(scenario), '--patients', PATIENTS, '--seed', '5',
               '--scheduler', client.scheduler.address, '--out', str(out))
    # Kill the worker as soon as adult#001's nodes run under it (the trial is under way).
    workers = set(client.run(os.getpid).values())
    worker = _wait(lambda: _worker_running(out / 'adult001' / 'params.yaml', workers), 180,
                   "adult#001's nodes")
    os.kill(worker, signal.SIGKILL)
    stdout, stderr = run.communicate(timeout=420)
    jobs_out, jobs_err = jobs.communicate(timeout=420)
    assert jobs.returncode == 0, jobs_err
    assert run.returncode == 0, stderr
    said = stdout + stderr
    assert 'adult#001: a worker running it was lost 1 time(s); rescheduled' in said
    assert json.loads((out / 'retries.json').read_text())['adult#001'] == [
        'a worker running it was lost 1 time(s); rescheduled',
        f'2 attempts; the earlier ones are in {out / "attempts"}']
    # The lost attempt's logs are kept; the second attempt wrote where --jobs writes.
    assert (out / 'attempts' / 'adult001-1' / 'logs').is_dir()
    for name in ('adult001', 'adult002'):
        assert (out / name / 'bag' / 'metadata.yaml').is_file()
        assert (out / name / 'trial.png').stat().st_size > 10000
        assert (out / name / 'logs' / 'virtual_patient.log').is_file()
    assert json.loads((out / 'failures.json').read_text()) == {}
    a = _without_run_fields(json.loads((tmp_path / 'jobs' / 'summary.json').read_text()))
    b = _without_run_fields(json.loads((out / 'summary.json').read_text()))
    assert sorted(b['patients']) == ['adult#001', 'adult#002']
    assert a == b
    assert (out / 'population_bg.png').is_file()
    assert 'median' in stdout and 'median' in jobs_out


def test_failed_trial_is_retried_once_and_reported(tmp_path, client):
    """A controller that exits at once: two attempts, the first set aside, exit 1."""
    scenario = tmp_path / 'short.yaml'
    scenario.write_text(SCENARIO)
    out = tmp_path / 'out'
    run = _cli('trial', str(scenario), '--patients', 'adult#003', '--scheduler',
               client.scheduler.address, '--controller-cmd', "python -c 'raise SystemExit(3)'",
               '--out', str(out))
    stdout, stderr = run.communicate(timeout=300)
    assert run.returncode == 1, stderr
    failures = json.loads((out / 'failures.json').read_text())
    assert 'controller exited with status 3' in failures['adult#003']
    retries = json.loads((out / 'retries.json').read_text())['adult#003']
    assert len(retries) == 2 and retries[0].startswith('attempt 1 failed (controller exited')
    assert 'adult#003: attempt 1 failed' in stdout + stderr
    assert (out / 'attempts' / 'adult003-1' / 'logs' / 'controller.log').is_file()
    assert (out / 'adult003' / 'logs' / 'controller.log').is_file()
    assert not (out / 'attempts' / 'adult003-2').exists()
    assert not (out / cluster.STOP_FILE).exists()


def _scenario(minutes=300):
    import argparse

    from t1d_ap.simulate_cmd import add_arguments
    p = argparse.ArgumentParser()
    add_arguments(p)
    return scenario_from_args(p.parse_args(['--minutes', str(minutes), '--meal', '30:60',
                                            '--bolus', '25:4', '--exercise', '150:45:60']))


def test_simulate_on_cluster_equals_one_batch_call(client):
    """All 30 patients in chunks of 7 on two workers: the arrays of one simulate() call."""
    scenario = _scenario()
    names = patient_names()
    one = simulate(names, scenario, seed=4)
    chunked = cluster.simulate_on_cluster(names, scenario, client, seed=4, chunk_size=7)
    assert [p.name for p in chunked.patients] == names
    for key in ('states', 'bg_mgdl', 'cgm_mgdl', 'hr_bpm', 'insulin_u_per_h',
                'km0_saturated_min'):
        np.testing.assert_allclose(getattr(chunked, key), getattr(one, key), rtol=0,
                                   atol=1e-9, err_msg=key)
    assert chunked.warnings == one.warnings
    got_names, metrics, _ = cluster.sweep_metrics(names, scenario, client, seed=4, chunk_size=7)
    assert got_names == names
    for k in (0, 17, 29):
        reference = glucose_metrics(one.t_min, one.bg_mgdl[k])
        for key in cluster.SWEEP_METRICS:
            if key in reference:
                assert metrics[key][k] == pytest.approx(reference[key], abs=1e-9), key
    assert metrics['min_mgdl'][0] == pytest.approx(one.bg_mgdl[0].min())
    assert np.ptp(metrics['mean_mgdl']) > 10  # the patients differ


def _read_rows(path):
    with open(path, newline='') as f:
        return list(csv.DictReader(f))


def test_simulate_sweep_cli_local_cluster_equals_in_process(tmp_path):
    """`t1d-ap simulate --scheduler local:2 --metrics`: the same file as without a cluster."""
    common = ['simulate', '--patient', 'adult#001', '--patient', 'child#002', '--minutes',
              '300', '--meal', '30:60', '--bolus', '25:4', '--exercise', '150:45:60',
              '--repeat', '2', '--vary', 'beta_per_bpm=0,0.002', '--chunk', '3',
              '--exercise-model', 'paper']
    here = _cli(*common, '--metrics', str(tmp_path / 'here.csv'))
    there = _cli(*common, '--metrics', str(tmp_path / 'there.csv'), '--scheduler', 'local:2')
    for proc in (here, there):
        _out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
    assert (tmp_path / 'here.csv').read_bytes() == (tmp_path / 'there.csv').read_bytes()
    rows = {r['patient']: r for r in _read_rows(tmp_path / 'there.csv')}
    assert len(rows) == 2 * 2 * 2
    a0, a1 = rows['adult#001~beta_per_bpm=0'], rows['adult#001~beta_per_bpm=0~r1']
    assert a0['base'] == 'adult#001' and a0['mean_mgdl'] == a1['mean_mgdl']  # BG: no noise
    low = rows['adult#001~beta_per_bpm=0.002']
    assert float(low['min_mgdl']) < float(a0['min_mgdl']) - 1  # beta acts during the bout


@pytest.mark.parametrize('argv, message', [
    (['simulate', '--scheduler', 'local:0'], 'local:N needs N in 1..'),
    (['simulate', '--scheduler', 'a b'], 'expected local:N or a scheduler address'),
    (['simulate', '--scheduler', 'http://x:1'], 'expected local:N or a scheduler address'),
    (['simulate', '--repeat', '0'], '--repeat'),
    (['simulate', '--vary', 'nosuch=1'], "unknown exercise parameter 'nosuch'"),
    (['simulate', '--vary', 'beta_per_bpm=1,1'], 'a value is given twice'),
    (['simulate', '--vary', 'beta_per_bpm'], 'expected FIELD=V1,V2'),
    (['simulate', '--chunk', '0'], '--chunk'),
    (['simulate', '--minutes', '20160', '--repeat', '300'], 'write --metrics FILE instead'),
    (['trial', 'scenarios/day_24h.yaml', '--jobs', '2', '--scheduler', 'local:2'],
     '--jobs and --scheduler: give one'),
])
def test_bad_cluster_input_is_one_line_and_exit_2(argv, message, capsys, tmp_path):
    """Every refusal before anything starts: status 2, one line naming the problem."""
    if argv[0] == 'trial':
        argv = [argv[0], str(Path(__file__).resolve().parents[1] / argv[1]), *argv[2:],
                '--out', str(tmp_path / 'out')]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
