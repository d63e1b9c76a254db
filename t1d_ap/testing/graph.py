"""A running lockstep graph for topic-level tests: the nodes as processes, the test as a peer.

``virtual_patient`` and ``hr_publisher`` (and optionally ``ap_controller`` and the recorder)
run as separate processes with the trial's parameters (:func:`t1d_ap.trial.node_parameters`)
in a ROS domain reserved for the graph (:class:`t1d_ap.processes.DomainReservation`). The test
process joins with one node of its own that subscribes to the patient's outputs and publishes
inputs.

How the test holds simulated time: ``hr_publisher``'s output is remapped to
``heart_rate_source``, and the test node relays each minute's heart rate to ``heart_rate`` only
when :meth:`PatientGraph.advance_to` lets that minute run. The patient waits for the heart rate
of every minute in lockstep (docs/nodes.md), so between two calls it is held at the start of
a minute: inputs published then act over that minute, as a controller's would.
"""

from __future__ import annotations

import os

# Every process that creates a ROS node keeps discovery on loopback (this module is imported
# only when a test uses the fixture, so importing the plugin changes nothing).
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import dataclasses  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import rclpy  # noqa: E402
import yaml  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Bool, Float64, Float64MultiArray  # noqa: E402

from t1d_ap import forkserver  # noqa: E402
from t1d_ap.closed_loop import Action, as_scenario, Observation  # noqa: E402
from t1d_ap.processes import (  # noqa: E402
    child_environment, clean_shared_memory, DomainReservation, node_argv)
from t1d_ap.recorder import ClockMarks  # noqa: E402
from t1d_ap.scenario import TrialScenario  # noqa: E402
from t1d_ap.testing.processes import Proc, stop_all  # noqa: E402
from t1d_ap.trial import node_parameters  # noqa: E402
from t1d_ros.qos import RELIABLE, RELIABLE_INPUT  # noqa: E402
from virtual_patient.params import get_patient  # noqa: E402
from virtual_patient.sensor import sensor_params  # noqa: E402

NS_PER_MIN = 60_000_000_000
HR_SOURCE = 'heart_rate_source'
#: Topics the test node publishes; the basal and bolus only when ap_controller is not running.
INPUTS = ('carbs', 'glucagon/bolus')
COMMANDS = ('insulin/basal_rate', 'insulin/bolus')
PATIENT_OUTPUTS = {'cgm': Float64, 'bg': Float64, 'pump/delivered': Float64,
                   'meal/announcement': Float64, '/diagnostics': DiagnosticArray}
CONTROLLER_OUTPUTS = {'insulin/basal_rate': Float64, 'insulin/bolus': Float64,
                      'hypo/prediction': Float64MultiArray, 'hypo/alert': Bool,
                      'carbs/recommendation': Float64}


class GraphFailed(AssertionError):
    """A node died or a wait ran out; the message names what was awaited and the log tail."""


def _value(msg):
    if isinstance(msg, Float64MultiArray):
        return list(msg.data)
    return msg.data if hasattr(msg, 'data') else msg


class PatientGraph:
    """The handle a ``patient_graph`` test gets (see docs/testing.md).

    Parameters
    ----------
    out_dir : Path
        Where the parameters, logs and bag go.
    patient : str
        Virtual patient name.
    scenario : TrialScenario, path, mapping or None
        A trial scenario (meals, exercise, rescue, sensor, pump, seed, controller); None: no
        meals, no exercise.
    duration_min : int or None
        Simulated minutes (default: the scenario's, or 1440).
    with_controller : bool
        Start our ``ap_controller`` (with the scenario's controller settings).
    with_recorder : bool
        Start the recorder; the bag is at :attr:`bag_path` once :meth:`finish` returned.
    controller : callable or None
        Let the test be the controller: ``controller(Observation) -> Action or None`` is called
        for every ``cgm`` sample and every ``meal/announcement`` (the patient waits for each
        answer); the handle publishes the action (bolus first, basal last; None or a None
        basal re-sends the basal in force). Not with ``with_controller``.
    patient_params, hr_params, controller_params : dict or None
        Extra ROS parameters of the nodes (override the trial's).
    extra_topics : dict or None
        More topics to subscribe to, ``{name: message class}``.
    timeout_s : float
        Wall-clock limit of each wait, s.
    """

    def __init__(self, out_dir, patient: str = 'adult#001', scenario=None,
                 duration_min: int | None = None, with_controller: bool = False,
                 with_recorder: bool = False, controller=None, patient_params=None,
                 hr_params=None, controller_params=None, extra_topics=None,
                 timeout_s: float = 60.0):
        if controller is not None and with_controller:
            raise ValueError('give controller (the test answers) or with_controller (our '
                             'ap_controller answers), not both')
        if controller is not None and not callable(controller):
            raise TypeError('controller must be callable: controller(Observation) -> Action')
        sc = as_scenario(scenario)
        if sc is None:
            sc = TrialScenario(name='patient_graph', description='', patients=patient,
                               duration_min=int(duration_min or 1440))
        elif duration_min is not None:
            sc = dataclasses.replace(sc, duration_min=int(duration_min))
        self.scenario = sc
        self.duration_min = sc.duration_min
        self.patient = get_patient(patient)
        self.out_dir = Path(out_dir)
        self.with_controller, self.with_recorder = bool(with_controller), bool(with_recorder)
        self.controller = controller
        self.timeout_s = float(timeout_s)
        self.bag_path = self.out_dir / 'bag' if with_recorder else None
        self._extra_params = {'virtual_patient': patient_params or {},
                              'hr_publisher': hr_params or {},
                              'ap_controller': controller_params or {}}
        self._extra_topics = dict(extra_topics or {})
        self.minute = 0
        self._released = -1
        self._hr_source: list[float] = []
        self._hr_override: dict[int, float] = {}
        self._raw: dict[str, list] = {}      # topic -> [(source timestamp ns, value)]
        self._own: dict[str, list] = {}      # topic -> [(minute, value)] the test published
        self._marks = ClockMarks()
        self._clock_minutes: list[int] = []
        self._basal_in_force = self.patient.basal_u_per_h
        self._last_cgm = None
        self._hr_sent: dict[int, float] = {}
        self._cgm_period = sensor_params(sc.sensor['model']).sample_min
        self._announce_minutes = sorted(max(m.t_min - m.announce_lead_min, 0) for m in sc.meals
                                        if m.grams > 0)
        self._answer_error = None
        self.children: list[Proc] = []
        self._domain = None
        self._ctx = self.node = self.executor = None
        self._started = self._closed = False

    # -- set-up -----------------------------------------------------------------------------
    def _counts(self):
        ctrl = int(self.with_controller)
        rec = int(self.with_recorder)
        return ctrl, rec

    def parameters(self) -> dict:
        """Return the ``--params-file`` content of the graph's nodes."""
        ctrl, rec = self._counts()
        params = node_parameters(self.scenario, self.patient.name, self.out_dir / 'bag', 'max')
        vp = params['virtual_patient']['ros__parameters']
        # The graph contract: who publishes and subscribes to what, the test node included.
        vp['wait_for_graph'] = [
            f'heart_rate:1:{1 + ctrl + rec}', f'cgm:1:{1 + ctrl + rec}', f'bg:1:{1 + rec}',
            f'pump/delivered:1:{1 + rec}', f'meal/announcement:1:{1 + ctrl + rec}',
            f'insulin/basal_rate:1:{1 + ctrl + rec}', f'insulin/bolus:1:{1 + ctrl + rec}',
            f'carbs:1:{1 + rec}', f'glucagon/bolus:1:{1 + rec}',
            # hr_publisher's time source and its own /clock subscription, the test node's,
            # ap_controller's time source, the recorder's time source and recording one.
            f'/clock:1:{3 + ctrl + 2 * rec}']
        vp['wait_for_recorder'] = bool(rec)
        vp['hr_reliability'] = 'reliable'      # the relay is reliable: no minute is lost
        vp['lockstep_wait_controller'] = bool(ctrl or self.controller is not None)
        # The test holds time for as long as it likes between two advance_to calls.
        vp['lockstep_timeout_s'] = 600.0
        vp['graph_timeout_s'] = max(30.0, self.timeout_s)
        params['hr_publisher']['ros__parameters']['wait_for_subscribers'] = 1  # the relay
        params['ap_controller']['ros__parameters']['wait_for_subscribers'] = 2 + rec
        for name, extra in self._extra_params.items():
            params[name]['ros__parameters'].update(extra)
        if not rec:
            del params['recorder']
        if not ctrl:
            del params['ap_controller']
        return params

    def start(self) -> 'PatientGraph':
        """Start the nodes and wait until the patient is held at minute 0."""
        if self._started:
            raise RuntimeError('the graph is started already')
        self._started = True
        log_dir = self.out_dir / 'logs'
        log_dir.mkdir(parents=True, exist_ok=True)
        params_file = self.out_dir / 'params.yaml'
        params_file.write_text(yaml.safe_dump(self.parameters(), sort_keys=False))
        modules = [('hr_publisher', 'hr_publisher.node', ['-r', f'heart_rate:={HR_SOURCE}']),
                   ('virtual_patient', 'virtual_patient.node', [])]
        if self.with_controller:
            modules.insert(0, ('ap_controller', 'ap_controller.node', []))
        if self.with_recorder:
            modules.insert(0, ('recorder', 't1d_ap.recorder', []))
        clean_shared_memory()
        self._domain = DomainReservation()
        try:
            self._start_test_node()
            env = child_environment(self._domain.domain_id, log_dir / 'ros')
            server = forkserver.shared()
            for name, module, extra in modules:
                self.children.append(Proc(name, node_argv(module, params_file, extra), env,
                                          log_dir, server=server))
            self._wait_held_at_zero()
        except BaseException:
            self.close()
            raise
        return self

    def _start_test_node(self):
        self._ctx = rclpy.Context()
        rclpy.init(args=['patient_graph'], context=self._ctx,
                   domain_id=self._domain.domain_id)
        self.node = rclpy.create_node('patient_graph', context=self._ctx)
        self.executor = SingleThreadedExecutor(context=self._ctx)
        self.executor.add_node(self.node)
        n, qin, qout = self.node, RELIABLE_INPUT, RELIABLE
        self._subs = {}
        self._subs[HR_SOURCE] = n.create_subscription(
            Float64, HR_SOURCE, lambda m: self._hr_source.append(float(m.data)), qin)
        self._subs['/clock'] = n.create_subscription(Clock, '/clock', self._on_clock, qin)
        topics = dict(PATIENT_OUTPUTS)
        if self.with_controller:
            topics.update(CONTROLLER_OUTPUTS)
        topics.update(self._extra_topics)
        for topic, msg_type in topics.items():
            self._raw.setdefault(topic, [])
            self._subs[topic] = n.create_subscription(
                msg_type, topic, lambda m, info, t=topic: self._on_message(t, m, info), qin)
        self._pubs = {'heart_rate': n.create_publisher(Float64, 'heart_rate', qout)}
        outputs = INPUTS + (() if self.with_controller else COMMANDS)
        for topic in outputs:
            self._pubs[topic] = n.create_publisher(Float64, topic, qout)

    def _on_clock(self, msg, info):
        sim_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        self._marks.add(info['source_timestamp'], sim_ns)
        self._clock_minutes.append(int(sim_ns // NS_PER_MIN))

    def _on_message(self, topic, msg, info):
        value = _value(msg)
        self._raw[topic].append((info['source_timestamp'], value))
        if self.controller is not None and topic in ('cgm', 'meal/announcement'):
            self._answer(topic, float(value))

    def _wait_held_at_zero(self):
        ctrl, rec = self._counts()
        expected = {'heart_rate': 1 + ctrl + rec, 'carbs': 1 + rec, 'glucagon/bolus': 1 + rec}
        if not self.with_controller:
            expected.update({t: 1 + rec for t in COMMANDS})
        subs = [self._subs[t] for t in ('cgm', 'bg', 'meal/announcement', 'pump/delivered')]
        if self.with_controller:
            subs += [self._subs[t] for t in COMMANDS]

        def ready():
            return (len(self._hr_source) >= 1 and len(self._clock_minutes) >= 1
                    and all(self._pubs[t].get_subscription_count() >= k
                            for t, k in expected.items())
                    and all(s.get_publisher_count() >= 1 for s in subs))
        self._spin_until(ready, 'the graph to start (patient held at minute 0)',
                         max(self.timeout_s, 90.0))

    # -- waiting ----------------------------------------------------------------------------
    def _check_children(self, allow_patient_exit: bool = False):
        for child in self.children:
            code = child.returncode
            if code is None:
                continue
            if child.name == 'virtual_patient' and code == 0 and allow_patient_exit:
                continue
            raise GraphFailed(f'{child.name} exited with status {code} at minute '
                              f'{self.minute} (log {child.log_path}):\n{child.tail(15)}')

    def _spin_until(self, condition, what: str, timeout_s: float | None = None,
                    allow_patient_exit: bool = False) -> None:
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while not condition():
            if self._answer_error is not None:
                error, self._answer_error = self._answer_error, None
                raise error
            self._check_children(allow_patient_exit)
            if time.monotonic() > deadline:
                tails = '\n'.join(f'--- {c.name}:\n{c.tail(8)}' for c in self.children)
                raise GraphFailed(f'timed out after {timeout_s or self.timeout_s:g} s waiting '
                                  f'for {what} (held at minute {self.minute})\n{tails}')
            self.executor.spin_once(timeout_sec=0.01)

    def wait_for(self, topic: str, count: int = 1, timeout_s: float | None = None) -> list:
        """Wait until ``topic`` has at least ``count`` messages; return all its values."""
        self._known(topic)
        self._spin_until(lambda: len(self.messages(topic)) >= count,
                         f'{count} message(s) on {topic}', timeout_s, allow_patient_exit=True)
        return self.messages(topic)

    # -- time -------------------------------------------------------------------------------
    def _expected(self, minute: int) -> dict:
        """Messages the patient (and a controller) must have sent before minute ``minute``."""
        period = self._cgm_period
        n_cgm = (minute + period - 1) // period
        n_ann = sum(1 for t in self._announce_minutes if t < minute)
        counts = {'bg': minute, 'pump/delivered': max(minute - 1, 0), 'cgm': n_cgm,
                  'meal/announcement': n_ann}
        if self.with_controller:
            counts['insulin/basal_rate'] = n_cgm + n_ann
        return counts

    def advance_to(self, minute: int) -> None:
        """Let simulated time run up to ``minute`` and hold it there.

        On return every message of minutes before ``minute`` (bg, pump/delivered, cgm,
        meal/announcement, and with ap_controller its basal answers) has arrived, and inputs
        you publish act over minute ``minute``. ``advance_to(duration_min)`` lets the patient
        publish its last minute and finish.
        """
        if not self._started or self._closed:
            raise RuntimeError('the graph is not running')
        if not isinstance(minute, int) or minute < self.minute:
            raise ValueError(f'minute {minute!r}: time only moves forward (now {self.minute})')
        if minute > self.duration_min:
            raise ValueError(f'minute {minute} is past the end ({self.duration_min} min)')
        last = minute == self.duration_min
        for t in range(self._released + 1, min(minute, self.duration_min)):
            self._spin_until(lambda: len(self._hr_source) > t, f'the heart rate of minute {t}')
            value = self._hr_override.pop(t, self._hr_source[t])
            self._pubs['heart_rate'].publish(Float64(data=float(value)))
            self._own.setdefault('heart_rate', []).append((t, float(value)))
            self._hr_sent[t] = float(value)
            self._released = t
            self.minute = t
        # At the end the patient publishes its last minute too and leaves without waiting for
        # the answers to it.
        expected = self._expected(minute + 1 if last else minute)
        if last and self.with_controller:
            expected['insulin/basal_rate'] = self._expected(minute)['insulin/basal_rate']

        def arrived():
            clock_ok = len(self._clock_minutes) > minute
            return clock_ok and all(len(self._raw.get(t, ())) >= k for t, k in expected.items())
        self._spin_until(arrived, f'the messages of the minutes before {minute}',
                         allow_patient_exit=last)
        if not last:
            self._spin_until(lambda: len(self._hr_source) > minute,
                             f'the heart rate of minute {minute}')
        self.minute = minute

    def finish(self) -> dict:
        """Run to the end, wait for the patient to exit, stop the rest; return exit codes.

        With the recorder, the bag at :attr:`bag_path` is closed on return.
        """
        self.advance_to(self.duration_min)
        patient = next(c for c in self.children if c.name == 'virtual_patient')
        self._spin_until(lambda: patient.returncode is not None, 'virtual_patient to exit',
                         allow_patient_exit=True)
        if patient.returncode != 0:
            raise GraphFailed(f'virtual_patient exited with {patient.returncode}:\n'
                              f'{patient.tail(15)}')
        stop_all(self.children)
        codes = {c.name: c.returncode for c in self.children}
        failed = {n: c for n, c in codes.items() if c != 0}
        if failed:
            raise GraphFailed(f'nodes exited with {failed}')
        return codes

    # -- inputs -----------------------------------------------------------------------------
    def publish(self, topic: str, value: float) -> None:
        """Publish ``value`` on ``topic``; it acts over the held minute :attr:`minute`.

        ``heart_rate`` replaces hr_publisher's value of the held minute; ``carbs`` (g),
        ``glucagon/bolus`` (ug), and without ap_controller ``insulin/basal_rate`` (U/h) and
        ``insulin/bolus`` (U) go to the patient as they are.
        """
        if topic not in self._pubs:
            raise ValueError(f'cannot publish on {topic!r}: the test publishes on '
                             f'{", ".join(sorted(self._pubs))}')
        if self.minute >= self.duration_min:
            raise RuntimeError('the patient has finished: nothing to publish to')
        if topic == 'heart_rate':
            self._hr_override[self.minute] = float(value)
            return
        self._send(topic, float(value), self.minute)

    def _send(self, topic, value, minute):
        self._pubs[topic].publish(Float64(data=value))
        self._own.setdefault(topic, []).append((minute, value))
        if topic == 'insulin/basal_rate':
            self._basal_in_force = value

    def _answer(self, topic, value):
        """Be the controller: answer one cgm sample or announcement (docs/nodes.md)."""
        # Messages of one topic arrive in order: the k-th sample or announcement has a known
        # minute (a /clock message may still be on its way).
        k = len(self._raw[topic]) - 1
        if topic == 'cgm':
            t = k * self._cgm_period
            self._last_cgm = value
        else:
            t = self._announce_minutes[k]
        if t >= self.duration_min:
            return   # the patient publishes its last minute and leaves without waiting
        obs = Observation(t_min=t, cgm_mgdl=value if topic == 'cgm' else None,
                          hr_bpm=self._hr_sent.get(t, float('nan')),
                          announced_meals_g=(value,) if topic != 'cgm' else (),
                          last_cgm_mgdl=self._last_cgm)
        try:
            action = self.controller(obs)
            if action is not None and not isinstance(action, Action):
                raise TypeError(f'controller returned {type(action).__name__}, not an Action')
        except Exception as exc:  # noqa: BLE001  (raised in the test's thread by the next wait)
            self._answer_error = exc
            action = None
        action = action or Action()
        if action.bolus_u:
            self._send('insulin/bolus', float(action.bolus_u), t)
        if action.glucagon_ug:
            self._send('glucagon/bolus', float(action.glucagon_ug), t)
        if action.carbs_g:
            self._send('carbs', float(action.carbs_g), t)
        basal = self._basal_in_force if action.basal_u_per_h is None else action.basal_u_per_h
        self._send('insulin/basal_rate', float(basal), t)

    # -- reading ----------------------------------------------------------------------------
    def _known(self, topic):
        if topic not in self._raw and topic not in self._own and topic not in self._pubs:
            raise ValueError(f'topic {topic!r} is not followed: known topics are '
                             f'{", ".join(sorted(set(self._raw) | set(self._pubs)))}')

    def stamped(self, topic: str) -> list:
        """Return ``[(minute, value)]`` of every message of ``topic`` so far, in order.

        The minute of a received message is the simulated minute in force when it was sent
        (from the /clock messages' source timestamps, as the recorder stamps a bag).
        """
        self._known(topic)
        if topic in self._own or topic in self._pubs:
            return list(self._own.get(topic, ()))
        out = []
        for stamp, value in self._raw[topic]:
            sim_ns = self._marks.at(stamp)
            out.append((None if sim_ns is None else int(sim_ns // NS_PER_MIN), value))
        return out

    def messages(self, topic: str) -> list:
        """Return the values of every message of ``topic`` so far, in arrival order."""
        return [value for _, value in self.stamped(topic)]

    def latest(self, topic: str):
        """Return the value of the last message of ``topic``, or None."""
        values = self.messages(topic)
        return values[-1] if values else None

    def log(self, name: str, lines: int = 20) -> str:
        """Return the last lines of a node's log (``virtual_patient``, ``hr_publisher``...)."""
        return next(c for c in self.children if c.name == name).tail(lines)

    @property
    def domain_id(self) -> int:
        """Return the graph's ROS domain id."""
        return self._domain.domain_id

    # -- teardown ---------------------------------------------------------------------------
    def close(self) -> None:
        """Stop every node, leave the domain (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            stop_all(self.children)
        finally:
            if self.node is not None:
                self.executor.remove_node(self.node)
                self.node.destroy_node()
            if self._ctx is not None:
                rclpy.try_shutdown(context=self._ctx)
            if self._domain is not None:
                self._domain.release()
