"""Feed a recorder that the test will SIGKILL, logging what the recorder has confirmed.

Usage: ``killed_recorder_feed.py LOG RATE``. Publishes /t/insulin/basal_rate = k / 1000
(k = 0, 1, ...) at RATE messages a second in bursts of 10, and one /t/bg per burst (a glucose
the report can use); after each burst, once the recorder has acknowledged it, appends ``k
wall_ns`` (k messages confirmed) to LOG. Runs until killed, or until an acknowledgement fails
to come. The replay's Fast DDS profile makes acknowledgements take milliseconds, not the
default 3-s heartbeat. Used by test_bag_repair.py.
"""

import sys
import time

import rclpy
from rclpy.duration import Duration
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64

from t1d_ros.environment import REPLAY_HEARTBEAT_MS, use_fast_heartbeat


def main(argv) -> None:
    """Feed (see the module docstring)."""
    log_path, rate = argv[1], float(argv[2])
    # Before the first node: Fast DDS reads the profile then.
    use_fast_heartbeat(REPLAY_HEARTBEAT_MS)
    rclpy.init()
    node = rclpy.create_node('killed_recorder_feed', namespace='/t')
    pub = node.create_publisher(Float64, 'insulin/basal_rate', QoSProfile(depth=1000))
    bg = node.create_publisher(Float64, 'bg', QoSProfile(depth=1000))
    deadline = time.monotonic() + 20.0
    while pub.get_subscription_count() < 1 or bg.get_subscription_count() < 1:
        assert time.monotonic() < deadline, 'recorder never subscribed'
        time.sleep(0.01)   # a poll of the match, under the deadline above
    k = 0
    t0 = time.monotonic()
    with open(log_path, 'w') as log:
        while k < 100000:
            for _ in range(10):
                pub.publish(Float64(data=k / 1000.0))
                k += 1
            bg.publish(Float64(data=120.0 + k / 1000.0))
            if not (pub.wait_for_all_acked(Duration(seconds=5.0))
                    and bg.wait_for_all_acked(Duration(seconds=5.0))):
                break
            log.write(f'{k} {time.time_ns()}\n')
            log.flush()
            time.sleep(max(0.0, t0 + k / rate - time.monotonic()))  # pacing, not a wait
    node.destroy_node()
    rclpy.shutdown()


if __name__ == '__main__':
    main(sys.argv)
