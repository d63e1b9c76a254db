"""An adversarial publisher against the virtual patient's pump: nothing gets through the limits.

The patient runs alone in lockstep (no controller, its own heart-rate wait off), in a process of
its own; an adversary process floods every input topic with NaN, inf, negative and absurd values
and 1000 boluses a second. The patient must survive, refuse or clamp every value, count and
report them, and deliver no more than its limits allow.

No fixed waits: the child processes wait for their subscribers to match and for their samples
to be acknowledged; the test waits for their output. The sleeps left in the children make the
workload (the flood's pace, a controller that stays alive until it is killed); nothing waits
on their duration.
"""

import ast
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from t1d_ap.processes import child_environment

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ADVERSARY = textwrap.dedent('''
    import math, sys, time
    import rclpy
    import rclpy.duration
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64
    rclpy.init()
    node = rclpy.create_node('adversary')
    clock = [0.0]  # the patient's sim time, min
    node.create_subscription(Clock, '/clock',
                             lambda m: clock.__setitem__(0, m.clock.sec / 60.0), 10)
    topics = ['insulin/bolus', 'insulin/basal_rate', 'heart_rate', 'carbs', 'glucagon/bolus']
    # KEEP_ALL: the writer never overwrites an unacknowledged sample, so every sample sent
    # reaches the patient unless the patient itself drops it.
    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {t: node.create_publisher(Float64, t, qos) for t in topics}
    deadline = time.monotonic() + 20
    while any(p.get_subscription_count() == 0 for p in pubs.values()):
        rclpy.spin_once(node, timeout_sec=0.05)
        if time.monotonic() > deadline:
            sys.exit('no subscriber')
    bad = [float('nan'), float('inf'), -float('inf'), -1.0, 1e9, 1000.0, 400.0, 0.0]
    sent = loops = 0

    def publish(pub, value):
        global sent
        while True:                  # a full KEEP_ALL history refuses: wait for the reader
            try:
                pub.publish(Float64(data=value))
                sent += 1
                return
            except rclpy._rclpy_pybind11.RCLError:
                time.sleep(0.001)
    # Flood for argv[1] s of wall time, or until the patient is halfway (minute argv[2]), or
    # argv[3] samples, so that the rest of its run is left for the acknowledgements: on a
    # loaded machine a flood bounded by time alone outgrew what the patient could take before
    # its end (seen at load 7: "samples not acknowledged").
    end = time.monotonic() + float(sys.argv[1])
    while time.monotonic() < end and clock[0] < float(sys.argv[2]) and sent < int(sys.argv[3]):
        rclpy.spin_once(node, timeout_sec=0.0)
        loops += 1
        for value in bad:
            for topic, pub in pubs.items():
                publish(pub, value)
        for _ in range(50):          # the bolus flood: about 1000 a second
            publish(pubs['insulin/bolus'], 5.0)
        time.sleep(0.05)
    # Every sample acknowledged: it is in the patient's queue (KEEP_ALL: nothing dropped)...
    if not all(pub.wait_for_all_acked(rclpy.duration.Duration(seconds=30))
               for pub in pubs.values()):
        sys.exit('samples not acknowledged')
    rclpy.spin_once(node, timeout_sec=0.0)
    print(sent, loops, clock[0], flush=True)  # clock: acknowledged before the patient's end
    # ...but a writer that leaves takes its samples still queued there along (Fast DDS): stay
    # until the test, which has seen the patient finish, closes our stdin.
    sys.stdin.read()
    node.destroy_node()
    rclpy.shutdown()
''')

RECORDER = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64
    rclpy.init()
    node = rclpy.create_node('observer')
    delivered, bg, diags = [], [], {}
    node.create_subscription(Float64, 'pump/delivered', lambda m: delivered.append(m.data), 1000)
    node.create_subscription(Float64, 'bg', lambda m: bg.append(m.data), 1000)
    node.create_subscription(DiagnosticArray, '/diagnostics',
                             lambda m: diags.update((s.name, {v.key: v.value for v in s.values})
                                                    for s in m.status), 1000)
    # Until the patient's last report (sim minute 40, published as it exits) or the limit.
    end = time.monotonic() + float(sys.argv[1])
    while time.monotonic() < end and not any(
            d.get('sim_minute') == '40' for d in diags.values()):
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps({'delivered': delivered, 'bg': bg, 'diags': diags}))
''')


def test_adversarial_inputs_are_refused_clamped_counted_and_reported(tmp_path, ros_domain):
    import json
    env = child_environment(ros_domain, tmp_path / 'ros')
    max_basal, max_bolus, max_iob = 3.0, 4.0, 6.0
    patient = subprocess.Popen(
        [sys.executable, '-m', 'virtual_patient.node', '--ros-args',
         '-p', 'time_mode:=accelerated', '-p', 'speed:=120.0', '-p', 'duration_min:=40',
         '-p', f'max_basal_u_per_h:={max_basal}', '-p', f'max_bolus_u:={max_bolus}',
         '-p', f'max_iob_u:={max_iob}', '-p', 'sensor_noise:=false',
         '-p', 'hr_reliability:=reliable',
         '-p', "wait_for_graph:=['insulin/bolus:1:1', 'pump/delivered:1:1']"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    observer = subprocess.Popen([sys.executable, '-c', RECORDER, '60'], env=env,
                                stdout=subprocess.PIPE, text=True)
    adversary = subprocess.Popen([sys.executable, '-c', ADVERSARY, '14', '20', '6000'], env=env,
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        counted = adversary.stdout.readline()   # the flood is over and acknowledged
        log = patient.communicate(timeout=120)[0]
        adversary.communicate(timeout=30)       # closes its stdin: it may leave now
        sent, loops, acked_at_min = int(counted.split()[0]), int(counted.split()[1]), \
            float(counted.split()[2])
        seen = json.loads(observer.communicate(timeout=60)[0])
    finally:
        for proc in (patient, observer, adversary):
            if proc.poll() is None:
                proc.kill()
    assert patient.returncode == 0, log
    # Every sample sent was in the patient's queues while it still ran (else "acknowledged"
    # could mean "its reader is gone").
    assert acked_at_min < 40, f'the flood was acknowledged only at minute {acked_at_min}'
    assert sent > 2000
    delivered = np.array(seen['delivered'])
    assert len(delivered) >= 30 and np.all(np.isfinite(seen['bg']))
    # Per minute: basal at most max basal, plus boluses at most max bolus in all...
    assert delivered.max() <= max_basal + max_bolus * 60.0 + 1e-9
    assert delivered.max() > max_basal  # ...and the valid part of the flood was delivered
    # ...and insulin on board never above max IOB: over 40 min a bolus keeps at least
    # iob_fraction(40) of itself on board, so boluses can total at most max_iob / that.
    from t1d_common.insulin import ExponentialInsulin
    total_u = np.sum(delivered) / 60.0
    bolus_bound = max_iob / float(ExponentialInsulin().iob_fraction(40.0))
    assert total_u <= max_basal * 40 / 60.0 + bolus_bound + 1e-6
    assert total_u > 1.0  # the valid boluses of the flood did get through
    diags = seen['diags']
    assert {'virtual_patient/pump_bolus', 'virtual_patient/pump_basal'} <= set(diags)
    counts = {k: max(int(d.get(k, 0)) for d in diags.values())
              for k in ('bolus_refused', 'basal_refused', 'heart_rate_refused', 'carbs_refused',
                        'glucagon_refused')}
    # Reported on /diagnostics (rate-limited, and forced once more after the end-of-run drain).
    assert min(counts.values()) > 0, (counts, log[-3000:])
    assert 'done at minute 40' in log
    # No sample is lost: every bad value sent was seen and refused, those still queued at the
    # last minute included (8 bad heart rates, 4 bad boluses and 4 bad basal rates per round;
    # 0, 1e9 and 1000 are clamped or valid).
    final = ast.literal_eval(log.split('counts ')[1].split(', pump ')[0])
    pump = ast.literal_eval(log.split(', pump ')[1].strip().splitlines()[0])
    assert final['heart_rate_refused'] == 8 * loops
    assert pump['bolus_refused'] == 4 * loops and pump['basal_refused'] == 4 * loops
    # Carbs (0-300 g) refuse all eight values of a round; glucagon (0-1000 ug] takes 1000 and
    # 400 and refuses the other six.
    assert final['carbs_refused'] == 8 * loops, (final, loops)
    assert final['glucagon_refused'] == 6 * loops, (final, loops)
    assert 'still queued' not in log


CONTROLLER = textwrap.dedent('''
    import sys, time
    import rclpy
    import rclpy.duration
    from std_msgs.msg import Float64
    rclpy.init()
    node = rclpy.create_node('ap_controller')
    pub = node.create_publisher(Float64, 'insulin/basal_rate', 100)
    while pub.get_subscription_count() < 1:
        rclpy.spin_once(node, timeout_sec=0.05)
    pub.publish(Float64(data=0.0))   # suspend...
    # ...acknowledged: the patient has the command (reliable: resent until it has)...
    if not pub.wait_for_all_acked(rclpy.duration.Duration(seconds=30)):
        sys.exit('suspension not acknowledged')
    print('sent', flush=True)
    time.sleep(60)                   # ...and be SIGKILLed by the test (a workload, not a wait)
''')


def test_controller_killed_mid_trial_pump_falls_back_to_programmed_basal(tmp_path, ros_domain):
    """A controller that suspends and dies: the suspension expires after the command timeout
    (30 min) and the pump delivers the programmed basal again, with a diagnostic."""
    import json
    import signal
    env = child_environment(ros_domain, tmp_path / 'ros')
    patient = subprocess.Popen(
        [sys.executable, '-m', 'virtual_patient.node', '--ros-args',
         '-p', 'time_mode:=accelerated', '-p', 'speed:=300.0', '-p', 'duration_min:=60',
         '-p', 'sensor_noise:=false',
         '-p', "wait_for_graph:=['insulin/basal_rate:1:1', 'pump/delivered:1:1']"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    observer = subprocess.Popen([sys.executable, '-c', RECORDER.replace("'40'", "'60'"), '60'],
                                env=env, stdout=subprocess.PIPE, text=True)
    controller = subprocess.Popen([sys.executable, '-c', CONTROLLER], env=env,
                                  stdout=subprocess.PIPE, text=True)
    try:
        assert controller.stdout.readline().strip() == 'sent'
        controller.send_signal(signal.SIGKILL)
        log = patient.communicate(timeout=60)[0]
        seen = json.loads(observer.communicate(timeout=60)[0])
    finally:
        for proc in (patient, observer, controller):
            if proc.poll() is None:
                proc.kill()
    assert patient.returncode == 0, log
    delivered = np.array(seen['delivered'])
    from virtual_patient.params import get_patient
    programmed = get_patient('adult#001').basal_u_per_h
    zero = np.nonzero(delivered == 0.0)[0]
    assert len(zero) >= 25  # suspended for the 30-min command timeout (minus the start)...
    assert len(zero) <= 31
    after = delivered[zero[-1] + 1:]
    assert len(after) > 5 and np.allclose(after, programmed, atol=1e-3)  # ...then programmed
    assert 'virtual_patient/basal_expired' in seen['diags']
