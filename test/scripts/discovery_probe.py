"""Check that importing the node shells leaves DDS discovery alone and run_node sets it.

Usage: ``discovery_probe.py VARIABLE`` (ROS_AUTOMATIC_DISCOVERY_RANGE). Clears VARIABLE,
imports the shells and prints ``after import: VALUE``; then runs the virtual patient's main
with ``rclpy.init`` replaced by a probe that prints ``at init: VALUE`` and raises
RuntimeError('probe'): run_node must end with one line and status 2, as on a bad argument.
Used by test_node_parameters.py.
"""

import os
import sys

VARIABLE = sys.argv[1]
os.environ.pop(VARIABLE, None)   # before anything of ours or of ROS is imported

import rclpy  # noqa: E402
import t1d_ros.run  # noqa: E402
import virtual_patient.node  # noqa: E402, I100
import ap_controller.node  # noqa: E402, F401, I100
import hr_publisher.node  # noqa: E402, F401
import t1d_ap.recorder  # noqa: E402, F401


def init(*args, **kwargs):
    """Stand in for rclpy.init: print the variable, then fail."""
    print('at init:', os.environ.get(VARIABLE))
    raise RuntimeError('probe')


def main() -> int:
    """Report the variable after the imports, then run the patient's main; return its status."""
    print('after import:', os.environ.get(VARIABLE))
    rclpy.init = init
    return t1d_ros.run.run_node(virtual_patient.node.VirtualPatient, ['vp'])


if __name__ == '__main__':
    raise SystemExit(main())
