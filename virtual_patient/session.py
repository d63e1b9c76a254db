"""One virtual patient advancing minute by minute: model, pump, CGM and scenario (ROS-free).

This is what the ``virtual_patient`` node drives; the model step is the batch simulator's
:func:`virtual_patient.model.advance`, so the two front ends share one implementation. Inputs
received during minute t (heart rate, commands, carbs, glucagon) act over [t, t+1).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from t1d_common.heart_rate import HR_MAX_BPM, HR_MIN_BPM, HR_REST_MAX_BPM
from t1d_common.limits import CARBS_MAX_G, GLUCAGON_MAX_UG
from t1d_common.units import MG_PER_G, MIN_PER_H
from virtual_patient.exercise import check_exercise_model, u_hr_from_hr
from virtual_patient.intake import Intake, intake_schedule, meal_size_mg
from virtual_patient.model import (
    advance, DEFAULT_SUBSTEPS, initial_state, N_INPUTS, S, U)
from virtual_patient.params import model_parameters, P, Patient
from virtual_patient.pump import Decision, Pump
from virtual_patient.sensor import CGM, noise_seed
# The settings live apart from the stepping, in a module without the model (no numba).
from virtual_patient.session_config import SessionConfig


@dataclass
class PatientSession:
    """A patient at minute ``minute``; call the input methods, then :meth:`advance`."""

    patient: Patient
    config: SessionConfig = SessionConfig()
    iob_fn: Callable[..., float] | None = None
    counts: Counter = field(default_factory=Counter)

    def __post_init__(self):
        self.params = model_parameters(self.patient,
                                       check_exercise_model(self.config.exercise_model))
        self.x = initial_state(self.patient)
        self.minute = 0
        self.pump = Pump(self.config.pump)
        self.cgm = CGM(self.config.sensor, noise_seed(self.config.seed, self.patient.name),
                       noise=self.config.sensor_noise)
        own = self.patient.basal_u_per_h
        programmed = self.config.programmed_basal_u_per_h
        self.programmed_basal_u_per_h = own if programmed is None else programmed
        self.basal_u_per_h = self.programmed_basal_u_per_h
        self.basal_expires_min = math.inf
        self.hr_bpm = self.patient.hr_b_bpm
        self.hr_b_bpm = self.patient.hr_b_bpm
        self.hr_minute = -math.inf
        self.meal_size_mg = 0.0
        self.last_delivered_u_per_h = 0.0
        self.boluses: list[tuple[float, float]] = []
        self._intake = Intake()
        self._prev_carbs_mg = 0.0
        self._schedule = intake_schedule(self.config.meals, self.config.dextrose,
                                         self.config.glucagon)

    # -- observations -------------------------------------------------------------------
    @property
    def bg_mgdl(self) -> float:
        """Return the true plasma glucose Gp/Vg, mg/dL."""
        return float(self.x[S.GP] / self.patient.table['Vg'])

    def cgm_reading(self) -> float | None:
        """Return the CGM reading of this minute (mg/dL) if it is a sample time, else None."""
        if not self.cgm.is_sample_time(self.minute):
            return None
        return self.cgm.read(self.minute, float(self.x[S.GS] / self.patient.table['Vg']))

    def announcements_due(self) -> list[float]:
        """Return the grams of scenario meals whose announcement is due this minute."""
        lead = self.config.announce_lead_min
        return [m.grams for m in self.config.meals
                if max(m.t_min - lead, 0) == self.minute]

    def hr_stale(self) -> bool:
        """Return True when no heart-rate sample arrived in the last ``hr_stale_min``."""
        return self.minute - self.hr_minute > self.config.hr_stale_min

    # -- inputs ---------------------------------------------------------------------------
    def set_heart_rate(self, bpm) -> bool:
        """Take a heart-rate sample (bpm); refuse and count NaN or values outside 30-230."""
        value = _finite(bpm)
        if value is None or not HR_MIN_BPM <= value <= HR_MAX_BPM:
            self.counts['heart_rate_refused'] += 1
            return False
        self.hr_bpm = value
        self.hr_minute = self.minute
        self.counts['heart_rate_accepted'] += 1
        return True

    def set_hr_baseline(self, bpm: float) -> None:
        """Use ``bpm`` as the resting heart rate HR_b from this minute on (a finite 30-150)."""
        value = _finite(bpm)
        if value is None or not HR_MIN_BPM <= value <= HR_REST_MAX_BPM:
            raise ValueError(f'HR_b must be a finite 30-150 bpm, got {bpm!r}')
        self.hr_b_bpm = value
        # The bench model measures intensity on the heart-rate reserve HR_max - HR_b.
        self.params[P.HRR] = self.patient.with_exercise(hr_b_bpm=value).exercise.hr_reserve_bpm

    def command_basal(self, u_per_h) -> Decision:
        """Apply a basal command (U/h) through the pump; it holds until replaced or expired."""
        decision = self.pump.basal(u_per_h)
        if decision.outcome != 'refused':
            self.basal_u_per_h = decision.delivered
            self.basal_expires_min = self.minute + self.config.command_timeout_min
        return decision

    def command_bolus(self, units) -> Decision:
        """Apply a bolus command (U) through the pump (max bolus, max IOB)."""
        iob = self.iob_fn(self.minute, self.boluses) if self.iob_fn else 0.0
        pending = self._intake.bolus_u
        decision = self.pump.bolus(units, iob_u=iob + pending, pending_u=pending)
        if decision.delivered > 0:
            self._intake.bolus_u += decision.delivered
        return decision

    def add_carbs(self, grams) -> bool:
        """Eat ``grams`` of carbohydrate during this minute; refuse NaN, <= 0 or > 300 g."""
        value = _finite(grams)
        if value is None or not 0 < value <= CARBS_MAX_G:
            self.counts['carbs_refused'] += 1
            return False
        self._intake.carbs_mg += value * MG_PER_G
        self._intake.new_meal_mg += value * MG_PER_G
        self.counts['carbs_accepted'] += 1
        return True

    def add_glucagon(self, ug) -> bool:
        """Give ``ug`` of subcutaneous glucagon this minute; refuse NaN, <= 0 or > 1000 ug."""
        value = _finite(ug)
        if value is None or not 0 < value <= GLUCAGON_MAX_UG:
            self.counts['glucagon_refused'] += 1
            return False
        self._intake.glucagon_ug += value
        self.counts['glucagon_accepted'] += 1
        return True

    # -- time -----------------------------------------------------------------------------
    def inputs(self) -> np.ndarray:
        """Return the model inputs of the current minute (without consuming them)."""
        planned = self._schedule.get(self.minute, Intake())
        carbs = planned.carbs_mg + self._intake.carbs_mg
        new_meal = planned.new_meal_mg + self._intake.new_meal_mg
        meal_size = meal_size_mg(self.meal_size_mg, self._prev_carbs_mg, carbs, new_meal)
        hr = self.hr_b_bpm if self.hr_stale() else self.hr_bpm
        u_hr = u_hr_from_hr(hr, self.hr_b_bpm)
        u = np.zeros(N_INPUTS)
        u[U.CHO] = carbs
        u[U.MEAL_SIZE] = meal_size
        u[U.INSULIN] = self.current_basal_u_per_h() / MIN_PER_H + self._intake.bolus_u
        u[U.U_HR] = u_hr
        u[U.EXERCISING] = 1.0 if u_hr > self.patient.exercise.threshold_bpm else 0.0
        u[U.GLUCAGON] = planned.glucagon_ug + self._intake.glucagon_ug
        u[U.DEXTROSE] = planned.dextrose_mg
        return u

    def current_basal_u_per_h(self) -> float:
        """Return the basal in force this minute: the last command, or programmed if expired."""
        if self.minute >= self.basal_expires_min:
            self.basal_u_per_h = self.programmed_basal_u_per_h
            self.basal_expires_min = math.inf
            self.counts['basal_command_expired'] += 1
        return self.basal_u_per_h

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the model step, changing nothing.

        The first step of a process otherwise pays the compilation, 20-30 s on a loaded
        machine with a cold cache: a node does it before simulated time starts.
        """
        advance(self.x, self.params, np.zeros(N_INPUTS), 1.0, DEFAULT_SUBSTEPS)

    def advance(self) -> float:
        """Advance one minute; return the insulin delivered over it, U/h."""
        u = self.inputs()
        self.x, saturated = advance(self.x, self.params, u, 1.0, DEFAULT_SUBSTEPS)
        if saturated:
            self.counts['km0_saturated_min'] += 1
        if self._intake.bolus_u > 0:
            self.boluses.append((float(self.minute), self._intake.bolus_u))
        self.meal_size_mg = float(u[U.MEAL_SIZE])
        self._prev_carbs_mg = float(u[U.CHO])
        self.last_delivered_u_per_h = float(u[U.INSULIN] * MIN_PER_H)
        self._intake = Intake()
        self.minute += 1
        return self.last_delivered_u_per_h


def _finite(value) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None
