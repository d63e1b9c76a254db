"""A patient session's settings, and building them from ROS parameter arrays (no model here).

Kept apart from :mod:`virtual_patient.session` so that what only describes a session (the
node's declared parameters, its command line) does not import the model's compiled kernels:
the ``virtual_patient`` node joins the DDS graph first and loads the model while discovery runs.
"""

from __future__ import annotations

from dataclasses import dataclass

from t1d_common.parameters import param
from t1d_common.records import Dose, Meal
from virtual_patient.exercise import DEFAULT_EXERCISE_MODEL, EXERCISE_MODELS
from virtual_patient.pump import PumpParams
from virtual_patient.sensor import SensorParams


@dataclass(frozen=True)
class SessionConfig:
    """Settings of a patient session.

    Attributes
    ----------
    meals : tuple of Meal
        Scenario meals (g over minutes).
    dextrose : tuple of Meal
        Scenario rescue glucose (tablets: fast-acting, its own absorption path), g.
    glucagon : tuple of Dose
        Scenario glucagon doses, ug.
    announce_lead_min : int
        Minutes before a meal its announcement is due.
    programmed_basal_u_per_h : float or None
        The pump's programmed basal, U/h; None: the patient's own.
    command_timeout_min : float
        A basal command expires to the programmed basal after this long, min.
    hr_stale_min : float
        Without a heart-rate sample for this long, the patient falls back to HR_b, min.
    seed : int
        Sensor-noise seed.
    sensor_noise : bool
        CGM noise on or off.
    sensor : SensorParams
        CGM model.
    pump : PumpParams
        Pump limits.
    exercise_model : str
        ``bench`` (default) or ``paper`` (:mod:`virtual_patient.exercise`).
    """

    meals: tuple = ()
    dextrose: tuple = ()
    glucagon: tuple = ()
    announce_lead_min: int = param(5, description='meal announcement lead time', unit='min',
                                   range=(0, 240))
    programmed_basal_u_per_h: float | None = param(None, description="pump's programmed basal",
                                                   unit='U/h', range=(-1.0, 50.0),
                                                   note="<0: the patient's own", unset=-1.0)
    command_timeout_min: float = param(30.0, description='a basal command expires to the '
                                       'programmed basal after this', unit='min',
                                       range=(1.0, 1440.0))
    hr_stale_min: float = param(2.0, description='no heart rate for this long -> HR_b',
                                unit='min', range=(0.5, 600.0))
    seed: int = param(0, description='CGM noise seed', range=(0, 2**31 - 1))
    sensor_noise: bool = param(True, description='CGM noise on/off')
    sensor: SensorParams = SensorParams()
    pump: PumpParams = PumpParams()
    exercise_model: str = param(DEFAULT_EXERCISE_MODEL, description='exercise physiology: bench '
                                '(default) or paper (the published equations)',
                                choices=EXERCISE_MODELS)


def meals_from_arrays(times, grams, durations=()) -> tuple:
    """Build meals from parallel arrays (ROS parameters); durations default to 1 min."""
    durations = list(durations) or [1] * len(times)
    if not len(times) == len(grams) == len(durations):
        raise ValueError('meal parameters must have equal lengths (times, grams, durations)')
    return tuple(Meal(int(t), float(g), int(d)) for t, g, d in zip(times, grams, durations))


def doses_from_arrays(times, amounts) -> tuple:
    """Build doses from parallel arrays (ROS parameters)."""
    if len(times) != len(amounts):
        raise ValueError('dose parameters must have equal lengths (times, amounts)')
    return tuple(Dose(int(t), float(a)) for t, a in zip(times, amounts))
