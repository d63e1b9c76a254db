"""The four nodes together: lockstep determinism, agreement with the batch simulator, supervision.

Every trial runs real node processes over DDS in a ROS domain reserved for it.
"""

import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from t1d_ap.report import bag_traces
from t1d_ap.scenario import load_scenario
from t1d_ap.trial import run_trial, TrialFailed
from t1d_ap.testing.bags import message_counts, raw_streams
from t1d_ap.testing.processes import poll_until, udp_queued_bytes, wait_until
from virtual_patient.params import get_patient
from virtual_patient.sensor import sensor_params
from virtual_patient.simulator import simulate

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / 'scenarios'


def _short(name='paper_control.yaml', minutes=150, **changes):
    scenario = load_scenario(SCENARIOS / name)
    meals = tuple(m for m in scenario.meals if m.t_min < minutes)
    return replace(scenario, duration_min=minutes, meals=meals, **changes)


def _streams(bag):
    traces = bag_traces(bag)
    return {k: traces[k][1] for k in ('cgm', 'insulin/basal_rate', 'insulin/bolus', 'bg')
            if k in traces}


#: Every topic the nodes publish in a trial, compared byte for byte.
_NODE_TOPICS = ('/heart_rate', '/cgm', '/bg', '/insulin/basal_rate', '/insulin/bolus',
                '/pump/delivered', '/exercise/state', '/hypo/prediction', '/hypo/alert',
                '/meal/announcement', '/clock', '/patient/profile')


def test_lockstep_trial_is_deterministic_and_closed_loop_acts(
        tmp_path, reference_trial, monkeypatch):
    """A second lockstep run with the same seed: the same bytes on every topic the nodes publish.

    The predictions are published at the same sim minutes too. (The recorder stamps a heart rate
    with the last /clock it has taken, which races between runs: other stamps are not compared.)
    The second run starts each node with an interpreter of its own (``T1D_AP_FORKSERVER=0``),
    the reference's were forked by the fork server: forking changes nothing either.
    """
    scenario, a = reference_trial
    monkeypatch.setenv('T1D_AP_FORKSERVER', '0')
    b = run_trial(scenario, 'adult#004', tmp_path / 'b')
    # Forked, the patient's model was loaded before it started (a plain start: 1-2 s).
    ready = re.search(r'model ready in ([\d.]+) s',
                      (a.out_dir / 'logs' / 'virtual_patient.log').read_text())
    assert ready and float(ready[1]) < 0.5
    # The answer to the last sample may come after the patient has gone: earlier minutes only.
    end_ns = scenario.duration_min * 60 * 10**9
    ra, rb = (raw_streams(r.bag_path, _NODE_TOPICS, end_ns, stamps=True) for r in (a, b))
    assert len(ra['/hypo/prediction']) == 48
    for topic in _NODE_TOPICS:
        assert [m for _, m in ra[topic]] == [m for _, m in rb[topic]], topic
    assert ra['/hypo/prediction'] == rb['/hypo/prediction']
    sa = _streams(a.bag_path)
    assert len(sa['cgm']) == 49 and len(sa['bg']) == 241
    # The controller answered every CGM sample and the announcement, and it did change basal.
    assert len(sa['insulin/basal_rate']) == len(sa['cgm']) + 1
    assert np.ptp(sa['insulin/basal_rate']) > 0.1
    # `t1d-ap report` on the bag: the consensus metrics of the recorded BG.
    (start, end), = scenario.exercise_windows
    out = subprocess.run([sys.executable, '-m', 't1d_ap.cli', 'report', str(a.bag_path),
                          '--exercise', f'{start:g}:{end:g}', '--out', str(tmp_path / 'report')],
                         capture_output=True, text=True, check=True)
    headline = json.loads(out.stdout)
    assert headline['source'] == 'bg' and 0 <= headline['tir_pct'] <= 100
    metrics = json.loads((tmp_path / 'report' / 'metrics.json').read_text())
    assert metrics['exercise'][0]['nadir_mgdl'] == pytest.approx(
        sa['bg'][int(start):int(end) + 121].min())
    assert (tmp_path / 'report' / 'trial.png').stat().st_size > 10000


def test_open_loop_lockstep_matches_batch_simulator(tmp_path):
    """One core, two front ends: ROS lockstep bg equals `t1d-ap simulate` to 0.5 mg/dL."""
    scenario = _short('paper_control.yaml', minutes=285,
                      sensor={'model': 'GuardianRT', 'noise': False})
    patient = get_patient('adult#003')
    run = run_trial(scenario, patient.name, tmp_path)
    bg_ros = bag_traces(run.bag_path)['bg'][1]
    batch = simulate([patient.name], scenario.open_loop_scenario(patient.cr_g_per_u),
                     sensor_noise=False).bg_mgdl[0]
    assert len(bg_ros) == len(batch)
    assert batch.min() < batch[0] - 15  # exercise and meal move glucose
    assert np.max(np.abs(bg_ros - batch)) <= 0.5


def test_heart_rate_known_ahead_changes_no_byte_of_the_trial(tmp_path, reference_trial):
    """The protocol without round trips gives the bag of the one with a round trip a minute.

    Round trips: the patient waits each minute for hr_publisher's answer to its /clock, and the
    controller takes /clock and heart_rate in an executor round each. Without (the reference
    trial): hr_publisher publishes every minute's heart rate at once, the patient relays one
    after each /clock, and the controller takes them before each answer. Same seed: the same
    bytes on every topic.
    """
    scenario, new = reference_trial
    old = run_trial(scenario, 'adult#004', tmp_path / 'old', hr_ahead=False,
                    extra_args={'ap_controller': ['-p', 'lockstep:=false']})
    assert 'lockstep_hr_ahead: false' in (old.out_dir / 'params.yaml').read_text()
    params = (new.out_dir / 'params.yaml').read_text()
    assert 'lockstep_hr_ahead: true' in params and 'publish_ahead_min: 241' in params
    assert 'lockstep: true' in params   # ap_controller's held /clock and heart_rate
    hr_log = (new.out_dir / 'logs' / 'hr_publisher.log').read_text()
    assert 'published on heart_rate/ahead' in hr_log
    # The answer to the last sample may come after the patient has gone: earlier minutes only.
    end_ns = scenario.duration_min * 60 * 10**9
    a, b = (raw_streams(r.bag_path, _NODE_TOPICS, end_ns) for r in (old, new))
    assert len(a['/heart_rate']) == 240 and len(a['/hypo/prediction']) == 48
    assert len(set(a['/heart_rate'])) > 20   # noise and a bout: the heart rate moves
    for topic in _NODE_TOPICS:
        assert a[topic] == b[topic], topic


def test_a_heart_rate_known_ahead_too_short_for_the_run_fails_naming_it(tmp_path):
    with pytest.raises(TrialFailed, match=r'heart_rate/ahead holds 10 minute\(s\) of heart rate; '
                       r'a run of 30 min needs 31'):
        run_trial(_short(minutes=30), 'adult#001', tmp_path,
                  extra_args={'hr_publisher': ['-p', 'publish_ahead_min:=10']})
    assert not _our_node_processes(tmp_path)


def test_a_child_that_dies_ends_the_trial_with_a_clear_message(tmp_path):
    scenario = _short(minutes=1440)
    # hr_publisher exits at once: its parameter is out of range (rate_hz must be > 0.01).
    with pytest.raises(TrialFailed, match='hr_publisher exited'):
        run_trial(scenario, 'adult#001', tmp_path,
                  extra_args={'hr_publisher': ['-p', 'rate_hz:=-5.0']})
    assert not _our_node_processes(tmp_path)


def _sim_minute(progress: Path) -> int:
    """Return the simulated minute the patient last wrote (its progress file), or -1."""
    try:
        return int(progress.read_text())
    except (OSError, ValueError):
        return -1


def _our_node_processes(tmp_path):
    out = subprocess.run(['pgrep', '-f', str(tmp_path)], capture_output=True, text=True)
    return [p for p in out.stdout.split() if int(p) != os.getpid()]


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_everything_within_5_s_with_a_readable_bag(tmp_path, sig):
    out = tmp_path / 'out'
    proc = subprocess.Popen([sys.executable, '-m', 't1d_ap.cli', 'trial',
                             str(SCENARIOS / 'day_24h.yaml'), '--patients', 'adult#001',
                             '--speed', '600', '--out', str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    bag = out / 'adult001' / 'bag'
    # Simulated time has run (10 sim-minutes a second at 600 x) past a few CGM samples.
    wait_until(lambda: _sim_minute(out / 'adult001' / 'progress') >= 40, 90, 'sim minute 40')
    proc.send_signal(sig)
    start = time.monotonic()
    stdout, stderr = proc.communicate(timeout=20)
    # The README's 5 s holds with room (1.0 s idle, 1.8 s beside four busy loops, measured);
    # beside two other test workers on the same two cores one run took 5.1 s, so the test
    # allows twice that. What it guards against is a node that ignores the signal: that one
    # is SIGKILLed only after the 20-s grace.
    assert time.monotonic() - start < 10.0
    assert proc.returncode == 128 + sig, stderr.decode()
    counts = message_counts(bag)
    # Everything published up to the signal is in the bag: minute 40 was reached before it.
    assert counts['/bg'] >= 40 and counts['/clock'] > 0
    assert not _our_node_processes(out)
    # Each node ended quietly: the patient once published its final counts into the context
    # rclpy had shut down on SIGINT, and died of RCLError with a traceback.
    for log in (out / 'adult001' / 'logs').glob('*.log'):
        assert 'Traceback' not in log.read_text(), log.name


#: Two days in closed loop with a meal and an exercise bout: every kind of message a trial
#: sends, and enough simulated minutes for a 3-s stall on a quiet machine (a day took 1.46 s
#: from minute 20 to minute 1400 there, cutting the stall short of the port's 1-s check).
_TWO_DAYS = """version: 1
name: two_days
patients: adult#001
duration_min: 2880
seed: 3
meals:
  - {t_min: 60, grams: 50}
exercise:
  noise_sd_bpm: 3.0
  bouts:
    - {start_min: 240, duration_min: 45, rise_bpm: 50, ramp_up_min: 5, ramp_down_min: 5}
controller:
  mode: closed_loop
  strategy: basal_reduction
"""


def test_a_recorder_stalled_for_3_s_loses_no_message(tmp_path):
    """The recorder stopped (SIGSTOP) for 3 s from minute 20 of two days: every message is in
    the bag, the controller's included.

    Meanwhile its UDP socket overflows (its readers take no shared memory), and what was
    dropped there comes back through the writers' heartbeats while they still hold it.
    History:
    - Fast DDS's 3-s heartbeat: a 0.3-s stall at minute 1328 of a day lost the last 5
      samples of /cgm, /insulin/basal_rate and /hypo/* (the writers left before it came);
      the project's profile heartbeats every 20 ms.
    - Histories 100 deep: a 0.5-s stall lost 35 of each per-minute topic; now 5000 (writers
      and the recorder's readers, 5-15 s of a lockstep trial).
    - The recorder's readers on shared memory: Fast DDS gives up a full port whose reader
      has taken nothing for 1 s, for good. A 3-s stall did so in one fresh-clone test run
      (the bag kept 131 of 1441 /bg; the trial failed saying so), and this test stopped at
      0.9 s; the recorder's readers now take UDP only (t1d_ros.environment.recorder_over_udp).
    """
    scenario = tmp_path / 'two_days.yaml'
    scenario.write_text(_TWO_DAYS)
    minutes = load_scenario(scenario).duration_min
    out = tmp_path / 'out'
    proc = subprocess.Popen([sys.executable, '-m', 't1d_ap.cli', 'trial', str(scenario),
                             '--out', str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    progress = out / 'adult001' / 'progress'
    try:
        wait_until(lambda: _sim_minute(progress) >= 20, 120, 'sim minute 20')
        recorder, = (pid for pid in _our_node_processes(out)
                     if 't1d_ap.recorder' in Path(f'/proc/{pid}/cmdline').read_text())
        os.kill(int(recorder), signal.SIGSTOP)
        try:
            stopped_at, stopped = _sim_minute(progress), time.monotonic()
            # The stall's length is the stimulus: lockstep does not wait for the recorder,
            # so the minutes advance meanwhile (the guard keeps the end out of the stall).
            poll_until(lambda: _sim_minute(progress) >= minutes - 40, 3.0)
            resumed_at, stalled_s = _sim_minute(progress), time.monotonic() - stopped
            queued = udp_queued_bytes(int(recorder))
        finally:
            os.kill(int(recorder), signal.SIGCONT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, (stdout + stderr).decode()
    assert resumed_at - stopped_at > 50, (stopped_at, resumed_at)
    assert stalled_s > 1.5, 'the stall must outlast the 1-s health check of a shared-memory port'
    # The data came over UDP: its socket filled while the recorder was stopped (over shared
    # memory, only discovery traffic, 2-18 KB, was seen queued there).
    assert queued > 100_000, queued
    counts = message_counts(out / 'adult001' / 'bag')
    samples = minutes // sensor_params().sample_min + 1
    for topic in ('/clock', '/bg', '/heart_rate', '/exercise/state'):
        assert counts[topic] == minutes + 1, topic
    assert counts['/pump/delivered'] == minutes
    assert counts['/cgm'] == counts['/hypo/prediction'] == counts['/hypo/alert'] == samples
    # One basal answer per CGM sample and one per meal announcement.
    assert counts['/insulin/basal_rate'] == samples + counts['/meal/announcement'] > samples
    assert 'not acknowledged' not in (out / 'adult001' / 'logs' / 'virtual_patient.log'
                                      ).read_text()


def test_sigkill_of_the_orchestrator_leaves_no_node_and_the_next_run_starts_clean(tmp_path):
    """A SIGKILLed `t1d-ap trial`: its nodes stop (parent-death signal), the bag is readable,
    and the next trial runs."""
    out = tmp_path / 'killed'
    proc = subprocess.Popen([sys.executable, '-m', 't1d_ap.cli', 'trial',
                             str(SCENARIOS / 'day_24h.yaml'), '--patients', 'adult#001',
                             '--speed', '60', '--out', str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_until(lambda: _sim_minute(out / 'adult001' / 'progress') >= 2, 90, 'sim minute 2')
    proc.kill()
    proc.wait(timeout=10)
    wait_until(lambda: not _our_node_processes(out), 10, 'the nodes to stop')
    assert sum(message_counts(out / 'adult001' / 'bag').values()) > 0
    run = run_trial(_short(minutes=30), 'adult#001', tmp_path / 'next')
    assert len(bag_traces(run.bag_path)['bg'][1]) == 31


def test_two_trials_at_once_do_not_hear_each_other(tmp_path):
    """Each trial has its own domain: each bag holds exactly its own patient's stream."""
    from concurrent.futures import ThreadPoolExecutor
    scenario = _short(minutes=60)
    with ThreadPoolExecutor(2) as pool:
        runs = list(pool.map(lambda name: run_trial(scenario, name, tmp_path),
                             ['adult#001', 'child#001']))
    assert runs[0].domain_id != runs[1].domain_id
    for run, name in zip(runs, ['adult#001', 'child#001']):
        bg = bag_traces(run.bag_path)['bg'][1]
        assert len(bg) == 61
        assert bg[0] == pytest.approx(get_patient(name).gb_mgdl)
