"""ROS 2 node ``virtual_patient``: a thin shell over the patient session core.

Publishes ``cgm`` (every 5 sim-min), ``bg`` and ``pump/delivered`` (every sim-min),
``meal/announcement`` (from the scenario, a lead time before each meal), ``exercise/state``
(every sim-min), ``patient/profile`` (latched, once), ``/clock`` (simulated modes) and
``/diagnostics``; consumes ``heart_rate``, ``insulin/basal_rate``, ``insulin/bolus``,
``glucagon/bolus`` and ``carbs``. Time modes and the lockstep protocol: docs/nodes.md.

With ``lockstep_hr_ahead`` the heart rate of every minute comes at once on ``heart_rate/ahead``
(hr_publisher's ``publish_ahead_min``) and this node publishes ``heart_rate`` itself, one value
right after each ``/clock``: the controller and the recorder see the same messages in the same
order of sim time as from hr_publisher, and no minute waits for a round trip.
"""

from __future__ import annotations

from collections import Counter
import json
import os
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Bool, Float64, Float64MultiArray, MultiArrayDimension, String

from t1d_common.insulin import delivered_bolus_iob
from t1d_common.units import NS_PER_MIN, NS_PER_S, S_PER_MIN
from t1d_ros.diagnostics import diagnostic_array, status
from t1d_ros.numeric_types import numeric_type
from t1d_ros.parameters import declare_all, guard_parameters
from t1d_ros.qos import (
    input_qos, LATCHED, quiet_publisher, quiet_subscription, RELIABLE, RELIABLE_INPUT)
from t1d_ros.run import run_node, spin_once, take_queued
from virtual_patient.exercise import check_exercise_model
from virtual_patient.hr_baseline import RestingHeartRateEstimator
from virtual_patient.parameters import MODES, SESSION, SPECS
from virtual_patient.params import get_patient
from virtual_patient.pump import pump_params
from virtual_patient.sensor import sensor_params
from virtual_patient.session_config import doses_from_arrays, meals_from_arrays, SessionConfig

#: Layout label of ``exercise/state``: the exercise states of the model, in this order.
EXERCISE_STATE_LABEL = 'h_bpm,theta,w_bpm'
#: Wall time between repeats of a /clock tick that no heart rate has answered yet, s.
CLOCK_REPEAT_S = 1.0
#: Longest the end of a run spends serving inputs still queued, s of wall time.
DRAIN_BUDGET_S = 30.0
#: Longest the end of a run waits for every reader to acknowledge what was published, s.
ACK_BUDGET_S = 5.0
#: Exit status when lockstep_timeout_fatal and the controller did not answer.
EXIT_NO_ANSWER = 4
#: The heart rate known ahead (hr_publisher.node.AHEAD_TOPIC; a shell imports no other shell).
HR_AHEAD_TOPIC = 'heart_rate/ahead'


class MissingAnswer(RuntimeError):
    """The controller did not answer a cgm sample or a meal announcement in lockstep."""


class VirtualPatient(Node):
    """One virtual patient (parameter ``patient``) with pump and CGM."""

    NODE_NAME = 'virtual_patient'
    #: The declared parameters (``virtual_patient --help`` prints them).
    PARAMETER_SPECS = SPECS

    def __init__(self, **node_kwargs):
        """Create the node; ``node_kwargs`` go to rclpy's Node (``cli_args``, ``context``)."""
        super().__init__('virtual_patient', **node_kwargs)
        p = declare_all(self, SPECS)
        self.mode = p['time_mode']
        self.speed = p['speed']
        self.duration_min = p['duration_min']
        self.wait_hr = p['lockstep_wait_hr']
        self.hr_ahead = p['lockstep_hr_ahead'] and self.mode == 'lockstep'
        if self.hr_ahead and self.duration_min <= 0:
            raise ValueError('lockstep_hr_ahead needs a duration_min > 0 (the heart rate of '
                             'every minute comes at once)')
        self.wait_ctrl = p['lockstep_wait_controller']
        self.step_timeout_s = p['lockstep_timeout_s']
        self.grace_s = p['lockstep_grace_s']
        self.graph = p['wait_for_graph']
        self.wait_recorder = p['wait_for_recorder']
        self.graph_timeout_s = p['graph_timeout_s']
        self.settle_s = p['graph_settle_s']
        self.timeout_fatal = p['lockstep_timeout_fatal']
        self.progress_file = p['progress_file']
        self._progress_written = 0.0
        self._progress_minute = None
        if self.mode not in MODES:
            raise ValueError(f'time_mode {self.mode!r} is not one of {", ".join(MODES)}')
        # Read every step, so they can change live; any other change is refused (read once).
        guard_parameters(self, {
            'lockstep_timeout_s': lambda v: lambda: setattr(self, 'step_timeout_s', float(v)),
            'lockstep_grace_s': lambda v: lambda: setattr(self, 'grace_s', float(v))})

        patient = get_patient(p['patient'])
        hr_b, beta = p['hr_b_bpm'], p['beta_per_bpm']
        if hr_b > 0:
            patient = patient.with_exercise(hr_b_bpm=hr_b)
        if beta >= 0:
            patient = patient.with_exercise(beta_per_bpm=beta)
        limits = {k: p[k] for k in ('max_basal_u_per_h', 'max_bolus_u', 'max_iob_u') if p[k] > 0}
        meal_t, meal_d = p['meal_times_min'], p['meal_durations_min']
        config = SessionConfig(
            meals=_nonzero(meals_from_arrays(
                meal_t, p['meal_grams'],
                [1] * len(meal_t) if list(meal_d) == [0.0] else meal_d)),
            dextrose=_nonzero(meals_from_arrays(p['dextrose_times_min'], p['dextrose_grams'])),
            glucagon=_nonzero(doses_from_arrays(p['glucagon_times_min'], p['glucagon_ug'])),
            sensor=sensor_params(p['sensor']), pump=pump_params(p['pump'], **limits),
            **{name: spec.core_value(p[name]) for name, spec in SESSION.items()})
        check_exercise_model(config.exercise_model)
        # No HR_b given: estimate it from the heart rate itself (virtual_patient.hr_baseline).
        window = p['hr_b_window_min']
        self._hr_b_estimator = (RestingHeartRateEstimator(window_min=window,
                                                          min_minutes=min(20.0, window))
                                if hr_b <= 0 else None)

        qos = RELIABLE
        inputs = RELIABLE_INPUT
        self.pub_cgm = quiet_publisher(self, Float64, 'cgm', qos)
        self.pub_bg = quiet_publisher(self, Float64, 'bg', qos)
        self.pub_delivered = quiet_publisher(self, Float64, 'pump/delivered', qos)
        self.pub_announce = quiet_publisher(self, Float64, 'meal/announcement', qos)
        self.pub_exercise = quiet_publisher(self, Float64MultiArray, 'exercise/state', qos)
        self.pub_profile = quiet_publisher(self, String, 'patient/profile', LATCHED)
        self.pub_diag = quiet_publisher(self, DiagnosticArray, '/diagnostics', qos)
        self.pub_clock = (quiet_publisher(self, Clock, '/clock', qos)
                          if self.mode != 'realtime' else None)
        self._hr_ahead: list | None = None
        self.pub_hr = None
        if self.hr_ahead:
            self._hr_type = numeric_type(p['hr_msg_type'])
            self.pub_hr = quiet_publisher(self, self._hr_type, 'heart_rate', qos)
            quiet_subscription(self, Float64MultiArray, HR_AHEAD_TOPIC, self._on_hr_ahead,
                               LATCHED)
        else:
            self.create_subscription(numeric_type(p['hr_msg_type']), 'heart_rate', self._on_hr,
                                     input_qos(p['hr_reliability']))
        quiet_subscription(self, Float64, 'insulin/basal_rate', self._on_basal, inputs)
        quiet_subscription(self, Float64, 'insulin/bolus', self._on_bolus, inputs)
        quiet_subscription(self, Float64, 'glucagon/bolus', self._on_glucagon, inputs)
        quiet_subscription(self, Float64, 'carbs', self._on_carbs, inputs)
        self._recorder_ready = False
        quiet_subscription(self, Bool, 'recorder/ready', self._on_recorder_ready, LATCHED)
        self._hr_seen = 0
        #: Messages taken per input topic (relative name), for the supervisor's bag check.
        self._received: Counter = Counter()
        self._answers = 0
        self._reported: dict = {}
        self._pending: dict = {}
        self._flushed = 0.0
        self.timeouts = 0
        self.clock_repeats = 0
        # The endpoints exist, so DDS discovery (its own threads) runs from here on. Only now
        # import the model (numba, about 0.8 s) and load its kernels (about 0.9 s from the cache;
        # a cold compile, 20-30 s on a loaded machine, would count as a stall once simulated
        # time runs): both overlap the graph forming instead of delaying it.
        compiling = time.monotonic()
        from virtual_patient.model import S
        from virtual_patient.session import PatientSession
        self._exercise_rows = (S.H, S.THETA, S.W)
        self.session = PatientSession(patient, config,
                                      iob_fn=delivered_bolus_iob if 'max_iob_u' in limits
                                      else None)
        self._profile = json.dumps(therapy_profile(patient,
                                                   self.session.programmed_basal_u_per_h))
        self.session.warm_up()
        self.get_logger().info(f'{patient.name}: {self.mode} mode, {self.duration_min} min, '
                               f'basal {self.session.programmed_basal_u_per_h:.3f} U/h '
                               f'(model ready in {time.monotonic() - compiling:.2f} s)')

    def report_callback_error(self, exc):
        """Count and report an exception that escaped a callback (t1d_ros.run.spin_once)."""
        self._warn('callback_error', f'callback failed: {exc!r}', level=DiagnosticStatus.ERROR)

    def _on_recorder_ready(self, msg):
        self._recorder_ready = bool(msg.data)

    # -- subscriptions: translate messages to session calls, report refusals -------------
    def _on_hr_ahead(self, msg):
        self._hr_ahead = list(msg.data)

    def _on_hr(self, msg):
        self._took('heart_rate')
        self._take_hr(msg.data)

    def _take_hr(self, value):
        self._hr_seen += 1
        if not self.session.set_heart_rate(value):
            self._warn('heart_rate', f'refused heart rate {value!r} (outside 30-230 bpm)')
        elif self._hr_b_estimator is not None:
            before = self._hr_b_estimator.estimate_bpm
            estimate = self._hr_b_estimator.add(float(self.session.minute),
                                                self.session.hr_bpm)
            if estimate is not None and 30.0 <= estimate <= 150.0:
                self.session.set_hr_baseline(estimate)
                if before is None:
                    self.get_logger().info(f'HR_b estimated from heart_rate: {estimate:.1f} bpm')

    def _on_basal(self, msg):
        self._took('insulin/basal_rate')
        self._answers += 1
        self._report_decision('basal', self.session.command_basal(msg.data))

    def _on_bolus(self, msg):
        self._took('insulin/bolus')
        self._report_decision('bolus', self.session.command_bolus(msg.data))

    def _on_glucagon(self, msg):
        self._took('glucagon/bolus')
        if not self.session.add_glucagon(msg.data):
            self._warn('glucagon', f'refused glucagon {msg.data!r} ug (0-1000 ug accepted)')

    def _on_carbs(self, msg):
        self._took('carbs')
        if not self.session.add_carbs(msg.data):
            self._warn('carbs', f'refused carbs {msg.data!r} g (0-300 g accepted)')

    def _took(self, topic):
        self._received[topic] += 1

    @property
    def _callbacks(self) -> int:
        """Input messages served so far (what :meth:`_drain` watches for)."""
        return sum(self._received.values())

    def _report_decision(self, kind, decision):
        if decision.outcome != 'accepted':
            self._warn(f'pump_{kind}', f'{kind} {decision.outcome}: {decision.reason}')

    def _warn(self, key, message, level=DiagnosticStatus.WARN):
        """Count a problem; it is reported on /diagnostics by the next :meth:`_flush`."""
        self._pending[key] = (level, message)
        # Log the first occurrence and then every 100th: a flood must not flood the log.
        n = self._reported[key] = self._reported.get(key, 0) + 1
        if n == 1 or n % 100 == 0:
            self.get_logger().warning(f'{message} (x{n})')

    def _flush(self, force: bool = False):
        """Publish the pending problems, at most every 0.5 s of wall time.

        Like a diagnostic_updater: a flood of bad commands must not become a flood of reports.
        """
        now = time.monotonic()
        if not self._pending or (not force and now - self._flushed < 0.5):
            return
        counts = dict(self.session.counts, **self.session.pump.counts,
                      lockstep_timeouts=self.timeouts)
        statuses = [status(f'virtual_patient/{key}', level, message,
                           sim_minute=self.session.minute, occurrences=self._reported[key],
                           **counts)
                    for key, (level, message) in self._pending.items()]
        self.pub_diag.publish(diagnostic_array(self, statuses))
        self._pending.clear()
        self._flushed = now

    # -- one simulated minute --------------------------------------------------------------
    def _publish_clock(self):
        if self.pub_clock is not None:
            msg = Clock()
            msg.clock.sec = self.session.minute * S_PER_MIN
            self.pub_clock.publish(msg)

    def _publish_observations(self) -> int:
        """Publish this minute's outputs; return how many answers the controller owes."""
        s = self.session
        self.pub_bg.publish(Float64(data=s.bg_mgdl))
        state = Float64MultiArray(data=[float(s.x[i]) for i in self._exercise_rows])
        state.layout.dim = [MultiArrayDimension(label=EXERCISE_STATE_LABEL, size=3, stride=3)]
        self.pub_exercise.publish(state)
        if s.minute > 0:
            self.pub_delivered.publish(Float64(data=s.last_delivered_u_per_h))
        owed = 0
        reading = s.cgm_reading()
        if reading is not None:
            self.pub_cgm.publish(Float64(data=reading))
            owed += 1
        for grams in s.announcements_due():
            self.pub_announce.publish(Float64(data=float(grams)))
            owed += 1
        if s.hr_stale() and s.minute > 0 and s.minute % 5 == 0:
            self._warn('heart_rate_stale', 'no heart rate: using the resting HR_b '
                       f'{s.hr_b_bpm:g} bpm')
        return owed

    def _advance(self):
        self._flush()
        before = self.session.counts['basal_command_expired']
        self.session.advance()
        self._write_progress()
        if self.session.counts['basal_command_expired'] > before:
            self._warn('basal_expired', 'basal command expired: back to the programmed basal '
                       f'{self.session.programmed_basal_u_per_h:.3f} U/h')

    def _write_progress(self, force: bool = False):
        """Write the simulated minute to ``progress_file`` (atomically, throttled).

        The first write (forced) is when time starts; none comes during the graph wait.
        """
        now = time.monotonic()
        if not self.progress_file or (not force and (
                self._progress_minute is None or now - self._progress_written < 0.25
                or self.session.minute == self._progress_minute)):
            return
        self._progress_written, self._progress_minute = now, self.session.minute
        tmp = f'{self.progress_file}.tmp'
        try:
            with open(tmp, 'w') as f:
                f.write(f'{self.session.minute}\n')
            os.replace(tmp, self.progress_file)
        except OSError as exc:  # a supervisor's convenience: never a reason to stop
            self._warn('progress_file', f'cannot write {self.progress_file}: {exc.strerror}')

    def _done(self) -> bool:
        return 0 < self.duration_min <= self.session.minute

    def _spin_until(self, executor, condition, timeout_s, every_s=None) -> bool:
        """Spin until ``condition()`` (True) or ``timeout_s`` (False).

        ``every_s()``, if given, is called after each ``CLOCK_REPEAT_S`` of the wait.
        """
        start = time.monotonic()
        deadline = start + timeout_s
        repeats = 0
        while not condition():
            now = time.monotonic()
            remaining = deadline - now
            if remaining <= 0 or not rclpy.ok():
                return False
            if every_s is not None and now - start >= (repeats + 1) * CLOCK_REPEAT_S:
                repeats += 1
                every_s()
            spin_once(executor, self, min(remaining, 0.05))
            self._write_progress()  # a long wait shows the minute it is stuck at
        return True

    def _wait_for_graph(self, executor):
        """Wait until the graph is complete: nothing published is lost to discovery.

        Two levels: the graph API (every node's endpoints announced, ``wait_for_graph``), then
        DDS matching of this node's own endpoints (``get_subscription_count`` of its
        publishers, ``get_publisher_count`` of its subscriptions, which count matched peers
        only), and the recorder's ``recorder/ready`` when ``wait_for_recorder`` is set: it
        says every recorded topic has matched its publishers.
        """
        wanted = []
        for entry in (e for e in self.graph if e):
            topic, pubs, subs = entry.rsplit(':', 2)
            wanted.append((self.resolve_topic_name(topic), int(pubs), int(subs)))
        own_pubs = {p.topic_name: p for p in self.publishers}
        own_subs = {s.topic_name: s for s in self.subscriptions}

        def unmatched():
            missing = []
            for t, p, s in wanted:
                if self.count_publishers(t) < p or self.count_subscribers(t) < s:
                    missing.append(f'{t} (graph: {self.count_publishers(t)}/{p} publishers, '
                                   f'{self.count_subscribers(t)}/{s} subscribers)')
                elif t in own_pubs and own_pubs[t].get_subscription_count() < s:
                    missing.append(f'{t} (matched {own_pubs[t].get_subscription_count()}/{s} '
                                   'subscribers)')
                elif t in own_subs and own_subs[t].get_publisher_count() < p:
                    missing.append(f'{t} (matched {own_subs[t].get_publisher_count()}/{p} '
                                   'publishers)')
            if self.wait_recorder and not self._recorder_ready:
                missing.append('recorder/ready')
            if self.hr_ahead and self._hr_ahead is None:
                missing.append(f'{HR_AHEAD_TOPIC} (no heart rate known ahead yet)')
            return missing
        if not self._spin_until(executor, lambda: not unmatched(), self.graph_timeout_s):
            raise RuntimeError(f'graph incomplete after {self.graph_timeout_s:g} s: '
                               + ', '.join(unmatched()))
        if self.hr_ahead and len(self._hr_ahead) <= self.duration_min:
            raise RuntimeError(f'{HR_AHEAD_TOPIC} holds {len(self._hr_ahead)} minute(s) of heart '
                               f'rate; a run of {self.duration_min} min needs '
                               f'{self.duration_min + 1}')

    def run(self, executor=None) -> int:
        """Drive time in the configured mode until ``duration_min``; return the exit status.

        ``executor``: the one that also runs the other nodes of a single-process trial
        (:mod:`t1d_ap.single_process`); None: one of its own, for this node alone.
        """
        if executor is None:
            executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(self)
        try:
            waited = time.monotonic()
            self._wait_for_graph(executor)
            self._spin_until(executor, lambda: False, self.settle_s)
            self.get_logger().info(f'graph complete after {time.monotonic() - waited:.2f} s: '
                                   'time starts')
            # Once, before the first /clock: every subscriber is matched now, and late joiners
            # with transient-local durability still get it.
            self.pub_profile.publish(String(data=self._profile))
            self._write_progress(force=True)
            if self.mode == 'lockstep':
                self._run_lockstep(executor)
            else:
                self._run_timed(executor)
        except MissingAnswer as exc:
            self.get_logger().error(str(exc))
            return EXIT_NO_ANSWER
        except RuntimeError as exc:
            self.get_logger().error(str(exc))
            return 3
        finally:
            # After SIGINT rclpy has shut the context down: nothing can be served or published
            # (a publish raises RCLError, which would replace the KeyboardInterrupt that ends
            # the run quietly), and the recorder has what was sent.
            if self.context.ok():
                # No sample lost: inputs still queued when the last minute is reached (a flood,
                # a loaded machine) are served, counted and reported before the final counts.
                if not self._drain(executor):
                    self._warn('drain', f'inputs still queued after {DRAIN_BUDGET_S:g} s at the '
                               'end of the run: not served', level=DiagnosticStatus.ERROR)
                self._flush(force=True)
                self._wait_acknowledged(executor)
            executor.remove_node(self)
        self.get_logger().info(
            f'done at minute {self.session.minute}: bg {self.session.bg_mgdl:.1f} mg/dL, '
            f'{self.timeouts} lockstep timeout(s), {self.clock_repeats} /clock repeat(s), '
            f'counts {dict(self.session.counts)}, '
            f'pump {dict(self.session.pump.counts)}')
        self._write_finished()
        return 0

    def _wait_acknowledged(self, executor) -> bool:
        """Serve callbacks until every reader has acknowledged every sample we published.

        A reliable writer that is gone cannot resend, so a sample lost on its way to a
        recorder starved of CPU would be lost for good. With the project's 20-ms heartbeat
        (:mod:`t1d_ros.environment`) readers acknowledge within milliseconds; with Fast DDS's
        default of 3 s this wait took 0.35 s a publisher. Bounded by ``ACK_BUDGET_S``: a reader
        that never answers (a stopped process) costs a warning, not the run.
        """
        pubs = [pub for pub in (self.pub_cgm, self.pub_bg, self.pub_delivered, self.pub_announce,
                                self.pub_exercise, self.pub_profile, self.pub_diag,
                                self.pub_clock, self.pub_hr) if pub is not None]
        now = Duration(seconds=0)

        def acknowledged() -> bool:
            pubs[:] = [pub for pub in pubs if not pub.wait_for_all_acked(now)]
            return not pubs
        if self._spin_until(executor, acknowledged, ACK_BUDGET_S):
            return True
        self.get_logger().warning(f'{", ".join(pub.topic_name for pub in pubs)}: not '
                                  f'acknowledged by every reader after {ACK_BUDGET_S:g} s; '
                                  'exiting anyway')
        return False

    def _write_finished(self):
        """Say the run is complete (``<progress_file>.done``): nothing more will be published.

        A supervisor can stop the other nodes while this process's DDS teardown still runs.
        The first line is the last minute; the second, JSON, counts the messages taken on each
        input topic, which a recorder of the same topics must hold too (the supervisor checks).
        """
        if self.progress_file:
            try:
                received = {self.resolve_topic_name(topic): n
                            for topic, n in sorted(self._received.items())}
                with open(f'{self.progress_file}.done', 'w') as f:
                    f.write(f'{self.session.minute}\n{json.dumps({"received": received})}\n')
            except OSError as exc:   # the supervisor then waits for the exit, as before
                self.get_logger().warning(f'cannot write {self.progress_file}.done: '
                                          f'{exc.strerror}')

    def _run_lockstep(self, executor):
        """Lockstep: one minute per round, each round waiting for that minute's inputs.

        The order matters for determinism. The heart-rate wait comes between /clock and the
        observations: hr_publisher answers the /clock, so by the time its answer is back the
        other nodes have had the /clock as long, and the controller stamps the CGM sample
        with this minute, not the last. After the controller's answer (its basal, sent last)
        the queue is drained and, for ``lockstep_grace_s``, anything it sent just before on
        other topics (a bolus, glucagon, carbs) is still taken: DDS orders messages within a
        topic, not across topics.
        """
        inputs = [sub for sub in self.subscriptions if sub.topic_name != '/recorder/ready']
        while rclpy.ok():
            hr_before = self._hr_seen
            self._publish_clock()
            if self.hr_ahead:
                self._relay_hr()
            elif self.wait_hr and not self._done():
                # A /clock reader may be best effort (hr_publisher's, a replay's) and lose a
                # tick sent as it matched: the tick is said again until heart rate answers
                # (both answer a minute once, so a repeat costs nothing).
                self._wait('heart_rate', executor, lambda: self._hr_seen > hr_before,
                           every_s=self._repeat_clock)
            answers_before = self._answers
            owed = self._publish_observations()
            if self._done():
                return
            if owed and self.wait_ctrl:
                # One answer per cgm sample and per announcement (both can fall in one minute).
                self._wait('controller', executor,
                           lambda: self._answers >= answers_before + owed,
                           lambda: self._missing_answer(owed, self._answers - answers_before))
                self._spin_until(executor, lambda: False, self.grace_s)
            # Everything queued now, without an executor round (most minutes wait for nothing).
            take_queued(self, inputs)
            self._advance()

    def _relay_hr(self):
        """Publish this minute's heart rate known ahead on ``heart_rate`` and take it."""
        value = self._hr_ahead[self.session.minute]
        data = float(value) if self._hr_type.__name__.startswith('Float') else int(value)
        self.pub_hr.publish(self._hr_type(data=data))
        self._take_hr(value)

    def _missing_answer(self, owed: int, got: int) -> MissingAnswer:
        s = self.session
        asked = (['cgm'] if s.cgm.is_sample_time(s.minute) else []) + \
            ['meal/announcement'] * len(s.announcements_due())
        first = (' (a first answer is lost when the controller subscribes to cgm before its '
                 'insulin/basal_rate publisher has matched its subscribers)'
                 if self._answers == 0 else '')
        return MissingAnswer(
            f'lockstep: no insulin/basal_rate answer to {" and ".join(asked[got:]) or "input"} '
            f'at minute {s.minute} within {self.step_timeout_s:g} s ({got} of {owed} answers): '
            'a lockstep controller must answer each cgm sample and each meal/announcement with '
            f'one insulin/basal_rate message{first} (docs/controllers.md)')

    def _repeat_clock(self):
        self.clock_repeats += 1
        self._publish_clock()

    def _wait(self, what, executor, condition, fatal=None, every_s=None):
        if not self._spin_until(executor, condition, self.step_timeout_s, every_s):
            if fatal is not None and self.timeout_fatal:
                raise fatal()
            self.timeouts += 1
            self._warn(f'lockstep_{what}', f'lockstep: no {what} input within '
                       f'{self.step_timeout_s:g} s at minute {self.session.minute}')

    def _drain(self, executor, budget_s: float = DRAIN_BUDGET_S) -> bool:
        """Run every callback that is ready now; return False if ``budget_s`` ran out first.

        spin_once runs at most one callback. Empty means three spins in a row that served no
        input: a spin may run a callback that is not an input (a parameter service,
        ``recorder/ready``).
        """
        deadline = time.monotonic() + budget_s
        idle = 0
        while idle < 3:
            if time.monotonic() > deadline:
                return False
            before = self._callbacks
            spin_once(executor, self, 0.0)
            idle = idle + 1 if self._callbacks == before else 0
        return True

    def _run_timed(self, executor):
        period_s = 0.05 if self.mode == 'accelerated' else 1.0
        rate = self.speed if self.mode == 'accelerated' else 1.0
        start = time.monotonic()
        self._publish_clock()
        self._publish_observations()
        while rclpy.ok() and not self._done():
            sim_min = (time.monotonic() - start) * rate / 60.0
            while self.session.minute + 1 <= sim_min and not self._done():
                self._advance()
                self._publish_observations()
            if self.pub_clock is not None:
                msg = Clock()
                ns = int(min(sim_min, self.duration_min or sim_min) * NS_PER_MIN)
                msg.clock.sec, msg.clock.nanosec = divmod(ns, NS_PER_S)
                self.pub_clock.publish(msg)
            # Serve every input that arrives until the next tick, not one callback per tick.
            tick = time.monotonic() + period_s
            while rclpy.ok() and (remaining := tick - time.monotonic()) > 0:
                spin_once(executor, self, remaining)


def therapy_profile(patient, basal_u_per_h: float) -> dict:
    """Return what a controller needs to know of the patient (``patient/profile``).

    Keys carry their units: CR g/U, CF mg/dL per U, programmed basal U/h, weight kg, HR_b bpm.
    """
    return {
        'patient': patient.name,
        'cr_g_per_u': float(patient.cr_g_per_u),
        'cf_mgdl_per_u': float(patient.cf_mgdl_per_u),
        'basal_u_per_h': float(basal_u_per_h),
        'weight_kg': float(patient.bw_kg),
        'hr_b_bpm': float(patient.hr_b_bpm),
    }


def _nonzero(items):
    return tuple(i for i in items if getattr(i, 'grams', getattr(i, 'amount', 0)) > 0)


def main(args=None):
    """Run the virtual_patient node."""
    raise SystemExit(run_node(VirtualPatient, args))


if __name__ == '__main__':
    main()
