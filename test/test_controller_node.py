"""The ap_controller node in its own process, driven over topics by a node in the test process.

No fixed sleeps: every publication waits until the node's subscription has matched the test's
publisher, and every check waits, with a deadline, for a message (an answer, a diagnostic).
The node starts with ``wait_for_subscribers:=1``: it subscribes to its inputs only once its
commands have a matched subscriber, so an answer is never lost to the node's own writer not
having matched the test's reader yet (the test sees only its own side of a match).
"""

import contextlib
import itertools
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Bool, Float32, Float64, Float64MultiArray

from t1d_ap.processes import child_environment, DomainReservation
from t1d_ap.testing.processes import poll_until, Proc
from virtual_patient.params import get_patient

pytestmark = pytest.mark.ros

# A domain reserved for this test worker's lifetime, so parallel trials never share it (the
# conftest has set the environment: loopback DDS, ints in float fields are errors).
_RESERVATION = DomainReservation()
DOMAIN = _RESERVATION.domain_id
PATIENT = get_patient('adult#001')
QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
#: Deadline of a wait on the node (matching, an answer), s: generous, since a wait ends as soon
#: as its condition holds, and on a loaded 2-core machine (load 9 seen) matching took > 15 s.
WAIT_S = 60.0
_names = itertools.count()


def _executable() -> str:
    local = Path(sys.executable).parent / 'ap_controller'
    return str(local) if local.exists() else (shutil.which('ap_controller') or 'ap_controller')


class Peer:
    """A node under test in its own process, and a node of the test process in its namespace.

    ``argv`` starts the node (``--ros-args`` and ``-p`` ``params`` are added); the namespace
    is our own, since other tests may share the domain id.
    """

    def __init__(self, log_dir: Path, argv: list, params, test_node: str, prefix: str):
        self.ns = f'/{prefix}{os.getpid()}_{next(_names)}'
        args = [arg for p in params for arg in ('-p', p)]
        self.proc = Proc(self.ns[1:], [*argv, '--ros-args', '-r', f'__ns:={self.ns}', *args],
                         child_environment(DOMAIN, log_dir / 'ros'), log_dir)
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN)
        self.node = rclpy.create_node(test_node, namespace=self.ns, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def _spin(self):
        assert self.proc.returncode is None, f'node exited: {self.output()}'
        self.executor.spin_once(timeout_sec=0.02)

    def spin_until(self, predicate, timeout: float = 8.0) -> bool:
        """Spin the test node until ``predicate()`` or ``timeout`` s; return the predicate."""
        return poll_until(predicate, timeout, self._spin)

    def output(self) -> str:
        """Return the node's output so far."""
        return self.proc.output()

    def close(self):
        """Leave the domain, then stop the node (SIGTERM; SIGKILL if it is still there)."""
        try:
            self.node.destroy_node()
            rclpy.try_shutdown(context=self.ctx)
        finally:
            self.proc.stop()


class Bench(Peer):
    """ap_controller under test and a test-side node that talks to it."""

    def __init__(self, log_dir: Path, *params: str, hr_type=Float64, sim_time: bool = False):
        super().__init__(log_dir, [_executable()], [
            'patient:=adult#001', f'use_sim_time:={str(sim_time).lower()}',
            'wait_for_subscribers:=1', *params], 'controller_test', 'apc')
        self.received = []   # (topic, value, source timestamp ns), in arrival order
        self.diagnostics = []
        # (header stamp: the node's clock, source timestamp: wall) of the node's reports, ns
        self.diag_stamps = []
        n = self.node
        self.pub_cgm = n.create_publisher(Float64, 'cgm', QOS)
        self.pub_meal = n.create_publisher(Float64, 'meal/announcement', QOS)
        self.pub_hr = n.create_publisher(hr_type, 'heart_rate', QOS)
        self.pub_clock = n.create_publisher(Clock, '/clock', QOS) if sim_time else None
        self.subs = [
            n.create_subscription(Float64, 'insulin/bolus',
                                  lambda m, i: self._got('bolus', m, i), QOS),
            n.create_subscription(Float64, 'insulin/basal_rate',
                                  lambda m, i: self._got('basal', m, i), QOS),
            n.create_subscription(DiagnosticArray, '/diagnostics', self._got_diag, QOS),
        ]
        # The predictor's and the predictive strategy's outputs, in the same arrival record.
        self.extra = [
            n.create_subscription(Float64MultiArray, 'hypo/prediction',
                                  lambda m, i: self._got_array('prediction', m, i), QOS),
            n.create_subscription(Bool, 'hypo/alert', lambda m, i: self._got('alert', m, i),
                                  QOS),
            n.create_subscription(Float64, 'carbs/recommendation',
                                  lambda m, i: self._got('recommendation', m, i), QOS),
            n.create_subscription(Float64, 'carbs', lambda m, i: self._got('carbs', m, i), QOS),
            n.create_subscription(Float64, 'glucagon/bolus',
                                  lambda m, i: self._got('glucagon', m, i), QOS),
        ]
        self.layouts = []

    def _got(self, topic, msg, info):
        self.received.append((topic, msg.data, info['source_timestamp']))

    def _got_array(self, topic, msg, info):
        self.layouts.append([(d.label, d.size, d.stride) for d in msg.layout.dim])
        self.received.append((topic, list(msg.data), info['source_timestamp']))

    def wait_extra(self, topics):
        """Wait until the node's publishers of ``topics`` are matched."""
        subs = [s for s in self.extra if s.topic_name.split('/')[-1] in topics
                or s.topic_name.endswith(tuple(topics))]
        ok = self.spin_until(lambda: all(s.get_publisher_count() > 0 for s in subs), WAIT_S)
        assert ok, f'no publisher of {topics}: {self.output()}'

    def published_order(self):
        """Return the topics received so far in the order they were published."""
        return [topic for topic, _, _ in sorted(self.received, key=lambda r: r[2])]

    def topic(self, name):
        return [v for topic, v, _ in self.received if topic == name]

    def _got_diag(self, msg, info):
        mine = f'{self.ns}/ap_controller'
        statuses = [s for s in msg.status if s.name == mine]
        if statuses:
            self.diagnostics += statuses
            self.diag_stamps.append((msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                                     info['source_timestamp']))

    def wait_matched(self, hr: bool = True):
        pubs = [self.pub_cgm, self.pub_meal] + ([self.pub_hr] if hr else [])
        pubs += [self.pub_clock] if self.pub_clock else []
        ok = self.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs)
                             and all(s.get_publisher_count() > 0 for s in self.subs), WAIT_S)
        assert ok, f'no match with the node: {self.output()}'

    def publish(self, publisher, msg):
        """Publish once ``publisher`` has a matched subscriber (nothing is lost to discovery)."""
        ok = self.spin_until(lambda: publisher.get_subscription_count() > 0, WAIT_S)
        assert ok, f'no subscriber on {publisher.topic_name}: {self.output()}'
        publisher.publish(msg)

    def set_clock(self, t_min: float):
        """Publish /clock = ``t_min`` and wait until the node's clock has it.

        /clock has no answer, and a message sent right after it on another topic can overtake
        it. A NaN announcement is refused, reported on /diagnostics stamped with the node's
        clock, and answered: probe until a report carries ``t_min`` (the probe's answer is
        left out of the record).
        """
        msg = Clock()
        msg.clock.sec = int(t_min * 60)
        wanted = msg.clock.sec * 10**9
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            # Again at every probe: the node's /clock reader is best effort, and one that has
            # not matched our writer yet drops the sample for good (repeating it is harmless).
            self.publish(self.pub_clock, msg)
            reports = len(self.diag_stamps)
            self.publish(self.pub_meal, Float64(data=float('nan')))
            assert self.spin_until(lambda: len(self.diag_stamps) > reports
                                   and self._answer_after(self.diag_stamps[-1][1]) is not None,
                                   WAIT_S), f'no answer to the probe: {self.output()}'
            # The probe's answer is the first basal sent after its report (a stale basal the
            # node's timer sent meanwhile stays in the record).
            del self.received[self._answer_after(self.diag_stamps[-1][1])]
            if self.diag_stamps[-1][0] >= wanted:
                return
        raise AssertionError(f'the node never took /clock {t_min} min')

    def _answer_after(self, source_ns: int):
        later = [(r[2], i) for i, r in enumerate(self.received)
                 if r[0] == 'basal' and r[2] > source_ns]
        return min(later)[1] if later else None

    def prime_heart_rate(self) -> int:
        """Publish NaN heart rates until the node reports one refused; return the count.

        The node's heart_rate reader is best effort: until it has matched our writer (the
        writer cannot tell), a sample is dropped for good. Once one is reported, the link is
        up. Do it before the first /clock (with sim time a heart rate then waits for none).
        """
        key = 'rejected_heart_rate'
        before = self.diagnostic_count(key)
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            self.publish(self.pub_hr, self.pub_hr.msg_type(data=float('nan')))
            if self.spin_until(lambda: self.diagnostic_count(key) > before, 0.05):
                return self.diagnostic_count(key)
        raise AssertionError(f'no heart rate reached the node: {self.output()}')

    def diagnostic_count(self, key: str) -> int:
        """Return the largest value of ``key`` the node has reported on /diagnostics."""
        return max((int(kv.value) for s in self.diagnostics for kv in s.values
                    if kv.key == key), default=0)

    def basals(self):
        return [v for topic, v, _ in self.received if topic == 'basal']

    def boluses(self):
        return [v for topic, v, _ in self.received if topic == 'bolus']

    def ask(self, publisher, value: float, answers: int = 1):
        """Publish ``value`` and wait for ``answers`` more basal messages; return them.

        A stale-CGM basal the node's timer sends meanwhile would count as an answer: tests with
        gaps longer than ``stale_cgm_min`` between inputs raise it.
        """
        before = len(self.basals())
        self.publish(publisher, publisher.msg_type(data=value))
        # An extra answer to this input would come before the answer to the next one (one
        # writer, one topic, in order): the next ask() returns it, and the test sees it.
        assert self.spin_until(lambda: len(self.basals()) >= before + answers, WAIT_S), (
            f'no answer to {value}: {self.output()}')
        return self.basals()[before:]


@contextlib.contextmanager
def benches(tmp_path):
    """Yield ``make(*params, **kwargs)``: a started, matched :class:`Bench`; each one is
    closed at the end and must exit 0."""
    made = []

    def make(*params, **kwargs):
        b = Bench(tmp_path, *params, **kwargs)
        made.append(b)
        b.wait_matched()
        return b

    yield make
    for b in made:
        b.close()
        assert b.proc.returncode == 0, f'node exit status {b.proc.returncode}:\n{b.proc.tail(20)}'


@pytest.fixture
def bench_factory(tmp_path):
    with benches(tmp_path) as make:
        yield make


def test_meal_announcement_gets_the_bolus_first_then_the_basal(bench_factory):
    b = bench_factory()
    assert b.ask(b.pub_cgm, 120.0) == [pytest.approx(PATIENT.basal_u_per_h, abs=1e-9)]
    assert b.ask(b.pub_meal, 60.0) == [pytest.approx(PATIENT.basal_u_per_h, abs=1e-9)]
    # In publication order (source timestamps: topics are not ordered between them on
    # arrival, and hypo/prediction and hypo/alert of the cgm answer are in the record too).
    bolus, basal = sorted(b.received, key=lambda r: r[2])[-2:]
    assert bolus[0] == 'bolus' and basal[0] == 'basal'
    # At target with the programmed basal running, IOB is 0: the bolus is 60 g / CR.
    assert bolus[1] == pytest.approx(60.0 / PATIENT.cr_g_per_u, abs=1e-9)
    assert b.ask(b.pub_meal, 0.0) == [pytest.approx(PATIENT.basal_u_per_h, abs=1e-9)]
    assert len(b.boluses()) == 1                      # no bolus message for 0 U


def test_one_answer_per_cgm_sample_high_raises_low_suspends(bench_factory):
    b = bench_factory()
    high = b.ask(b.pub_cgm, 250.0)
    assert len(high) == 1 and high[0] > PATIENT.basal_u_per_h
    assert b.ask(b.pub_cgm, 260.0) != []
    low = b.ask(b.pub_cgm, 60.0)
    assert low == [0.0]
    assert b.ask(b.pub_meal, 0.0) == [0.0]           # after any stray answer to the CGMs
    assert len(b.basals()) == 4 and b.boluses() == []
    assert b.spin_until(lambda: any('suspend' in s.message for s in b.diagnostics))


@pytest.mark.parametrize('bad', [float('nan'), -5.0, float('inf')])
def test_invalid_cgm_is_refused_reported_and_still_answered(bench_factory, bad):
    b = bench_factory()
    first = b.ask(b.pub_cgm, 200.0)
    assert b.ask(b.pub_cgm, bad) == first             # the basal in force, unchanged
    assert b.spin_until(lambda: any('rejected cgm' in s.message for s in b.diagnostics))
    counts = {kv.key: kv.value for kv in b.diagnostics[-1].values}
    assert counts['rejected_cgm'] == '1'
    assert b.ask(b.pub_meal, float('nan')) == first   # a bad announcement: answered, no bolus
    assert b.boluses() == []
    assert len(b.ask(b.pub_cgm, 120.0)) == 1          # still alive and answering


def test_float32_heart_rate_is_accepted_and_drives_the_basal_reduction(bench_factory):
    b = bench_factory('hr_msg_type:=Float32', 'exercise_strategy:=basal_reduction',
                      'reduction_timing:=heart_rate', hr_type=Float32)
    assert b.pub_hr.get_subscription_count() == 1     # the types match
    refused = b.prime_heart_rate()                    # a NaN: refused and reported
    assert b.ask(b.pub_cgm, 120.0) == [pytest.approx(PATIENT.basal_u_per_h, abs=1e-9)]
    b.publish(b.pub_hr, Float32(data=150.0))
    # A bad heart rate after it: once its rejection is reported, the 150 bpm (same topic,
    # before it) has been taken.
    b.publish(b.pub_hr, Float32(data=float('nan')))
    assert b.spin_until(lambda: b.diagnostic_count('rejected_heart_rate') > refused)
    assert b.ask(b.pub_cgm, 120.0) == [pytest.approx(0.5 * PATIENT.basal_u_per_h, abs=1e-6)]


def test_open_loop_answers_with_the_programmed_basal(bench_factory):
    b = bench_factory('closed_loop:=false')
    assert b.ask(b.pub_cgm, 300.0) == [pytest.approx(PATIENT.basal_u_per_h, abs=1e-9)]
    assert b.ask(b.pub_cgm, 60.0) == [pytest.approx(PATIENT.basal_u_per_h, abs=1e-9)]


def test_sim_time_minutes_drive_the_scheduled_reduction(bench_factory):
    # No stale-CGM basal between the samples (44 min apart): it would come out of band.
    b = bench_factory('exercise_strategy:=basal_reduction', 'exercise_start_min:=60.0',
                      'exercise_duration_min:=45.0', 'stale_cgm_min:=120.0', sim_time=True)
    programmed = pytest.approx(PATIENT.basal_u_per_h, abs=1e-9)
    reduced = pytest.approx(0.5 * PATIENT.basal_u_per_h, abs=1e-9)
    for t_min, expected in ((55.0, programmed), (60.0, reduced), (104.0, reduced),
                            (105.0, programmed)):
        b.set_clock(t_min)
        assert b.ask(b.pub_cgm, 120.0) == [expected], t_min


def test_stale_cgm_falls_back_to_the_programmed_basal(bench_factory):
    b = bench_factory('stale_cgm_min:=0.02', 'stale_check_period_s:=0.2')
    assert b.ask(b.pub_cgm, 300.0)[0] > PATIENT.basal_u_per_h
    assert b.spin_until(lambda: len(b.basals()) >= 2)
    assert b.basals()[1] == pytest.approx(PATIENT.basal_u_per_h, abs=1e-9)
    assert b.spin_until(lambda: any('stale' in s.message for s in b.diagnostics))
    # Three more stale checks (each reported with its count), and still no new basal.
    checks = b.diagnostic_count('stale_checks')
    assert b.spin_until(lambda: b.diagnostic_count('stale_checks') >= checks + 3)
    assert len(b.basals()) == 2                       # published once, not at every check


@pytest.mark.parametrize('param, message', [
    ('patient:=adult#099', 'unknown patient'),
    ('target_mgdl:=110', 'decimal point'),
    ('hr_msg_type:=Float16', 'unsupported'),
])
def test_bad_configuration_exits_with_a_one_line_error(tmp_path, param, message):
    env = child_environment(DOMAIN, tmp_path)
    done = subprocess.run([_executable(), '--ros-args', '-p', param], env=env, timeout=20,
                          capture_output=True, text=True)
    assert done.returncode == 2
    assert message in done.stderr and 'Traceback' not in done.stderr


def test_predictive_strategy_without_the_predictor_exits_with_a_one_line_error(tmp_path):
    env = child_environment(DOMAIN, tmp_path)
    done = subprocess.run([_executable(), '--ros-args', '-p', 'exercise_strategy:=predictive',
                           '-p', 'predictor_enabled:=false'], env=env, timeout=20,
                          capture_output=True, text=True)
    assert done.returncode == 2
    assert 'predictor' in done.stderr and 'Traceback' not in done.stderr
    bad = subprocess.run([_executable(), '--ros-args', '-p', 'predictor_sample_min:=7.0'],
                         env=env, timeout=20, capture_output=True, text=True)
    assert bad.returncode == 2 and 'multiples' in bad.stderr


def test_cgm_publishes_prediction_and_alert_before_the_basal(bench_factory):
    b = bench_factory()
    b.wait_extra(['prediction', 'alert'])
    assert b.ask(b.pub_cgm, 120.0) == [pytest.approx(PATIENT.basal_u_per_h, abs=1e-9)]
    assert b.spin_until(lambda: b.topic('alert') and b.topic('prediction'))
    # Publication order (source timestamps; the arrival order across topics is the test
    # executor's): the basal answer comes last.
    assert b.published_order() == ['prediction', 'alert', 'basal']
    prediction = b.topic('prediction')[0]
    assert b.layouts[0] == [('bg_mgdl_every_5_min', 13, 13)]   # 0, 5, ..., 60 min
    assert prediction[0] == 120.0
    # At rest, no insulin on board, one CGM sample: the prediction is flat, no alert.
    assert prediction == pytest.approx([120.0] * 13, abs=1e-9)
    assert b.topic('alert') == [False]
    # A meal announcement: bolus then basal, and no prediction.
    b.ask(b.pub_meal, 40.0)
    assert b.published_order()[-2:] == ['bolus', 'basal']
    assert len(b.topic('prediction')) == 1


def test_predictive_alert_publishes_the_recommendation_then_the_basal(bench_factory):
    # A given transfer function (the order of the answer is under test, not the model): the
    # plain TF with a held heart rate predicts the crossing from one 5-min sample.
    b = bench_factory('exercise_strategy:=predictive', 'carbs_target_mgdl:=150.0',
                      'publish_recommended_carbs_on_carbs_topic:=true', 'dual_hormone:=false',
                      'tf_K_mgdl_per_bpm:=1.513', 'tf_T_min:=134.9', 'tf_tau_min:=12.0',
                      sim_time=True)
    b.wait_extra(['prediction', 'alert', 'recommendation', 'carbs'])
    refused = b.prime_heart_rate()
    b.set_clock(0.0)
    b.publish(b.pub_hr, Float64(data=float(PATIENT.hr_b_bpm + 60.0)))
    # A bad heart rate after it: both are stamped minute 0 once /clock 5 arrives, and the
    # rejection report says the node has taken them (no wait on a guessed duration).
    b.publish(b.pub_hr, Float64(data=float('nan')))
    b.set_clock(5.0)
    assert b.spin_until(lambda: b.diagnostic_count('rejected_heart_rate') > refused)
    assert b.ask(b.pub_cgm, 90.0) == [0.0]               # suspended
    assert b.spin_until(lambda: b.topic('carbs') and b.topic('recommendation')
                        and b.topic('alert'))
    order = b.published_order()
    assert order == ['carbs', 'recommendation', 'prediction', 'alert', 'basal']
    assert b.topic('alert') == [True]
    grams = b.topic('recommendation')[0]
    assert grams == b.topic('carbs')[0] and 5.0 <= grams <= 15.0
    assert b.spin_until(lambda: any('hypo predicted' in s.message for s in b.diagnostics))
    values = {kv.key: kv.value for kv in next(
        s for s in b.diagnostics if 'hypo predicted' in s.message).values}
    assert float(values['minutes_to_threshold']) <= 60.0
    assert values['predictor_model'].startswith('given K, T, tau: K 1.513')
