"""Import the modules named on the command line; say what that loaded and changed.

Usage: ``import_probe.py MODULE...``. Prints one JSON line: ``loaded``, which of rclpy,
matplotlib and matplotlib.pyplot the imports brought in, and ``env_changed``, whether they
changed ``os.environ``. Used by test_metrics.py and test_plugin.py.
"""

import importlib
import json
import os
import sys

WATCHED = ('rclpy', 'matplotlib', 'matplotlib.pyplot')


def main(argv) -> None:
    """Import and report (see the module docstring)."""
    before = dict(os.environ)
    for module in argv[1:]:
        importlib.import_module(module)
    print(json.dumps({'loaded': [m for m in WATCHED if m in sys.modules],
                      'env_changed': dict(os.environ) != before}))


if __name__ == '__main__':
    main(sys.argv)
