"""``/diagnostics``: statuses, and a node's counted problems reported at a bounded rate."""

from __future__ import annotations

import math
import time
from collections import Counter

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock
from rclpy.clock_type import ClockType

from t1d_ros.qos import quiet_publisher, RELIABLE

#: DiagnosticStatus levels as ints (the message constants are bytes).
OK, WARN, ERROR = 0, 1, 2


def status(node_name: str, level: int, message: str, **values) -> DiagnosticStatus:
    """Return a DiagnosticStatus; ``level`` is DiagnosticStatus.OK/WARN/... or its int value."""
    level = level if isinstance(level, bytes) else bytes([level])
    return DiagnosticStatus(level=level, name=node_name, message=message,
                            hardware_id='t1d_exercise_ap',
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


def diagnostic_array(node, statuses) -> DiagnosticArray:
    """Return a DiagnosticArray stamped with the node's clock."""
    msg = DiagnosticArray()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.status = list(statuses)
    return msg


def log_counted(node, n: int, message: str, error: bool = False) -> None:
    """Log the first and every 100th occurrence of a problem: a flood must not flood the log."""
    if n == 1 or n % 100 == 0:
        # Two call sites, not one call of a chosen method: rclpy keys a logging context by its
        # caller's line and raises ValueError when one line logs at a second severity, which
        # killed a controller that had logged a counted warning and then a counted error.
        if error:
            node.get_logger().error(f'{message} (x{n})')
        else:
            node.get_logger().warning(f'{message} (x{n})')


class Reporter:
    """Counted problems of a node: logged (first, every 100th) and on /diagnostics.

    Reports go out at most every ``period_s`` of wall time (a steady timer publishes what is
    pending), like a diagnostic_updater: a flood of bad input is not a flood of reports.
    """

    def __init__(self, node, period_s: float = 0.5):
        self.node = node
        self.counts: Counter = Counter()
        self.period_s = period_s
        self._pending: dict = {}
        self._sent = -math.inf
        self._name = node.get_fully_qualified_name()
        self._pub = quiet_publisher(node, DiagnosticArray, '/diagnostics', RELIABLE)
        node.create_timer(period_s, self.flush, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def problem(self, key: str, message: str, level: int = WARN, count: bool = True) -> None:
        """Count (unless ``count`` is False: counted by the caller) and report a problem."""
        if count:
            self.counts[key] += 1
        log_counted(self.node, self.counts[key] or 1, message, error=level >= ERROR)
        self._pending[key] = (level, message)
        if time.monotonic() - self._sent >= self.period_s:
            self.flush()

    def flush(self) -> None:
        """Publish the pending reports (one status each, with every count)."""
        if not self._pending:
            return
        counts = dict(sorted(self.counts.items()))
        statuses = [status(self._name, level, message, problem=key, **counts)
                    for key, (level, message) in self._pending.items()]
        self._pending.clear()
        self._sent = time.monotonic()
        try:
            self._pub.publish(diagnostic_array(self.node, statuses))
        except Exception as exc:  # noqa: BLE001 (a failed report must not stop the node)
            self.node.get_logger().error(f'diagnostics failed: {exc!r}')
