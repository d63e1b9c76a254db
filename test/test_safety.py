"""An adversarial publisher against the virtual patient's pump: nothing gets through the limits.

The patient runs alone in lockstep (no controller, its own heart-rate wait off), in a process of
its own; an adversary process floods every input topic with NaN, inf, negative and absurd values
and 1000 boluses a second. The patient must survive, refuse or clamp every value, count and
report them, and deliver no more than its limits allow.

No fixed waits: the child processes (test/scripts) wait for their subscribers to match and
for their samples to be acknowledged; the test waits, with deadlines, for their output. The
one sleep left in a child paces the flood; nothing waits on its duration.
"""

import ast
import json
import signal
import sys
from pathlib import Path

import numpy as np
import pytest

from t1d_common.insulin import ExponentialInsulin
from virtual_patient.params import get_patient

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SCRIPTS = Path(__file__).resolve().parent / 'scripts'


def _patient(procs, *params):
    """Start the virtual patient (accelerated, no sensor noise) with ``-p`` ``params``."""
    argv = [sys.executable, '-m', 'virtual_patient.node', '--ros-args',
            '-p', 'time_mode:=accelerated', '-p', 'sensor_noise:=false']
    for param in params:
        argv += ['-p', param]
    return procs.start('patient', argv)


def _seen(observer) -> dict:
    """Return what the observer script heard (it prints it as it leaves)."""
    assert observer.wait(60) == 0, observer.tail(20)
    return json.loads(observer.wait_for_line('seen ', 0).split(' ', 1)[1])


def test_adversarial_inputs_are_refused_clamped_counted_and_reported(procs):
    max_basal, max_bolus, max_iob = 3.0, 4.0, 6.0
    patient = _patient(procs, 'speed:=120.0', 'duration_min:=40',
                       f'max_basal_u_per_h:={max_basal}', f'max_bolus_u:={max_bolus}',
                       f'max_iob_u:={max_iob}', 'hr_reliability:=reliable',
                       "wait_for_graph:=['insulin/bolus:1:1', 'pump/delivered:1:1']")
    observer = procs.start('observer', [sys.executable, SCRIPTS / 'observer.py', 60, 40])
    adversary = procs.start('adversary', [sys.executable, SCRIPTS / 'adversary.py', 14, 20,
                                          6000], stdin=True)
    # The flood is over and acknowledged (20 s to match, 14 s of flood, 30 s of acks).
    counted = adversary.wait_for_line('acknowledged ', 120).split()
    patient.wait(120)
    log = patient.output()
    adversary.close_stdin()                   # it may leave now
    adversary.wait(30)
    sent, loops, acked_at_min = int(counted[1]), int(counted[2]), float(counted[3])
    seen = _seen(observer)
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


def test_controller_killed_mid_trial_pump_falls_back_to_programmed_basal(procs):
    """A controller that suspends and dies: the suspension expires after the command timeout
    (30 min) and the pump delivers the programmed basal again, with a diagnostic."""
    patient = _patient(procs, 'speed:=300.0', 'duration_min:=60',
                       "wait_for_graph:=['insulin/basal_rate:1:1', 'pump/delivered:1:1']")
    observer = procs.start('observer', [sys.executable, SCRIPTS / 'observer.py', 60, 60])
    controller = procs.start('controller', [sys.executable, SCRIPTS / 'suspending_controller.py'])
    controller.wait_for_line('sent', 60)
    controller.signal(signal.SIGKILL)
    patient.wait(60)
    log = patient.output()
    seen = _seen(observer)
    assert patient.returncode == 0, log
    delivered = np.array(seen['delivered'])
    programmed = get_patient('adult#001').basal_u_per_h
    zero = np.nonzero(delivered == 0.0)[0]
    assert len(zero) >= 25  # suspended for the 30-min command timeout (minus the start)...
    assert len(zero) <= 31
    after = delivered[zero[-1] + 1:]
    assert len(after) > 5 and np.allclose(after, programmed, atol=1e-3)  # ...then programmed
    assert 'virtual_patient/basal_expired' in seen['diags']
