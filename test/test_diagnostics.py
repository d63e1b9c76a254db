"""Counted problems are logged through rclpy without ever raising (t1d_ros.diagnostics)."""

import pytest
import rclpy.logging

from t1d_ros.diagnostics import log_counted

pytestmark = pytest.mark.ros  # rclpy's logging, no node and no DDS


class _Node:
    """What log_counted needs of a node: one logger, the same object on every call."""

    def __init__(self, name):
        self._logger = rclpy.logging.get_logger(name)

    def get_logger(self):
        return self._logger


def test_a_counted_warning_then_a_counted_error_both_log():
    """rclpy refuses a second severity from one call site (ValueError): seen in CI, where a
    controller that had logged a rejected meal died when it then logged a callback error."""
    node = _Node('t1d_test_log_counted')
    for n in (1, 100, 1):
        log_counted(node, n, 'a warning')
        log_counted(node, n, 'an error', error=True)
