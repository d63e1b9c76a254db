"""The recorder node and the bag reader, over real DDS between processes (no mocks).

Each test runs the recorder and a small publisher script (test/scripts) as processes in a DDS
domain of its own (pytest -n 2 runs tests side by side), then stops the recorder with a signal
and reads the bag back with rosbags, with the independent mcap-ros2-support decoder and with
:mod:`t1d_ap.bag`.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import Float64

from t1d_ap.bag import bag_topics, read_trial_bag, relative_name
from t1d_ap.recorder import DEFAULT_TOPICS, ClockMarks, Recorder, clock_ns, parse_topic
from t1d_ap.testing.processes import wait_until

pytestmark = pytest.mark.ros

with warnings.catch_warnings():  # its module docstring warns about mcap_ros1 on import
    warnings.simplefilter('ignore', DeprecationWarning)
    from mcap_ros2.reader import read_ros2_messages

VENV_BIN = Path(sys.executable).parent
RECORDER = VENV_BIN / 'recorder'
SCRIPTS = Path(__file__).resolve().parent / 'scripts'
NS = '/t'
STEPS = 200
#: What scripts/steps_publisher.py publishes: the recorder says ready once it has matched them.
PUBLISHED = "ready_topics:=[cgm, hypo/prediction, hypo/alert, /diagnostics, /clock]"


def start_recorder(procs, tmp_path, *params):
    """Start the recorder in namespace /t, recording to tmp_path/bag; return (proc, bag)."""
    bag = tmp_path / 'bag'
    argv = [RECORDER, '--ros-args', '-r', f'__ns:={NS}', '-p', f'bag_path:={bag}']
    for param in params:
        argv += ['-p', param]
    return procs.start('recorder', argv), bag


@contextlib.contextmanager
def publishing(procs, *args, timeout=20):
    """Run scripts/steps_publisher.py until it is done; let it exit when the block ends.

    The block stops the recorder while the publisher is still there (its best-effort samples
    are delivered as long as it lives); the publisher must then exit 0.
    """
    pub = procs.start('publisher', [sys.executable, SCRIPTS / 'steps_publisher.py', *args],
                      stdin=True)
    pub.wait_for_line('done', timeout)
    try:
        yield pub
    finally:
        pub.close_stdin()
    assert pub.wait(10) == 0, pub.output()


def stop(proc, sig, timeout=10) -> str:
    """Signal a process (unless ``sig`` is None), wait for it to exit 0, return its output."""
    if sig is not None:
        proc.signal(sig)
    assert proc.wait(timeout) == 0, proc.output()
    return proc.output()


def read_rosbags(bag: Path) -> dict[str, list[tuple[int, object]]]:
    """Return {topic: [(t_ns, message)]} decoded by rosbags' AnyReader."""
    out = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for conn, t_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
    return out


def read_mcap(bag: Path) -> dict[str, list[tuple[int, object]]]:
    """Return {topic: [(t_ns, message)]} decoded by mcap-ros2-support (independent of rosbags)."""
    out = {}
    for msg in read_ros2_messages(str(next(bag.glob('*.mcap')))):
        out.setdefault(msg.channel.topic, []).append((msg.log_time_ns, msg.ros_msg))
    return out


def expected_steps(every=1):
    """Return the steps k (1..STEPS) at which a topic published every ``every`` steps."""
    return [k for k in range(1, STEPS + 1) if k % every == 0]


def check_values(msgs):
    """Assert the values the publisher sent arrived, all of them, in order."""
    assert [m.data for _, m in msgs['/t/cgm']] == [100.0 + k / 2 for k in expected_steps()]
    assert [list(m.data) for _, m in msgs['/t/hypo/prediction']] == [
        [k, k + 0.5, k + 1.0] for k in expected_steps(10)]
    assert [m.data for _, m in msgs['/t/hypo/alert']] == [k % 50 == 0 for k in expected_steps(25)]
    assert [m.clock.sec for _, m in msgs['/clock']] == expected_steps()
    (_, diag), = msgs['/diagnostics']
    assert [s.name for s in diag.status] == ['publisher', 'other']


def check_bag(bag: Path) -> dict:
    """Check metadata, both decoders and monotonic stamps; return the rosbags messages."""
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9
    assert meta['storage_identifier'] == 'mcap'
    ours, theirs = read_rosbags(bag), read_mcap(bag)
    check_values(ours)
    check_values(theirs)
    for topic, msgs in ours.items():
        stamps = [t for t, _ in msgs]
        assert stamps == [t for t, _ in theirs[topic]], topic
        assert all(np.diff(stamps) >= 0), f'{topic}: stamps go back'
    assert meta['message_count'] == sum(map(len, ours.values()))
    return ours


def offered_reliability(bag: Path) -> dict[str, list[str]]:
    """Return {topic: [reliability offered by each publisher]} from metadata.yaml."""
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    return {t['topic_metadata']['name']: [q['reliability'] for q in
                                          t['topic_metadata']['offered_qos_profiles']]
            for t in meta['topics_with_message_count']}


@pytest.mark.timeout(60)
def test_sigint_wall_clock_reliable_clock(procs, tmp_path):
    """SIGINT: every message in the bag, both decoders agree, wall-clock stamps."""
    recorder, bag = start_recorder(procs, tmp_path, PUBLISHED)
    t_start = time.time_ns()
    with publishing(procs, STEPS, 'reliable', 1, 0.001):
        output = stop(recorder, signal.SIGINT)
    msgs = check_bag(bag)
    stamps = np.array([t for topic in msgs.values() for t, _ in topic])
    assert t_start < stamps.min() and stamps.max() < time.time_ns()  # reception, wall clock
    assert f'{NS}/cgm={STEPS}' in output and '/clock=' in output
    # Every topic of docs/nodes.md is in the bag, the silent ones with no message.
    listed = {topic: (msgtype, n) for topic, msgtype, n in bag_topics(bag, NS)}
    assert {name: msgtype for name, (msgtype, _) in listed.items()} == dict(
        parse_topic(entry) for entry in DEFAULT_TOPICS)
    assert listed['cgm'][1] == STEPS and listed['bg'][1] == 0
    offered = offered_reliability(bag)
    assert offered['/clock'] == ['reliable'] and offered['/t/cgm'] == ['reliable']
    assert offered['/t/bg'] == []


@pytest.mark.timeout(60)
def test_sigterm_sim_time_best_effort_clock(procs, tmp_path):
    """SIGTERM with use_sim_time: stamps are the sim time of the step each message belongs to."""
    recorder, bag = start_recorder(procs, tmp_path, 'use_sim_time:=true', PUBLISHED)
    # Two /clock subscriptions: the recorder's and its time source's. No pause between steps:
    # the recorder lags behind and still stamps with the /clock sent before each message.
    with publishing(procs, STEPS, 'best_effort', 2, 0.0):
        stop(recorder, signal.SIGTERM)
    msgs = check_bag(bag)
    every = {'/clock': 1, '/t/cgm': 1, '/t/hypo/prediction': 10, '/t/hypo/alert': 25}
    for topic, n in every.items():
        assert [t for t, _ in msgs[topic]] == [k * 10**9 for k in expected_steps(n)], topic
    assert [t for t, _ in msgs['/diagnostics']] == [STEPS * 10**9]  # sent after the last step
    assert offered_reliability(bag)['/clock'] == ['best_effort']
    trial = read_trial_bag(bag, NS)
    t_ns, clock_s = trial['/clock']
    np.testing.assert_array_equal(t_ns, np.array(expected_steps()) * 10**9)
    np.testing.assert_array_equal(clock_s, expected_steps())


@pytest.mark.timeout(60)
def test_sigint_right_after_a_burst(procs, tmp_path):
    """SIGINT as soon as a burst is acknowledged (in the recorder's queues): none is lost."""
    recorder, bag = start_recorder(procs, tmp_path, PUBLISHED)
    with publishing(procs, STEPS, 'reliable', 1, 0.0, recorder.pid):
        stop(recorder, None)  # the publisher signalled it
    check_bag(bag)


@pytest.mark.timeout(60)
@pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")  # lark, under rclpy
def test_close_drains_queued_messages(ros_domain, tmp_path, monkeypatch):
    """close() writes what DDS delivered but no callback took yet (in process, no spinning)."""
    monkeypatch.setenv('ROS_LOG_DIR', str(tmp_path / 'ros'))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    nodes = []
    try:
        bag = tmp_path / 'bag'
        recorder = Recorder(context=ctx, namespace=NS, parameter_overrides=[
            Parameter('bag_path', value=str(bag))])
        nodes.append(recorder)
        publisher = rclpy.create_node('publisher', context=ctx, namespace=NS)
        nodes.append(publisher)
        pub = publisher.create_publisher(Float64, 'cgm', QoSProfile(depth=1000))
        wait_until(lambda: pub.get_subscription_count() >= 1, 10.0, 'the recorder to match')
        for k in range(500):
            pub.publish(Float64(data=float(k)))
        assert pub.wait_for_all_acked(Duration(seconds=5))
        assert recorder.close() == 500
        assert recorder.close() == 0  # closing twice is harmless
    finally:
        for node in nodes:
            node.destroy_node()
        ctx.try_shutdown()
    t_ns, cgm = read_trial_bag(bag, NS)['cgm']
    np.testing.assert_array_equal(cgm, np.arange(500.0))
    assert np.all(np.diff(t_ns) >= 0)


@pytest.mark.timeout(60)
@pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")  # lark, under rclpy
def test_a_message_waits_for_a_clock_resent_after_it(ros_domain, tmp_path, monkeypatch):
    """A /clock that arrives after a message sent after it (lost, then resent by its writer)
    still stamps that message: it waits until a /clock sent after it has come.

    The messages go straight into the node's recording path, with the DDS source times of a
    resent /clock (its sending order is not what arrives); stamped at once, the heart rate read
    minute 1 (seen in a loaded test run: 3 of 241 samples one minute early).
    """
    monkeypatch.setenv('ROS_LOG_DIR', str(tmp_path / 'ros'))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    store = get_typestore(Stores.ROS2_JAZZY)

    def clock(minute):
        msg = store.types['rosgraph_msgs/msg/Clock'](
            clock=store.types['builtin_interfaces/msg/Time'](sec=60 * minute, nanosec=0))
        return bytes(store.serialize_cdr(msg, 'rosgraph_msgs/msg/Clock'))

    def value(x):
        return bytes(store.serialize_cdr(store.types['std_msgs/msg/Float64'](data=x),
                                         'std_msgs/msg/Float64'))
    bag = tmp_path / 'bag'
    recorder = Recorder(context=ctx, namespace=NS, parameter_overrides=[
        Parameter('bag_path', value=str(bag)), Parameter('use_sim_time', value=True)])
    try:
        hr, cgm = f'{NS}/heart_rate', f'{NS}/cgm'
        recorder._record('/clock', clock(1), {'source_timestamp': 100})
        recorder._record(hr, value(71.0), {'source_timestamp': 150})   # after minute 1
        recorder._record(hr, value(72.0), {'source_timestamp': 250})   # sent after minute 2 ...
        recorder._record('/clock', clock(2), {'source_timestamp': 200})  # ... which comes late
        recorder._record(cgm, value(120.0), {'source_timestamp': 260})
        recorder._record('/clock', clock(3), {'source_timestamp': 300})
        recorder._record(hr, value(73.0), {'source_timestamp': 350})   # no later /clock: close
        assert recorder.close() == 0
    finally:
        recorder.destroy_node()
        ctx.try_shutdown()
    topics = read_trial_bag(bag, NS)
    np.testing.assert_array_equal(topics['heart_rate'][0] // 60_000_000_000, [1, 2, 3])
    np.testing.assert_array_equal(topics['heart_rate'][1], [71.0, 72.0, 73.0])
    assert topics['cgm'][0].tolist() == [2 * 60_000_000_000]


@pytest.mark.timeout(60)
def test_throughput_keeps_up(procs, tmp_path):
    """A sustained 2000 msgs/s for 2 s on one topic is recorded whole (a busy CI machine)."""
    recorder, bag = start_recorder(procs, tmp_path, 'ready_topics:=[bg]')
    n_msgs, rate = 4000, 2000.0
    flood = procs.start('flood', [sys.executable, SCRIPTS / 'flood.py', n_msgs, rate, NS])
    assert flood.wait(30) == 0, flood.output()
    stop(recorder, signal.SIGINT)
    t_ns, values = read_trial_bag(bag, NS)['bg']
    np.testing.assert_array_equal(values, np.arange(n_msgs, dtype=float))
    assert np.all(np.diff(t_ns) >= 0)


@pytest.mark.timeout(30)
@pytest.mark.parametrize('param, error', [
    ("topics:=['cgm']", 'bad topics entry'),
    ("topics:=['cgm:std_msgs/msg/NoSuchType']", 'unknown to the rosbags typestore'),
    ('storage_id:=rosbag1', 'storage_id must be one of'),
])
def test_bad_parameters_exit_2_without_bag(procs, tmp_path, param, error):
    """A bad parameter is one line on stderr, exit status 2, and no bag directory."""
    recorder, bag = start_recorder(procs, tmp_path, param)
    assert recorder.wait(timeout=20) == 2
    assert error in recorder.output()
    assert not bag.exists()


@pytest.mark.timeout(30)
def test_existing_bag_path_is_refused(procs, tmp_path):
    """The recorder never overwrites a bag."""
    (tmp_path / 'bag').mkdir()
    recorder, _ = start_recorder(procs, tmp_path)
    assert recorder.wait(timeout=20) == 2
    assert 'exists already' in recorder.output()


def write_bag(path: Path, storage: StoragePlugin):
    """Write a small trial bag with rosbags alone (namespace /p1), in the given storage."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = store.types
    time_t = types['builtin_interfaces/msg/Time']
    status = types['diagnostic_msgs/msg/DiagnosticStatus']
    key_value = types['diagnostic_msgs/msg/KeyValue']
    header = types['std_msgs/msg/Header'](stamp=time_t(sec=0, nanosec=0), frame_id='')
    layout = types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0)
    messages = {
        ('/p1/cgm', 'std_msgs/msg/Float64'): [
            (60 * 10**9, types['std_msgs/msg/Float64'](data=120.5)),
            (120 * 10**9, types['std_msgs/msg/Float64'](data=118.0))],
        ('/p1/heart_rate', 'std_msgs/msg/UInt8'): [
            (60 * 10**9, types['std_msgs/msg/UInt8'](data=72))],
        ('/p1/hypo/alert', 'std_msgs/msg/Bool'): [(60 * 10**9, types['std_msgs/msg/Bool'](
            data=True))],
        ('/p1/hypo/prediction', 'std_msgs/msg/Float64MultiArray'): [
            (60 * 10**9, types['std_msgs/msg/Float64MultiArray'](
                layout=layout, data=np.array([90.0, 80.0])))],
        ('/clock', 'rosgraph_msgs/msg/Clock'): [(90 * 10**9, types['rosgraph_msgs/msg/Clock'](
            clock=time_t(sec=90, nanosec=500_000_000)))],
        ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray'): [
            (60 * 10**9, types['diagnostic_msgs/msg/DiagnosticArray'](header=header, status=[
                status(level=1, name='patient', message='late', hardware_id='',
                       values=[key_value(key='timeouts', value='3')]),
                status(level=0, name='controller', message='ok', hardware_id='', values=[])]))],
        ('/p1/bg', 'std_msgs/msg/Float64'): [],
    }
    with Writer(path, version=9, storage_plugin=storage) as writer:
        for (topic, msgtype), msgs in messages.items():
            conn = writer.add_connection(topic, msgtype, typestore=store)
            for t_ns, msg in msgs:
                writer.write(conn, t_ns, store.serialize_cdr(msg, msgtype))


@pytest.mark.parametrize('storage', [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
def test_read_trial_bag_decodes_each_type(tmp_path, storage):
    """read_trial_bag and bag_topics on MCAP and sqlite3 bags, namespace stripped."""
    bag = tmp_path / 'bag'
    write_bag(bag, storage)
    trial = read_trial_bag(bag, '/p1')
    assert set(trial) == {'cgm', 'heart_rate', 'hypo/alert', 'hypo/prediction', '/clock',
                          '/diagnostics'}
    t_ns, cgm = trial['cgm']
    assert t_ns.dtype == np.int64 and t_ns.tolist() == [60 * 10**9, 120 * 10**9]
    assert cgm.dtype == float and cgm.tolist() == [120.5, 118.0]
    assert trial['heart_rate'][1].tolist() == [72.0]
    assert trial['hypo/alert'][1].dtype == bool and trial['hypo/alert'][1].tolist() == [True]
    (prediction,) = trial['hypo/prediction'][1]
    assert prediction.tolist() == [90.0, 80.0]
    assert trial['/clock'][1].tolist() == [90.5]
    t_diag, statuses = trial['/diagnostics']
    assert t_diag.tolist() == [60 * 10**9] * 2
    assert statuses == [(1, 'patient', 'late', {'timeouts': '3'}), (0, 'controller', 'ok', {})]
    assert set(read_trial_bag(bag, '/p1', topics=['cgm'])) == {'cgm'}
    assert '/p1/cgm' in read_trial_bag(bag)
    assert bag_topics(bag, '/p1') == [
        ('/clock', 'rosgraph_msgs/msg/Clock', 1),
        ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 1),
        ('bg', 'std_msgs/msg/Float64', 0), ('cgm', 'std_msgs/msg/Float64', 2),
        ('heart_rate', 'std_msgs/msg/UInt8', 1), ('hypo/alert', 'std_msgs/msg/Bool', 1),
        ('hypo/prediction', 'std_msgs/msg/Float64MultiArray', 1)]


def test_relative_name():
    """Namespace stripping keeps topics outside the namespace whole."""
    assert relative_name('/p1/cgm', '/p1') == 'cgm'
    assert relative_name('/p1/cgm', '/p1/') == 'cgm'
    assert relative_name('/p10/cgm', '/p1') == '/p10/cgm'
    assert relative_name('/clock', '/p1') == '/clock'
    assert relative_name('/clock', '/') == 'clock'
    assert relative_name('/p1/cgm', None) == '/p1/cgm'


def test_parse_topic():
    """Topic entries: 'name:pkg/msg/Type' or 'name:pkg/Type'; anything else is refused."""
    assert parse_topic('cgm:std_msgs/msg/Float64') == ('cgm', 'std_msgs/msg/Float64')
    assert parse_topic('/clock:rosgraph_msgs/Clock') == ('/clock', 'rosgraph_msgs/msg/Clock')
    for bad in ('cgm', 'cgm:Float64', ':std_msgs/msg/Float64', 'x:std_srvs/srv/Empty'):
        with pytest.raises(ValueError):
            parse_topic(bad)


def test_clock_marks_and_clock_decoding():
    """The sim time in force at an instant is that of the last /clock sent at or before it."""
    marks = ClockMarks()
    assert marks.at(5) is None
    for wall, sim in ((10, 100), (20, 200), (30, 300)):
        marks.add(wall, sim)
    assert [marks.at(t) for t in (9, 10, 19, 20, 35, 0)] == [None, 100, 100, 200, 300, None]
    marks.add(15, 150)  # the wall clock stepped back: older marks no longer apply
    assert marks.at(29) == 150 and marks.at(14) is None
    # Sent before the first /clock, which started simulated time: sim time 0, even when it
    # arrives after later /clock messages (a latched sample resent to a reader on UDP; the
    # node's clock had stamped a day's patient/profile at minute 3). Unknown once the first
    # mark is gone, or when the first /clock seen came later than time 0.
    started = ClockMarks()
    for wall, sim in ((10, 0), (20, 60), (30, 120)):
        started.add(wall, sim)
    assert [started.at(t) for t in (5, 10, 25, 0)] == [0, 0, 60, None]
    started.add(5, 180)   # stepped back: the first mark is no longer the first /clock
    assert started.at(4) is None
    joined_late = ClockMarks()
    joined_late.add(10, 180)
    assert joined_late.at(5) is None
    store = get_typestore(Stores.ROS2_JAZZY)
    clock = store.types['rosgraph_msgs/msg/Clock'](
        clock=store.types['builtin_interfaces/msg/Time'](sec=61, nanosec=5))
    raw = bytes(store.serialize_cdr(clock, 'rosgraph_msgs/msg/Clock'))
    assert clock_ns(raw) == 61 * 10**9 + 5
    big_endian = bytes(store.serialize_cdr(clock, 'rosgraph_msgs/msg/Clock',
                                           little_endian=False))
    assert clock_ns(big_endian) == 61 * 10**9 + 5
