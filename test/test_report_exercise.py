"""`t1d-ap report`: exercise found in the heart rate; the controller named in every report.

The bags are real rosbag2 MCAP files written with rosbags (sim-time stamps, our topic types),
read back by `t1d-ap report`: the first test runs the console script in its own process, the
others call it in this one (t1d_ap.testing.cli: matplotlib is imported once).
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

from t1d_ap.report import (
    exercise_from_heart_rate, population_report, summary_table, trial_report)
from t1d_ap.scenario import parse_scenario
from t1d_ap.testing.cli import run_cli
from t1d_ap.trial import TrialRun

ROOT = Path(__file__).resolve().parents[1]
STORE = get_typestore(Stores.ROS2_JAZZY)
FLOAT64, STRING = 'std_msgs/msg/Float64', 'std_msgs/msg/String'
NS_PER_MIN = 60 * 10**9
MINUTES = 180
STEP = (60, 105)          # the heart rate is 130 bpm over [60, 105), 70 at rest


def _hr(minute: int) -> float:
    # A deterministic +-3 bpm wobble: noise the detection must ride over.
    wobble = 3.0 * np.sin(1.7 * minute)
    return (130.0 if STEP[0] <= minute < STEP[1] else 70.0) + wobble


def write_bag(path: Path, profile_hr_b=None, hr=True) -> Path:
    """Write bg and cgm (and heart_rate, patient/profile) at sim-time stamps of each minute."""
    f64 = STORE.types[FLOAT64]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {t: writer.add_connection(f'/{t}', FLOAT64, typestore=STORE)
                 for t in ('bg', 'cgm', 'heart_rate')}
        if profile_hr_b is not None:
            profile = writer.add_connection('/patient/profile', STRING, typestore=STORE)
            text = json.dumps({'patient': 'adult#001', 'hr_b_bpm': profile_hr_b})
            writer.write(profile, 0, STORE.serialize_cdr(STORE.types[STRING](data=text),
                                                         STRING))
        for minute in range(MINUTES + 1):
            stamp = minute * NS_PER_MIN
            bg = 140.0 - (20.0 if minute >= STEP[0] else 0.0)
            writer.write(conns['bg'], stamp, STORE.serialize_cdr(f64(data=bg), FLOAT64))
            if minute % 5 == 0:
                writer.write(conns['cgm'], stamp, STORE.serialize_cdr(f64(data=bg), FLOAT64))
            if hr:
                writer.write(conns['heart_rate'], stamp,
                             STORE.serialize_cdr(f64(data=_hr(minute)), FLOAT64))
    return path


def _report(*args, own_process=False):
    if own_process:
        return subprocess.run([sys.executable, '-m', 't1d_ap.cli', 'report', *map(str, args)],
                              capture_output=True, text=True, timeout=120, cwd=ROOT)
    return run_cli('report', *args)


@pytest.mark.slow
def test_report_finds_the_exercise_in_the_heart_rate_with_the_profiles_hr_b(tmp_path):
    bag = write_bag(tmp_path / 'bag', profile_hr_b=70.0)
    proc = _report(bag, '--out', tmp_path / 'r', '--start-time', '07:00', own_process=True)
    assert proc.returncode == 0, proc.stderr
    headline = json.loads(proc.stdout)
    assert headline['exercise_windows'] == [list(map(float, STEP))]
    assert headline['exercise_source'] == 'heart_rate'
    metrics = json.loads((tmp_path / 'r' / 'metrics.json').read_text())
    assert metrics['hr_b_source'] == 'patient/profile' and metrics['hr_b_bpm'] == 70.0
    assert metrics['start_time'] == '07:00'
    [ex] = metrics['exercise']
    assert (ex['start_min'], ex['end_min']) == STEP
    assert (tmp_path / 'r' / 'trial.png').stat().st_size > 10000


@pytest.mark.slow
def test_without_a_profile_rest_is_estimated_from_the_heart_rate(tmp_path):
    bag = write_bag(tmp_path / 'bag')
    proc = _report(bag, '--out', tmp_path / 'r')
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((tmp_path / 'r' / 'metrics.json').read_text())
    assert metrics['exercise_windows'] == [list(map(float, STEP))]
    assert metrics['hr_b_source'] == '25th percentile of heart_rate'
    assert 66.0 < metrics['hr_b_bpm'] < 72.0


@pytest.mark.slow
def test_given_windows_win_and_a_short_burst_or_no_heart_rate_is_no_exercise(tmp_path):
    bag = write_bag(tmp_path / 'bag', profile_hr_b=70.0)
    proc = _report(bag, '--out', tmp_path / 'given', '--exercise', '10:20')
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((tmp_path / 'given' / 'metrics.json').read_text())
    assert metrics['exercise_windows'] == [[10.0, 20.0]]
    assert metrics['exercise_source'] == 'given'
    # A 45-min step with --min-exercise 50 is not exercise; a threshold above it neither.
    for flags in (('--min-exercise', '50'), ('--hr-threshold', '80')):
        proc = _report(bag, '--out', tmp_path / flags[0].strip('-'), *flags)
        assert proc.returncode == 0, proc.stderr
        assert json.loads(proc.stdout)['exercise_windows'] == []
    bag = write_bag(tmp_path / 'no_hr', hr=False)
    proc = _report(bag, '--out', tmp_path / 'no_hr_r')
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)['exercise_source'] == 'none'


@pytest.mark.parametrize('flags, needle', [
    (('--hr-threshold', '-1'), '--hr-threshold'),
    (('--min-exercise', 'nan'), '--min-exercise'),
    (('--start-time', '25:00'), '--start-time'),
])
def test_bad_report_flags_are_one_line_and_status_2(tmp_path, flags, needle):
    bag = write_bag(tmp_path / 'bag')
    proc = _report(bag, '--out', tmp_path / 'r', *flags)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and 'Traceback' not in proc.stderr


def test_detection_keeps_separate_bouts_and_ignores_nan():
    t = np.arange(0.0, 300.0)
    hr = np.full(t.shape, 65.0)
    hr[30:50] = 120.0
    hr[100:105] = 120.0          # 5 min: too short
    hr[200:260] = 110.0
    hr[220] = np.nan             # a missing sample holds the last value
    windows, hr_b = exercise_from_heart_rate(t, hr)
    assert hr_b == 65.0
    assert windows == [(30.0, 50.0), (200.0, 260.0)]
    assert exercise_from_heart_rate([], []) == ([], None)


def _run(tmp_path, name, bag, controller):
    out = tmp_path / name
    out.mkdir()
    return TrialRun(name, out, bag, 7, 1.5, controller)


def test_the_controller_is_named_in_metrics_summary_and_table(tmp_path):
    bag = write_bag(tmp_path / 'bag', profile_hr_b=70.0)
    scenario = parse_scenario({'duration_min': MINUTES, 'start_time': '06:30',
                               'controller': {'strategy': 'basal_reduction'},
                               'exercise': {'bouts': [{'start_min': 60, 'duration_min': 45,
                                                       'rise_bpm': 60}]}}, 'step')
    ours = trial_report(_run(tmp_path, 'adult#001', bag, 'ap_controller'), scenario)
    assert ours['controller'] == 'ap_controller closed_loop/basal_reduction'
    assert ours['exercise_source'] == 'given' and ours['exercise_windows'] == [[60.0, 105.0]]
    written = json.loads((tmp_path / 'adult#001' / 'metrics.json').read_text())
    assert written['controller'] == ours['controller'] and written['start_time'] == '06:30'
    summary = population_report(tmp_path, scenario, {'adult#001': ours})
    assert summary['controller'] == ours['controller']
    assert summary['patients']['adult#001']['controller'] == ours['controller']
    assert summary_table(summary).splitlines()[0] == (
        'scenario step, controller ap_controller closed_loop/basal_reduction')
    # An external command is named as it was run.
    command = f'{sys.executable} examples/basal_correction_controller.py'
    theirs = trial_report(_run(tmp_path, 'adult#002', bag, command), scenario)
    assert theirs['controller'] == command
    assert json.loads((tmp_path / 'summary.json').read_text())['controller'] == ours['controller']
