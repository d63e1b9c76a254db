"""Nodes never die of a message, refuse what they cannot apply, and stamp inputs by when sent.

Real node processes over DDS, driven by a node in the test process; every wait is on a
condition (a message, a count, a process exit) with a deadline.
"""

import subprocess
import sys
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from ap_controller.controller import Controller
from ap_controller.node import ApController, CGM_RANGE_MGDL
from ap_controller.parameters import PARAMETERS
from ap_controller.stamping import InputTimes
from t1d_ap.processes import child_environment
from test_controller_node import Bench, benches as bench_group, DOMAIN, PATIENT, Peer, QOS, \
    WAIT_S

pytestmark = pytest.mark.ros

NODES = ('ap_controller.node', 'hr_publisher.node', 'virtual_patient.node')


@pytest.fixture
def benches(tmp_path):
    with bench_group(tmp_path) as make:
        yield make


def _clock(sec: int, nanosec: int = 0) -> Clock:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = sec, nanosec
    return msg


def _count(b: Bench, key: str) -> int:
    return b.diagnostic_count(key)


def _until(b, publish, predicate, timeout: float = WAIT_S) -> bool:
    """Publish (again and again) until ``predicate`` holds: /clock readers are best effort.

    A best-effort reader that has not matched the writer yet never gets the sample, and the
    writer cannot tell (it sees its side of the match only); repeating a /clock is harmless.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        publish()
        if b.spin_until(predicate, 0.05):
            return True
    return predicate()


# -- the controller: any clock, any value --------------------------------------------------

def test_controller_survives_any_clock_counts_and_reports_it(benches):
    b = benches(sim_time=True)
    b.set_clock(10.0)
    assert len(b.ask(b.pub_cgm, 120.0)) == 1
    # A negative time killed the node (rclpy's time source raised): refused now, and the
    # node's clock stays where it was.
    assert _until(b, lambda: b.pub_clock.publish(_clock(-60)),
                  lambda: _count(b, 'clock_refused') >= 1), b.output()
    refused = _count(b, 'clock_refused')
    assert _until(b, lambda: b.pub_clock.publish(_clock(5, 2_000_000_000)),  # nanosec >= 1e9
                  lambda: _count(b, 'clock_refused') > refused), b.output()
    assert len(b.ask(b.pub_cgm, 121.0)) == 1
    # The largest time a Clock holds (68 years), then back to minute 20: taken, the jump
    # back reported, and the node keeps answering.
    b.set_clock((2**31 - 1) / 60.0)
    assert len(b.ask(b.pub_cgm, 122.0)) == 1
    b.set_clock(20.0)
    assert b.spin_until(lambda: _count(b, 'clock_jumped_back') >= 1), b.output()
    assert len(b.ask(b.pub_cgm, 123.0)) == 1
    assert any('jumped back' in s.message for s in b.diagnostics)


@pytest.mark.parametrize('cgm', [1e308, CGM_RANGE_MGDL[1] + 0.5, CGM_RANGE_MGDL[0] - 0.5,
                                 -1e308])
def test_cgm_outside_the_sensor_range_is_refused_counted_and_answered(benches, cgm):
    b = benches()
    first = b.ask(b.pub_cgm, 200.0)
    # 1e308 drove the maximum basal before: now the basal in force, unchanged.
    assert b.ask(b.pub_cgm, cgm) == first
    assert b.spin_until(lambda: _count(b, 'rejected_cgm') == 1), b.output()
    assert any('rejected cgm' in s.message for s in b.diagnostics)
    # The range's own ends are readings (a sensor clips to them).
    assert len(b.ask(b.pub_cgm, CGM_RANGE_MGDL[0])) == 1
    assert len(b.ask(b.pub_cgm, CGM_RANGE_MGDL[1])) == 1
    assert _count(b, 'rejected_cgm') == 1


def test_absurd_meal_and_heart_rate_are_refused_counted_and_answered(benches):
    b = benches('exercise_strategy:=basal_reduction', 'reduction_timing:=heart_rate')
    first = b.ask(b.pub_cgm, 120.0)
    assert b.ask(b.pub_meal, 1e308) == first         # no bolus, no carbs on board
    assert b.boluses() == []
    refused = b.prime_heart_rate()
    for hr in (1e308, 500.0, 10.0):                  # outside 30-230 bpm
        b.publish(b.pub_hr, Float64(data=hr))
    assert b.spin_until(lambda: _count(b, 'rejected_heart_rate') == refused + 3), b.output()
    assert b.ask(b.pub_cgm, 120.0) == first          # no exercise read into them
    assert _count(b, 'rejected_meal') == 1


# -- parameters -----------------------------------------------------------------------------

#: How long one set_parameters request waits for its answer before it is sent again, s.
ANSWER_S = 5.0


def _set(b: Bench, node: str, *params):
    """Ask ``node`` to set ``params``; return its results.

    The request is sent again while no answer comes (setting the same values twice changes
    nothing): rmw_fastrtps drops a service's response when the client's response reader is
    not matched to the response writer within the writer's max_blocking_time (100 ms by
    default; ``__rmw_send_response``), which discovery on a loaded machine can exceed. Seen
    once in a fresh-clone test run: no answer in 60 s.
    """
    client = AsyncParameterClient(b.node, f'{b.ns}/{node}')
    assert b.spin_until(client.services_are_ready, WAIT_S), f'no parameter service of {node}'
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        future = client.set_parameters(list(params))
        if b.spin_until(future.done, min(ANSWER_S, deadline - time.monotonic())):
            return future.result().results
    raise AssertionError(f'no answer to set_parameters from {node} in {WAIT_S:g} s')


def test_controller_applies_live_safety_limits_and_refuses_the_rest(benches):
    b = benches()
    assert b.ask(b.pub_cgm, 120.0)
    [ok] = _set(b, 'ap_controller', Parameter('max_bolus_u', Parameter.Type.DOUBLE, 1.0))
    assert ok.successful, ok.reason
    b.ask(b.pub_meal, 60.0)                          # 6 U of carbs at CR 10: capped at 1 U
    assert b.boluses() == [pytest.approx(1.0)]
    for param in (Parameter('patient', Parameter.Type.STRING, 'adult#002'),
                  Parameter('target_mgdl', Parameter.Type.DOUBLE, 100.0),
                  Parameter('use_sim_time', Parameter.Type.BOOL, True)):
        [refused] = _set(b, 'ap_controller', param)
        assert not refused.successful and 'start-up' in refused.reason, param.name
    # Out of its declared range: refused by the range check.
    [refused] = _set(b, 'ap_controller', Parameter('max_bolus_u', Parameter.Type.DOUBLE, 500.0))
    assert not refused.successful
    b.ask(b.pub_meal, 60.0)
    assert b.boluses()[-1] == pytest.approx(1.0)     # the live value still holds


class _Other(Peer):
    """Another node (hr_publisher, virtual_patient) in its own process, plus a test node."""

    def __init__(self, tmp_path, module, *params):
        super().__init__(tmp_path, [sys.executable, '-m', module], params, 'robustness_test',
                         f'rob_{module.split(".")[0]}_')
        self.hr = []
        self.statuses = []
        self.pub_clock = self.node.create_publisher(Clock, '/clock', QOS)
        self.node.create_subscription(Float64, 'heart_rate', lambda m: self.hr.append(m.data),
                                      QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._diag, QOS)

    def _diag(self, msg):
        self.statuses += [s for s in msg.status if s.name.startswith(self.ns)]

    def count(self, key):
        return max((int(kv.value) for s in self.statuses for kv in s.values if kv.key == key),
                   default=0)


@pytest.fixture
def others(tmp_path):
    made = []

    def make(module, *params):
        o = _Other(tmp_path, module, *params)
        made.append(o)
        return o

    yield make
    for o in made:
        o.close()


def test_hr_publisher_and_patient_refuse_parameter_changes_they_cannot_apply(others):
    hr = others('hr_publisher.node')
    [refused] = _set(hr, 'hr_publisher', Parameter('hr_b_bpm', Parameter.Type.DOUBLE, 80.0))
    assert not refused.successful and 'start-up' in refused.reason
    vp = others('virtual_patient.node', 'time_mode:=realtime', 'duration_min:=0')
    [ok] = _set(vp, 'virtual_patient',
                Parameter('lockstep_timeout_s', Parameter.Type.DOUBLE, 9.0))
    assert ok.successful, ok.reason
    [refused] = _set(vp, 'virtual_patient',
                     Parameter('patient', Parameter.Type.STRING, 'adult#002'))
    assert not refused.successful and 'start-up' in refused.reason


# -- hr_publisher: any clock; a wall-clock publisher in a simulation ------------------------

def test_hr_publisher_survives_any_clock(others):
    o = others('hr_publisher.node', 'use_sim_time:=true', 'wait_for_subscribers:=1')
    # Its own /clock subscription opens once heart_rate is matched: two /clock readers.
    assert o.spin_until(lambda: o.pub_clock.get_subscription_count() >= 2, WAIT_S), o.output()
    assert _until(o, lambda: o.pub_clock.publish(_clock(0)), lambda: len(o.hr) == 1)
    assert _until(o, lambda: o.pub_clock.publish(_clock(-120)),      # killed the node before
                  lambda: o.count('clock_refused') >= 1), o.output()
    assert _until(o, lambda: o.pub_clock.publish(_clock(2**31 - 1)),  # 68 years: the noise
                  lambda: o.count('clock_jump_refused') >= 1), o.output()  # would fill RAM
    assert _until(o, lambda: o.pub_clock.publish(_clock(60)), lambda: len(o.hr) == 2)
    assert o.hr[1] == pytest.approx(70.0)                  # minute 1 at rest: still answering
    assert o.proc.returncode is None


def test_wall_clock_hr_publisher_in_a_simulation_exits_with_one_line(others):
    o = others('hr_publisher.node')                        # no use_sim_time
    assert o.spin_until(lambda: o.pub_clock.get_subscription_count() >= 1, WAIT_S), o.output()
    _until(o, lambda: o.pub_clock.publish(_clock(60)), lambda: o.proc.returncode is not None)
    assert o.proc.wait(20) == 2
    out = o.output()
    assert 'use_sim_time:=true' in out and 'Traceback' not in out
    line = [ln for ln in out.splitlines() if ln.startswith('hr_publisher: error:')]
    assert len(line) == 1, out


# -- a broken --params-file -------------------------------------------------------------------

@pytest.mark.parametrize('module', NODES)
@pytest.mark.parametrize('case, expected', [
    ('missing', 'no such file'), ('directory', 'is not a file'), ('yaml', 'params file'),
    ('string', 'expected a mapping'), ('no_section', 'ros__parameters'),
    ('bad_type', 'hr_b_bpm'),
])
def test_broken_params_file_ends_with_one_line_and_status_2(tmp_path, module, case, expected):
    contents = {
        'yaml': 'a: [unclosed\n', 'string': 'just a string\n',
        'no_section': 'ap_controller: {patient: adult#001}\n',
        'bad_type': '/**:\n  ros__parameters:\n    hr_b_bpm: fast\n',
    }
    path = tmp_path / 'params.yaml'
    if case == 'directory':
        path = tmp_path
    elif case in contents:
        path.write_text(contents[case])
    env = child_environment(DOMAIN, tmp_path / 'log')
    done = subprocess.run([sys.executable, '-m', module, '--ros-args', '--params-file',
                           str(path)], env=env, timeout=60, capture_output=True, text=True)
    assert done.returncode == 2, done.stderr
    assert 'Traceback' not in done.stderr and expected in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr


# -- determinism: the stamp of an input is when it was sent -----------------------------------

def test_input_times_settle_the_same_stamps_in_any_arrival_order():
    """A heart rate sent after /clock t is stamped t whether it arrives before or after it."""
    ms = 1_000_000
    events = [('clock', 1 * ms, 0), ('hr', 2 * ms, 70.0), ('cgm', 3 * ms, 120.0),
              ('clock', 4 * ms, 60_000_000_000), ('hr', 5 * ms, 71.0)]
    orders = [[0, 1, 2, 3, 4], [0, 2, 1, 3, 4], [0, 3, 1, 2, 4], [0, 1, 3, 4, 2]]
    results = []
    for order in orders:
        times = InputTimes()
        got = []
        for i in order:
            kind, wall, value = events[i]
            if kind == 'clock':
                got += [('hr', t, v) for t, v in times.add_clock(wall, value)]
            elif kind == 'hr':
                got += [('hr', t, v) for t, v in times.heart_rate(wall, value)]
            else:
                t, settled = times.stamp(wall)
                got += [('hr', s, v) for s, v in settled] + [('cgm', t, value)]
        results.append(sorted(got, key=repr))
    assert all(r == results[0] for r in results)
    assert ('hr', 0, 70.0) in results[0] and ('cgm', 0, 120.0) in results[0]
    # The last heart rate was sent after the last /clock: it waits for a later one.
    assert ('hr', 60_000_000_000, 71.0) not in results[0]


def _core_params():
    p = {name: default for name, default, *_ in PARAMETERS}
    p['patient'] = PATIENT.name
    return ApController._controller_params(p)


def test_controller_predictions_equal_the_cores_whatever_the_arrival_order(patient_graph):
    """The lockstep protocol with the real hr_publisher (its heart rate races the /clock).

    Before, a third of the heart rates were stamped a minute late and the predictions moved
    by up to 2.6 mg/dL between two runs; now every prediction equals, bit for bit, that of the
    controller core fed every input at its own minute. The graph (the plugin's
    ``patient_graph``): the patient, hr_publisher and ap_controller as processes; the
    controller hears ``/clock`` from the patient and the heart rate from another participant.
    """
    graph = patient_graph(with_controller=True, scenario={
        'duration_min': 90, 'seed': 7,
        'exercise': {'noise_sd_bpm': 3.0, 'bouts': [
            {'start_min': 20, 'duration_min': 30, 'rise_bpm': 50.0, 'ramp_up_min': 5.0,
             'ramp_down_min': 5.0}]}})
    graph.advance_to(90)
    cgm = {5 * k: v for k, v in enumerate(graph.messages('cgm'))}
    predictions = graph.wait_for('hypo/prediction', len(cgm))
    heart = dict(graph.stamped('heart_rate'))
    assert sorted(heart) == list(range(90)) and sorted(cgm) == list(range(0, 91, 5))
    declared = {name: default for name, default, *_ in PARAMETERS}
    declared.update(graph.parameters()['ap_controller']['ros__parameters'])
    core = Controller(ApController._controller_params(declared))
    expected = []
    for minute in range(91):
        if minute in heart:
            core.on_heart_rate(float(minute), heart[minute])
        if minute in cgm:
            cmd = core.on_cgm(float(minute), cgm[minute])
            expected.append([cgm[minute]] + [float(v) for v in cmd.prediction.bg_mgdl])
    assert max(heart.values()) > PATIENT.hr_b_bpm + 30     # the bout moved the predictor
    counted = {kv.key: kv.value for d in graph.messages('/diagnostics') for s in d.status
               if s.name.endswith('ap_controller') for kv in s.values
               if kv.key in ('late_heart_rate', 'late_cgm', 'clock_overtaken')}
    late = [k for k, v in counted.items() if int(v)]
    assert predictions == expected, f'mismatch (counted: {late})'
