"""What an import reads: the signal kinds, the checked samples, the import's error (ROS-free)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from t1d_common.heart_rate import HR_MAX_BPM, HR_MIN_BPM
from t1d_common.units import NS_PER_S

#: mg/dL per mmol/L of glucose (molar mass 180.182 g/mol).
MGDL_PER_MMOL = 18.0182
#: What a sensor can report, (low, high) in the unit of the file.
SENSOR_RANGE = {'mg/dL': (40.0, 500.0), 'mmol/L': (2.2, 27.8), 'bpm': (HR_MIN_BPM, HR_MAX_BPM)}
#: Bad or refused lines kept to show (all are counted).
SHOWN = 10


@dataclass(frozen=True)
class Kind:
    """A signal that can be imported.

    Attributes
    ----------
    name : str
        Kind name and default topic.
    unit : str
        Unit of the published values.
    keywords : tuple of str
        Header words that name a value column of this kind (lower case).
    """

    name: str
    unit: str
    keywords: tuple


KINDS = {
    'cgm': Kind('cgm', 'mg/dL',
                ('glucose', 'cgm', 'sgv', 'egv', 'sensor', 'bg', 'mg/dl', 'mmol', 'value')),
    'heart_rate': Kind('heart_rate', 'bpm', ('heart', 'hr', 'bpm', 'pulse', 'value')),
}
#: Options of --unit, --time-unit and --date-order.
UNITS = ('auto', 'mgdl', 'mmol')
TIME_UNITS = ('auto', 's', 'min', 'ms')
DATE_ORDERS = ('auto', 'mdy', 'dmy')


class CsvImportError(ValueError):
    """A CSV that cannot be imported; the message names the file and line."""


class BadLine(Exception):
    """One line that cannot be used (an error, or skipped with ``skip_bad``)."""


@dataclass
class Samples:
    """The samples of one CSV column, checked and in the output unit, and what was left out.

    Attributes
    ----------
    kind : Kind
        What they are.
    times_ns : list of int
        Sample times, ns: since the Unix epoch (datetimes, Unix numbers) or since the time
        origin of the file (other numbers). Kept by :func:`read_samples` only.
    values : list of float
        Values in ``kind.unit`` (mg/dL or bpm). Kept by :func:`read_samples` only.
    lines : list of int
        The CSV line of each sample (1-based). Kept by :func:`read_samples` only.
    count : int
        Samples kept.
    first_ns, last_ns : int or None
        Times of the first and last sample kept, ns (as ``times_ns``).
    epoch : bool
        Whether the times are Unix times.
    source_unit : str
        Unit of the values in the file (``mmol/L``, ``mg/dL``, ``bpm``).
    sensor_range : tuple of float
        (low, high) accepted, in ``source_unit``.
    time_column, value_column : str
        Columns used (header names, or ``column N``).
    notes : list of str
        What was decided and why (unit, date order...), for the user.
    skipped : int
        Bad lines left out with ``skip_bad``.
    skipped_lines : list of str
        Messages of the first :data:`SHOWN` of them.
    refused : int
        Values outside ``sensor_range``, left out.
    refused_lines : list of str
        Messages of the first :data:`SHOWN` of them.
    empty : int
        Rows without a value (other event types, metadata rows), skipped.
    bag : Path or None
        The bag written (:func:`import_csv`).
    """

    kind: Kind
    times_ns: list = field(default_factory=list)
    values: list = field(default_factory=list)
    lines: list = field(default_factory=list)
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    epoch: bool = False
    source_unit: str = ''
    sensor_range: tuple = ()
    time_column: str = ''
    value_column: str = ''
    notes: list = field(default_factory=list)
    skipped: int = 0
    skipped_lines: list = field(default_factory=list)
    refused: int = 0
    refused_lines: list = field(default_factory=list)
    empty: int = 0
    bag: Path | None = None

    @property
    def span_s(self) -> float:
        """Return the time from the first to the last sample, s."""
        if not self.count or self.first_ns is None or self.last_ns is None:
            return 0.0  # no sample kept (the first one sets both stamps)
        return (self.last_ns - self.first_ns) / NS_PER_S
