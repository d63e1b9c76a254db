"""A controller that suspends the pump once and then hangs until it is killed.

Publishes ``insulin/basal_rate`` = 0 once the patient subscribes, prints ``sent`` once the
patient has acknowledged it (reliable: resent until it has), then waits for a signal: the test
SIGKILLs it, a controller dying mid-trial. Used by test_safety.py.
"""

import signal
import sys

import rclpy
import rclpy.duration
from std_msgs.msg import Float64


def main() -> None:
    """Suspend, report, and wait to be killed."""
    rclpy.init()
    node = rclpy.create_node('ap_controller')
    pub = node.create_publisher(Float64, 'insulin/basal_rate', 100)
    while pub.get_subscription_count() < 1:
        rclpy.spin_once(node, timeout_sec=0.05)
    pub.publish(Float64(data=0.0))   # suspend...
    if not pub.wait_for_all_acked(rclpy.duration.Duration(seconds=30)):
        sys.exit('suspension not acknowledged')
    print('sent', flush=True)
    signal.pause()                   # ...and be SIGKILLed by the test


if __name__ == '__main__':
    main()
