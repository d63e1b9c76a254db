"""Publish a known trial-like stream for the recorder: STEPS steps, then one /diagnostics.

Usage: ``steps_publisher.py STEPS CLOCK_RELIABILITY CLOCK_SUBSCRIPTIONS PAUSE_S [PID]``.
Step k (1..STEPS) publishes /clock = k s and /t/cgm = 100 + k / 2; every 10th step
/t/hypo/prediction = [k, k + 0.5, k + 1], every 25th /t/hypo/alert = (k % 50 == 0); PAUSE_S s
between steps. /clock has the given reliability and waits for that many subscriptions. Starts
once the recorder says (recorder/ready) that its side has matched every publisher. Once all
is acknowledged it SIGINTs process PID (if given: the recorder, while it may still be busy
with the backlog), prints ``done`` and stays until its stdin closes, so that best-effort
samples still in flight are not lost with the process. Used by test_recorder.py.
"""

import os
import signal
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Bool, Float64, Float64MultiArray


def main(argv) -> None:
    """Publish the steps (see the module docstring)."""
    steps, clock_rel, clock_subs, pause = int(argv[1]), argv[2], int(argv[3]), float(argv[4])
    signal_pid = int(argv[5]) if len(argv) > 5 else None
    rclpy.init()
    node = rclpy.create_node('publisher', namespace='/t')
    qos = QoSProfile(depth=1000)
    clock_qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy[clock_rel.upper()])
    pubs = {
        'cgm': (node.create_publisher(Float64, 'cgm', qos), 1),
        'pred': (node.create_publisher(Float64MultiArray, 'hypo/prediction', qos), 1),
        'alert': (node.create_publisher(Bool, 'hypo/alert', qos), 1),
        'diag': (node.create_publisher(DiagnosticArray, '/diagnostics', qos), 1),
        'clock': (node.create_publisher(Clock, '/clock', clock_qos), clock_subs),
    }
    ready = []
    node.create_subscription(Bool, 'recorder/ready', ready.append, QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    deadline = time.monotonic() + 15.0
    while any(p.get_subscription_count() < n for p, n in pubs.values()) or not ready:
        assert time.monotonic() < deadline, 'recorder never subscribed'
        rclpy.spin_once(node, timeout_sec=0.01)
    for k in range(1, steps + 1):
        clock = Clock()
        clock.clock.sec = k
        pubs['clock'][0].publish(clock)
        pubs['cgm'][0].publish(Float64(data=100.0 + k / 2))
        if k % 10 == 0:
            pubs['pred'][0].publish(Float64MultiArray(data=[float(k), k + 0.5, k + 1.0]))
        if k % 25 == 0:
            pubs['alert'][0].publish(Bool(data=k % 50 == 0))
        time.sleep(pause)   # the stream's pace (a workload, not a wait)
    status = DiagnosticStatus(level=DiagnosticStatus.WARN, name='publisher', message='done',
                              values=[KeyValue(key='steps', value=str(steps))])
    diag = DiagnosticArray(status=[status, DiagnosticStatus(name='other')])
    diag.header.stamp.sec = steps
    pubs['diag'][0].publish(diag)
    for name, (pub, _) in pubs.items():
        if name != 'clock' or clock_rel == 'reliable':
            assert pub.wait_for_all_acked(Duration(seconds=5)), name
    if signal_pid:
        os.kill(signal_pid, signal.SIGINT)
    print('done', flush=True)
    sys.stdin.read()
    node.destroy_node()
    rclpy.shutdown()


if __name__ == '__main__':
    main(sys.argv)
