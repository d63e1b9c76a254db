"""One trial executor, three nodes: a callback error is contained by the node that raised it.

Prints the callback-error counts of the failing and of another node with the error reported,
then, after a ConfigurationError in a callback, ``ended: <node> <message> <rounds seen>``.
Argument: the ROS domain id. Used by test_single_process.py.
"""

import sys

import rclpy
from std_msgs.msg import Float64

from t1d_ap.single_process import trial_executor
from t1d_ap.testing.processes import wait_until
from t1d_ros.errors import ConfigurationError
from t1d_ros.qos import RELIABLE
from t1d_ros.run import spin_once


def main() -> None:
    """Raise a bug, then a refusal, in one node's callback; print what each did."""
    rclpy.init(domain_id=int(sys.argv[1]))
    talker, bad, good = (rclpy.create_node(n) for n in ('talker', 'bad', 'good'))
    reported: list = []
    bad.report_callback_error = reported.append
    pub = talker.create_publisher(Float64, 'x', RELIABLE)
    seen: list = []

    def fail(msg):
        if msg.data > 1.0:
            raise ConfigurationError('refused')
        raise ZeroDivisionError('bug')
    bad.create_subscription(Float64, 'x', fail, RELIABLE)
    good.create_subscription(Float64, 'x', lambda m: seen.append(m.data), RELIABLE)
    rounds: list = []
    executor = trial_executor(lambda: rounds.append(1))
    for node in (talker, bad, good):
        executor.add_node(node)
    wait_until(lambda: pub.get_subscription_count() >= 2, 20, 'the match')
    pub.publish(Float64(data=1.0))

    def served():
        # Contained by its own node, not the caller; the executor's nodes are a set, so
        # either subscriber may come first.
        assert spin_once(executor, talker, 0.05)
        return bool(seen and reported)
    wait_until(served, 20, 'both subscribers served')
    print(bad.callback_errors, getattr(talker, 'callback_errors', 0), repr(reported[0]))
    pub.publish(Float64(data=2.0))
    try:
        for _ in range(100):
            spin_once(executor, talker, 0.05)
    except ConfigurationError as exc:
        print('ended:', exc.node_name, exc, len(rounds) > 0)


if __name__ == '__main__':
    main()
