"""Record what the virtual patient delivers, its BG and its diagnostics; print them as JSON.

Usage: ``observer.py SECONDS LAST_MINUTE``. Listens until the patient's last report (its
``sim_minute`` LAST_MINUTE, published as it exits) or SECONDS s, then prints ``seen
{"delivered": [...], "bg": [...], "diags": {status name: {key: value}}}``. Used by
test_safety.py.
"""

import json
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import Float64


def main(argv) -> None:
    """Listen (see the module docstring) and print what was heard."""
    seconds, last_minute = float(argv[1]), argv[2]
    rclpy.init()
    node = rclpy.create_node('observer')
    delivered, bg, diags = [], [], {}
    node.create_subscription(Float64, 'pump/delivered', lambda m: delivered.append(m.data),
                             1000)
    node.create_subscription(Float64, 'bg', lambda m: bg.append(m.data), 1000)
    node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: diags.update((s.name, {v.key: v.value for v in s.values}) for s in m.status),
        1000)
    end = time.monotonic() + seconds
    while time.monotonic() < end and not any(
            d.get('sim_minute') == last_minute for d in diags.values()):
        rclpy.spin_once(node, timeout_sec=0.05)
    print('seen', json.dumps({'delivered': delivered, 'bg': bg, 'diags': diags}), flush=True)


if __name__ == '__main__':
    main(sys.argv)
