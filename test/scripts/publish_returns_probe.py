"""Probe whether a message is queued at a subscriber of the same process when publish() returns.

Two nodes of one process, a controller publishing a bolus then a basal and a patient taking
each from its queue right after: prints how many of 200 pairs were both there (the premise of
the single-process mode's zero lockstep grace). Argument: the ROS domain id. Used by
test_single_process.py.
"""

import sys

import rclpy
from std_msgs.msg import Float64

from t1d_ap.testing.processes import wait_until
from t1d_ros.qos import RELIABLE, RELIABLE_INPUT
from t1d_ros.run import take_one


def main() -> None:
    """Publish 200 pairs; print the count taken at once."""
    rclpy.init(domain_id=int(sys.argv[1]))
    pub_node, sub_node = rclpy.create_node('controller'), rclpy.create_node('patient')
    bolus = pub_node.create_publisher(Float64, 'insulin/bolus', RELIABLE)
    basal = pub_node.create_publisher(Float64, 'insulin/basal_rate', RELIABLE)
    subs = [sub_node.create_subscription(Float64, t, lambda m: None, RELIABLE_INPUT)
            for t in ('insulin/bolus', 'insulin/basal_rate')]
    wait_until(lambda: min(bolus.get_subscription_count(),
                           basal.get_subscription_count()) >= 1, 20, 'the match')
    got = []
    for i in range(200):
        bolus.publish(Float64(data=float(i)))
        basal.publish(Float64(data=float(i) + 0.5))
        got.append([None if (m := take_one(s)) is None else m[0].data for s in subs])
    print(sum(g == [float(i), i + 0.5] for i, g in enumerate(got)))


if __name__ == '__main__':
    main()
