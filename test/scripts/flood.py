"""Publish Float64 0, 1, ... on NAMESPACE/bg at RATE messages a second, for the recorder.

Usage: ``flood.py COUNT RATE NAMESPACE``. Starts once the recorder has matched (both sides:
our subscription count and its recorder/ready), paces the messages in batches of 30 and exits
0 once every one is acknowledged. Used by test_recorder.py.
"""

import sys
import time

import rclpy
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool, Float64


def main(argv) -> None:
    """Flood (see the module docstring)."""
    count, rate, namespace = int(argv[1]), float(argv[2]), argv[3]
    rclpy.init()
    node = rclpy.create_node('flood', namespace=namespace)
    pub = node.create_publisher(Float64, 'bg', QoSProfile(depth=1000))
    ready = []
    node.create_subscription(Bool, 'recorder/ready', ready.append, QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    deadline = time.monotonic() + 15.0
    while pub.get_subscription_count() < 1 or not ready:  # both sides of the match
        assert time.monotonic() < deadline, 'recorder never subscribed'
        rclpy.spin_once(node, timeout_sec=0.01)
    t0 = time.monotonic()
    for i in range(count):
        pub.publish(Float64(data=float(i)))
        if i % 30 == 29:   # the flood's pace, in batches (a workload, not a wait)
            time.sleep(max(0.0, t0 + (i + 1) / rate - time.monotonic()))
    assert pub.wait_for_all_acked(Duration(seconds=5))


if __name__ == '__main__':
    main(sys.argv)
