"""A user's own node: it publishes on cgm, so a trial in its domain would hear it.

Prints ``up`` once its node exists, then spins. It leaves at once on SIGTERM: rclpy's own
teardown can hang for many seconds under load (seen in CI), and the tests are about the
domain, not about that teardown. Used by test_trial_domain.py.
"""

import os
import signal

import rclpy
from std_msgs.msg import Float64


def main() -> None:
    """Create the node, say so, and spin until a signal."""
    signal.signal(signal.SIGTERM, lambda *_: os._exit(0))
    rclpy.init()
    node = rclpy.create_node('users_own_node')
    node.create_publisher(Float64, 'cgm', 10)
    print('up', flush=True)
    try:
        rclpy.spin(node)
    except BaseException:  # noqa: B036  (any way out is a way out)
        pass


if __name__ == '__main__':
    main()
