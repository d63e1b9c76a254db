"""Trial scenarios: versioned YAML, validated with errors that name the field (SPEC section 7).

A scenario describes one protocol for any patient: duration, meals (with announcement lead and
bolus policy), exercise bouts or a heart-rate file, rescue carbohydrate and glucagon, the
controller and its parameters, sensor, pump and seed. See ``scenarios/*.yaml`` and
docs/scenarios.md.

The file format is one declarative schema (:data:`SCHEMA`): the loader validates against it and
:func:`json_schema` renders it as the JSON Schema of the docs. Every mapping refuses unknown keys,
every number has both bounds (from :mod:`t1d_ap.limits`), and ``controller.params`` is checked
against the ``ap_controller`` node's declared parameters before any node starts. The YAML itself
is read by :mod:`t1d_ap.safe_yaml` (size limit, no aliases, no duplicate keys).
"""

from __future__ import annotations

import json
import math
import re
import reprlib
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

from ap_controller.parameters import PARAMETERS
from ap_controller.controller_params import REDUCTION_TIMINGS
from hr_publisher.profiles import HeartRateDataError, load_hr_csv
from t1d_ap import limits as L
from t1d_ap import scenario_random
from t1d_ap.safe_yaml import load_bounded, YamlInputError
from t1d_common.records import Bout, Dose, Meal
from virtual_patient.exercise import ExerciseParams

if TYPE_CHECKING:
    from virtual_patient.simulator import Scenario

SCHEMA_VERSION = 1
STRATEGIES = ('none', 'basal_reduction', 'predictive')
CONTROLLER_MODES = ('closed_loop', 'open_loop')
EXERCISE_MODELS = ('bench', 'paper')
SENSORS = ('GuardianRT', 'Dexcom')
PUMPS = ('tslim_x2', 'Insulet', 'Cozmo')
#: Controller parameters a trial sets from other scenario fields (or needs for its plumbing):
#: given in ``controller.params`` they would silently override the field, so they are refused.
RESERVED_PARAMS = {
    'patient': 'the trial sets it per patient (patients, or t1d-ap trial --patients)',
    'closed_loop': 'use controller.mode',
    'exercise_strategy': 'use controller.strategy',
    'wait_for_subscribers': 'the trial sets it for lockstep',
    'hr_msg_type': 'the trial publishes heart_rate as Float64',
    'lockstep': 'the trial sets it from --speed (max: lockstep)',
}


class ScenarioError(ValueError):
    """A scenario file that does not validate; the message names the field."""


@dataclass(frozen=True)
class MealSpec:
    """A scenario meal: ``grams`` over [t_min, t_min + duration_min), announced and bolused."""

    t_min: int
    grams: float
    duration_min: int = 1
    announce_lead_min: int = 5
    bolus: bool = True


@dataclass(frozen=True)
class TrialScenario:
    """A validated scenario.

    Attributes
    ----------
    name : str
        Scenario name (default: file stem).
    description : str
        One paragraph for the report.
    patients : str
        Default patient selection (``adults``, ``adult#001,adult#002``...).
    duration_min : int
        Simulated minutes.
    seed : int
        Seed of sensor and heart-rate noise.
    meals : tuple of MealSpec
        Meals.
    bouts : tuple of Bout
        Exercise bouts (heart-rate schedule).
    hr_file : str
        A heart-rate CSV to replay instead of bouts ('' for none); relative to the YAML file.
    hr_noise_sd_bpm : float
        Heart-rate noise, bpm.
    hr_b_bpm : float or None
        Resting heart rate override, bpm.
    dextrose : tuple of Meal
        Rescue glucose (g), each within one minute.
    glucagon : tuple of Dose
        Glucagon doses (ug).
    controller_mode : str
        ``closed_loop`` (the AP) or ``open_loop`` (programmed basal and meal boluses only).
    strategy : str
        Exercise strategy: ``none``, ``basal_reduction``, ``predictive``.
    controller_params : dict
        Extra ap_controller parameters, checked against the node's declared ones (floating
        point ones as float).
    sensor : dict
        ``model`` (GuardianRT, Dexcom) and ``noise`` (bool).
    pump : dict
        ``model`` and optional limits ``max_basal_u_per_h``, ``max_bolus_u``, ``max_iob_u``.
    exercise_model : str
        Which exercise physiology acts on glucose: ``bench`` (default) or ``paper``.
    controller_command : tuple of str
        An executable run as the controller instead of ``ap_controller`` (argv; empty: ours).
        See docs/controllers.md.
    start_time : str
        Time of day at t = 0, ``HH:MM`` (default ``00:00``: t_min is the minute of the day).
    random_seed : int or None
        The seed the ``random`` block was drawn from (None: nothing drawn). ``meals`` and
        ``bouts`` hold the drawn events.
    """

    name: str
    description: str
    patients: str
    duration_min: int
    seed: int = 0
    meals: tuple = ()
    bouts: tuple = ()
    hr_file: str = ''
    hr_noise_sd_bpm: float = 0.0
    hr_b_bpm: float | None = None
    dextrose: tuple = ()
    glucagon: tuple = ()
    controller_mode: str = 'closed_loop'
    strategy: str = 'none'
    controller_params: dict = field(default_factory=dict)
    sensor: dict = field(default_factory=lambda: {'model': 'GuardianRT', 'noise': True})
    pump: dict = field(default_factory=lambda: {'model': 'tslim_x2'})
    exercise_model: str = 'bench'
    controller_command: tuple = ()
    start_time: str = '00:00'
    random_seed: int | None = None

    @property
    def start_min_of_day(self) -> int:
        """Return the time of day at t = 0 as minutes after midnight, min."""
        return scenario_random.clock_minutes(self.start_time)

    @property
    def exercise_windows(self) -> list[tuple[float, float]]:
        """Return (start, end) of each bout, min."""
        return [(b.start_min, b.end_min) for b in self.bouts]

    def open_loop_scenario(self, cr_g_per_u: float) -> Scenario:
        """Return the batch-simulator scenario of this protocol with meal boluses carbs/CR."""
        # Imported here: the simulator brings numba, which the orchestrator does not need.
        from virtual_patient.simulator import Scenario
        boluses = tuple(Dose(max(m.t_min - m.announce_lead_min, 0), m.grams / cr_g_per_u)
                        for m in self.meals if m.bolus)
        return Scenario(minutes=self.duration_min,
                        meals=tuple(Meal(m.t_min, m.grams, m.duration_min) for m in self.meals),
                        boluses=boluses, bouts=self.bouts, dextrose=self.dextrose,
                        glucagon=self.glucagon)


# -- the schema ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Number:
    """A number in [low, high] (``open_low``: (low, high]); ``whole``: an integer."""

    low: float
    high: float
    doc: str
    default: float | None = None
    whole: bool = False
    open_low: bool = False


@dataclass(frozen=True)
class Text:
    """A string."""

    doc: str
    default: str | None = None


@dataclass(frozen=True)
class Flag:
    """``true`` or ``false``."""

    doc: str
    default: bool | None = None


@dataclass(frozen=True)
class OneOf:
    """One of ``choices`` (compared with their type: ``true`` is not 1)."""

    choices: tuple
    doc: str
    default: object = None


@dataclass(frozen=True)
class Record:
    """A mapping of exactly these ``fields`` (``required`` must be given); null means empty."""

    fields: dict
    doc: str
    required: tuple = ()


@dataclass(frozen=True)
class ListOf:
    """A list of at most ``max_items`` ``item``; null means empty; ``default`` when not given."""

    item: object
    doc: str
    max_items: int = L.EVENTS_MAX
    default: tuple | None = None


@dataclass(frozen=True)
class Clock:
    """A time of day, the string ``HH:MM`` (24 h, 00:00 - 23:59)."""

    doc: str
    default: str | None = None


CLOCK_PATTERN = '^([01][0-9]|2[0-3]):[0-5][0-9]$'


@dataclass(frozen=True)
class ControllerParams:
    """``controller.params``: ap_controller parameters by their declared name, type and range."""

    doc: str


def _t_min(what: str) -> Number:
    return Number(0, L.MINUTES_MAX - 1, f'minute of the {what}, min (< duration_min)', whole=True)


MEAL = Record({
    't_min': _t_min('start of the meal'),
    'grams': Number(0.0, L.CARBS_MAX_G, 'carbohydrate, g', open_low=True),
    'duration_min': Number(1, L.MEAL_DURATION_MAX_MIN, 'eating time, min', 1, whole=True),
    'announce_lead_min': Number(0, L.ANNOUNCE_LEAD_MAX_MIN, 'the meal is announced (and '
                                'bolused) this long before t_min, min', 5, whole=True),
    'bolus': Flag('give a carbs/CR bolus at the announcement', True),
}, 'a meal', required=('t_min', 'grams'))

BOUT = Record({
    'start_min': _t_min('start of the bout'),
    'duration_min': Number(1, L.BOUT_DURATION_MAX_MIN, 'duration of the plateau, min',
                           whole=True),
    'rise_bpm': Number(0.0, L.HR_RISE_MAX_BPM, 'heart-rate rise above rest, bpm (HR_b plus '
                       f'the rises of overlapping bouts <= {L.HR_PEAK_MAX_BPM:g} bpm)'),
    'ramp_up_min': Number(0.0, L.RAMP_MAX_MIN, 'linear ramp from rest to the plateau, min', 0.0),
    'ramp_down_min': Number(0.0, L.RAMP_MAX_MIN, 'linear ramp back to rest after the plateau, '
                            'min', 0.0),
}, 'an exercise bout (heart-rate schedule)', required=('start_min', 'duration_min', 'rise_bpm'))

MEAL_SLOT = Record({
    'at': Clock('mean time of day of the meal, HH:MM'),
    'sd_min': Number(0.0, 720.0, 'SD of the time, min', 0.0),
    'grams': Number(0.0, L.CARBS_MAX_G, 'mean carbohydrate, g', open_low=True),
    'sd_g': Number(0.0, 150.0, 'SD of the carbohydrate, g', 0.0),
    'probability': Number(0.0, 1.0, 'chance the meal is eaten on a day', 1.0),
}, 'a meal slot, drawn once per day', required=('at', 'grams'))

RANDOM = Record({
    'seed': Number(0, L.SEED_MAX, "seed of the draw (default: the scenario's seed)",
                   whole=True),
    'meals': Record({
        'slots': ListOf(MEAL_SLOT, "meal slots (default: simglucose's RandomScenario; [] "
                        'for none)', max_items=48,
                        default=tuple(scenario_random.default_slots())),
        'eat_rate_g_per_min': Number(0.5, 300.0, 'eating rate: a meal lasts grams / rate, '
                                     'min', 5.0),
        'announce_lead_min': Number(0, L.ANNOUNCE_LEAD_MAX_MIN, 'announcement lead of the '
                                    'drawn meals, min', 5, whole=True),
        'bolus': Flag('give a carbs/CR bolus at the announcement', True),
    }, 'meals drawn every day (given: drawn; absent: none)'),
    'exercise': Record({
        'probability': Number(0.0, 1.0, 'chance of a bout on a day', 0.7),
        'earliest': Clock('earliest start of a bout, HH:MM', '09:00'),
        'latest': Clock('latest start of a bout, HH:MM (>= earliest)', '19:00'),
        'min_duration_min': Number(1, L.BOUT_DURATION_MAX_MIN, 'shortest plateau, min', 30,
                                   whole=True),
        'max_duration_min': Number(1, L.BOUT_DURATION_MAX_MIN, 'longest plateau, min '
                                   '(>= min_duration_min)', 60, whole=True),
        'min_rise_bpm': Number(0.0, L.HR_RISE_MAX_BPM, 'smallest heart-rate rise, bpm', 30.0),
        'max_rise_bpm': Number(0.0, L.HR_RISE_MAX_BPM, 'largest heart-rate rise, bpm '
                               '(>= min_rise_bpm)', 60.0),
        'ramp_up_min': Number(0.0, L.RAMP_MAX_MIN, 'ramp from rest to the plateau, min', 5.0),
        'ramp_down_min': Number(0.0, L.RAMP_MAX_MIN, 'ramp back to rest, min', 5.0),
    }, 'at most one bout a day (given: drawn; absent: none)'),
}, 'meals and exercise drawn from a seed, expanded into meals and exercise.bouts before '
   'validation (python -m t1d_ap.scenario --expand FILE prints the result)')

SCHEMA = Record({
    'version': OneOf((SCHEMA_VERSION,), 'schema version', SCHEMA_VERSION),
    'name': Text('scenario name (default: the file name without .yaml)'),
    'description': Text('one paragraph for the report', ''),
    'patients': Text('default patients: adults, adolescents, children, all, or names '
                     'adult#001,child#002', 'adult#001'),
    'duration_min': Number(1, L.MINUTES_MAX, 'simulated time, min', whole=True),
    'start_time': Clock('time of day at t = 0, HH:MM in quotes (YAML reads an unquoted 10:30 '
                        'as the number 630)', '00:00'),
    'seed': Number(0, L.SEED_MAX, 'seed of sensor and heart-rate noise', 0, whole=True),
    'exercise_model': OneOf(EXERCISE_MODELS, 'exercise physiology acting on glucose', 'bench'),
    'meals': ListOf(MEAL, 'meals (carbohydrate starting in one minute, with dextrose, <= '
                    f'{L.CARBS_MAX_G:g} g)'),
    'exercise': Record({
        'bouts': ListOf(BOUT, 'exercise bouts'),
        'hr_file': Text('heart-rate CSV (time min, bpm) to replay instead of bouts, relative '
                        'to the scenario file; must exist', ''),
        'noise_sd_bpm': Number(0.0, L.HR_NOISE_MAX_BPM, 'heart-rate noise SD, bpm', 0.0),
        'hr_b_bpm': Number(L.HR_REST_MIN_BPM, L.HR_REST_MAX_BPM, "resting heart rate HR_b, bpm "
                           "(default: the patient's)"),
    }, 'heart rate: bouts or a recorded file'),
    'rescue': Record({
        'dextrose': ListOf(Record({
            't_min': _t_min('dose'),
            'grams': Number(0.0, L.CARBS_MAX_G, 'oral glucose, g', open_low=True),
        }, 'oral dextrose', required=('t_min', 'grams')), 'rescue carbohydrate'),
        'glucagon': ListOf(Record({
            't_min': _t_min('dose'),
            'ug': Number(0.0, L.GLUCAGON_MAX_UG, 'subcutaneous glucagon, ug (<= '
                         f'{L.GLUCAGON_MAX_UG:g} ug in one minute)', open_low=True),
        }, 'a glucagon dose', required=('t_min', 'ug')), 'glucagon doses'),
    }, 'rescue treatments'),
    'controller': Record({
        'mode': OneOf(CONTROLLER_MODES, 'closed_loop (the AP) or open_loop (programmed basal '
                      'and meal boluses)', 'closed_loop'),
        'strategy': OneOf(STRATEGIES, 'exercise strategy', 'none'),
        'params': ControllerParams('ap_controller parameters (docs/nodes.md)'),
        'command': ListOf(Text('one argument'), 'run this executable (argv) as the controller '
                          'instead of ap_controller (docs/controllers.md); its own parameters '
                          'go in it: --ros-args -p name:=value', max_items=100),
    }, 'the controller'),
    'sensor': Record({
        'model': OneOf(SENSORS, 'CGM model', 'GuardianRT'),
        'noise': Flag('CGM noise', True),
    }, 'the CGM'),
    'pump': Record({
        'model': OneOf(PUMPS, 'pump model (its own limits)', 'tslim_x2'),
        'max_basal_u_per_h': Number(0.0, L.BASAL_MAX_U_PER_H, 'override of the highest basal '
                                    'rate, U/h', open_low=True),
        'max_bolus_u': Number(0.0, L.BOLUS_MAX_U, 'override of the largest bolus, U',
                              open_low=True),
        'max_iob_u': Number(0.0, L.IOB_MAX_U, 'insulin-on-board limit, U', open_low=True),
    }, 'the insulin pump'),
    'random': RANDOM,
}, 'a t1d_exercise_ap trial scenario', required=('duration_min',))

#: name -> (default, low, high) of the ap_controller node's declared parameters.
_PARAM_TABLE = {name: (default, low, high) for name, default, _d, low, high in PARAMETERS}
_PARAM_DOCS = {name: doc for name, _v, doc, _l, _h in PARAMETERS}
_PARAM_CHOICES = {'reduction_timing': tuple(REDUCTION_TIMINGS)}
#: Bounds of the elements of list parameters (the node has none: a huge horizon would make a
#: trajectory of that many samples), min.
_PARAM_ITEM_BOUNDS = {'predictor_horizons_min': (0.0, 240.0)}


# -- validation ---------------------------------------------------------------------------------

def _join(where: str, key) -> str:
    return f'{where}.{key}' if where else str(key)


def _describe(value) -> str:
    # reprlib: a long list or string is cut before it is rendered, not after.
    return reprlib.repr(value)


def _validate(spec, value, where: str):
    """Return ``value`` checked against ``spec`` (defaults filled in); raise ScenarioError."""
    if isinstance(spec, Record):
        return _validate_record(spec, value, where)
    if isinstance(spec, ListOf):
        if value is None:
            return []
        if not isinstance(value, list):
            raise ScenarioError(f'{where}: expected a list, got {type(value).__name__}')
        if len(value) > spec.max_items:
            raise ScenarioError(f'{where}: at most {spec.max_items} entries, got {len(value)}')
        return [_validate(spec.item, v, f'{where}[{i}]') for i, v in enumerate(value)]
    if isinstance(spec, Number):
        return _number(spec, value, where)
    if isinstance(spec, Text):
        if not isinstance(value, str):
            raise ScenarioError(f'{where}: expected a string, got {_describe(value)}')
        return value
    if isinstance(spec, Flag):
        if not isinstance(value, bool):
            raise ScenarioError(f'{where}: expected true or false, got {_describe(value)}')
        return value
    if isinstance(spec, Clock):
        return _clock(value, where)
    if isinstance(spec, OneOf):
        if not any(type(value) is type(c) and value == c for c in spec.choices):
            raise ScenarioError(f'{where}: {_describe(value)} is not one of '
                                f'{", ".join(map(str, spec.choices))}')
        return value
    if isinstance(spec, ControllerParams):
        return _controller_params(value, where)
    raise TypeError(f'unknown spec {spec!r}')


def _validate_record(spec: Record, value, where: str) -> dict:
    name = where or 'scenario'
    if value is None and where and not spec.required:   # `exercise:` with nothing under it
        value = {}
    if not isinstance(value, dict):
        raise ScenarioError(f'{name}: expected a mapping, got {type(value).__name__}')
    unknown = [k for k in value if k not in spec.fields]
    if unknown:
        raise ScenarioError(f'{name}: unknown field(s) {", ".join(sorted(map(str, unknown)))}; '
                            f'known: {", ".join(spec.fields)}')
    out = {}
    for key, sub in spec.fields.items():
        if key in value:
            out[key] = _validate(sub, value[key], _join(where, key))
        elif key in spec.required:
            raise ScenarioError(f'{_join(where, key)}: required field is missing')
        elif isinstance(sub, ListOf) and sub.default is not None:
            out[key] = _validate(sub, list(sub.default), _join(where, key))
        elif isinstance(sub, (Record, ListOf, ControllerParams)):
            out[key] = _validate(sub, None, _join(where, key))
        elif getattr(sub, 'default', None) is not None:
            out[key] = sub.default
    return out


def _clock(value, where: str) -> str:
    if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 24 * 60:
        # YAML 1.1 reads an unquoted 07:00 as the base-60 number 420.
        raise ScenarioError(f'{where}: expected a time of day "HH:MM" in quotes, got {value} '
                            f'(an unquoted {value // 60:02d}:{value % 60:02d} is a number '
                            'in YAML)')
    if not isinstance(value, str) or not re.fullmatch(CLOCK_PATTERN, value):
        raise ScenarioError(f'{where}: expected a time of day HH:MM (00:00 - 23:59), got '
                            f'{_describe(value)}')
    return value


def _number(spec: Number, value, where: str):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        what = 'a whole number' if spec.whole else 'a number'
        raise ScenarioError(f'{where}: expected {what}, got {_describe(value)}')
    if not math.isfinite(value):
        raise ScenarioError(f'{where}: must be finite, got {value}')
    if spec.whole:
        if value != int(value):
            raise ScenarioError(f'{where}: expected a whole number, got {value!r}')
        value = int(value)
    else:
        value = float(value)
    shown = value if spec.whole else f'{value:g}'
    if value < spec.low or (spec.open_low and value == spec.low):
        raise ScenarioError(f'{where}: must be {">" if spec.open_low else ">="} {spec.low:g}, '
                            f'got {shown}')
    if value > spec.high:
        raise ScenarioError(f'{where}: must be <= {spec.high:g}, got {shown}')
    return value


def _controller_params(value, where: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ScenarioError(f'{where}: expected a mapping, got {type(value).__name__}')
    out = {}
    for key, v in value.items():
        here = _join(where, key)
        if key in RESERVED_PARAMS:
            raise ScenarioError(f'{here}: not allowed here: {RESERVED_PARAMS[key]}')
        if key not in _PARAM_TABLE:
            raise ScenarioError(f'{where}: unknown ap_controller parameter {_describe(key)} '
                                '(docs/nodes.md lists them)')
        default, low, high = _PARAM_TABLE[key]
        out[key] = _param_value(default, low, high, v, here, _PARAM_CHOICES.get(key),
                                _PARAM_ITEM_BOUNDS.get(key, (-math.inf, math.inf)))
    return out


def _param_value(default, low, high, v, where, choices=None,
                 item_bounds=(-math.inf, math.inf)):
    """Check ``v`` as the node would declare it (type of ``default``, range [low, high])."""
    if isinstance(default, bool):
        return _validate(Flag(''), v, where)
    if isinstance(default, (int, float)):
        # An int for a floating-point parameter is made a float here: ROS would refuse it.
        return _number(Number(-math.inf if low is None else low,
                              math.inf if high is None else high, '',
                              whole=isinstance(default, int)), v, where)
    if isinstance(default, str):
        v = _validate(Text(''), v, where)
        if choices and v not in choices:
            raise ScenarioError(f'{where}: {_describe(v)} is not one of {", ".join(choices)}')
        return v
    if isinstance(default, list):   # a list of floats (ROS cannot type an empty list)
        if not isinstance(v, list) or not v:
            raise ScenarioError(f'{where}: expected a non-empty list of numbers, got '
                                f'{_describe(v)}')
        item_low, item_high = item_bounds
        item = Number(item_low, item_high, '', open_low=True)
        return [_number(item, x, f'{where}[{i}]') for i, x in enumerate(v)]
    raise TypeError(f'parameter {where} has an unsupported default {default!r}')


# -- loading ------------------------------------------------------------------------------------

def load_scenario(path: str | Path) -> TrialScenario:
    """Read and validate a scenario YAML file (bounded size, no aliases, no duplicate keys)."""
    path = Path(path)
    try:
        data = load_bounded(path, L.SCENARIO_FILE_MAX_BYTES, L.SCENARIO_DEPTH_MAX,
                            L.SCENARIO_VALUES_MAX)
    except YamlInputError as exc:
        raise ScenarioError(f'scenario {exc}') from None
    if data is None:
        raise ScenarioError(f'scenario {path}: the file is empty')
    return parse_scenario(data, default_name=path.stem, base_dir=path.parent)


def expand_scenario(data) -> dict:
    """Return the concrete scenario mapping of ``data``: its ``random`` block drawn.

    The same seed gives the same mapping. Without ``random``, ``data`` unchanged. Raise
    ScenarioError naming the field when ``data`` does not validate.
    """
    d = _validate(SCHEMA, data, '')
    if 'random' not in data:
        return data
    rand, raw = d['random'], data.get('random') or {}
    ex = rand['exercise']
    if 'exercise' in raw:
        if (d['exercise'] or {}).get('hr_file'):
            raise ScenarioError('random.exercise: not with exercise.hr_file (bouts or a file)')
        order = {'earliest': scenario_random.clock_minutes(ex['earliest']),
                 'latest': scenario_random.clock_minutes(ex['latest'])}
        for low, high in (('earliest', 'latest'), ('min_duration_min', 'max_duration_min'),
                          ('min_rise_bpm', 'max_rise_bpm')):
            if order.get(low, ex[low]) > order.get(high, ex[high]):
                raise ScenarioError(f'random.exercise.{high}: must be >= {low} ({ex[low]}), '
                                    f'got {ex[high]}')
    return scenario_random.expand(data, d)


def parse_scenario(data, default_name: str = 'scenario', base_dir: Path = Path('.')):
    """Validate a scenario mapping (as loaded from YAML); raise ScenarioError naming the field.

    A ``random`` block is drawn first (:func:`expand_scenario`) and the concrete scenario
    validated by the same schema.
    """
    d = _validate(SCHEMA, data, '')
    if 'random' in data:
        seed = d['random'].get('seed', d['seed'])
        concrete = parse_scenario(expand_scenario(data), default_name, base_dir)
        return replace(concrete, random_seed=seed)
    duration = d['duration_min']
    meals = tuple(MealSpec(**m) for m in d['meals'])
    for i, m in enumerate(meals):
        _within(m.t_min, duration, f'meals[{i}].t_min')
    exercise = d['exercise']
    bouts = tuple(Bout(float(b['start_min']), float(b['duration_min']), b['rise_bpm'],
                       b['ramp_up_min'], b['ramp_down_min']) for b in exercise['bouts'])
    for i, b in enumerate(bouts):
        _within(int(b.start_min), duration, f'exercise.bouts[{i}].start_min')
    hr_b = exercise.get('hr_b_bpm')
    peak = L.peak_hr_bpm(hr_b if hr_b is not None else ExerciseParams().hr_b_bpm, bouts)
    if peak > L.HR_PEAK_MAX_BPM:
        raise ScenarioError(f'exercise.bouts: the heart rate would reach {peak:g} bpm (HR_b + '
                            f'the rises of overlapping bouts); at most {L.HR_PEAK_MAX_BPM:g} bpm')
    hr_file = exercise['hr_file']
    if hr_file and bouts:
        raise ScenarioError('exercise: give either bouts or hr_file, not both')
    if hr_file:
        hr_file = _check_hr_file(hr_file, base_dir)
    rescue = d['rescue']
    dextrose = tuple(Meal(r['t_min'], r['grams'], 1) for r in rescue['dextrose'])
    glucagon = tuple(Dose(r['t_min'], r['ug']) for r in rescue['glucagon'])
    for i, r in enumerate(dextrose):
        _within(r.t_min, duration, f'rescue.dextrose[{i}].t_min')
    for i, dose in enumerate(glucagon):
        _within(dose.t_min, duration, f'rescue.glucagon[{i}].t_min')
    _per_minute(meals + dextrose, lambda m: m.grams, L.CARBS_MAX_G, 'g of carbohydrate',
                'meals')
    _per_minute(glucagon, lambda g: g.amount, L.GLUCAGON_MAX_UG, 'ug of glucagon',
                'rescue.glucagon')
    controller, pump = d['controller'], d['pump']
    if controller['command']:
        # mode, strategy and params configure ap_controller: with another controller they
        # would silently do nothing.
        given = sorted(set(data.get('controller') or {}) & {'mode', 'strategy', 'params'})
        if given:
            raise ScenarioError(f'controller.{given[0]}: applies to ap_controller only, not to '
                                'controller.command (pass its parameters in the command: '
                                '--ros-args -p name:=value)')
        if not all(controller['command']):
            raise ScenarioError('controller.command: an argument is empty')
    return TrialScenario(
        name=d.get('name', default_name), description=d['description'],
        patients=d['patients'], duration_min=duration, seed=d['seed'], meals=meals,
        bouts=bouts, hr_file=hr_file, hr_noise_sd_bpm=exercise['noise_sd_bpm'], hr_b_bpm=hr_b,
        dextrose=dextrose, glucagon=glucagon, controller_mode=controller['mode'],
        strategy=controller['strategy'], controller_params=controller['params'],
        sensor=d['sensor'], pump=pump, exercise_model=d['exercise_model'],
        controller_command=tuple(controller['command']), start_time=d['start_time'])


def _within(t_min: int, duration: int, where: str) -> None:
    if t_min >= duration:
        raise ScenarioError(f'{where}: must be < duration_min ({duration}), got {t_min}')


def _per_minute(items, amount, high: float, unit: str, where: str) -> None:
    for t, total in sorted(L.per_minute_totals(items, amount).items()):
        if total > high:
            raise ScenarioError(f'{where}: {total:g} {unit} in minute {t}, more than the '
                                f'{high:g} allowed in one minute')


def _check_hr_file(hr_file: str, base_dir: Path) -> str:
    path = Path(hr_file)
    if not path.is_absolute():
        path = (base_dir / path).resolve()
    if not path.is_file():
        raise ScenarioError(f'exercise.hr_file: no such file: {path}')
    try:
        load_hr_csv(str(path))
    except HeartRateDataError as exc:
        raise ScenarioError(f'exercise.hr_file: {exc}') from None
    return str(path)


# -- JSON Schema --------------------------------------------------------------------------------

def json_schema() -> dict:
    """Return the JSON Schema (draft 2020-12) of a scenario file, generated from :data:`SCHEMA`.

    Rules across fields are in the descriptions: times before ``duration_min``, the heart-rate
    peak, per-minute totals, bouts or ``hr_file``.
    """
    out: dict[str, object] = {'$schema': 'https://json-schema.org/draft/2020-12/schema',
                              'title': 't1d_exercise_ap scenario, version 1'}
    out.update(_json(SCHEMA))
    return out


def _json(spec) -> dict[str, object]:
    out: dict[str, object]
    if isinstance(spec, Record):
        nullable = spec is not SCHEMA and not spec.required
        out = {'description': spec.doc, 'type': ['object', 'null'] if nullable else 'object',
               'properties': {k: _json(v) for k, v in spec.fields.items()},
               'additionalProperties': False}
        if spec.required:
            out['required'] = list(spec.required)
        return out
    if isinstance(spec, ListOf):
        out = {'description': spec.doc, 'type': ['array', 'null'], 'items': _json(spec.item),
               'maxItems': spec.max_items}
        if spec.default is not None:
            out['default'] = list(spec.default)
        return out
    if isinstance(spec, Number):
        out = {'description': spec.doc, 'type': 'integer' if spec.whole else 'number',
               'exclusiveMinimum' if spec.open_low else 'minimum': spec.low,
               'maximum': spec.high}
    elif isinstance(spec, Text):
        out = {'description': spec.doc, 'type': 'string'}
    elif isinstance(spec, Clock):
        out = {'description': spec.doc, 'type': 'string', 'pattern': CLOCK_PATTERN}
    elif isinstance(spec, Flag):
        out = {'description': spec.doc, 'type': 'boolean'}
    elif isinstance(spec, OneOf):
        out = {'description': spec.doc, 'enum': list(spec.choices)}
    elif isinstance(spec, ControllerParams):
        return {'description': spec.doc, 'type': ['object', 'null'],
                'properties': {name: _param_json(name) for name in _PARAM_TABLE
                               if name not in RESERVED_PARAMS},
                'additionalProperties': False}
    else:
        raise TypeError(f'unknown spec {spec!r}')
    if getattr(spec, 'default', None) is not None:
        out['default'] = spec.default
    return out


def _param_json(name: str) -> dict[str, object]:
    default, low, high = _PARAM_TABLE[name]
    out: dict[str, object] = {'description': _PARAM_DOCS[name]}
    if isinstance(default, bool):
        out['type'] = 'boolean'
    elif isinstance(default, (int, float)):
        out['type'] = 'integer' if isinstance(default, int) else 'number'
        if low is not None:
            out.update(minimum=low, maximum=high)
    elif isinstance(default, str):
        out['type'] = 'string'
        if name in _PARAM_CHOICES:
            out['enum'] = list(_PARAM_CHOICES[name])
    else:
        items: dict[str, object] = {'type': 'number'}
        if name in _PARAM_ITEM_BOUNDS:
            low, high = _PARAM_ITEM_BOUNDS[name]
            items.update(exclusiveMinimum=low, maximum=high)
        out.update(type='array', items=items, minItems=1)
    out['default'] = default
    return out


SCHEMA_BEGIN = '<!-- generated: python -m t1d_ap.scenario --docs docs/scenarios.md -->'
SCHEMA_END = '<!-- end of generated schema -->'


def schema_block() -> str:
    """Return the JSON Schema as the fenced block docs/scenarios.md holds between markers."""
    return f'{SCHEMA_BEGIN}\n```json\n{json.dumps(json_schema(), indent=2)}\n```\n{SCHEMA_END}'


def _main(argv) -> int:
    """Print the JSON Schema, or with ``--docs FILE`` rewrite the block between the markers.

    ``--expand FILE`` prints the concrete scenario of FILE (its ``random`` block drawn) as YAML;
    a file that does not validate is one line on stderr and status 2.
    """
    if len(argv) == 2 and argv[0] == '--expand':
        import yaml
        path = Path(argv[1])
        try:
            data = load_bounded(path, L.SCENARIO_FILE_MAX_BYTES, L.SCENARIO_DEPTH_MAX,
                                L.SCENARIO_VALUES_MAX)
            concrete = expand_scenario(data if data is not None else {})
            load_scenario(path)   # every rule across fields too
        except (YamlInputError, ScenarioError, OSError) as exc:
            print(f'scenario: error: {exc}', file=sys.stderr)
            return 2
        sys.stdout.write(yaml.safe_dump(concrete, sort_keys=False))
        return 0
    if len(argv) == 2 and argv[0] == '--docs':
        path = Path(argv[1])
        text = path.read_text()
        start, end = text.index(SCHEMA_BEGIN), text.index(SCHEMA_END) + len(SCHEMA_END)
        path.write_text(text[:start] + schema_block() + text[end:])
        return 0
    if argv:
        print('usage: python -m t1d_ap.scenario [--docs FILE | --expand FILE]',
              file=sys.stderr)
        return 2
    json.dump(json_schema(), sys.stdout, indent=2)
    sys.stdout.write('\n')
    return 0


if __name__ == '__main__':
    sys.exit(_main(sys.argv[1:]))
