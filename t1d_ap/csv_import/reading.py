"""One read of a CSV export: options checked, columns and units decided, samples streamed."""

from __future__ import annotations

import math
from itertools import islice
from pathlib import Path

from t1d_ap.csv_import.columns import header_time_unit, header_unit, HEADER_ROWS, locate
from t1d_ap.csv_import.samples import (
    BadLine, CsvImportError, DATE_ORDERS, KINDS, MGDL_PER_MMOL, Samples, SENSOR_RANGE, SHOWN,
    TIME_UNITS, UNITS)
from t1d_ap.csv_import.times import (
    DateOrderVote, DMY, EPOCH_S_FROM, epoch_ns, NS_MAX, NS_PER_UNIT, parse_datetime)
from t1d_common.csv_rows import CsvRows, is_number, parse_number

#: A glucose column whose values are mostly below this is mmol/L.
MMOL_BELOW = 35.0


class CsvImport:
    """One read of a CSV export: options checked, header found, then samples streamed."""

    #: Per read (set by :meth:`samples`): whether the date times have a time zone (None
    #: until the first), and the line of the first sample kept.
    aware: bool | None
    first_line: int | None

    def __init__(self, path, kind: str, unit: str = 'auto', time_column: str | None = None,
                 value_column: str | None = None, time_unit: str = 'auto',
                 date_order: str = 'auto', skip_bad: bool = False, absolute: bool = False):
        self.path = path = Path(path)
        if kind not in KINDS:
            raise CsvImportError(f'unknown kind {kind!r}: use {" or ".join(KINDS)}')
        spec = KINDS[kind]
        if unit not in UNITS:
            raise CsvImportError(f'unknown unit {unit!r}: use {", ".join(UNITS)}')
        if kind != 'cgm' and unit != 'auto':
            raise CsvImportError('--unit is for --kind cgm (heart rate is always bpm)')
        if time_unit not in TIME_UNITS or date_order not in DATE_ORDERS:
            raise CsvImportError(f'time unit must be one of {TIME_UNITS}, date order one of '
                                 f'{DATE_ORDERS}')
        self.skip_bad, self.absolute = skip_bad, absolute
        self.source = CsvRows(path, error=CsvImportError)
        try:
            self._setup(spec, unit, time_column, value_column, time_unit, date_order)
        except BaseException:
            self.source.close()
            raise

    def _setup(self, spec, unit, time_column, value_column, time_unit, date_order) -> None:
        path, delimiter = self.path, self.source.delimiter
        self.delimiter = delimiter
        rows = self.source.rows()
        head = [(n, [c.strip() for c in cells]) for n, cells in islice(rows, HEADER_ROWS)]
        rows.close()
        header_row, self.t_col, self.v_col, notes = locate(head, spec, time_column,
                                                           value_column, path, delimiter)
        header = head[header_row][1] if header_row is not None else None
        self.skip = header_row + 1 if header_row is not None else 0
        self.out = out = Samples(kind=spec, notes=notes)
        t_col, v_col = self.t_col, self.v_col
        out.time_column = (header[t_col] if header and t_col < len(header)
                           else f'column {t_col + 1}')
        out.value_column = (header[v_col] if header and v_col < len(header)
                            else f'column {v_col + 1}')

        # The column's time format, from the first sample that has a time: numbers or dates.
        cells, first, found = self._cells(), None, False
        for cell in cells:
            found = True
            if cell[1]:
                first = cell
                break
        cells.close()
        if not found:
            raise CsvImportError(f'{path}: no samples in column {out.value_column!r}')
        first_time = first[1] if first else ''  # none: every line is bad, said by samples()
        self.numeric = is_number(first_time, delimiter)
        self.ns_per = 0
        if self.numeric:
            ns_unit = time_unit if time_unit != 'auto' else header_time_unit(out.time_column)
            if ns_unit is None and parse_number(first_time, delimiter) >= EPOCH_S_FROM:
                ns_unit = 's'
                out.epoch = True
                notes.append('numeric times above 1e9 read as Unix seconds')
            elif ns_unit is None:
                ns_unit = 'min'
                notes.append(f'numeric times in {out.time_column!r} read as minutes (no unit '
                             'in the header); --time-unit s if they are seconds')
            self.ns_per = NS_PER_UNIT[ns_unit]
        else:
            out.epoch = True

        # Unit: the header wins over the values; an explicit --unit must agree with the header.
        chosen = None
        if spec.name == 'cgm':
            named = header_unit(out.value_column)
            if unit != 'auto' and named and named != unit:
                raise CsvImportError(f'--unit {unit} contradicts the column header '
                                     f'{out.value_column!r}')
            chosen = unit if unit != 'auto' else named
        vote_order = (not self.numeric and date_order == 'auto'
                      and DMY.match(first_time) is not None)
        vote_unit = spec.name == 'cgm' and chosen is None
        self.order = date_order if date_order != 'auto' else 'mdy'
        if vote_order or vote_unit:  # decided from the whole column: one more pass
            order_vote, below, total = self._vote(vote_order, vote_unit)
            if vote_order:
                self.order = order_vote.decide(notes)
            if vote_unit:
                chosen = 'mmol' if 2 * below > total else 'mgdl'
                if chosen == 'mmol':
                    share = 'all' if below == total else f'{below} of'
                    notes.append(f'{share} {total} glucose values are below {MMOL_BELOW:g}: '
                                 f'read as mmol/L and converted to mg/dL (x {MGDL_PER_MMOL})')
        if chosen == 'mmol' and not vote_unit:
            notes.append(f'glucose in mmol/L converted to mg/dL (x {MGDL_PER_MMOL})')
        self.scale = MGDL_PER_MMOL if chosen == 'mmol' else 1.0
        out.source_unit = 'mmol/L' if chosen == 'mmol' else spec.unit
        out.sensor_range = SENSOR_RANGE[out.source_unit]

    def _cells(self, counts: Samples | None = None):
        """Yield (line, time text, value text) of the rows that hold a value."""
        t_col, v_col = self.t_col, self.v_col
        for line_no, row in islice(self.source.rows(), self.skip, None):
            value_text = row[v_col].strip() if v_col < len(row) else ''
            if not value_text:
                if counts is not None and any(c.strip() for c in row):
                    counts.empty += 1
                continue
            yield line_no, row[t_col].strip() if t_col < len(row) else '', value_text

    def _vote(self, order: bool, unit: bool):
        """Return (date order vote, values below MMOL_BELOW, finite values) of the column."""
        votes, below, total = DateOrderVote(), 0, 0
        for _, time_text, value_text in self._cells():
            if order and time_text:
                votes.add(time_text)
            if unit:
                try:
                    value = parse_number(value_text, self.delimiter)
                except ValueError:
                    continue
                if math.isfinite(value):
                    total += 1
                    below += value < MMOL_BELOW
        return votes, below, total

    def _time_ns(self, text: str, line_no: int) -> int:
        """Return the time of a cell, ns; raise BadLine."""
        if self.numeric:
            try:
                t = parse_number(text, self.delimiter)
            except ValueError:
                raise BadLine(f'unreadable time {text!r}') from None
            if not math.isfinite(t):
                raise BadLine(f'unreadable time {text!r}')
            scaled = t * self.ns_per
            if not -NS_MAX - 1 <= scaled <= NS_MAX:
                raise BadLine(f'time {text!r} is outside what a bag can stamp (within '
                              f'2^63 ns, 292 years, of 0)')
            t_ns = round(scaled)
        else:
            try:
                moment = parse_datetime(text, self.order)
            except (ValueError, OverflowError):
                raise BadLine(f'unreadable time {text!r}') from None
            aware = moment.tzinfo is not None
            if self.aware is None:
                self.aware = aware
            elif aware != self.aware:
                raise CsvImportError(f'{self.path} line {line_no}: some times have a time '
                                     'zone and others not')
            t_ns = epoch_ns(moment)
            if not -NS_MAX - 1 <= t_ns <= NS_MAX:
                raise BadLine(f'time {text!r} is outside what a bag can stamp (int64 ns: '
                              '1677-09-21 to 2262-04-11)')
        if self.absolute and t_ns < 0:
            raise BadLine(f'time {text!r} is before 1970-01-01T00:00:00Z (or negative): '
                          '--absolute stamps are ns since then; leave it out to stamp '
                          'relative to the first sample')
        first = self.out.first_ns
        if first is not None and t_ns - first > NS_MAX:
            raise BadLine(f'time {text!r} is more than 2^63 ns (292 years) after the first '
                          f'sample (line {self.first_line}): no bag can stamp it')
        return t_ns

    def samples(self):
        """Yield (line, time ns, value in the output unit) of every sample kept.

        Raises
        ------
        CsvImportError
            A bad line without ``skip_bad``, times that do not increase, or (once the file
            is read) no sample kept or more values refused than kept.
        """
        out, path, delimiter = self.out, self.path, self.delimiter
        name, low, high = out.kind.name, *out.sensor_range
        unit, scale = out.source_unit, self.scale
        self.aware = None
        self.first_line = None
        prev_ns = prev_line = None
        for line_no, time_text, value_text in self._cells(out):
            try:
                if not time_text:
                    raise BadLine(f'value {value_text!r} without a time')
                t_ns = self._time_ns(time_text, line_no)
                try:
                    value = parse_number(value_text, delimiter)
                except ValueError:
                    raise BadLine(f'{name} value {value_text!r} is not a number') from None
                if not math.isfinite(value):
                    raise BadLine(f'{name} value is {value_text!r}')
            except BadLine as exc:
                text = f'{path} line {line_no}: {exc}'
                if not self.skip_bad:
                    raise CsvImportError(text + ' (--skip-bad skips such lines)') from None
                out.skipped += 1
                if len(out.skipped_lines) < SHOWN:
                    out.skipped_lines.append(text)
                continue
            if not low <= value <= high:
                out.refused += 1
                if len(out.refused_lines) < SHOWN:
                    out.refused_lines.append(f'{path} line {line_no}: {name} {value_text} '
                                             f'{unit} is outside the sensor range '
                                             f'{low:g}-{high:g} {unit}')
                continue
            if prev_ns is not None and t_ns <= prev_ns:
                word = 'repeats' if t_ns == prev_ns else 'goes back before'
                raise CsvImportError(f'{path} line {line_no}: time {word} line {prev_line} '
                                     '(times must increase; sort the file)')
            if out.first_ns is None:
                out.first_ns, self.first_line = t_ns, line_no
            prev_ns, prev_line = t_ns, line_no
            out.last_ns = t_ns
            out.count += 1
            yield line_no, t_ns, value * scale
        self._check_refusals()

    def _check_refusals(self) -> None:
        out = self.out
        low, high = out.sensor_range
        wrong = '--unit or --value-column' if out.kind.name == 'cgm' else '--value-column'
        where = f'outside the sensor range {low:g}-{high:g} {out.source_unit}'
        if not out.count and out.refused:
            raise CsvImportError(f'{self.path}: all {out.refused} {out.kind.name} values are '
                                 f'{where}: wrong {wrong}?')
        if not out.count:
            raise CsvImportError(f'{self.path}: no usable samples ({out.skipped} bad line(s))')
        if out.refused > out.count:
            raise CsvImportError(f'{self.path}: {out.refused} of {out.refused + out.count} '
                                 f'{out.kind.name} values are {where}: wrong {wrong}? (the '
                                 f'first: {out.refused_lines[0]})')

    def close(self) -> None:
        """Remove any temporary copy of the input."""
        self.source.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_samples(path, kind: str, unit: str = 'auto', time_column: str | None = None,
                 value_column: str | None = None, time_unit: str = 'auto',
                 date_order: str = 'auto', skip_bad: bool = False) -> Samples:
    """Read and check the samples of a CSV export, and keep them all in memory.

    :func:`import_csv` streams a file of any size into a bag instead.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    kind : str
        ``cgm`` (glucose, published in mg/dL) or ``heart_rate`` (bpm).
    unit : str
        Glucose unit of the file: ``auto`` (header, else values), ``mgdl`` or ``mmol``.
    time_column, value_column : str or None
        Header name or 1-based column number; None: found from the header.
    time_unit : str
        Unit of numeric times: ``auto`` (header, else minutes), ``s``, ``min`` or ``ms``.
    date_order : str
        ``auto``, ``mdy`` or ``dmy`` for dates such as 05/01/2024.
    skip_bad : bool
        Skip bad lines (counted in ``Samples.skipped``) instead of failing.

    Returns
    -------
    Samples
        Times in ns, values in mg/dL or bpm.

    Raises
    ------
    CsvImportError
        The file cannot be used; the message names the line.
    """
    with CsvImport(path, kind, unit, time_column, value_column, time_unit, date_order,
                   skip_bad) as reading:
        out = reading.out
        for line_no, t_ns, value in reading.samples():
            out.lines.append(line_no)
            out.times_ns.append(t_ns)
            out.values.append(value)
    return out
