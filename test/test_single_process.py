"""Single-process mode: the trial's nodes in one process, on one executor, give the same bag.

`run_trial(single_process=True)` (`t1d-ap trial --single-process`) constructs the recorder,
ap_controller, hr_publisher and virtual_patient in one process (t1d_ap.single_process) from the
same parameter file; the four-process run is the reference. Every trial runs real nodes over
DDS in a ROS domain reserved for it.
"""

import fcntl
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import fields, is_dataclass, replace
from pathlib import Path

import pytest
import yaml

from t1d_ap.processes import DOMAIN_LOCK_DIR
from t1d_ap.scenario import load_scenario
from t1d_ap.trial import recorded_topics, run_trial, STOP, TrialFailed
from t1d_ap.testing.bags import decoded_streams, message_counts
from t1d_ap.testing.processes import wait_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = Path(__file__).resolve().parent / 'scripts'
SCENARIOS = ROOT / 'scenarios'
#: Not compared: the nodes report problems on /diagnostics at most every 0.5 s of wall time
#: with wall-clock header stamps, so how many messages and which stamps depend on the machine.
WALL_CLOCK_TOPICS = ('/diagnostics',)


def _day(minutes: int, seed: int = 7):
    """Return the day scenario cut to ``minutes``, with a meal and a bout inside it."""
    day = load_scenario(SCENARIOS / 'day_24h.yaml')
    return replace(day, duration_min=minutes, seed=seed,
                   meals=(replace(day.meals[0], t_min=40),),
                   bouts=(replace(day.bouts[0], start_min=90.0),))


def _plain(value):
    """Return a decoded message as plain Python (dataclasses to dicts, arrays to lists)."""
    if is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in fields(value)}
    if hasattr(value, 'tolist'):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _streams(bag: Path) -> dict:
    """Return {topic: [(sim-time stamp ns, decoded message)]} of every topic in the bag."""
    return {topic: [(stamp, _plain(msg)) for stamp, msg in messages]
            for topic, messages in decoded_streams(bag).items()}


def _process_of(out: Path):
    """Return the pid of the single-process trial writing under ``out``, or None."""
    found = subprocess.run(['pgrep', '-f', f't1d_ap.single_process.*{out}'],
                           capture_output=True, text=True).stdout.split()
    return int(found[0]) if found else None


def _minute(progress: Path) -> int:
    try:
        return int(progress.read_text())
    except (OSError, ValueError):
        return -1


def _domain_held(domain_id: int) -> bool:
    """Tell whether some process holds the reservation of ``domain_id``."""
    fd = os.open(DOMAIN_LOCK_DIR / f'{domain_id}.lock', os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


class _Background:
    """run_trial in a thread; ``result`` is its TrialRun or the exception it raised."""

    def __init__(self, *args, **kwargs):
        self.result = None
        self.thread = threading.Thread(target=self._run, args=args, kwargs=kwargs, daemon=True)
        self.thread.start()

    def _run(self, *args, **kwargs):
        try:
            self.result = run_trial(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 (handed to the test)
            self.result = exc

    def join(self, timeout_s: float):
        self.thread.join(timeout_s)
        assert not self.thread.is_alive(), f'run_trial still running after {timeout_s:g} s'
        return self.result


def test_single_process_bag_streams_equal_the_four_process_ones(tmp_path, reference_trial):
    """Same seed: every recorded topic has the same sim-time stamps and decoded values."""
    scenario, four = reference_trial
    one = run_trial(scenario, 'adult#004', tmp_path / 'one', single_process=True)
    # Really one process for our nodes, and really four before.
    assert sorted(p.name for p in (one.out_dir / 'logs').glob('*.log')) == ['nodes.log']
    assert {'recorder.log', 'virtual_patient.log'} <= {
        p.name for p in (four.out_dir / 'logs').glob('*.log')}
    log = (one.out_dir / 'logs' / 'nodes.log').read_text()
    for node in ('[recorder]', '[ap_controller]', '[hr_publisher]', '[virtual_patient]'):
        assert node in log
    # The same parameters, but for the grace that covers ordering between processes.
    params = [yaml.safe_load((run.out_dir / 'params.yaml').read_text()) for run in (four, one)]
    patient = params[1]['virtual_patient']['ros__parameters']
    assert patient.pop('lockstep_grace_s') == 0.0
    assert 'lockstep_grace_s' not in params[0]['virtual_patient']['ros__parameters']
    for p in params:   # each run's own output paths
        p['virtual_patient']['ros__parameters'].pop('progress_file')
        p['recorder']['ros__parameters'].pop('bag_path')
    assert params[0] == params[1]

    a, b = _streams(four.bag_path), _streams(one.bag_path)
    assert set(a) == set(b) == set(recorded_topics())
    assert len(a['/bg']) == 241 and len(a['/cgm']) == 49 and len(a['/insulin/bolus']) >= 1
    assert len(a['/hypo/prediction']) >= 48 and len(a['/meal/announcement']) == 1
    assert len({m['data'] for _, m in a['/heart_rate']}) > 20   # noise and a bout
    end_ns = scenario.duration_min * 60 * 10**9
    for topic in sorted(set(a) - set(WALL_CLOCK_TOPICS)):
        assert [m for m in a[topic] if m[0] < end_ns] == [m for m in b[topic] if m[0] < end_ns], \
            topic
        # The answer to the last sample comes as the patient leaves: between processes it may
        # miss the recorder (a race of 0.3 s); in one process it is always there.
        tail_a, tail_b = ([m for m in s[topic] if m[0] >= end_ns] for s in (a, b))
        assert tail_a == tail_b[:len(tail_a)], topic
    assert len(b['/hypo/prediction']) == len(b['/cgm']) == 49


def test_in_one_process_a_message_is_queued_when_publish_returns(ros_domain):
    """The premise of a zero grace: Fast DDS delivers within a process before publish returns.

    So the controller's bolus, sent before its basal, is queued at the patient when the basal
    is; nothing it sent comes later.
    """
    out = subprocess.run([sys.executable, str(SCRIPTS / 'publish_returns_probe.py'),
                          str(ros_domain)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-1] == '200'


def test_the_executor_contains_a_callback_error_in_its_node_and_ends_on_a_refusal(ros_domain):
    """One executor, several nodes: the node whose callback raised counts and reports it.

    A ConfigurationError (a node refusing to go on, like hr_publisher on the wall clock while a
    simulation runs) still ends the run, naming the node.
    """
    out = subprocess.run([sys.executable, str(SCRIPTS / 'executor_containment_probe.py'),
                          str(ros_domain)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines[0] == "1 0 ZeroDivisionError('bug')"
    assert lines[1] == 'ended: bad refused True'


def test_a_node_refusing_its_parameters_fails_the_trial_naming_it(tmp_path):
    """A node that cannot start: the trial fails at once with its one-line error, no hang."""
    start = time.monotonic()
    with pytest.raises(TrialFailed, match=r'exited with status 2[^\n]*\n(.*\n)*.*ap_controller: '
                       r'error: .*predictor_horizons_min'):
        run_trial(_day(60), 'adult#001', tmp_path, single_process=True,
                  extra_args={'ap_controller': ['-p', 'predictor_horizons_min:=[7.0]']})
    assert time.monotonic() - start < 60
    assert _process_of(tmp_path) is None


def test_a_stop_request_leaves_a_readable_bag_and_the_domain_reserved_meanwhile(tmp_path):
    """STOP (the CLI's SIGINT/SIGTERM): the process stops in seconds, its bag is closed."""
    out = tmp_path / 'out'
    trial = _Background(_day(1440), 'adult#001', out, single_process=True)
    try:
        wait_until(lambda: _minute(out / 'adult001' / 'progress') >= 100, 120, 'sim minute 100')
        pid = _process_of(out)
        env = Path(f'/proc/{pid}/environ').read_bytes().split(b'\0')
        domain = int(next(v for v in env if v.startswith(b'ROS_DOMAIN_ID='))[14:])
        assert _domain_held(domain)
        STOP.set()
        start = time.monotonic()
        result = trial.join(15)
        assert time.monotonic() - start < 8
    finally:
        STOP.clear()
    assert isinstance(result, TrialFailed) and 'interrupted' in str(result)
    assert not _domain_held(domain)
    assert (out / 'adult001' / 'bag' / 'metadata.yaml').exists()   # closed, not repaired
    counts = message_counts(out / 'adult001' / 'bag')
    assert counts['/bg'] >= 100 and counts['/cgm'] >= 20
    assert _process_of(out) is None


def test_a_frozen_process_is_caught_by_the_stall_watchdog(tmp_path):
    """Simulated time that stops (the process frozen): failed after the stall limit, killed."""
    out = tmp_path / 'out'
    trial = _Background(_day(1440), 'adult#001', out, single_process=True, stall_s=2.0)
    wait_until(lambda: _minute(out / 'adult001' / 'progress') >= 50, 120, 'sim minute 50')
    pid = _process_of(out)
    os.kill(pid, signal.SIGSTOP)
    result = trial.join(30)
    assert isinstance(result, TrialFailed), result
    assert 'simulated time stopped at minute' in str(result)
    wait_until(lambda: _process_of(out) is None, 10, 'the process to be killed')


def test_a_crashed_process_fails_the_trial_with_its_status(tmp_path):
    """The process dies mid-run (SIGKILL, as the OOM killer would): a clear failure, no hang."""
    out = tmp_path / 'out'
    trial = _Background(_day(1440), 'adult#001', out, single_process=True)
    wait_until(lambda: _minute(out / 'adult001' / 'progress') >= 50, 120, 'sim minute 50')
    os.kill(_process_of(out), signal.SIGKILL)
    result = trial.join(20)
    assert isinstance(result, TrialFailed), result
    assert 'the nodes (one process, single-process mode) exited with status -9' in str(result)


def test_cli_flag_runs_the_trial_in_one_process_and_reports(tmp_path):
    out = tmp_path / 'out'
    scenario = tmp_path / 'short.yaml'
    text = (SCENARIOS / 'day_24h.yaml').read_text()
    data = yaml.safe_load(text)
    data.update(duration_min=60, meals=[{'t_min': 20, 'grams': 30}])
    data['exercise']['bouts'][0].update(start_min=30, duration_min=20)
    scenario.write_text(yaml.safe_dump(data))
    done = subprocess.run([sys.executable, '-m', 't1d_ap.cli', 'trial', str(scenario),
                           '--patients', 'adult#002', '--single-process', '--out', str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert (out / 'adult002' / 'logs' / 'nodes.log').exists()
    assert not (out / 'adult002' / 'logs' / 'recorder.log').exists()
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['patients']['adult#002']['bg']['n_samples'] == 61
    assert (out / 'adult002' / 'metrics.json').exists()
