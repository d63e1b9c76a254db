"""A controller that answers the first ``answers`` cgm samples or announcements, then stops.

Run by the trial as its controller (``controller_command``). Parameters: ``answers`` (default
3) and ``wait_for_subscribers`` (the trial's graph contract: subscribe to the inputs only once
the basal command has that many subscribers). Used by test_trial_outputs.py.
"""

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import Float64


class FallsSilent(Node):
    """Answer ``answers`` inputs with a basal of 1 U/h, then nothing."""

    def __init__(self):
        super().__init__('falls_silent')
        self.left = self.declare_parameter('answers', 3).value
        self.needed = self.declare_parameter('wait_for_subscribers', 0).value
        self.pub = self.create_publisher(Float64, 'insulin/basal_rate', 100)
        self.gate = self.create_timer(0.02, self.open_gate,
                                      clock=Clock(clock_type=ClockType.STEADY_TIME))

    def open_gate(self) -> None:
        """Subscribe to the inputs once the command has its subscribers."""
        if self.pub.get_subscription_count() >= self.needed:
            self.gate.cancel()
            self.create_subscription(Float64, 'cgm', self.on_input, 100)
            self.create_subscription(Float64, 'meal/announcement', self.on_input, 100)

    def on_input(self, msg) -> None:
        """Answer, while answers are left."""
        if self.left > 0:
            self.left -= 1
            self.pub.publish(Float64(data=1.0))


def main() -> None:
    """Spin the controller until the trial stops it."""
    rclpy.init()
    try:
        rclpy.spin(FallsSilent())
    except BaseException:  # noqa: B036  (a signal or a shutdown: leave quietly)
        pass


if __name__ == '__main__':
    main()
