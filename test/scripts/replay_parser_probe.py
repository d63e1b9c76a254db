"""Build the ``t1d-ap`` parser and parse ``replay bag --clock``; print the player's defaults.

Prints ``DEPTH ACK_EVERY CLOCK_HZ RCLPY_LOADED``: the parser of every command is built at
start-up, so it must take the replay's defaults without loading rclpy. Used by test_replay.py.
"""

import sys

from t1d_ap import cli


def main() -> None:
    """Parse and report (see the module docstring)."""
    args = cli.build_parser(cli._modules()).parse_args(['replay', 'bag', '--clock'])
    print(args.depth, args.ack_every, args.clock, 'rclpy' in sys.modules)


if __name__ == '__main__':
    main()
