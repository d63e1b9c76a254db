"""CGM sensor: the model's subcutaneous glucose plus seeded, autocorrelated Johnson-SU noise.

The noise follows the UVA/Padova sensor error model (Breton and Kovatchev, J Diabetes Sci
Technol 2008), as simglucose implements it: a 15-min sequence e_k = PACF (e_{k-1} + v_k),
v_k ~ N(0, 1), mapped through the Johnson SU transform xi + lambda sinh((e - gamma) / delta),
then interpolated to the sensor's sample times. Here the interpolation is a Catmull-Rom cubic
between 15-min knots, so the noise can be produced one sample at a time (as the ROS node needs)
and is identical to the batch result. Readings are clipped to the sensor range.
"""

from __future__ import annotations

import csv
import math
import zlib
from dataclasses import dataclass
from importlib import resources

import numpy as np

KNOT_MIN = 15.0


@dataclass(frozen=True)
class SensorParams:
    """CGM parameters (defaults: simglucose's GuardianRT row, range narrowed to 40-400 mg/dL).

    Attributes
    ----------
    name : str
        Sensor name.
    pacf : float
        Autocorrelation of the 15-min error sequence.
    gamma, lambda_, delta, xi : float
        Johnson SU parameters (lambda_ and xi in mg/dL).
    sample_min : int
        Sample period, min.
    min_mgdl, max_mgdl : float
        Reporting range; readings are clipped to it, mg/dL.
    """

    name: str = 'GuardianRT'
    pacf: float = 0.7
    gamma: float = -0.5444
    lambda_: float = 15.9574
    delta: float = 1.6898
    xi: float = -5.47
    sample_min: int = 5
    min_mgdl: float = 40.0
    max_mgdl: float = 400.0


def sensor_params(name: str = 'GuardianRT') -> SensorParams:
    """Return the noise parameters of a sensor of the population table (range 40-400 mg/dL)."""
    with resources.files('virtual_patient').joinpath('data', 'sensor_params.csv').open() as f:
        rows = {r['Name']: r for r in csv.DictReader(f)}
    if name not in rows:
        raise ValueError(f'unknown sensor {name!r}; known: {", ".join(rows)}')
    r = rows[name]
    return SensorParams(name=name, pacf=float(r['PACF']), gamma=float(r['gamma']),
                        lambda_=float(r['lambda']), delta=float(r['delta']), xi=float(r['xi']),
                        sample_min=5)


def noise_seed(seed: int, patient_name: str) -> list[int]:
    """Return the seed sequence of one patient's sensor: the same in every process."""
    return [int(seed), zlib.crc32(patient_name.encode())]


class CGMNoise:
    """Seeded sensor error (mg/dL) at any time, generated lazily and reproducibly."""

    def __init__(self, params: SensorParams, seed):
        self.params = params
        self._rng = np.random.default_rng(seed)
        self._e: list[float] = []
        self._knots: list[float] = []

    def _knot(self, k: int) -> float:
        p = self.params
        while len(self._knots) <= k:
            v = self._rng.standard_normal()
            e = v if not self._e else p.pacf * (self._e[-1] + v)
            self._e.append(e)
            self._knots.append(p.xi + p.lambda_ * math.sinh((e - p.gamma) / p.delta))
        return self._knots[k]

    def at(self, t_min: float) -> float:
        """Return the error (mg/dL) at time ``t_min`` >= 0."""
        k = int(t_min // KNOT_MIN)
        s = t_min / KNOT_MIN - k
        p0 = self._knot(max(k - 1, 0))
        p1, p2, p3 = self._knot(k), self._knot(k + 1), self._knot(k + 2)
        return 0.5 * ((2 * p1) + (-p0 + p2) * s + (2 * p0 - 5 * p1 + 4 * p2 - p3) * s * s
                      + (-p0 + 3 * p1 - 3 * p2 + p3) * s ** 3)


class CGM:
    """A CGM that reads subcutaneous glucose every ``sample_min`` with optional noise."""

    def __init__(self, params: SensorParams = SensorParams(), seed=0, noise: bool = True):
        self.params = params
        self.noise = CGMNoise(params, seed) if noise else None

    def read(self, t_min: float, gs_mgdl: float) -> float:
        """Return the reading (mg/dL) for true subcutaneous glucose ``gs_mgdl`` at ``t_min``."""
        value = gs_mgdl + (self.noise.at(t_min) if self.noise else 0.0)
        return float(min(max(value, self.params.min_mgdl), self.params.max_mgdl))

    def is_sample_time(self, minute: int) -> bool:
        """Return True when integer minute ``minute`` is a sample instant."""
        return minute % self.params.sample_min == 0

    def trace(self, gs_mgdl: np.ndarray) -> np.ndarray:
        """Return readings for a per-minute trace, held between samples (row t: minute t).

        Noise-free, ``gs_mgdl`` may hold many traces (minutes on the last axis).
        """
        if self.noise is None:
            # Noise-free: the same held, clipped samples as read() gives, without a Python loop.
            gs = np.asarray(gs_mgdl, dtype=float)
            step = int(self.params.sample_min)
            samples = np.clip(gs[..., ::step], self.params.min_mgdl, self.params.max_mgdl)
            return np.repeat(samples, step, axis=-1)[..., :gs.shape[-1]]
        out = np.empty(len(gs_mgdl))
        last = float('nan')
        for minute, g in enumerate(gs_mgdl):
            if self.is_sample_time(minute):
                last = self.read(minute, float(g))
            out[minute] = last
        return out
