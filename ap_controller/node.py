"""ROS 2 node ``ap_controller``: a thin shell over :class:`ap_controller.controller.Controller`.

Subscribes ``cgm`` (mg/dL), ``meal/announcement`` (g) and ``heart_rate`` (bpm, any numeric
std_msgs type by parameter ``hr_msg_type``, best effort); publishes ``insulin/bolus`` (U),
``insulin/basal_rate`` (U/h) and ``/diagnostics``. Lockstep protocol (docs/nodes.md): every
``cgm`` sample and every ``meal/announcement``, accepted or rejected, is answered with the bolus
first (only when > 0) and then, always, the basal rate. Time is the node's clock in minutes
(simulated time with ``use_sim_time``), and each input is stamped with the time it was *sent*
(:mod:`ap_controller.stamping`: arrival order across topics does not change a result).
With ``lockstep`` (a lockstep trial, sim time) ``/clock`` and ``heart_rate`` wait in their
readers and are taken when a ``cgm`` sample or announcement comes, as they are already before
stamping it: the same answers, without an executor round per minute for each.

Bad input never ends the node: a CGM outside the sensors' range (:data:`CGM_RANGE_MGDL`), a
heart rate outside 30-230 bpm, an announcement outside 0-300 g, a ``/clock`` rclpy cannot hold
(negative) is refused, counted and reported on ``/diagnostics``; a CGM or announcement is still
answered. A ``/clock`` that jumps back is taken (the controller starts a new history) and
reported. Parameters are read once at start-up, except the safety limits in
:data:`LIVE_PARAMETERS`, which ``set_parameters`` changes on the running controller; a change of
any other parameter is refused (``successful=False`` and the reason).

Hypoglycaemia predictor (``predictor_enabled``, default true; its model, unless ``tf_*`` are
given, is the patient's online estimate from noisy exercise sessions with its post-exercise
recovery, :func:`ap_controller.tf_online.model_for`, or the population prior for a patient
without one; every ``/diagnostics`` status says which, as ``predictor_model``): every
``heart_rate`` message updates it, and every accepted ``cgm`` sample publishes, before the basal
rate,

- ``hypo/prediction`` (std_msgs/Float64MultiArray, mg/dL): the predicted BG at 0, dt, 2 dt, ...
  up to the largest horizon after the sample (element 0 is the CGM itself); the one layout
  dimension is labelled ``bg_mgdl_every_<dt>_min`` (dt = ``predictor_sample_min``);
- ``hypo/alert`` (std_msgs/Bool): BG predicted below ``hypo_threshold_mgdl`` within
  ``alert_horizon_min``.

The predicted minutes to the threshold are logged when an alert starts and reported on
``/diagnostics`` at every alerting sample. With ``exercise_strategy: predictive`` an alert also
suspends (or cuts) the basal and may publish, before the basal rate, a carbohydrate
recommendation on ``carbs/recommendation`` (std_msgs/Float64, g; also on ``carbs``, which the
virtual patient eats at once, if ``publish_recommended_carbs_on_carbs_topic``: a user who
follows the advice) and, with ``dual_hormone``, a glucagon mini-dose on ``glucagon/bolus``
(std_msgs/Float64, ug).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import replace

from ap_controller.command import Command
from ap_controller.controller import Controller
from ap_controller.controller_params import (
    ControllerParams, ExerciseWindow, predictor_model_text)
from ap_controller.inputs import InputRejected
# The declared parameters, generated from ControllerParams' field metadata in a ROS-free module
# (the scenario loader checks controller.params against the same table).
from ap_controller.parameters import CORE, PARAMETERS, SPECS
from ap_controller.stamping import InputTimes
from ap_controller.tf_online import model_for
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock as SteadyClock, ClockType
from rclpy.node import Node
from std_msgs.msg import Bool, Float64, Float64MultiArray, MultiArrayDimension
from t1d_common.heart_rate import HR_MAX_BPM, HR_MIN_BPM
from t1d_common.limits import CARBS_MAX_G
from t1d_common.units import NS_PER_MIN
from t1d_ros.clock import SimClock
from t1d_ros.diagnostics import diagnostic_array, ERROR, log_counted, status, WARN
from t1d_ros.numeric_types import numeric_type
from t1d_ros.parameters import declare_all, guard_parameters
from t1d_ros.qos import quiet_publisher, quiet_subscription, RELIABLE, SENSOR_INPUT
from t1d_ros.run import HeldGroup, run_node, take_one
# The one name -> therapy-profile lookup: the plant's (a shell may read a core's table; the
# controller core is handed the profile).
from virtual_patient.therapy import therapy_profile

__all__ = ['ApController', 'CGM_RANGE_MGDL', 'LIVE_PARAMETERS', 'main', 'PARAMETERS']
#: CGM readings the controller accepts, mg/dL: what sensors report (Dexcom and Medtronic
#: 40-400, FreeStyle Libre 40-500; the virtual patient's sensor clips to 40-400, and
#: ``t1d-ap import-csv`` uses the same 40-500). Outside it a value is no reading (1e308 drove
#: the maximum basal before).
CGM_RANGE_MGDL = (40.0, 500.0)
#: Parameters ``set_parameters`` changes at run time: the safety limits, which the controller
#: reads at every command (0 re-derives a derived default, as at start-up).
LIVE_PARAMETERS = ('max_bolus_u', 'max_basal_u_per_h', 'max_iob_u', 'suspend_below_mgdl',
                   'suspend_horizon_min')
#: ControllerParams fields the node sets by a rule of its own, not value for value.
_SPECIAL = ('tf_K_mgdl_per_bpm', 'tf_T_min', 'tf_tau_min', 'predictor_horizons_min')
#: Queued messages taken at most per catch-up (the rest wait for the executor).
_CATCH_UP_LIMIT = 10000


def _positive_or(value: float, fallback: float) -> float:
    return float(value) if value > 0 else float(fallback)


class ApController(Node):
    """The artificial-pancreas controller node."""

    NODE_NAME = 'ap_controller'
    #: The declared parameters (``ap_controller --help`` prints them).
    PARAMETER_SPECS = SPECS

    def __init__(self, **node_kwargs):
        """Create the node; ``node_kwargs`` go to rclpy's Node (``cli_args``, ``context``)."""
        super().__init__('ap_controller', **node_kwargs)
        p = declare_all(self, SPECS)
        guard_parameters(self, {n: self._live_parameter(n) for n in LIVE_PARAMETERS})
        self.params = self._controller_params(p)
        self.controller = Controller(self.params)
        self._carbs_on_carbs_topic = p['publish_recommended_carbs_on_carbs_topic']
        self._prediction_label = f'bg_mgdl_every_{self.params.predictor_sample_min:g}_min'
        self._alerting = False
        # Which model the predictor runs (prior, or identified from how many sessions): on
        # every /diagnostics status the node publishes.
        self._predictor_model = (predictor_model_text(self.params)
                                 if self.params.predictor_enabled else None)
        self.counts: Counter = Counter()
        self._stale_basal: float | None = None   # basal published while stale (None: fresh)
        self._diag_name = self.get_fully_qualified_name()
        self._times = InputTimes()
        self._last_t: float | None = None   # time of the last input given to the controller
        self._sub_hr = None
        # Lockstep: /clock and heart_rate are taken only by _catch_up, before each answer.
        self._held = (HeldGroup() if p['lockstep'] and self.get_parameter('use_sim_time').value
                      else None)
        # Before any other /clock subscription: it replaces rclpy's, which dies of a bad time.
        self.sim_clock = SimClock(self, self._on_clock, self._clock_problem,
                                  callback_group=self._held)
        q = RELIABLE
        self.pub_basal = quiet_publisher(self, Float64, 'insulin/basal_rate', q)
        self.pub_bolus = quiet_publisher(self, Float64, 'insulin/bolus', q)
        self.pub_diag = quiet_publisher(self, DiagnosticArray, '/diagnostics', q)
        self.pub_prediction = self.pub_alert = None
        if self.params.predictor_enabled:
            self.pub_prediction = quiet_publisher(self, Float64MultiArray, 'hypo/prediction', q)
            self.pub_alert = quiet_publisher(self, Bool, 'hypo/alert', q)
        self.pub_recommendation = self.pub_carbs = self.pub_glucagon = None
        if self.params.exercise_strategy == 'predictive':
            self.pub_recommendation = quiet_publisher(self, Float64, 'carbs/recommendation', q)
            if self._carbs_on_carbs_topic:
                self.pub_carbs = quiet_publisher(self, Float64, 'carbs', q)
            if self.params.dual_hormone:
                self.pub_glucagon = quiet_publisher(self, Float64, 'glucagon/bolus', q)
        self._hr_type = numeric_type(p['hr_msg_type'])
        self._min_subscribers = p['wait_for_subscribers']
        if self._min_subscribers > 0:
            # Inputs only once every subscriber has matched our commands: the patient's wait
            # for our cgm subscription then covers that matching too, so the recorder and the
            # patient get the very first answer.
            self._gate = self.create_timer(0.02, self._open_gate,
                                           clock=SteadyClock(clock_type=ClockType.STEADY_TIME))
        else:
            self._subscribe_inputs()
        self.create_timer(p['stale_check_period_s'], self._check_stale)
        self.get_logger().info(
            f'{p["patient"]}: CR {self.params.cr_g_per_u:g} g/U, CF '
            f'{self.params.cf_mgdl_per_u:.3g} mg/dL/U, basal {self.params.basal_u_per_h:.3g} U/h, '
            f'Kp {self.params.kp_u_per_h_per_mgdl:.3g} U/h per mg/dL, max basal '
            f'{self.params.max_basal_u_per_h:.3g} U/h, max IOB {self.params.max_iob_u:.3g} U, '
            f'exercise strategy {self.params.exercise_strategy}, '
            f'{"closed" if self.params.closed_loop else "open"} loop')
        if self.params.predictor_enabled:
            pr = self.params
            within = self.controller.predictor.alert_horizon_min
            self.get_logger().info(
                f'hypo predictor: {self._predictor_model}, horizons '
                f'{list(pr.predictor_horizons_min)} '
                f'min every {pr.predictor_sample_min:g} min, threshold '
                f'{pr.hypo_threshold_mgdl:g} mg/dL within {within:g} min, trend '
                f'{pr.predictor_use_trend}, IOB {pr.predictor_use_iob}')

    def _open_gate(self):
        if min(self.pub_basal.get_subscription_count(),
               self.pub_bolus.get_subscription_count()) >= self._min_subscribers:
            self._gate.cancel()
            self._subscribe_inputs()

    def _subscribe_inputs(self):
        q = RELIABLE
        # The cgm subscription is created first: when a cgm sample and a meal announcement are
        # ready together, the executor takes them in creation order.
        quiet_subscription(self, Float64, 'cgm', self._on_cgm, q)
        quiet_subscription(self, Float64, 'meal/announcement', self._on_meal, q)
        self._sub_hr = self.create_subscription(self._hr_type, 'heart_rate',
                                                self._on_heart_rate, SENSOR_INPUT,
                                                callback_group=self._held)

    def _live_parameter(self, name: str):
        """Return the ``prepare(value)`` of a live parameter (t1d_ros.parameters.guard_parameters).

        Its ``unset`` value (0) re-derives a derived default, as at start-up.
        """
        def prepare(value):
            value = CORE[name].core_value(value)
            params = replace(self.controller.params, **{name: value})   # ValueError: refused

            def apply():
                self.params = self.controller.params = params
            return apply
        return prepare

    # -- parameters -----------------------------------------------------------------------

    @staticmethod
    def _controller_params(p: dict) -> ControllerParams:
        """Return the core's settings for the declared values ``p`` (name -> value).

        Each ControllerParams field is its parameter's value, with the parameter's ``unset``
        value meaning the core's None (derived) or, for the therapy fields, the patient's own;
        the transfer function and the horizons follow rules of their own (below).
        """
        patient = therapy_profile(p['patient'])   # UnknownPatientError is a ValueError
        tf = {}
        if p['predictor_enabled'] or p['exercise_strategy'] == 'predictive':
            given = {k: p[k] for k in ('tf_K_mgdl_per_bpm', 'tf_T_min', 'tf_tau_min')
                     if p[k] >= 0}
            if len(given) < 3:
                # The patient's online estimate from noisy sessions (data/predictor_models.csv),
                # else the population prior: never a fit to the simulator's noise-free output.
                m = model_for(patient.name)
                tf = dict(tf_K_mgdl_per_bpm=m.K_mgdl_per_bpm, tf_T_min=m.T_min,
                          tf_tau_min=m.tau_min, predictor_recovery_fraction=m.recovery_fraction,
                          predictor_recovery_min=m.recovery_min,
                          predictor_session_min=m.session_min,
                          predictor_exercise_threshold_bpm=p['hr_threshold_bpm'],
                          predictor_sessions=None if given else m.sessions)
            tf.update(given)
            dt = p['predictor_sample_min']
            horizons = [float(h) for h in p['predictor_horizons_min']]
            # The published trajectory is a uniform grid: every horizon must be on it.
            if not horizons or any(h <= 0 or abs(h / dt - round(h / dt)) > 1e-9
                                   for h in horizons):
                raise ValueError(f'predictor_horizons_min {horizons} must be positive '
                                 f'multiples of predictor_sample_min ({dt:g} min)')
            tf['predictor_horizons_min'] = tuple(horizons)
        windows = ()
        if p['exercise_start_min'] >= 0:
            windows = (ExerciseWindow(p['exercise_start_min'], p['exercise_duration_min'],
                                      p['reduction_lead_min'], p['reduction_extend_min']),)
        values = {}
        for name, spec in CORE.items():
            if name in _SPECIAL:
                continue
            values[name] = (_positive_or(p[name], getattr(patient, name)) if spec.from_profile
                            else spec.core_value(p[name]))
        return ControllerParams(**values, exercise_windows=windows, **tf)

    # -- callbacks ------------------------------------------------------------------------

    def _now_min(self) -> float:
        return self.get_clock().now().nanoseconds / NS_PER_MIN

    def _on_cgm(self, msg, info) -> None:
        self._answer('cgm', msg.data, self._cgm, self._stamp(info))

    def _on_meal(self, msg, info) -> None:
        self._answer('meal', msg.data, self._meal, self._stamp(info))

    def _cgm(self, t: float, value) -> Command:
        _check_range('CGM', value, *CGM_RANGE_MGDL, 'mg/dL')
        return self.controller.on_cgm(t, value)

    def _meal(self, t: float, value) -> Command:
        _check_range('carbohydrate', value, 0.0, CARBS_MAX_G, 'g')
        return self.controller.on_meal_announcement(t, value)

    # -- time -----------------------------------------------------------------------------

    def _on_clock(self, sim_ns: int, info) -> None:
        overtaken = self._times.overtaken
        settled = self._times.add_clock(info.get('source_timestamp', 0), sim_ns)
        if self._times.overtaken > overtaken:
            self.counts['clock_overtaken'] = self._times.overtaken
            message = (f'/clock {sim_ns / 1e9:g} s arrived after an input sent after it: that '
                       'input was stamped with the time before')
            log_counted(self, self.counts['clock_overtaken'], message)
            self._diagnose(WARN, message)
        self._heart_rates(settled)

    def _clock_problem(self, key: str, message: str) -> None:
        self.counts[key] = self.sim_clock.counts[key]
        log_counted(self, self.counts[key], message)
        if key == 'clock_jumped_back':
            self._last_t = None   # a new simulation: its inputs are not late
        self._diagnose(WARN, message)

    def _catch_up(self) -> None:
        """Take the /clock and heart rates already queued: they were sent before this input."""
        for sub, take in ((self.sim_clock.subscription, self.sim_clock.receive),
                          (self._sub_hr, self._on_heart_rate)):
            for _ in range(_CATCH_UP_LIMIT):
                message = take_one(sub)
                if message is None:
                    break
                take(*message)

    def _stamp(self, info) -> float:
        """Return the time (min) of a CGM sample or announcement, as of when it was sent."""
        if not self.sim_clock.active:
            return self._now_min()
        self._catch_up()
        sim_ns, settled = self._times.stamp(info.get('source_timestamp', 0))
        self._heart_rates(settled)
        return self._now_min() if sim_ns is None else sim_ns / NS_PER_MIN

    def _in_order(self, kind: str, t: float) -> float:
        """Return ``t``, or the last input's time if ``t`` is before it (counted, reported).

        A message held up longer than a lockstep step would otherwise move the controller's
        time back, which starts a new history.
        """
        if self.sim_clock.active and self._last_t is not None and t < self._last_t:
            self.counts[f'late_{kind}'] += 1
            message = (f'{kind} sent at minute {t:g} arrived after an input of minute '
                       f'{self._last_t:g}: taken as of minute {self._last_t:g}')
            log_counted(self, self.counts[f'late_{kind}'], message)
            self._diagnose(WARN, message)
            t = self._last_t
        self._last_t = t
        return t

    def _answer(self, kind: str, value, handler, t: float) -> None:
        """Run ``handler(t, value)`` and publish its answer; on any failure, still answer."""
        t = self._in_order(kind, t)
        try:
            try:
                cmd = handler(t, value)
            except InputRejected as exc:
                self._report_rejection(kind, value, exc)
                cmd = self.controller.hold(t)
            if not cmd.stale:
                self._stale_basal = None   # fresh again: the next stale period publishes anew
        except Exception as exc:  # noqa: BLE001 (never crash: a pump needs an answer)
            self._internal_error(kind, value, exc)
            cmd = Command(t, self.params.basal_u_per_h, reason='internal error')
        self._publish(cmd, value)

    def _on_heart_rate(self, msg, info) -> None:
        if self.sim_clock.active:
            self._heart_rates(self._times.heart_rate(info.get('source_timestamp', 0), msg.data))
        else:
            self._heart_rate(self._now_min(), msg.data)

    def _heart_rates(self, settled) -> None:
        for sim_ns, value in settled:
            self._heart_rate(self._now_min() if sim_ns is None else sim_ns / NS_PER_MIN, value)

    def _heart_rate(self, t: float, value) -> None:
        try:
            _check_range('heart rate', value, HR_MIN_BPM, HR_MAX_BPM, 'bpm')
            self.controller.on_heart_rate(self._in_order('heart_rate', t), value)
        except InputRejected as exc:
            self._report_rejection('heart_rate', value, exc)
        except Exception as exc:  # noqa: BLE001 (never crash on an input)
            self._internal_error('heart_rate', value, exc)

    def report_callback_error(self, exc: Exception) -> None:
        """Count and report an exception that escaped a callback (t1d_ros.run.spin_once)."""
        self._internal_error('callback', None, exc)

    def _check_stale(self) -> None:
        t = self._now_min()
        try:
            # Only a stale CGM moves the controller's clock here: a heart rate sent before
            # now but taken after this timer would otherwise be "before" the controller's time
            # (a new history), and only on the runs where the timer came first.
            if not self.controller.is_stale(t):
                return
            cmd = self.controller.on_stale(self._in_order('stale_check', t))
        except Exception as exc:  # noqa: BLE001 (never crash in the timer)
            self._internal_error('stale check', None, exc)
            return
        if cmd is None:
            return
        self.counts['stale_checks'] += 1
        self._diagnose(WARN, cmd.reason, basal_u_per_h=cmd.basal_u_per_h,
                       stale_cgm_min=self.params.stale_cgm_min)
        # Outside the lockstep answers: publish only when the stale basal changes, so a
        # stalled stream does not get a message a minute.
        if self._stale_basal != cmd.basal_u_per_h:
            self._stale_basal = cmd.basal_u_per_h
            self.pub_basal.publish(Float64(data=float(cmd.basal_u_per_h)))

    # -- output ---------------------------------------------------------------------------

    def _publish(self, cmd: Command, value=None) -> None:
        # The lockstep answer: the bolus first, then everything else, the basal rate last (the
        # patient takes the basal as the end of the answer; what it must apply within the
        # step, glucagon and eaten carbohydrate, goes before it).
        if cmd.bolus_u > 0:
            self.pub_bolus.publish(Float64(data=float(cmd.bolus_u)))
        try:
            if cmd.prediction is not None:
                self._report_alert(cmd, float(value))   # value: the CGM it answers
            self._publish_rescue(cmd)
            if cmd.prediction is not None:
                self._publish_prediction(cmd, float(value))
        except Exception as exc:  # noqa: BLE001 (the basal answer must still go out)
            self._internal_error('prediction output', None, exc)
        self.pub_basal.publish(Float64(data=float(cmd.basal_u_per_h)))
        for limit in cmd.limits:
            self.counts[f'limit_{limit}'] += 1
        if cmd.limits:
            self._diagnose(WARN, f'safety limit: {", ".join(cmd.limits)}',
                           basal_u_per_h=cmd.basal_u_per_h, bolus_u=cmd.bolus_u,
                           iob_u=round(cmd.iob_u, 3), reason=cmd.reason)

    def _publish_rescue(self, cmd: Command) -> None:
        if cmd.glucagon_ug > 0 and self.pub_glucagon is not None:
            self.pub_glucagon.publish(Float64(data=float(cmd.glucagon_ug)))
            self.counts['glucagon_doses'] += 1
            self.get_logger().warning(f'glucagon mini-dose {cmd.glucagon_ug:g} ug: {cmd.reason}')
        if cmd.carbs_recommendation_g > 0 and self.pub_recommendation is not None:
            grams = Float64(data=float(cmd.carbs_recommendation_g))
            if self.pub_carbs is not None:
                self.pub_carbs.publish(grams)
            self.pub_recommendation.publish(grams)
            self.counts['carbs_recommendations'] += 1
            self.get_logger().warning(f'eat {cmd.carbs_recommendation_g:g} g of carbohydrate: '
                                      f'{cmd.reason}')

    def _publish_prediction(self, cmd: Command, cgm_mgdl: float) -> None:
        pred = cmd.prediction
        msg = Float64MultiArray()
        data = [cgm_mgdl] + [float(v) for v in pred.bg_mgdl]
        msg.layout.dim = [MultiArrayDimension(label=self._prediction_label, size=len(data),
                                              stride=len(data))]
        msg.data = data
        self.pub_prediction.publish(msg)
        self.pub_alert.publish(Bool(data=bool(pred.alert)))

    def _report_alert(self, cmd: Command, cgm_mgdl: float) -> None:
        pred = cmd.prediction
        minutes = pred.minutes_to_threshold
        if pred.alert:
            nadir = min(cgm_mgdl, float(pred.bg_mgdl.min()))
            if not self._alerting:
                self.counts['hypo_alerts'] += 1
                self.get_logger().warning(
                    f'hypo alert: BG predicted below {self.params.hypo_threshold_mgdl:g} mg/dL '
                    f'in {minutes:.0f} min (predicted nadir {nadir:.0f} mg/dL)')
            self._diagnose(WARN, f'hypo predicted in {minutes:.0f} min',
                           minutes_to_threshold=round(minutes, 1),
                           predicted_nadir_mgdl=round(nadir, 1), reason=cmd.reason)
        elif self._alerting:
            self.get_logger().info('hypo alert cleared')
        self._alerting = pred.alert

    def _internal_error(self, kind: str, value, exc: Exception) -> None:
        self.counts['internal_errors'] += 1
        self.get_logger().error(f'internal error on {kind} {value!r}: {exc!r}')
        self._diagnose(ERROR, f'internal error on {kind}: {exc!r}')

    def _report_rejection(self, kind: str, value, exc: Exception) -> None:
        self.counts[f'rejected_{kind}'] += 1
        shown = value if isinstance(value, (int, float)) and math.isfinite(value) else repr(value)
        log_counted(self, self.counts[f'rejected_{kind}'], f'rejected {kind} {shown}: {exc}')
        self._diagnose(WARN, f'rejected {kind}: {exc}')

    def _diagnose(self, level: int, message: str, **values) -> None:
        try:
            values.update(sorted(self.counts.items()))
            if self._predictor_model is not None:
                values['predictor_model'] = self._predictor_model
            report = status(self._diag_name, level, message, **values)
            self.pub_diag.publish(diagnostic_array(self, [report]))
        except Exception as exc:  # noqa: BLE001 (a failed report must not stop the answers)
            self.get_logger().error(f'diagnostics failed: {exc!r} ({message})')


def _check_range(name: str, value, low: float, high: float, unit: str) -> None:
    """Raise InputRejected if a finite ``value`` is outside [low, high] (the core refuses NaN)."""
    x = float(value)
    if math.isfinite(x) and not low <= x <= high:
        raise InputRejected(f'{name} {x:g} {unit} is outside {low:g}-{high:g} {unit}')


def main(args=None) -> int:
    """Run the ``ap_controller`` node until shutdown."""
    return run_node(ApController, args)


if __name__ == '__main__':
    raise SystemExit(main())
