"""The ``virtual_patient`` node's declared parameters (ROS-free), in the order it declares them.

The session's own settings are :class:`~virtual_patient.session_config.SessionConfig` fields, which
carry their description, unit and range (:func:`t1d_common.parameters.param`); the settings only
the node has (time mode, scenario arrays, device names and limits, the lockstep protocol) are
written here. The node declares from :data:`SPECS`; ``virtual_patient --help`` and
docs/nodes.md show them. (The patients' physiological parameters are
:mod:`virtual_patient.params`.)
"""

from __future__ import annotations

from t1d_common.parameters import ParamSpec, specs_of
from virtual_patient.session_config import SessionConfig

#: How simulated time runs (docs/nodes.md).
MODES = ('lockstep', 'accelerated', 'realtime')
#: The SessionConfig fields the node declares, by name.
SESSION = specs_of(SessionConfig)

#: Every declared parameter.
SPECS = (
    ParamSpec('patient', 'adult#001', 'virtual patient name, e.g. adult#003'),
    ParamSpec('time_mode', 'lockstep', 'how simulated time runs', choices=MODES),
    ParamSpec('speed', 60.0, 'accelerated mode: sim time per wall time', 'x', (0.1, 10000.0)),
    ParamSpec('duration_min', 1440, 'time to simulate', 'min', (0, 10**7), '0: forever'),
    ParamSpec('hr_b_bpm', 0.0, 'resting heart rate HR_b', 'bpm', (0.0, 150.0),
              '0: estimated online from heart_rate, the patient default 70 until then',
              unset=0.0),
    ParamSpec('hr_b_window_min', 60.0, 'online HR_b: resting window', 'min', (5.0, 600.0)),
    SESSION['exercise_model'],
    ParamSpec('beta_per_bpm', -1.0, 'exercise beta', '1/bpm', (-1.0, 1.0),
              '<0: the paper table value', unset=-1.0),
    SESSION['programmed_basal_u_per_h'],
    SESSION['command_timeout_min'],
    SESSION['hr_stale_min'],
    SESSION['announce_lead_min'],
    SESSION['seed'],
    SESSION['sensor_noise'],
    ParamSpec('sensor', 'GuardianRT', 'CGM noise model', choices=('GuardianRT', 'Dexcom')),
    ParamSpec('pump', 'tslim_x2', 'pump model', choices=('tslim_x2', 'Insulet', 'Cozmo')),
    ParamSpec('max_basal_u_per_h', 0.0, 'pump max basal', 'U/h', (0.0, 100.0),
              '0: pump default', unset=0.0),
    ParamSpec('max_bolus_u', 0.0, 'pump max bolus', 'U', (0.0, 100.0), '0: pump default',
              unset=0.0),
    ParamSpec('max_iob_u', 0.0, 'pump max insulin on board', 'U', (0.0, 200.0), '0: none',
              unset=0.0),
    ParamSpec('meal_times_min', [0.0], 'scenario meal start times', 'min'),
    ParamSpec('meal_grams', [0.0], 'scenario meal carbohydrate', 'g'),
    ParamSpec('meal_durations_min', [0.0], 'scenario meal durations', 'min', note='0: 1 min'),
    ParamSpec('dextrose_times_min', [0.0], 'scenario dextrose times', 'min'),
    ParamSpec('dextrose_grams', [0.0], 'scenario dextrose', 'g'),
    ParamSpec('glucagon_times_min', [0.0], 'scenario glucagon times', 'min'),
    ParamSpec('glucagon_ug', [0.0], 'scenario glucagon doses', 'ug'),
    ParamSpec('hr_msg_type', 'Float64', 'heart_rate message type (Float64, Float32, Int32, '
              'UInt16, UInt8, ...)'),
    ParamSpec('hr_reliability', 'best_effort', 'heart_rate subscription QoS: best_effort '
              '(matches any bridge) or reliable (no sample dropped; needs a reliable publisher)',
              choices=('best_effort', 'reliable')),
    ParamSpec('lockstep_wait_hr', True, 'lockstep: wait for the heart rate each step'),
    ParamSpec('lockstep_hr_ahead', False, "lockstep: take every minute's heart rate at once "
              "from heart_rate/ahead (hr_publisher's publish_ahead_min) and publish it on "
              'heart_rate after each /clock, instead of waiting for it'),
    ParamSpec('lockstep_wait_controller', True, "lockstep: wait for the controller's answer to "
              'cgm/announcements'),
    ParamSpec('lockstep_timeout_s', 5.0, 'lockstep: wait limit per step', 's', (0.01, 600.0)),
    ParamSpec('lockstep_grace_s', 0.002, "lockstep: after the controller's answer, keep taking "
              'its other messages for this long', 's', (0.0, 1.0)),
    ParamSpec('wait_for_graph', [''], 'topic:min_publishers:min_subscribers entries that must '
              'be in the graph before time starts'),
    ParamSpec('wait_for_recorder', False, 'wait for the recorder to report every topic matched'),
    ParamSpec('graph_timeout_s', 30.0, 'graph wait limit', 's', (0.0, 600.0)),
    ParamSpec('graph_settle_s', 0.0, 'after the graph is complete, serve callbacks this long '
              'before time starts (a controller whose commands are not matched yet on its '
              'side)', 's', (0.0, 60.0)),
    ParamSpec('lockstep_timeout_fatal', False, 'lockstep: a missing controller answer ends the '
              'run (exit 4) instead of being counted'),
    ParamSpec('progress_file', '', 'write the simulated minute here (at most every 0.25 s of '
              'wall time; for a supervisor)'),
)
