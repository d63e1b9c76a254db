"""A trial's outputs are never overwritten; its time limits scale; a stalled trial fails fast.

Real trials (real node processes over DDS), real output directories and lock files.
"""

import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from t1d_ap.processes import OutputLock
from t1d_ap.scenario import load_scenario
from t1d_ap.testing.processes import wait_until
from t1d_ap.trial import run_trial, time_limits, TrialFailed

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / 'scenarios'
SCRIPTS = Path(__file__).resolve().parent / 'scripts'
#: A controller that answers the first ``answers`` inputs and then falls silent.
FALLS_SILENT = SCRIPTS / 'falls_silent.py'


def _cli(procs, name, *args):
    """Start ``t1d-ap trial ARGS`` as process ``name`` (its stderr apart)."""
    return procs.start(name, [sys.executable, '-m', 't1d_ap.cli', 'trial', *args],
                       stderr_apart=True)


def _short_file(tmp_path, minutes=40):
    path = tmp_path / 'short.yaml'
    path.write_text(f'duration_min: {minutes}\nseed: 2\npatients: adult#001\n'
                    'meals:\n  - {t_min: 20, grams: 30}\n')
    return path


def _snapshot(out: Path) -> dict:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob('*'))
            if p.is_file() and p.name != '.t1d_ap_trial.lock'}


def test_a_concurrent_run_and_a_rerun_into_the_same_out_are_refused(procs, tmp_path):
    """A second trial while the first runs, and a rerun after it, exit 2 with one line; the
    first run's failures.json, summary, logs and bag are left byte for byte."""
    scenario, out = _short_file(tmp_path), tmp_path / 'out'
    first = _cli(procs, 'first', scenario, '--out', out)
    wait_until(lambda: (out / 'adult001' / 'logs').exists() or first.returncode is not None,
               60, 'the first run to start')
    second = _cli(procs, 'second', scenario, '--out', out, '--patients', 'child#001')
    assert second.wait(60) == 2
    err = second.errors()
    assert err.strip().count('\n') == 0 and 'another trial is writing there' in err
    assert first.wait(300) == 0, first.errors()
    assert json.loads((out / 'failures.json').read_text()) == {}
    before = _snapshot(out)
    assert 'adult001/logs/virtual_patient.log' in before and 'summary.json' in before
    rerun = _cli(procs, 'rerun', scenario, '--out', out)
    assert rerun.wait(60) == 2
    err = rerun.errors()
    assert err.strip().count('\n') == 0
    assert 'holds an earlier run' in err and 'failures.json' in err and 'adult001' in err
    assert _snapshot(out) == before


def test_a_held_out_directory_is_refused_at_once(procs, tmp_path):
    """The lock is a real flock: held by another process, the CLI refuses before any node."""
    out = tmp_path / 'busy'
    with OutputLock(out):
        start = time.monotonic()
        proc = _cli(procs, 'trial', _short_file(tmp_path), '--out', out)
        status = proc.wait(60)
    assert status == 2 and 'another trial is writing there' in proc.errors()
    assert time.monotonic() - start < 30
    assert not (out / 'adult001').exists()


def test_run_trial_refuses_an_existing_patient_directory(tmp_path):
    earlier = tmp_path / 'adult001' / 'logs'
    earlier.mkdir(parents=True)
    (earlier / 'virtual_patient.log').write_text('earlier run')
    with pytest.raises(TrialFailed, match='exists already'):
        run_trial(load_scenario(SCENARIOS / 'day_24h.yaml'), 'adult#001', tmp_path)
    assert (earlier / 'virtual_patient.log').read_text() == 'earlier run'


def test_time_limits_scale_with_the_trial():
    """14 lockstep days took 97 s here: the limit leaves a margin of 10; accelerated runs
    get their duration / speed plus half again."""
    total, stall = time_limits(14 * 1440, 'max')
    assert total >= 10 * 97 and stall >= 2 * 5.0 + 10
    assert time_limits(1440, 'max')[0] < total
    total, stall = time_limits(1440, 60.0)
    assert total >= 1.5 * 1440 and stall > 60 / 60.0
    assert time_limits(1440, 1.0)[1] > 60   # one sim-minute lasts a wall minute


def test_simulated_time_that_stops_fails_the_trial_within_the_progress_limit(tmp_path):
    """A controller that falls silent while the patient would wait 600 s per step: the
    orchestrator's watchdog ends the trial after the progress limit, not at the total."""
    day = load_scenario(SCENARIOS / 'day_24h.yaml')
    scenario = replace(day, duration_min=600)
    start = time.monotonic()
    with pytest.raises(TrialFailed, match=r'simulated time stopped at minute 15: no progress '
                                          r'for 10 s'):
        run_trial(scenario, 'adult#001', tmp_path / 'out',
                  controller_command=['python', FALLS_SILENT], stall_s=10.0,
                  extra_args={'virtual_patient': ['-p', 'lockstep_timeout_s:=600.0'],
                              'controller': ['-p', 'answers:=3']})
    assert time.monotonic() - start < 90


def test_a_controller_that_does_not_answer_an_announcement_is_named(tmp_path):
    """The patient ends the trial at the first missing answer, naming it and the minute."""
    scenario = replace(load_scenario(_short_file(tmp_path, minutes=60)),
                       controller_command=('python', str(FALLS_SILENT)))
    start = time.monotonic()
    # cgm at minutes 0, 5, 10, 15 (4 answers), then the announcement at 15 (meal at 20).
    with pytest.raises(TrialFailed) as failed:
        run_trial(scenario, 'adult#001', tmp_path / 'out',
                  extra_args={'controller': ['-p', 'answers:=4']})
    message = str(failed.value)
    assert 'did not answer in lockstep' in message
    assert 'no insulin/basal_rate answer to meal/announcement at minute 15 within 5 s' in message
    assert 'docs/controllers.md' in message
    assert time.monotonic() - start < 90


def _bag_of(path: Path, counts: dict) -> Path:
    """Write a real rosbag2 (MCAP) with ``counts[topic]`` Float64 messages of each topic."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    msg = store.types['std_msgs/msg/Float64']
    with Writer(path, version=9) as writer:
        for topic, n in counts.items():
            conn = writer.add_connection(topic, 'std_msgs/msg/Float64', typestore=store)
            for k in range(n):
                writer.write(conn, k * 60_000_000_000,
                             store.serialize_cdr(msg(data=float(k)), 'std_msgs/msg/Float64'))
    return path


def test_a_bag_short_of_a_per_minute_message_fails_the_trial_naming_the_topic(tmp_path):
    """A bag that lost messages would give wrong metrics: the trial says so instead."""
    from t1d_ap.trial import check_bag_complete
    check_bag_complete(_bag_of(tmp_path / 'whole', {'/bg': 31, '/exercise/state': 31}), 30)
    short = _bag_of(tmp_path / 'short', {'/bg': 30, '/exercise/state': 31})
    with pytest.raises(TrialFailed, match=r'31 messages .* /bg 30: the recorder lost'):
        check_bag_complete(short, 30)
    (short / 'metadata.yaml').write_text('')
    with pytest.raises(TrialFailed, match='no readable metadata.yaml'):
        check_bag_complete(short, 30)


def test_a_bag_short_of_what_the_patient_took_fails_the_trial_naming_the_topic(tmp_path):
    """Every /bg can arrive while the controller's commands are lost on the way to the recorder
    (a recorder stalled for 2.5 s once kept 82 of 292 basal commands): the patient's count of
    what it took is the reference, read from its ``.done`` file."""
    from t1d_ap.trial import check_bag_complete, inputs_taken
    progress = tmp_path / 'progress'
    assert inputs_taken(progress) == {}   # the patient did not finish: nothing to compare
    progress.with_name('progress.done').write_text('30\n')
    assert inputs_taken(progress) == {}   # a patient of an older version wrote the minute only
    progress.with_name('progress.done').write_text(
        '30\n{"received": {"/insulin/basal_rate": 7, "/insulin/bolus": 1, "/not_recorded": 9}}\n')
    taken = inputs_taken(progress)
    assert taken == {'/insulin/basal_rate': 7, '/insulin/bolus': 1, '/not_recorded': 9}
    per_minute = {'/bg': 31, '/exercise/state': 31}
    # More in the bag than the patient took is fine (the recorder heard what came after its end).
    check_bag_complete(_bag_of(tmp_path / 'whole', {
        **per_minute, '/insulin/basal_rate': 8, '/insulin/bolus': 1}), 30, taken)
    short = _bag_of(tmp_path / 'short', {**per_minute, '/insulin/basal_rate': 6})
    with pytest.raises(TrialFailed, match=r'fewer messages than the patient took on '
                                          r'/insulin/basal_rate 6 of 7, /insulin/bolus 0 of 1: '
                                          'the recorder lost messages'):
        check_bag_complete(short, 30, taken)
