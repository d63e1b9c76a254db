"""Flood every input topic of the virtual patient with bad values and 1000 boluses a second.

Usage: ``adversary.py SECONDS MINUTE SAMPLES``. Floods for SECONDS s of wall time, or until the
patient's clock reaches MINUTE (its halfway point), or SAMPLES samples, so that the rest of
its run is left for the acknowledgements: on a loaded machine a flood bounded by time alone
outgrew what the patient could take before its end (seen at load 7: "samples not
acknowledged"). Once every sample is acknowledged it prints ``acknowledged SENT ROUNDS
MINUTE`` and stays until its stdin closes: a writer that leaves takes its samples still queued
at the reader along (Fast DDS). Used by test_safety.py.
"""

import sys
import time

import rclpy
import rclpy.duration
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

TOPICS = ('insulin/bolus', 'insulin/basal_rate', 'heart_rate', 'carbs', 'glucagon/bolus')
BAD = (float('nan'), float('inf'), -float('inf'), -1.0, 1e9, 1000.0, 400.0, 0.0)
#: Longest a full history may refuse samples (the reader takes none), s.
FULL_HISTORY_S = 30.0


def publish(pub, value: float) -> None:
    """Publish ``value``; while the KEEP_ALL history is full, retry until the reader takes one."""
    deadline = time.monotonic() + FULL_HISTORY_S
    while True:
        try:
            pub.publish(Float64(data=value))
            return
        except rclpy._rclpy_pybind11.RCLError:
            if time.monotonic() > deadline:
                sys.exit(f'the history stayed full for {FULL_HISTORY_S:g} s')
            time.sleep(0.001)   # a poll of the history, under the deadline above


def main(argv) -> None:
    """Flood (see the module docstring) and report the counts."""
    seconds, last_minute, samples = float(argv[1]), float(argv[2]), int(argv[3])
    rclpy.init()
    node = rclpy.create_node('adversary')
    clock = [0.0]  # the patient's sim time, min
    node.create_subscription(Clock, '/clock',
                             lambda m: clock.__setitem__(0, m.clock.sec / 60.0), 10)
    # KEEP_ALL: the writer never overwrites an unacknowledged sample, so every sample sent
    # reaches the patient unless the patient itself drops it.
    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {t: node.create_publisher(Float64, t, qos) for t in TOPICS}
    deadline = time.monotonic() + 20
    while any(p.get_subscription_count() == 0 for p in pubs.values()):
        rclpy.spin_once(node, timeout_sec=0.05)
        if time.monotonic() > deadline:
            sys.exit('no subscriber')
    sent = rounds = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end and clock[0] < last_minute and sent < samples:
        rclpy.spin_once(node, timeout_sec=0.0)
        rounds += 1
        for value in BAD:
            for pub in pubs.values():
                publish(pub, value)
                sent += 1
        for _ in range(50):          # the bolus flood: about 1000 a second
            publish(pubs['insulin/bolus'], 5.0)
            sent += 1
        time.sleep(0.05)             # the flood's pace (a workload, not a wait)
    # Every sample acknowledged: it is in the patient's queue (KEEP_ALL: nothing dropped)...
    if not all(pub.wait_for_all_acked(rclpy.duration.Duration(seconds=30))
               for pub in pubs.values()):
        sys.exit('samples not acknowledged')
    rclpy.spin_once(node, timeout_sec=0.0)
    # The clock: acknowledged before the patient's end.
    print('acknowledged', sent, rounds, clock[0], flush=True)
    # ...but a writer that leaves takes its samples still queued there along: stay until the
    # test, which has seen the patient finish, closes our stdin.
    sys.stdin.read()
    node.destroy_node()
    rclpy.shutdown()


if __name__ == '__main__':
    main(sys.argv)
