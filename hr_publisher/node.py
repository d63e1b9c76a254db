"""ROS 2 node ``hr_publisher``: simulated heart rate on ``heart_rate`` (bpm).

The heart rate comes from a schedule of bouts over rest (with ramps), seeded AR(1) noise, or a
CSV trace (time min, bpm) replayed on the node's clock. With ``use_sim_time`` it publishes the
value of minute t each time ``/clock`` reaches a new minute t (what the lockstep protocol needs,
and at least once per sim-minute in accelerated mode); in real time at ``rate_hz`` of the wall
clock. A real wearable bridge can take its place: the patient only needs ``heart_rate``.

Known ahead (``publish_ahead_min`` N > 0): the heart rate of minutes 0..N-1 is computed at once
and published once, latched, on ``heart_rate/ahead`` (std_msgs/Float64MultiArray, bpm, element
m is minute m, each value as ``heart_rate`` would carry it); nothing goes on ``heart_rate`` and
``/clock`` is not answered. A lockstep patient then relays one value a minute on ``heart_rate``
itself, right after its ``/clock``: no round trip per minute (docs/nodes.md).

Bad input never ends the node: a ``/clock`` rclpy cannot hold (negative), or one more than the
longest trial (:data:`MAX_JUMP_MIN`) ahead of the last, is refused, counted and reported on
``/diagnostics``. Started without ``use_sim_time`` while a ``/clock`` is published (a simulation
runs, whose every lockstep step would then wait for the next wall-clock heart rate), it logs
one error line, reports it and exits with status 2. Parameters are read once at start-up:
``set_parameters`` refuses every change.
"""

from __future__ import annotations

import math

import numpy as np
from rclpy.clock import Clock as SteadyClock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from hr_publisher.parameters import SPECS
from hr_publisher.profiles import HeartRateNoise, load_hr_csv, schedule_hr
from t1d_common.limits import MINUTES_MAX
from t1d_common.records import Bout
from t1d_common.units import NS_PER_MIN
from t1d_ros.clock import clock_ns, SimClock
from t1d_ros.diagnostics import ERROR, Reporter
from t1d_ros.errors import ConfigurationError
from t1d_ros.numeric_types import numeric_type
from t1d_ros.parameters import declare_all, guard_parameters
from t1d_ros.qos import LATCHED, quiet_publisher, quiet_subscription, RELIABLE, SENSOR_INPUT
from t1d_ros.run import run_node

#: Largest step of simulated time one /clock may make, min (the longest trial): the noise is
#: generated minute by minute, so a /clock of 68 years would take the memory.
MAX_JUMP_MIN = MINUTES_MAX
#: Topic and layout label of the heart rate known ahead (``publish_ahead_min``).
AHEAD_TOPIC = 'heart_rate/ahead'
AHEAD_LABEL = 'hr_bpm_per_minute_from_0'


class HeartRatePublisher(Node):
    """Publish a heart-rate profile."""

    NODE_NAME = 'hr_publisher'
    #: The declared parameters (``hr_publisher --help`` prints them).
    PARAMETER_SPECS = SPECS

    def __init__(self, **node_kwargs):
        """Create the node; ``node_kwargs`` go to rclpy's Node (``cli_args``, ``context``)."""
        super().__init__('hr_publisher', **node_kwargs)
        p = declare_all(self, SPECS)
        self.hr_b = p['hr_b_bpm']
        self.rate_hz = p['rate_hz']
        self.min_subscribers = p['wait_for_subscribers']
        ramp_up, ramp_down = p['bout_ramp_up_min'], p['bout_ramp_down_min']
        self.bouts = [Bout(s, du, r, _nth(ramp_up, i), _nth(ramp_down, i))
                      for i, (s, du, r) in enumerate(zip(
                          p['bout_start_min'], p['bout_duration_min'], p['bout_rise_bpm']))
                      if du > 0]
        self.noise = (HeartRateNoise(p['noise_sd_bpm'], p['seed']) if p['noise_sd_bpm'] > 0
                      else None)
        self.trace = None
        csv_file = p['csv_file']
        if csv_file:
            trace = load_hr_csv(csv_file)
            self.trace, filled = trace.per_minute(int(math.floor(trace.t_min[-1])) + 1)
            if filled:
                self.get_logger().warning(f'{csv_file}: {filled} minute(s) without a sample '
                                          'filled by linear interpolation')
        self.msg_cls = numeric_type(p['msg_type'])
        self.ahead_min = p['publish_ahead_min']
        self.last_minute = -1
        guard_parameters(self)
        self.reporter = Reporter(self)
        # Before our own /clock subscription: it replaces rclpy's, which dies of a bad time.
        self.sim_clock = SimClock(self, on_problem=self._clock_problem)
        if self.ahead_min > 0:
            if self.sim_clock.active:   # no time to follow: nothing is published by time
                self.destroy_subscription(self.sim_clock.subscription)
            # Latched: the patient gets it whenever it matches; nothing else to do afterwards.
            self.pub = quiet_publisher(self, Float64MultiArray, AHEAD_TOPIC, LATCHED)
            self.pub.publish(self.ahead_message(self.ahead_min))
            self.get_logger().info(f'heart rate of minutes 0..{self.ahead_min - 1} published '
                                   f'on {AHEAD_TOPIC}')
            return
        qos = QoSProfile(depth=RELIABLE.depth, reliability=(
            ReliabilityPolicy.BEST_EFFORT if p['reliability'] == 'best_effort'
            else ReliabilityPolicy.RELIABLE))
        self.pub = quiet_publisher(self, self.msg_cls, 'heart_rate', qos)
        if self.sim_clock.active:
            # Listening to /clock only once every subscriber has matched our publisher makes
            # the clock master's wait for our /clock subscription a wait for that matching
            # too: no heart rate is lost to discovery.
            self._gate = self.create_timer(0.02, self._open_gate,
                                           clock=SteadyClock(clock_type=ClockType.STEADY_TIME))
        else:
            self.start_ns = self.get_clock().now().nanoseconds
            self.create_timer(1.0 / self.rate_hz, self._on_timer)
            # Only to notice a simulation that this wall-clock publisher would slow to 1 step
            # a wall second (lockstep) or put out of step (accelerated).
            quiet_subscription(self, Clock, '/clock', self._on_foreign_clock, SENSOR_INPUT)

    def _open_gate(self):
        if self.pub.get_subscription_count() >= self.min_subscribers:
            self._gate.cancel()
            quiet_subscription(self, Clock, '/clock', self._on_clock, SENSOR_INPUT)

    def hr_at(self, t_min: float) -> float:
        """Return the heart rate at time ``t_min`` (min), bpm."""
        minute = int(math.floor(t_min))
        if self.trace is not None:
            hr = float(self.trace[min(minute, len(self.trace) - 1)])
        else:
            hr = float(schedule_hr([t_min], self.hr_b, self.bouts)[0])
        if self.noise is not None:
            hr += self.noise.at_minute(minute)
        return hr

    def _wire_value(self, value: float):
        """Return ``value`` (bpm) as a ``msg_type`` message carries it."""
        if self.msg_cls.__name__.startswith(('Float',)):
            return float(value)
        return max(0, min(255, int(round(value))))

    def _publish(self, t_min: float):
        self.pub.publish(self.msg_cls(data=self._wire_value(self.hr_at(t_min))))

    def hr_minutes(self, minutes: int) -> np.ndarray:
        """Return the heart rate of minutes 0..minutes-1, bpm: :meth:`hr_at` of each, at once.

        Element-wise arithmetic only, so each value is the very float :meth:`hr_at` gives.
        """
        t = np.arange(minutes, dtype=float)
        if self.trace is not None:
            hr = self.trace[np.minimum(np.arange(minutes), len(self.trace) - 1)].astype(float)
        else:
            hr = schedule_hr(t, self.hr_b, self.bouts)
        if self.noise is not None:
            hr = hr + np.array([self.noise.at_minute(m) for m in range(minutes)])
        return hr

    def ahead_message(self, minutes: int) -> Float64MultiArray:
        """Return the heart rate of minutes 0..minutes-1 (bpm) as ``heart_rate/ahead`` has it."""
        data = [float(self._wire_value(v)) for v in self.hr_minutes(minutes)]
        msg = Float64MultiArray(data=data)
        msg.layout.dim = [MultiArrayDimension(label=AHEAD_LABEL, size=minutes, stride=minutes)]
        return msg

    def _on_clock(self, msg: Clock):
        ns = clock_ns(msg)
        if ns is None:
            return   # refused and counted by the node's clock (self.sim_clock)
        minute = ns // NS_PER_MIN
        if minute > self.last_minute:
            if minute - max(self.last_minute, 0) > MAX_JUMP_MIN:
                self.reporter.problem('clock_jump_refused', f'refused /clock of minute '
                                      f'{minute}: {minute - max(self.last_minute, 0)} min ahead '
                                      f'of the last, more than {MAX_JUMP_MIN} min')
                return
            self.last_minute = minute
            self._publish(float(minute))

    def _clock_problem(self, key: str, message: str):
        self.reporter.counts[key] = self.sim_clock.counts[key]
        self.reporter.problem(key, message, count=False)

    def _on_foreign_clock(self, msg: Clock):
        message = ('/clock is being published (a simulation runs) but hr_publisher runs on '
                   'the wall clock: start it with -p use_sim_time:=true (in lockstep every step '
                   'would wait for the next wall-clock heart rate)')
        self.reporter.problem('wall_clock_in_simulation', message, level=ERROR)
        self.reporter.flush()
        raise ConfigurationError(message)

    def report_callback_error(self, exc: Exception):
        """Count and report an exception that escaped a callback (t1d_ros.run.spin_once)."""
        self.reporter.problem('internal_error', f'callback failed: {exc!r}', level=ERROR)

    def _on_timer(self):
        self._publish((self.get_clock().now().nanoseconds - self.start_ns) / NS_PER_MIN)


def _nth(values, i):
    values = list(values)
    return float(values[i] if i < len(values) else values[-1])


def main(args=None):
    """Run the hr_publisher node."""
    raise SystemExit(run_node(HeartRatePublisher, args))


if __name__ == '__main__':
    main()
