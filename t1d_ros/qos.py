"""QoS profiles of the project's topics, and endpoints without rclpy's QoS-event handlers."""

from __future__ import annotations

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Commands and physiological signals between our nodes: reliable, deep enough for bursts.
#: On a writer the depth is also the window of repair: a sample a reader has not acknowledged
#: is gone once ``depth`` newer ones are published, and a lockstep trial publishes 300 (under
#: load) to 950 (quiet machine) a second on each per-minute topic. 5000 hold 5-15 s of it
#: (100 lost 35 samples of each per-minute topic to a recorder stopped for 0.5 s; 1000, 45 of
#: /exercise/state to one stopped for 2.5 s); a trial's recorder takes UDP, where nothing is
#: given up (t1d_ap.recorder). No cost measured on a lockstep day (x0.97 wall, x1.00 CPU
#: against 1000, BENCHMARKS.md).
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
#: Command inputs: a deep queue, so a burst of commands is served, not overwritten.
RELIABLE_INPUT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
#: Sensor input from third-party bridges: best effort is accepted too (a best-effort
#: subscription matches both reliable and best-effort publishers).
SENSOR_INPUT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                          reliability=ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.VOLATILE)
#: One message kept for late joiners (``patient/profile``, ``recorder/ready``).
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def input_qos(reliability: str) -> QoSProfile:
    """Return the input QoS for ``best_effort`` (sensor bridges) or ``reliable``."""
    if reliability not in ('best_effort', 'reliable'):
        raise ValueError(f'reliability {reliability!r}: use best_effort or reliable')
    return SENSOR_INPUT if reliability == 'best_effort' else RELIABLE_INPUT


def quiet_publisher(node, msg_type, topic, qos):
    """Create a publisher without rclpy's default QoS-event handlers.

    Each handler is one more waitable that every executor round walks through (rclpy's
    executor costs about 0.9 ms a round with the patient's 13 endpoints): for our internal
    topics, whose QoS we set on both ends, they buy nothing. Inputs from third-party bridges
    keep theirs, so a QoS mismatch there is still reported.
    """
    return node.create_publisher(msg_type, topic, qos, event_callbacks=PublisherEventCallbacks(
        use_default_callbacks=False))


def quiet_subscription(node, msg_type, topic, callback, qos):
    """Create a subscription without default QoS-event handlers (see quiet_publisher)."""
    return node.create_subscription(
        msg_type, topic, callback, qos,
        event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
