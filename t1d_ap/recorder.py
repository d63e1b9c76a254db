"""Recorder node: writes the trial's topics to a rosbag2 (MCAP, version 9) without rosbag2.

There is no rosbag2 on PyPI, so this node subscribes with ``raw=True`` and hands the exact CDR
bytes it received to the pure-Python ``rosbags`` writer. Each message is stamped, in
nanoseconds, with the node's clock at reception: the DDS reception time in wall-clock mode; with
``use_sim_time:=true``, the sim time in force when the message was sent (the last /clock sent
before it), which is what a recorder that never lags would read from its clock. So that a
/clock resent after a loss still stamps the messages sent after it, a message waits in memory
until a /clock sent after it has arrived (in lockstep, the next minute's), at most ``HOLD_S``.

SIGINT and SIGTERM stop the spin loop of :meth:`Recorder.run` between two rounds of callbacks
(never inside a write); :func:`t1d_ros.run.run_node` then calls :meth:`Recorder.close`, which
drains the messages still queued in the subscriptions into the bag and finalises it. Further
signals are ignored until the process exits.

Crash safety: every ``FLUSH_S`` of wall time the pending MCAP chunk is closed and the file
flushed to the operating system, so a recorder killed at any moment (SIGKILL, OOM killer)
leaves a file of complete chunks plus at most one torn record, and loses only the messages of
its last ``FLUSH_S`` (plus the time they waited in a queue or for their /clock). Such a bag has no
MCAP summary and no metadata.yaml: :func:`t1d_ap.bag.open_bag` reads it through a repaired
copy and ``t1d-ap repair`` repairs it on disk. While it writes, the recorder holds an exclusive
``flock`` on the MCAP, which tells a reader that the bag is still being recorded. With sqlite3
storage the transaction is committed at the same period.

Stalls: with ``--udp`` (what a trial starts) the recorder's readers take their data over UDP on
loopback, never through shared memory (:func:`t1d_ros.environment.recorder_over_udp`). Fast
DDS gives up a shared-memory reader's full port after 1 s without a take, and every later
message with it; over UDP the reliable writers resend what a stalled recorder lacks once it
runs again, from histories of ``t1d_ros.qos.RELIABLE``'s depth. A lockstep trial's patient
waits up to its ack budget (``virtual_patient.node.ACK_BUDGET_S``) for the recorder after the
last minute, so a stall must end within that of the trial's end. Not the default: a
best-effort subscription (``best_effort_topics``: /clock and heart_rate unless told) has no
repair, and a burst overflows a UDP socket (about 200 KB) sooner than a shared-memory port (31
of a burst's /clock samples lost in the recorder's test); a trial subscribes reliably only.

Throughput: each callback also takes the messages queued behind it on its subscription, so the
executor's per-message overhead (hundreds of microseconds) is paid once per burst, not once per
message.

An orchestrator knows the recorder is listening from the graph (the publishers' matched
subscription counts): the subscriptions are created in the order of the ``topics`` parameter
and the bag opens right after them, before any callback can run.
"""

from __future__ import annotations

import bisect
import fcntl
import signal
import struct
import sys
import time
from pathlib import Path

import rclpy
import rclpy.logging
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import (
    Connection, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import Bool

from t1d_ap.message_types import CLOCK_TYPE, message_class, TOPICS
from t1d_common.parameters import ParamSpec
from t1d_common.units import NS_PER_S
from t1d_ros.environment import recorder_over_udp
from t1d_ros.parameters import declare_all
from t1d_ros.qos import RELIABLE, SENSOR_INPUT
from t1d_ros.run import HeldGroup, run_node, take_one

#: What is recorded by default: the topic table of docs/nodes.md.
DEFAULT_TOPICS = list(TOPICS)
#: The recorder's own flag (before ``--ros-args``): its readers on UDP only (module docstring).
UDP_FLAG = '--udp'
#: Topics subscribed best effort, so that both reliable and best-effort publishers match
#: (heart-rate bridges may be either; rclpy's own /clock subscription is best effort too).
DEFAULT_BEST_EFFORT = ['/clock', 'heart_rate']
#: Reader queue depth (messages): deep enough for lockstep bursts while the writer works, and
#: as deep as our writers' histories: once a stalled recorder runs again, everything its
#: writers kept arrives at once (1000 lost 18 of /exercise/state after a 3-s stall).
DEPTH = RELIABLE.depth
#: Quiet spell (s) that ends the drain of the queues at close.
QUIET_S = 0.05
#: Pause (s) between two takes of the queues when they were empty; DEPTH / POLL_S bounds the
#: burst rate absorbed (200k msgs/s).
POLL_S = 0.005
#: Period (s) of the executor rounds (parameter services, time source).
SPIN_PERIOD_S = 0.1
#: Longest (s of wall time) a message sent after the newest /clock seen waits for a later one
#: before it is stamped with the newest (see Recorder._record).
HOLD_S = 1.0
#: Wall-clock period (s) of the chunk flushes: a SIGKILL loses at most this much of recording.
#: Each flush that has messages adds one chunk (its index costs about 150 bytes of memory until
#: close): 7 MB a day of continuous wall-clock recording.
FLUSH_S = 0.5

STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
#: The declared parameters (``recorder --help`` prints them).
SPECS = (
    ParamSpec('bag_path', '', 'output directory of the rosbag2 (must not exist yet)'),
    ParamSpec('topics', DEFAULT_TOPICS, "topics to record, as 'name:pkg/msg/Type'; relative "
              'names follow the namespace'),
    ParamSpec('best_effort_topics', DEFAULT_BEST_EFFORT, 'topics subscribed best effort '
              '(matches any publisher); the others are reliable'),
    ParamSpec('storage_id', 'mcap', 'bag storage', choices=tuple(STORAGES)),
    ParamSpec('ready_topics', [''], 'topics whose publishers must all be matched before '
              'recorder/ready (latched) says true'),
)


def parse_topic(entry: str) -> tuple[str, str]:
    """Split a ``name:type`` entry into the name and the full type (``pkg/msg/Name``).

    ``pkg/Name`` is accepted too. Raises ValueError on a malformed entry.
    """
    name, sep, msgtype = (part.strip() for part in entry.partition(':'))
    parts = msgtype.split('/')
    if not sep or not name or len(parts) not in (2, 3) or not all(parts):
        raise ValueError(f"bad topics entry {entry!r}: expected 'name:pkg/msg/Type'")
    if len(parts) == 2:
        parts.insert(1, 'msg')
    if parts[1] != 'msg':
        raise ValueError(f'bad topics entry {entry!r}: only messages can be recorded')
    return name, '/'.join(parts)


def _qos_time(duration) -> QosTime:
    """Convert an rclpy Duration to the sec/nsec pair of rosbag2 metadata."""
    sec, nsec = divmod(int(duration.nanoseconds), NS_PER_S)
    return QosTime(sec, nsec)


def _enum(cls, policy):
    """Map an rclpy QoS policy to the rosbags enum of the same name (UNKNOWN if none)."""
    return cls.__members__.get(getattr(policy, 'name', ''), cls.UNKNOWN)


def bag_qos(profile: QoSProfile) -> Qos:
    """Return the rosbags form of an rclpy QoS profile (for ``offered_qos_profiles``)."""
    return Qos(history=_enum(QosHistory, profile.history), depth=int(profile.depth),
               reliability=_enum(QosReliability, profile.reliability),
               durability=_enum(QosDurability, profile.durability),
               deadline=_qos_time(profile.deadline), lifespan=_qos_time(profile.lifespan),
               liveliness=_enum(QosLiveliness, profile.liveliness),
               liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def clock_ns(data: bytes) -> int:
    """Return the time carried by a CDR-serialised rosgraph_msgs/Clock, in nanoseconds."""
    # 4-byte encapsulation header (byte 1 odd = little endian), then int32 sec, uint32 nanosec.
    sec, nanosec = struct.unpack_from('<iI' if data[1] & 1 else '>iI', data, 4)
    return sec * NS_PER_S + nanosec


class ClockMarks:
    """The sim time in force at a wall-clock instant, from the /clock messages seen.

    Each mark pairs the wall time a /clock was sent (its DDS source timestamp, ns) with the sim
    time it carried (ns). Only the newest marks are kept: a message waits in a queue for less
    than a second, not for thousands of /clock messages.
    """

    KEEP = 10_000

    def __init__(self):
        self._wall = []
        self._sim = []
        # Whether the first mark kept is the first /clock seen (nothing dropped or cleared).
        self._from_first = True

    def add(self, wall_ns: int, sim_ns: int):
        """Add the /clock sent at ``wall_ns`` carrying ``sim_ns``."""
        if not wall_ns:
            return
        if self._wall and wall_ns < self._wall[-1]:  # the wall clock stepped back: start anew
            self._wall.clear()
            self._sim.clear()
            self._from_first = False
        self._wall.append(wall_ns)
        self._sim.append(sim_ns)
        if len(self._wall) > 2 * self.KEEP:
            del self._wall[:self.KEEP], self._sim[:self.KEEP]
            self._from_first = False

    def newest(self) -> int | None:
        """Return when the newest /clock seen was sent (its source timestamp, ns), or None."""
        return self._wall[-1] if self._wall else None

    def at(self, wall_ns: int) -> int | None:
        """Return the sim time (ns) of the last /clock sent at or before ``wall_ns``, or None.

        A message sent before the first /clock seen, when that one started simulated time
        (sim time 0), was sent at sim time 0: a lockstep trial's ``patient/profile``, latched,
        can reach a recorder on UDP after the first minutes' /clock (it is resent to a reader
        that joins), and the node's clock would stamp it minutes late. None when unknown.
        """
        if not wall_ns:
            return None
        i = bisect.bisect_right(self._wall, wall_ns)
        if i:
            return self._sim[i - 1]
        return 0 if self._from_first and self._sim and self._sim[0] == 0 else None


class Recorder(Node):
    """Subscribe raw to every configured topic and write what arrives to a rosbag2."""

    NODE_NAME = 'recorder'
    PARAMETER_SPECS = SPECS

    def __init__(self, held: bool = False, **node_kwargs):
        """Create the node; ``node_kwargs`` go to rclpy's Node (context, parameter_overrides).

        ``held``: no executor runs the subscriptions; the owner calls :meth:`poll` (a
        single-process trial, whose executor rounds would cost more than the takes), from the
        thread that publishes ``/clock``, so no /clock comes while a poll takes the queues.
        """
        self._writer: Writer | None = None
        self._held = HeldGroup() if held else None
        self._stopping = False
        self._next_flush = 0.0
        # (taken at, topic, data, info, stamp ns or None: from the marks when written) of the
        # messages waiting for a later /clock, and of those queued behind them, in arrival order.
        self._pending: list[tuple[float, str, bytes, dict, int | None]] = []
        try:
            super().__init__('recorder', **node_kwargs)
            self._setup()
        except BaseException as exc:
            self._close_writer()  # a valid, empty bag rather than a torn one
            if isinstance(exc, Exception) and not self._context_ok():
                # SIGINT/SIGTERM while starting (rclpy's RCLError is not importable from a
                # public module): a clean exit, as later on.
                raise ExternalShutdownException() from None
            raise

    def _context_ok(self) -> bool:
        """Tell whether the node's rclpy context is still up."""
        try:
            return self.context.ok()
        except AttributeError:  # Node.__init__ failed before setting its context
            return rclpy.ok()

    def _setup(self):
        """Read the parameters, subscribe, open the bag."""
        p = declare_all(self, SPECS)
        bag_path, entries, best_effort = p['bag_path'], p['topics'], p['best_effort_topics']
        storage, ready = p['storage_id'], p['ready_topics']
        if not bag_path:
            raise ValueError('parameter bag_path is required')
        if storage not in STORAGES:
            raise ValueError(f'storage_id must be one of {", ".join(STORAGES)}, not {storage!r}')
        self._bag_path = Path(bag_path)
        self._sim_time = self.get_parameter('use_sim_time').value
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        best_effort = {self.resolve_topic_name(name) for name in best_effort if name}
        self._topics = self._resolve(entries)
        try:
            self._writer = writer = Writer(bag_path, version=9,
                                           storage_plugin=STORAGES[storage])
        except WriterError as exc:  # the bag exists already: never overwrite one
            raise ValueError(str(exc)) from None
        self._connections: dict[str, Connection] = {}
        self._counts = dict.fromkeys(self._topics, 0)
        self._marks = ClockMarks()
        clocks = [topic for topic, msgtype in self._topics.items() if msgtype == CLOCK_TYPE]
        self._clock_topic = clocks[0] if self._sim_time and clocks else None
        self._subs = {topic: self._subscribe(topic, msgtype, topic in best_effort)
                      for topic, msgtype in self._topics.items()}
        # An orchestrator starts time only once the recorder has matched every publisher, so
        # the first messages of a trial are in the bag too.
        self._ready_topics = {self.resolve_topic_name(t): 1 for t in ready if t}
        unknown = set(self._ready_topics) - set(self._subs)
        if unknown:
            raise ValueError(f'ready_topics {sorted(unknown)} are not recorded topics')
        self._ready_pub = self.create_publisher(Bool, 'recorder/ready', QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL)) if self._ready_topics else None
        # Opened last: a signal during the set-up leaves no half-written bag behind. Nothing
        # is lost meanwhile: callbacks run only once the node spins.
        try:
            writer.open()
        except WriterError as exc:
            raise ValueError(str(exc)) from None
        writer.set_custom_data('t1d_ap.namespace', self.get_namespace())
        self._lock_storage(writer)
        self.flush()  # the MCAP header on disk now: a bag killed before any message is not empty
        self.get_logger().info(f'recording {len(self._subs)} topics to {bag_path} '
                               f'({storage}, sim time {self._sim_time})')

    def _resolve(self, entries) -> dict[str, str]:
        """Return {fully qualified topic: msgtype}, checking each type is known to rosbags."""
        topics: dict[str, str] = {}
        for entry in entries:
            name, msgtype = parse_topic(entry)
            if msgtype not in self._typestore.fielddefs:
                raise ValueError(f'message type {msgtype} is unknown to the rosbags typestore')
            message_class(msgtype)  # fail now, before the bag directory is created
            topic = self.resolve_topic_name(name)
            if topics.setdefault(topic, msgtype) != msgtype:
                raise ValueError(f'topic {topic} listed with two types')
        return topics

    def _subscribe(self, topic: str, msgtype: str, best_effort: bool):
        """Create the raw subscription of one topic."""
        qos = SENSOR_INPUT if best_effort else RELIABLE
        qos = QoSProfile(history=qos.history, depth=DEPTH, reliability=qos.reliability,
                         durability=qos.durability)

        def on_message(data: bytes, info: dict) -> None:
            self._on_message(topic, data, info)
        # rclpy annotates the callback as taking the message only, yet passes a callback of two
        # parameters the message info as well (Subscription.CallbackType.WithMessageInfo).
        return self.create_subscription(message_class(msgtype), topic,
                                        on_message,  # type: ignore[arg-type]
                                        qos, raw=True, callback_group=self._held)

    def _open_writer(self) -> Writer:
        if self._writer is None:
            raise RuntimeError(f'the bag {self._bag_path} is closed')
        return self._writer

    def _connection(self, topic: str):
        """Return the bag connection of ``topic``, adding it on first use.

        Adding it lazily lets the connection carry the QoS its publishers offer, as rosbag2's
        recorder does; a replay uses them.
        """
        conn = self._connections.get(topic)
        if conn is None:
            try:
                offered = [bag_qos(info.qos_profile)
                           for info in self.get_publishers_info_by_topic(topic)]
            except Exception:  # noqa: BLE001  (graph gone after shutdown: QoS is optional)
                offered = []
            conn = self._open_writer().add_connection(topic, self._topics[topic],
                                                      typestore=self._typestore,
                                                      offered_qos_profiles=offered)
            self._connections[topic] = conn
        return conn

    def _stamp_ns(self, topic: str, data: bytes, info: dict) -> int:
        """Return the bag timestamp of a message, in nanoseconds.

        Wall time: the DDS reception time (the node's system clock). Simulated time: the sim
        time in force when the message was sent, from the /clock messages on the wire.
        """
        if not self._sim_time:
            return info.get('received_timestamp') or self.get_clock().now().nanoseconds
        if self._topics[topic] == CLOCK_TYPE:
            sim_ns = clock_ns(data)
            self._marks.add(info.get('source_timestamp', 0), sim_ns)
            return sim_ns
        # The node's now() is no use for a message that waited in a queue: the time source
        # (depth 1, served first) has already moved on to the newest /clock.
        marked_ns = self._marks.at(info.get('source_timestamp', 0))
        if marked_ns is None and self._held is not None and info.get('source_timestamp'):
            # Held: recording since before anything was sent, so a message sent before the
            # first /clock was sent at sim time 0; the node's clock, served by the executor
            # while this message waited for a poll, may have moved on since.
            return 0
        return self.get_clock().now().nanoseconds if marked_ns is None else marked_ns

    def _record(self, topic: str, data: bytes, info: dict):
        """Write one received message (raw CDR bytes) to the bag, or hold it for its /clock.

        A message is stamped with the last /clock sent before it, but a /clock lost on its way
        here and resent by its writer (a full shared-memory port) arrives after the messages
        sent after it: stamped at once, those read one minute early (3 of 241 heart-rate
        samples in one loaded run). /clock has one writer and reliable delivery is in order,
        so once a /clock sent after a message has arrived, every /clock sent before it has
        too: until then (at most ``HOLD_S``, or the close) the message waits.
        """
        if self._clock_topic is not None:
            if topic == self._clock_topic:
                self._write(topic, data, info)
                if self._pending:
                    self._release(self._marks.newest())
                return
            sent, newest = info.get('source_timestamp'), self._marks.newest()
            if sent and newest is not None and sent > newest:
                self._pending.append((time.monotonic(), topic, data, info, None))
                return
            if self._pending:
                # Its stamp is known now (a message sent before the first /clock takes the
                # node's clock, which moves on); it waits only to stay behind the held ones.
                self._pending.append((time.monotonic(), topic, data, info,
                                      self._stamp_ns(topic, data, info)))
                return
        self._write(topic, data, info)

    def _release(self, before_ns: int | None = None, taken_before: float | None = None) -> None:
        """Write the held messages that may go now, in their arrival order.

        Those sent before ``before_ns`` (ns, source time), or taken before ``taken_before``
        (monotonic s); with neither given, all of them.
        """
        everything = before_ns is None and taken_before is None
        released = 0
        for taken, topic, data, info, stamp_ns in self._pending:
            if not (everything
                    or (before_ns is not None and info.get('source_timestamp', 0) < before_ns)
                    or (taken_before is not None and taken < taken_before)):
                break   # the rest waits behind it: one topic stays in order
            self._write(topic, data, info, stamp_ns)
            released += 1
        del self._pending[:released]

    def _write(self, topic: str, data: bytes, info: dict, stamp_ns: int | None = None):
        """Write one message to the bag, stamped ``stamp_ns`` (None: :meth:`_stamp_ns`)."""
        if stamp_ns is None:
            stamp_ns = self._stamp_ns(topic, data, info)
        self._open_writer().write(self._connection(topic), stamp_ns, data)
        self._counts[topic] += 1

    def _on_message(self, topic: str, data: bytes, info: dict):
        """Record a message and then the ones queued behind it on the same topic."""
        self._catch_up_clock(topic)
        self._record(topic, data, info)
        # Taking the queue here costs microseconds a message; a round through the executor
        # per message costs hundreds and would cap the recorder at a few thousand msgs/s.
        self._take_queued(topic)

    def _catch_up_clock(self, topic: str):
        """Record the queued /clock messages first: a message is stamped with those before it."""
        if self._clock_topic is not None and topic != self._clock_topic:
            self._take_queued(self._clock_topic)

    def _take_queued(self, topic: str, limit: int = DEPTH, catch_up: bool = True) -> int:
        """Record up to ``limit`` messages waiting in a subscription's queue; return how many.

        ``catch_up``: take the /clock queued meanwhile before each message.
        """
        sub = self._subs[topic]
        taken = 0
        while taken < limit:  # bounded: the other topics get their turn in the executor
            message = take_one(sub)
            if message is None:
                break
            if catch_up:
                self._catch_up_clock(topic)  # the /clock sent before it may have come since
            self._record(topic, *message)
            taken += 1
        return taken

    def _drain(self, quiet_s: float = QUIET_S, limit_s: float = 2.0) -> int:
        """Write the queued messages until none came for ``quiet_s`` (s); return how many.

        Waiting for a quiet spell catches a burst still being delivered when the signal came
        (DDS delivers as long as the node lives); ``limit_s`` (s) bounds the wait when
        publishers go on sending.
        """
        drained, idle = 0, False
        deadline = time.monotonic() + limit_s
        while time.monotonic() < deadline:
            taken = self._take_all()
            drained += taken
            if not taken and idle:
                break
            idle = not taken
            if idle:
                time.sleep(quiet_s)
        return drained

    def run(self) -> int:
        """Record until SIGINT or SIGTERM; return the exit status (0).

        The loop takes whatever is queued on every subscription, then sleeps ``POLL_S``: a
        round of rclpy's executor costs about 0.3 ms of CPU, paid per message when messages
        trickle in one at a time (35 % of a core at 1000 msgs/s), while a take costs a few
        microseconds. The stamps come from DDS (reception or source time), so the delay of a
        poll does not show in the bag. The executor still runs every ``SPIN_PERIOD_S`` for the
        parameter services and the time source.

        rclpy's own signal handlers raise KeyboardInterrupt wherever the main thread is, which
        can be between taking a message and writing it, or inside the writer; these only ask
        the loop to stop.
        """
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        next_spin = 0.0
        try:
            while not self._stopping and self._context_ok():
                if not self.poll():
                    time.sleep(POLL_S)
                if time.monotonic() >= next_spin:
                    executor.spin_once(timeout_sec=0)
                    next_spin = time.monotonic() + SPIN_PERIOD_S
        finally:
            executor.remove_node(self)
            executor.shutdown(timeout_sec=0)
        return 0

    def poll(self) -> int:
        """Say ready once matched, record what is queued, flush if due; return how many."""
        self._announce_ready()
        if self._held is not None and self._clock_topic is not None:
            # /clock first, then the rest: every /clock a message was sent after is marked
            # (no /clock comes meanwhile), without one more take of /clock per message.
            taken = self._take_queued(self._clock_topic) + sum(
                self._take_queued(topic, catch_up=False) for topic in self._subs
                if topic != self._clock_topic)
        else:
            taken = self._take_all()
        if self._pending:
            self._release(taken_before=time.monotonic() - HOLD_S)
        if time.monotonic() >= self._next_flush:
            self.flush()
        return taken

    def _announce_ready(self):
        """Publish recorder/ready once every ready topic has a matched publisher."""
        if self._ready_pub is not None and all(
                self._subs[t].get_publisher_count() >= n for t, n in self._ready_topics.items()):
            self._ready_pub.publish(Bool(data=True))
            self.get_logger().info(f'ready: {len(self._ready_topics)} topics matched')
            self._ready_pub = None

    def _take_all(self) -> int:
        """Record what is queued on every subscription (at most a queue each); return how many."""
        return sum(self._take_queued(topic) for topic in self._subs)

    def _lock_storage(self, writer: Writer):
        """Hold an exclusive lock on the MCAP while writing it (released when the process ends).

        Readers that find an unfinished MCAP test it to tell a live recording from a dead one.
        """
        storage = writer.storage
        if isinstance(storage, McapWriter):
            try:
                fcntl.flock(storage.bio.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # a file system without locks: readers just cannot tell
                pass

    def flush(self):
        """Put every message written so far into the file, as complete MCAP chunks.

        rosbags' MCAP writer keeps the open chunk in memory until it reaches 1 MiB (a whole
        trial, for our topics) and the file behind a buffer: both go to the operating system
        here, which a SIGKILL of this process does not undo. An empty chunk is not closed (the
        connections added meanwhile stay in it until its first message).
        """
        self._next_flush = time.monotonic() + FLUSH_S
        storage = getattr(self._writer, 'storage', None)
        if isinstance(storage, McapWriter):
            if storage.chunk.msgs:
                storage.close_chunk()
            storage.bio.flush()
        elif isinstance(storage, Sqlite3Writer):
            storage.conn.commit()

    def _on_signal(self, signum, _frame):
        """Ask the spin loop to stop (Python runs this between two bytecodes of the loop)."""
        self._stopping = True
        # A second signal must not cut the close short (Python's exit restores the default
        # action, which would kill it); the close is bounded and SIGKILL is still there.
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)

    def _close_writer(self):
        """Finalise the bag if it is open; safe to call twice."""
        writer, self._writer = self._writer, None
        if writer is not None and writer.storage is not None:
            writer.close()

    def close(self) -> int:
        """Drain the queues, add the silent topics, finalise the bag and log a summary.

        Returns the number of messages drained from the queues (0 if already closed).
        """
        if self._writer is None:
            return 0
        drained = self._drain()
        self._release()
        for topic in self._topics:
            self._connection(topic)  # a topic that stayed silent is listed with 0 messages
        self._close_writer()
        counts = ', '.join(f'{topic}={n}' for topic, n in self._counts.items() if n)
        summary = (f'closed {self._bag_path}: {sum(self._counts.values())} messages '
                   f'({drained} drained at close); {counts or "no messages"}')
        try:
            # Not the node's logger: if rclpy was shut down first (a signal before run()), its
            # /rosout publisher is dead and says so.
            rclpy.logging.get_logger(f'{self.get_logger().name}.close').info(summary)
        except Exception:  # noqa: BLE001  (logging already shut down: still say it)
            print(summary, flush=True)
        return drained


def main(args=None) -> int:
    """Console entry point ``recorder [--udp] [--ros-args ...]``.

    ``--udp`` (before ``--ros-args``): the readers take UDP only (see the module), what a trial
    asks for, all of whose subscriptions are reliable.
    """
    argv = list(sys.argv if args is None else args)
    own = argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv
    if UDP_FLAG not in own[1:]:
        return run_node(Recorder, argv)
    argv.remove(UDP_FLAG)
    with recorder_over_udp():
        return run_node(Recorder, argv)


if __name__ == '__main__':
    raise SystemExit(main())
