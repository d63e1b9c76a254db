"""Replay a rosbag2 (MCAP or sqlite3, a bag directory or a bare .mcap/.db3 file) onto topics.

Like ``ros2 bag play``, without rosbag2: the stored CDR bytes go out as they are, with the
original timing or a rate factor (--rate 10), as fast as possible (--rate max), or paced by
another node's /clock (--follow-clock, for a lockstep virtual_patient). --clock publishes the
bag time on /clock. Put BAG first (``--clock`` takes an optional number). ROS arguments go
after --ros-args (e.g. ``--ros-args -r __ns:=/p1``). Progress goes to stderr; the count per
topic to stdout. SIGINT or SIGTERM stops the replay cleanly (exit 0); exit 3 when the
subscribers or graph asked for by --wait-for-subscribers/--wait-for-graph do not appear
in time. Workflows: docs/replay.md.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time

# ROS-free (the parser is built for every t1d-ap command, which must not load rclpy).
from t1d_ap.replay.options import DEFAULT_ACK_EVERY, DEFAULT_CLOCK_HZ, DEFAULT_DEPTH

HELP = 'replay a rosbag2 (MCAP or sqlite3) with its original timing, a rate, or /clock'

EXIT_TIMEOUT = 3


def parse_rate(text: str):
    """Return None for ``max`` or a rate factor > 0 (dimensionless)."""
    if text == 'max':
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected max or a number, got {text!r}') from None
    if not 0 < value < float('inf'):
        raise argparse.ArgumentTypeError(f'must be > 0, got {text!r}')
    return value


def add_arguments(p) -> None:
    """Add the replay flags."""
    p.add_argument('bag', metavar='BAG', help='bag directory (metadata.yaml) or .mcap/.db3 file')
    p.add_argument('--rate', type=parse_rate, default=1.0, metavar='R|max',
                   help='rate factor (default 1: original timing; 10: ten times faster) or '
                        'max: as fast as the subscribers acknowledge')
    p.add_argument('--clock', nargs='?', type=float, const=DEFAULT_CLOCK_HZ, default=None,
                   metavar='HZ', help='publish /clock from the bag time at HZ of wall time '
                   f'(default {DEFAULT_CLOCK_HZ:g}) and before each message')
    p.add_argument('--follow-clock', action='store_true',
                   help="pace by another node's /clock: the message at bag offset d goes out "
                        'when that clock reaches d (a lockstep virtual_patient)')
    p.add_argument('--coalesce', action='store_true',
                   help='with --follow-clock: only the newest due message of each topic per '
                        'clock tick')
    p.add_argument('--topics', nargs='+', default=[], metavar='TOPIC',
                   help='play only these topics (default: all)')
    p.add_argument('--remap', nargs='+', action='extend', default=[], metavar='FROM:=TO',
                   help='remap topics, e.g. heart_rate:=/p1/heart_rate')
    p.add_argument('--start-offset', type=float, default=0.0, metavar='SEC',
                   help='skip the first SEC seconds of the bag')
    p.add_argument('--loop', action='store_true', help='play again and again until stopped')
    p.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                   help='start once every topic has N matched subscribers (discovery takes '
                        'up to 3 s; what is sent before is lost)')
    p.add_argument('--wait-for-graph', nargs='+', action='extend', default=[],
                   metavar='TOPIC:PUBS:SUBS',
                   help='start once TOPIC has PUBS publishers and SUBS subscribers in the '
                        'graph, e.g. insulin/basal_rate:1:1 (a controller and its recorder)')
    p.add_argument('--wait-timeout', type=float, default=30.0, metavar='SEC',
                   help='limit of those waits (default 30 s; exit 3 when reached)')
    p.add_argument('--delay', type=float, default=0.0, metavar='SEC',
                   help='pause SEC seconds after those waits, before the first message')
    p.add_argument('--qos', choices=('reliable', 'best_effort'), default='reliable',
                   help='publisher reliability (default reliable)')
    p.add_argument('--depth', type=int, default=DEFAULT_DEPTH, metavar='N',
                   help=f'publisher history depth (default {DEFAULT_DEPTH})')
    p.add_argument('--ack-every', type=int, default=DEFAULT_ACK_EVERY, metavar='N',
                   help='with --rate max: wait for acknowledgements every N messages '
                        f'(default {DEFAULT_ACK_EVERY})')
    p.add_argument('--ack-timeout', type=float, default=10.0, metavar='SEC',
                   help='limit of each acknowledgement wait (default 10 s)')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.add_argument('--ros-args', nargs=argparse.REMAINDER, default=[], dest='ros_args',
                   help='ROS arguments (the rest of the command line)')


def options_from_args(args):
    """Return the :class:`t1d_ap.replay.options.ReplayOptions` of parsed arguments."""
    from t1d_ap.replay.options import ReplayOptions
    return ReplayOptions(
        rate=args.rate, clock_hz=args.clock, follow_clock=args.follow_clock,
        coalesce=args.coalesce, topics=tuple(args.topics), remaps=tuple(args.remap),
        start_offset_s=args.start_offset, loop=args.loop,
        wait_for_subscribers=args.wait_for_subscribers,
        wait_for_graph=tuple(args.wait_for_graph), wait_timeout_s=args.wait_timeout,
        delay_s=args.delay,
        best_effort=args.qos == 'best_effort', depth=args.depth, ack_every=args.ack_every,
        ack_timeout_s=args.ack_timeout)


def run(args) -> int:
    """Play the bag; print the count per topic."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from tqdm import tqdm

    from t1d_ap.replay.node import Replay, ReplayError
    from t1d_ap.replay.plan import BagPlan
    from t1d_ros.environment import REPLAY_HEARTBEAT_MS, use_fast_heartbeat

    options = options_from_args(args)
    use_fast_heartbeat(REPLAY_HEARTBEAT_MS)
    with BagPlan.open(args.bag, options) as plan:
        for note in plan.notes:
            print(f't1d-ap replay: note: {note}', file=sys.stderr)
        # Our own handlers, not rclpy's (which would shut the context down under the loop):
        # a signal asks the player to stop after the message in hand, so the counts printed
        # are exactly what went out.
        node: Replay | None = None
        caught: int | None = None  # the signal that stopped the player

        def stop(signum, frame):
            nonlocal caught
            caught = signum
            if node is None:
                raise KeyboardInterrupt
            node.request_stop()
        rclpy.init(args=['t1d-ap-replay', '--ros-args', *args.ros_args],
                   signal_handler_options=SignalHandlerOptions.NO)
        previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
        status = 0
        bar = tqdm(total=None if options.loop else plan.count, unit='msg', file=sys.stderr,
                   disable=True if args.no_progress else None, desc='replay')
        start = time.monotonic()
        try:
            node = Replay(plan, options)
            node.wait_until_ready()
            start = time.monotonic()
            node.play(progress=bar.update)
        except KeyboardInterrupt:  # a signal while the node was being created
            pass
        except ReplayError as exc:
            print(f't1d-ap replay: error: {exc}', file=sys.stderr)
            status = EXIT_TIMEOUT
        finally:
            bar.close()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            if node is not None:
                _summary(node, time.monotonic() - start, caught is not None)
                node.destroy_node()
            rclpy.try_shutdown()
    return status


def _summary(node, elapsed_s: float, interrupted: bool) -> None:
    counts = node.counts()
    total = sum(counts.values())
    how = 'interrupted after' if interrupted else 'replayed'
    print(f'{how} {total} messages in {elapsed_s:.2f} s', flush=True)
    skipped = node.skipped()
    for topic, n in counts.items():
        extra = f' ({skipped[topic]} coalesced away)' if topic in skipped else ''
        print(f'  {topic}: {n}{extra}', flush=True)
    if node.ack_timeouts:
        print(f'  acknowledgement timeouts: {node.ack_timeouts}', flush=True)
