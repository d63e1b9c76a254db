"""``t1d-ap replay`` in its own process, heard by a node in the test process (real DDS).

Bags come from an independent writer (``mcap_ros2``, with a metadata.yaml written by hand the
way Jazzy's ``ros2 bag record`` writes it, and as a bare .mcap) and from ``rosbags``.
"""

import json
import signal
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from hr_publisher.profiles import HeartRateTrace
from t1d_ap.message_types import message_class
from t1d_ap.replay.options import DEFAULT_ACK_EVERY, DEFAULT_CLOCK_HZ, DEFAULT_DEPTH, ReplayOptions
from t1d_ap.replay.plan import BagPlan, storage_path
from t1d_ap.testing.processes import poll_until
from virtual_patient.simulator import Scenario, simulate

pytestmark = pytest.mark.ros

RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
BEST_EFFORT = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
FLOAT64 = 'std_msgs/msg/Float64'
EPOCH_NS = 1_714_550_400_000_000_000  # 2024-05-01T08:00:00Z: a wall-clock recording
NS = 1_000_000_000
CLOCK_MSGDEF = ('builtin_interfaces/Time clock\n' + '=' * 80 + '\nMSG: builtin_interfaces/Time\n'
                'int32 sec\nuint32 nanosec\n')


# -- processes and the test-side nodes --------------------------------------------------------
class Bench:
    """Child processes in the test's domain (the ``procs`` fixture) and test nodes in it."""

    def __init__(self, procs):
        self.procs = procs
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=procs.domain_id)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.nodes = []

    def node(self, name: str, sim_time: bool = False):
        """Return a new test-side node (``use_sim_time`` on request)."""
        overrides = [Parameter('use_sim_time', value=True)] if sim_time else []
        node = rclpy.create_node(name, context=self.ctx, parameter_overrides=overrides)
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def listen(self, node, topic: str, msg_type=Float64, qos=RELIABLE) -> list:
        """Subscribe; return the list that fills with (arrival time s, message).

        The arrival time is the DDS reception time, not the callback's: the test process may
        spin late when the machine is busy.
        """
        got = []
        node.create_subscription(
            msg_type, topic, lambda m, info: got.append((info['received_timestamp'] / NS, m)),
            qos)
        return got

    def start(self, name: str, argv: list):
        """Start a child (a :class:`t1d_ap.testing.processes.Proc`)."""
        return self.procs.start(name, argv)

    def replay(self, *args):
        """Start ``t1d-ap replay`` with ``args``."""
        return self.start('replay', [sys.executable, '-m', 't1d_ap.cli', 'replay', *map(str, args),
                                     '--no-progress'])

    def spin_until(self, predicate, timeout: float) -> bool:
        """Spin the test nodes until ``predicate()`` or ``timeout`` s; return the predicate."""
        return poll_until(predicate, timeout, lambda: self.executor.spin_once(timeout_sec=0.02))

    def finish(self, proc, timeout: float = 15.0) -> tuple[int, str]:
        """Spin until ``proc`` exits; return its status and output.

        What it sent may still be on its way: a test waits for the messages it counts.
        """
        if not self.spin_until(lambda: proc.returncode is not None, timeout):
            pytest.fail(f'{proc.argv[:4]} still running after {timeout} s:\n{proc.output()}')
        return proc.returncode, proc.output()

    def close(self):
        """Stop every child (SIGINT, then SIGKILL), destroy the nodes, shut down."""
        self.procs.close(signal.SIGINT, 5.0)
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown(timeout_sec=0)
        rclpy.try_shutdown(context=self.ctx)


@pytest.fixture
def bench(procs):
    """A Bench in the test's reserved domain, torn down whatever happens."""
    b = Bench(procs)
    try:
        yield b
    finally:
        b.close()


# -- bags --------------------------------------------------------------------------------------
def _type_hash(msgtype: str) -> str:
    """Return the RIHS01 hash the ROS package installed for ``msgtype`` (not from rosbags)."""
    pkg, _, name = msgtype.split('/')
    path = Path(sys.prefix) / 'share' / pkg / 'msg' / f'{name}.json'
    hashes = json.loads(path.read_text())['type_hashes']
    return next(h['hash_string'] for h in hashes if h['type_name'] == msgtype)


def _cdr_float64(value: float) -> bytes:
    return b'\x00\x01\x00\x00' + struct.pack('<d', value)  # little-endian CDR header


def _cdr_clock(ns: int) -> bytes:
    return b'\x00\x01\x00\x00' + struct.pack('<iI', *divmod(ns, NS))


def write_independent_bag(directory: Path, n: int, layout: str = 'ros2_bag') -> Path:
    """Write /heart_rate (60 + i bpm) and /clock at 1 s spacing without rosbags or rclpy.

    ``ros2_bag``: the layout of Jazzy's ``ros2 bag record`` (MCAP through the ``mcap`` library
    with ros2msg schemas, the offered QoS in each channel's metadata, a metadata.yaml of
    version 9 with ``type_description_hash`` from the installed ROS packages); messages are
    CDR encoded by hand. ``mcap_ros2``: a bare MCAP from ``mcap_ros2.writer.Writer`` (no
    metadata.yaml, no QoS). ``mismatched``: that MCAP plus a metadata.yaml that offers a QoS
    the MCAP does not carry. Returns the directory.
    """
    directory.mkdir()
    mcap = directory / f'{directory.name}_0.mcap'
    infinite = '{sec: 9223372036, nsec: 854775807}'
    qos = ('[{history: keep_last, depth: 10, reliability: reliable, durability: volatile, '
           f'deadline: {infinite}, lifespan: {infinite}, liveliness: automatic, '
           f'liveliness_lease_duration: {infinite}, avoid_ros_namespace_conventions: false}}]')
    stamps = [EPOCH_NS + i * NS for i in range(n)]
    with open(mcap, 'wb') as f:
        if layout == 'ros2_bag':
            from mcap.writer import Writer as McapWriter
            writer = McapWriter(f)
            writer.start(profile='ros2', library='test_replay')
            channels = {}
            for topic, msgtype, msgdef in (('/clock', 'rosgraph_msgs/msg/Clock', CLOCK_MSGDEF),
                                           ('/heart_rate', FLOAT64, 'float64 data')):
                schema = writer.register_schema(msgtype, 'ros2msg', msgdef.encode())
                channels[topic] = writer.register_channel(
                    topic, 'cdr', schema, metadata={'offered_qos_profiles': qos})
            for i, t in enumerate(stamps):
                writer.add_message(channels['/clock'], log_time=t, data=_cdr_clock(t),
                                   publish_time=t, sequence=i)
                writer.add_message(channels['/heart_rate'], log_time=t,
                                   data=_cdr_float64(60.0 + i), publish_time=t, sequence=i)
            writer.finish()
        else:
            from mcap_ros2.writer import Writer as McapRos2Writer
            writer = McapRos2Writer(f)
            hr = writer.register_msgdef(FLOAT64, 'float64 data')
            clock = writer.register_msgdef('rosgraph_msgs/msg/Clock', CLOCK_MSGDEF)
            for i, t in enumerate(stamps):
                writer.write_message('/clock', clock, {'clock': {'sec': t // NS, 'nanosec': 0}},
                                     log_time=t, publish_time=t, sequence=i)
                writer.write_message('/heart_rate', hr, {'data': 60.0 + i}, log_time=t,
                                     publish_time=t, sequence=i)
            writer.finish()
    if layout == 'mcap_ros2':
        return directory
    entries = (('/clock', 'rosgraph_msgs/msg/Clock'), ('/heart_rate', FLOAT64))
    topics = ''.join(f'''
    - topic_metadata:
        name: {name}
        type: {msgtype}
        serialization_format: cdr
        offered_qos_profiles: {qos}
        type_description_hash: {_type_hash(msgtype)}
      message_count: {n}''' for name, msgtype in entries)
    span = (n - 1) * NS
    (directory / 'metadata.yaml').write_text(f'''rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: {span}
  starting_time:
    nanoseconds_since_epoch: {EPOCH_NS}
  message_count: {2 * n}
  topics_with_message_count:{topics}
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - {mcap.name}
  files:
    - path: {mcap.name}
      starting_time:
        nanoseconds_since_epoch: {EPOCH_NS}
      duration:
        nanoseconds: {span}
      message_count: {2 * n}
  custom_data: ~
  ros_distro: jazzy
''')
    return directory


def write_rosbags_bag(path: Path, series: dict, storage=StoragePlugin.MCAP, start_ns: int = 0):
    """Write {topic: [(t s, value)]} as Float64 with the rosbags writer; return the path."""
    msg = TYPESTORE.types[FLOAT64]
    with Writer(path, version=9, storage_plugin=storage) as writer:
        for topic, samples in series.items():
            conn = writer.add_connection(topic, FLOAT64, typestore=TYPESTORE)
            for t, value in samples:
                writer.write(conn, start_ns + round(t * NS),
                             TYPESTORE.serialize_cdr(msg(data=float(value)), FLOAT64))
    return path


def counts(output: str) -> dict:
    """Parse the replay's final count per topic."""
    out = {}
    for line in output.splitlines():
        if line.startswith('  /') and ':' in line:
            topic, _, n = line.strip().partition(': ')
            out[topic] = int(n.split()[0])
    return out


# -- without processes ---------------------------------------------------------------------------
def test_cli_takes_the_players_defaults_without_loading_rclpy():
    """The parser of every t1d-ap command is built with the player's defaults, and no rclpy.

    The defaults live in the ROS-free t1d_ap.replay.options; the parser is built for every
    command, so loading rclpy there would slow down all of them.
    """
    proc = subprocess.run([sys.executable, Path(__file__).resolve().parent / 'scripts'
                           / 'replay_parser_probe.py'], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == [str(DEFAULT_DEPTH), str(DEFAULT_ACK_EVERY),
                                   str(DEFAULT_CLOCK_HZ), 'False']


def test_bag_forms_and_selection(tmp_path):
    """A directory with metadata.yaml, a bare .mcap, a directory holding only an .mcap."""
    with_meta = write_independent_bag(tmp_path / 'with_meta', 5)
    bare_dir = write_independent_bag(tmp_path / 'bare', 5, layout='mcap_ros2')
    mismatched = write_independent_bag(tmp_path / 'mismatched', 5, layout='mismatched')
    mcap = next(bare_dir.glob('*.mcap'))
    assert storage_path(with_meta) == with_meta
    assert storage_path(bare_dir) == mcap
    with BagPlan.open(mismatched, ReplayOptions()) as plan:
        assert 'does not match' in plan.notes[0] and plan.path.suffix == '.mcap'
    for path in (with_meta, bare_dir, mcap, mismatched):
        with BagPlan.open(path, ReplayOptions()) as plan:
            assert sorted(plan.topics) == ['/clock', '/heart_rate']
            assert plan.start_ns == EPOCH_NS
            values = [TYPESTORE.deserialize_cdr(raw, FLOAT64).data
                      for _, _, topic, raw in plan.messages(loop=False)
                      if topic.name == '/heart_rate']
            assert values == [60.0, 61.0, 62.0, 63.0, 64.0]
    with BagPlan.open(with_meta, ReplayOptions(clock_hz=10.0, topics=('heart_rate',))) as plan:
        assert list(plan.topics) == ['/heart_rate']
    with BagPlan.open(with_meta, ReplayOptions(clock_hz=10.0)) as plan:
        assert list(plan.topics) == ['/heart_rate'] and 'not played' in plan.notes[0]
    with BagPlan.open(with_meta, ReplayOptions(loop=True, start_offset_s=1.5)) as plan:
        assert plan.count == 6 and plan.period_ns == 2 * NS + NS  # span 2..4 s + 1 s spacing
    with pytest.raises(ValueError, match='cgm.*not in the bag'):
        BagPlan.open(with_meta, ReplayOptions(topics=('cgm',)))
    with pytest.raises(ValueError, match='does not exist'):
        BagPlan.open(tmp_path / 'nothing', ReplayOptions())
    for bad in (dict(rate=0.0), dict(follow_clock=True, clock_hz=10.0), dict(coalesce=True),
                dict(ack_every=2000), dict(remaps=('heart_rate=/x',)),
                dict(wait_for_graph=('bg:1',))):
        with pytest.raises(ValueError):
            ReplayOptions(**bad)


def test_cli_errors_are_one_line(tmp_path):
    """A missing bag and a bad remap: exit 2 and one line, no traceback."""
    bag = write_independent_bag(tmp_path / 'b', 3)
    for args, word in (([str(tmp_path / 'missing')], 'does not exist'),
                       ([str(bag), '--remap', 'nocolon'], 'bad remap'),
                       ([str(bag), '--rate', '0'], 'must be > 0')):
        proc = subprocess.run([sys.executable, '-m', 't1d_ap.cli', 'replay', *args],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, proc.stderr
        assert word in proc.stderr and 'Traceback' not in proc.stderr


# -- (a) an independently written bag at 10x ---------------------------------------------------
@pytest.mark.parametrize('layout', ['ros2_bag', 'mcap_ros2'])
def test_independent_bag_at_rate_10(bench, tmp_path, layout):
    """Every message, in order, with the right values, 1 s spacing played as ~0.1 s."""
    n = 20
    bag = write_independent_bag(tmp_path / 'ros2bag', n, layout)
    if layout == 'mcap_ros2':
        bag = next(bag.glob('*.mcap'))  # the bare file
    node = bench.node('listener')
    hr = bench.listen(node, '/heart_rate')
    clock = bench.listen(node, '/clock', Clock)
    proc = bench.replay(bag, '--rate', 10, '--wait-for-subscribers', 1)
    rc, output = bench.finish(proc)
    assert rc == 0, output
    bench.spin_until(lambda: len(hr) >= n and len(clock) >= n, 5.0)
    assert counts(output) == {'/clock': n, '/heart_rate': n}
    assert [m.data for _, m in hr] == [60.0 + i for i in range(n)]
    assert [m.clock.sec for _, m in clock] == [EPOCH_NS // NS + i for i in range(n)]
    gaps = np.diff([t for t, _ in hr])
    assert 0.085 < statistics.median(gaps) < 0.115, gaps
    assert gaps.min() > 0.03 and gaps.max() < 0.3, gaps
    assert 1.5 < hr[-1][0] - hr[0][0] < 2.3  # 19 s of bag at 10x


# -- (b) our own bag with --clock: a use_sim_time node's clock follows the bag -------------------
def test_clock_drives_sim_time(bench, tmp_path):
    """/clock from the bag time: sim time starts at the bag's start and advances with it."""
    start_ns = 3600 * NS  # a sim-time recording that starts at 1 h
    bag = write_rosbags_bag(tmp_path / 'ours', {'heart_rate': [(i, 70.0 + i) for i in range(11)]},
                            start_ns=start_ns)
    node = bench.node('simtime', sim_time=True)
    hr = bench.listen(node, 'heart_rate')
    seen = []
    node.create_subscription(Float64, 'heart_rate', lambda m: seen.append(
        (m.data, node.get_clock().now().nanoseconds)), RELIABLE)
    clock = bench.listen(node, '/clock', Clock, BEST_EFFORT)
    assert node.get_clock().now().nanoseconds == 0  # no /clock yet
    # Two readers of each topic: heart_rate twice, /clock by us and by the node's time source.
    proc = bench.replay(bag, '--rate', 5, '--clock', 50, '--wait-for-subscribers', 2)
    rc, output = bench.finish(proc)
    assert rc == 0, output
    # Best effort, but in order: once the last /clock is here, the others that came are too.
    end = start_ns + 10 * NS
    bench.spin_until(lambda: len(hr) >= 11 and len(seen) >= 11 and clock
                     and clock[-1][1].clock.sec * NS + clock[-1][1].clock.nanosec >= end, 5.0)
    assert [m.data for _, m in hr] == [70.0 + i for i in range(11)]
    times = [m.clock.sec * NS + m.clock.nanosec for _, m in clock]
    assert times == sorted(times) and times[0] == start_ns
    assert times[-1] == start_ns + 10 * NS
    # 2 s of wall time at 50 Hz, plus one before each message.
    assert 80 <= counts(output)['/clock'] <= 125, output
    assert len(times) >= 60  # best effort, but on one machine nearly all arrive
    assert start_ns + 9 * NS <= node.get_clock().now().nanoseconds <= start_ns + 10 * NS
    # The clock went out before each message: the subscriber's time never lags by a sample.
    assert all(now >= start_ns + (value - 70.0 - 1) * NS for value, now in seen), seen


# -- (c) topic selection, remap, start offset, sqlite3 -------------------------------------------
def test_topics_remap_offset_sqlite3(bench, tmp_path):
    """Only heart_rate plays, on /p1/heart_rate, from 2.5 s on; cgm is left out."""
    bag = write_rosbags_bag(tmp_path / 'sqlite', {
        'heart_rate': [(i, 80.0 + i) for i in range(8)],
        '/cgm': [(5.0 * i, 120.0) for i in range(2)],
    }, storage=StoragePlugin.SQLITE3)
    assert list(bag.glob('*.db3'))
    node = bench.node('remapped')
    p1 = bench.listen(node, '/p1/heart_rate')
    plain = bench.listen(node, '/heart_rate')
    cgm = bench.listen(node, '/cgm')
    proc = bench.replay(bag, '--rate', 'max', '--topics', 'heart_rate', '--start-offset', 2.5,
                        '--remap', 'heart_rate:=/p1/heart_rate', '--wait-for-subscribers', 1)
    rc, output = bench.finish(proc)
    assert rc == 0, output
    bench.spin_until(lambda: len(p1) >= 5, 5.0)
    assert counts(output) == {'/p1/heart_rate': 5}
    assert [m.data for _, m in p1] == [83.0, 84.0, 85.0, 86.0, 87.0]
    assert plain == [] and cgm == []


def test_loop_and_sigint(bench, tmp_path):
    """--loop repeats the bag; SIGINT ends the replay cleanly with its counts."""
    bag = write_rosbags_bag(tmp_path / 'loop', {'heart_rate': [(i, 90.0 + i) for i in range(4)]})
    node = bench.node('looper')
    hr = bench.listen(node, '/heart_rate')
    proc = bench.replay(bag, '--rate', 20, '--loop', '--wait-for-subscribers', 1)
    assert bench.spin_until(lambda: len(hr) >= 10, 20.0), proc.output()
    proc.signal(signal.SIGINT)
    rc, output = bench.finish(proc)
    assert rc == 0, output
    assert 'interrupted after' in output and 'Traceback' not in output
    values = [m.data for _, m in hr]
    assert values[:10] == [90.0, 91.0, 92.0, 93.0] * 2 + [90.0, 91.0]
    # The period is the span plus one spacing: 4 s of bag, 0.2 s of wall time at 20x.
    gaps = np.diff([t for t, _ in hr][:10])
    assert 0.03 < gaps[3] < 0.12 and abs(gaps[3] - statistics.median(gaps)) < 0.03, gaps
    assert counts(output)['/heart_rate'] >= len(hr)


def test_wait_for_subscribers_times_out(bench, tmp_path):
    """Nobody listening: exit 3 with one line naming the topic."""
    bag = write_rosbags_bag(tmp_path / 'alone', {'heart_rate': [(0.0, 70.0)]})
    proc = bench.replay(bag, '--wait-for-subscribers', 1, '--wait-timeout', 1)
    rc, output = bench.finish(proc)
    assert rc == 3, output
    assert 'not ready after 1 s: /heart_rate (0/1 subscribers)' in output, output


def test_trial_bag_with_wait_for_subscribers_skips_silent_topics(bench, tmp_path):
    """A trial's own bag lists topics that never had a message: they are not played, so
    --wait-for-subscribers 1 starts once the topics with messages have a reader."""
    from dataclasses import replace

    from t1d_ap.bag import bag_topics
    from t1d_ap.scenario import load_scenario
    from t1d_ap.trial import run_trial
    scenario = load_scenario(Path(__file__).resolve().parents[1] / 'scenarios'
                             / 'paper_control.yaml')
    run = run_trial(replace(scenario, duration_min=40, meals=()), 'adult#001', tmp_path / 'trial')
    listed = bag_topics(run.bag_path)
    silent = [topic for topic, _, n in listed if n == 0]
    assert '/insulin/bolus' in silent and '/carbs' in silent  # no meal, no rescue carbs
    node = bench.node('trial_listener')
    heard = {topic: bench.listen(node, topic, message_class(msgtype))
             for topic, msgtype, n in listed if n}
    proc = bench.replay(run.bag_path, '--rate', 'max', '--wait-for-subscribers', 1,
                        '--wait-timeout', 20)
    rc, output = bench.finish(proc, timeout=40.0)
    assert rc == 0, output
    note = next(line for line in output.splitlines() if 'without messages are not played' in line)
    assert sorted(note.rpartition(': ')[2].split(', ')) == sorted(silent), note
    expected = {topic: n for topic, _, n in listed if n}
    assert counts(output) == expected
    assert bench.spin_until(lambda: {t: len(m) for t, m in heard.items()} == expected, 5.0), \
        {t: len(m) for t, m in heard.items()}


# -- (e) heart rate recorded from a session drives a virtual patient -----------------------------
EXERCISE = (20, 60)  # minutes of the replayed session with HR 140 bpm (70 at rest)
MINUTES = 90


def _session_hr(t_min):
    t = np.asarray(t_min, dtype=float)
    return np.where((t >= EXERCISE[0]) & (t < EXERCISE[1]), 140.0, 70.0)


def _patient(bench, name: str, replayed: bool):
    wait = "['heart_rate:1:1','/clock:1:1','bg:1:1']" if replayed else "['bg:1:1']"
    return bench.start(name, [
        sys.executable, '-m', 'virtual_patient.node', '--ros-args',
        '-p', 'patient:=adult#003', '-p', 'time_mode:=lockstep',
        '-p', f'lockstep_wait_hr:={str(replayed).lower()}',
        '-p', 'lockstep_wait_controller:=false', '-p', f'duration_min:={MINUTES}',
        '-p', 'sensor_noise:=false', '-p', f'wait_for_graph:={wait}'])


@pytest.mark.parametrize('sampling', ['per_minute', 'every_10_s_coalesced'])
def test_replayed_heart_rate_drives_lockstep_patient(bench, tmp_path, sampling):
    """The patient (lockstep, clock master) takes the replayed heart rate minute by minute.

    The replay follows the patient's /clock (--follow-clock): the sample recorded at minute t
    goes out when the patient's clock reads t, which is the heart-rate obligation of the
    lockstep protocol. The bg trace then equals the batch simulator's with the same heart
    rate, and falls during the replayed exercise while a patient without replay stays flat.
    """
    step_s = 60.0 if sampling == 'per_minute' else 10.0
    # Samples up to minute 89: the patient's clock reaches minute 90 only as it ends.
    times = np.arange(0.0, (MINUTES - 1) * 60.0 + 1.0, step_s)
    bag = write_rosbags_bag(tmp_path / 'session', {
        'heart_rate': list(zip(times, _session_hr(times / 60.0)))}, start_ns=EPOCH_NS)
    node = bench.node('bg_listener')
    bg = bench.listen(node, 'bg')
    args = ['--follow-clock', '--wait-for-subscribers', 1]
    if sampling != 'per_minute':
        args.append('--coalesce')
    replay = bench.replay(bag, *args)
    patient = _patient(bench, 'patient', replayed=True)
    rc, log = bench.finish(patient, timeout=25.0)
    assert rc == 0, log
    bench.spin_until(lambda: len(bg) >= MINUTES + 1, 5.0)
    assert '0 lockstep timeout(s)' in log and f"'heart_rate_accepted': {MINUTES}" in log, log
    rc, output = bench.finish(replay, timeout=5.0)
    assert rc == 0, output
    assert counts(output) == {'/heart_rate': MINUTES}
    if sampling != 'per_minute':
        assert f'({(MINUTES - 1) * 5} coalesced away)' in output, output
    values = np.array([m.data for _, m in bg])
    assert len(values) == MINUTES + 1

    minutes = np.arange(MINUTES, dtype=float)
    batch = simulate(['adult#003'], Scenario(
        minutes=MINUTES, hr_trace=HeartRateTrace(minutes, _session_hr(minutes))),
        sensor_noise=False).bg_mgdl[0]
    assert np.max(np.abs(values - batch)) < 0.01

    # The same patient without a replay: resting heart rate, basal steady state, flat.
    bg.clear()  # the same subscription hears the second run: the runs are sequential
    rc, log = bench.finish(_patient(bench, 'patient_alone', replayed=False), timeout=25.0)
    assert rc == 0, log
    bench.spin_until(lambda: len(bg) >= MINUTES + 1, 5.0)
    alone = np.array([m.data for _, m in bg])
    assert len(alone) == MINUTES + 1 and np.ptp(alone) < 1.0
    end = EXERCISE[1]
    assert values[end] < alone[end] - 50.0  # exercise took glucose down (beta of adult#003)
    assert np.all(values[:EXERCISE[0] + 1] == pytest.approx(alone[:EXERCISE[0] + 1], abs=0.01))


# -- a recorded CGM + heart-rate stream drives ap_controller open loop -------------------------
def test_recorded_stream_drives_controller_open_loop(bench, tmp_path):
    """The controller (use_sim_time) answers every replayed CGM sample with a basal command.

    A 3 h session of adult#003 (exercise at 60-100 min, bg 147 -> 53 mg/dL) from the batch
    simulator, replayed at 3000x with /clock: offline evaluation of the controller on a fixed
    (open-loop) record; it suspends basal as the replayed glucose falls.
    """
    minutes = np.arange(180.0)
    hr = np.where((minutes >= 60) & (minutes < 100), 140.0, 70.0)
    cgm = simulate(['adult#003'], Scenario(minutes=180, hr_trace=HeartRateTrace(minutes, hr)),
                   sensor_noise=False).cgm_mgdl[0]
    bag = write_rosbags_bag(tmp_path / 'session', {
        'heart_rate': [(60.0 * m, hr[m]) for m in range(180)],
        # 1 ms after the minute's heart rate, as a CGM sample follows the minute's clock.
        'cgm': [(60.0 * m + 0.001, cgm[m]) for m in range(0, 180, 5)]})
    node = bench.node('controller_listener')
    basal = []
    sub = node.create_subscription(Float64, 'insulin/basal_rate',
                                   lambda m: basal.append((time.monotonic(), m)), RELIABLE)
    controller = bench.start('controller', [
        sys.executable, '-m', 'ap_controller.node', '--ros-args', '-p', 'patient:=adult#003',
        '-p', 'use_sim_time:=true'])
    # The answers go to our listener, not to the replay: wait for that matching here. The
    # graph (--wait-for-graph) shows both ends at once, but measured, their matching may
    # take 2 s more (the first 15 answers were lost in 1 of 3 parallel runs).
    assert bench.spin_until(lambda: sub.get_publisher_count() >= 1, 15.0), \
        controller.output()
    proc = bench.replay(bag, '--rate', 3000, '--clock', 100, '--wait-for-subscribers', 1,
                        '--wait-for-graph', 'insulin/basal_rate:1:1')
    rc, output = bench.finish(proc, timeout=20.0)
    assert rc == 0, output
    assert counts(output)['/cgm'] == 36
    assert bench.spin_until(lambda: len(basal) >= 36, 3.0), [m.data for _, m in basal]
    rates = np.array([m.data for _, m in basal])
    assert len(rates) == 36 and np.all(np.isfinite(rates)) and np.all(rates >= 0)
    assert rates[:12].min() > 0.5 and rates[18:24].max() == 0.0, rates  # suspended while low
