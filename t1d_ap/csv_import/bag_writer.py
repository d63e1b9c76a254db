"""Checked samples -> a rosbag2 of std_msgs/Float64, written atomically (rosbags, no rclpy)."""

from __future__ import annotations

import os
import shutil
import struct
import tempfile
from pathlib import Path

from t1d_ap.csv_import.reading import CsvImport
from t1d_ap.csv_import.samples import CsvImportError, Samples
from t1d_ap.csv_import.times import iso_utc, NS_MAX

_PACK_DOUBLE = struct.Struct('<d').pack
#: CDR encapsulation header (little endian) of a std_msgs/msg/Float64, before its 8 bytes.
_CDR_LE = b'\x00\x01\x00\x00'


def _check_new(out: Path) -> None:
    if out.exists() or out.is_symlink():
        raise CsvImportError(f'{out} exists: remove it or choose another --out')


class _AtomicBag:
    """A rosbag2 written under a temporary name beside ``out``, renamed to ``out`` at commit.

    Leaving the ``with`` block without :meth:`commit` (an error, Ctrl-C, SIGTERM turned into
    SystemExit) deletes the temporary directory, so no half-written bag is ever seen at
    ``out``.
    """

    def __init__(self, out: Path, topic: str, storage: str, absolute: bool):
        from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
        from rosbags.typesys import get_typestore, Stores

        plugins = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise CsvImportError(f'storage must be mcap or sqlite3, not {storage!r}')
        _check_new(out)
        self.out, self.absolute = out, absolute
        self.origin: int | None = None
        self.writer: Writer | None = None
        self.tmp: Path | None = None
        self._error = WriterError
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            self.tmp = Path(tempfile.mkdtemp(prefix=f'{out.name}.part-', dir=out.parent))
        except OSError as exc:
            raise CsvImportError(f'cannot write {out}: {exc.strerror or exc}') from None
        try:
            typestore = get_typestore(Stores.ROS2_JAZZY)
            msgtype = 'std_msgs/msg/Float64'
            probe = typestore.serialize_cdr(typestore.types[msgtype](data=1.5), msgtype)
            assert bytes(probe) == _CDR_LE + _PACK_DOUBLE(1.5)  # the bytes written by write()
            # Named after the target, so the storage file is <out>/<out name>.mcap once renamed.
            self.writer = writer = Writer(self.tmp / out.name, version=9,
                                          storage_plugin=plugins[storage])
            writer.open()
            self.conn = writer.add_connection(topic, msgtype, typestore=typestore)
        except (WriterError, OSError) as exc:
            self.abort()
            raise CsvImportError(f'cannot write {out}: {exc}') from None
        except BaseException:
            self.abort()
            raise

    def write(self, line_no: int, t_ns: int, value: float) -> None:
        """Write one Float64, stamped at ``t_ns`` (absolute) or from the first sample, ns."""
        if self.origin is None:
            self.origin = 0 if self.absolute else t_ns
        stamp = t_ns - self.origin
        if not 0 <= stamp <= NS_MAX:
            raise CsvImportError(f'line {line_no}: stamp {stamp} ns is outside a bag\'s '
                                 f'0..2^63-1 ns')
        assert self.writer is not None, 'write after commit or abort'
        try:
            self.writer.write(self.conn, stamp, _CDR_LE + _PACK_DOUBLE(value))
        except (self._error, OSError) as exc:
            raise CsvImportError(f'cannot write {self.out}: {exc}') from None

    def commit(self, custom: dict) -> Path:
        """Close the bag with ``custom`` as its custom_data and move it to ``out``."""
        writer, tmp = self.writer, self.tmp
        assert writer is not None and tmp is not None, 'commit after commit or abort'
        staged = writer.path
        try:
            for key, value in custom.items():
                writer.set_custom_data(key, value)
            writer.close()
            self.writer = None
            _check_new(self.out)  # someone else's, made while we were writing
            os.rename(staged, self.out)
        except (self._error, OSError) as exc:
            raise CsvImportError(f'cannot write {self.out}: {exc}') from None
        tmp.rmdir()
        self.tmp = None
        return self.out

    def abort(self) -> None:
        """Drop the half-written bag and its temporary directory."""
        if self.writer is not None:
            try:
                self.writer.abort()
            except Exception:  # the directory goes anyway
                pass
            self.writer = None
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.abort()  # a no-op after commit


def _custom_data(samples: Samples, absolute: bool) -> dict:
    custom = {
        't1d_ap.kind': samples.kind.name, 't1d_ap.unit': samples.kind.unit,
        't1d_ap.source_unit': samples.source_unit,
        't1d_ap.time_origin_ns': str(samples.first_ns),
        't1d_ap.time_origin_is_epoch': str(samples.epoch).lower(),
        't1d_ap.stamps': 'absolute' if absolute else 'relative to the first sample',
    }
    if samples.epoch:
        # Set by the first sample kept; a read that keeps none raises CsvImportError.
        assert samples.first_ns is not None
        custom['t1d_ap.time_origin'] = iso_utc(samples.first_ns)
    return custom


def import_csv(path, out, kind: str, topic: str | None = None, absolute: bool = False,
               storage: str = 'mcap', **options) -> Samples:
    """Stream a CSV export into a new rosbag2 (version 9) of std_msgs/msg/Float64.

    Rows are read, checked and written one at a time, so memory does not grow with the file.
    The bag appears at ``out`` only when complete: any error removes what was written.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    out : str or Path
        Bag directory to create; it must not exist.
    kind : str
        ``cgm`` (published in mg/dL) or ``heart_rate`` (bpm).
    topic : str or None
        Topic name (default: the kind, relative so that a replay's namespace applies).
    absolute : bool
        Stamp with the times themselves (Unix ns for dates) instead of relative to the first
        sample (first sample at 0).
    storage : str
        ``mcap`` or ``sqlite3``.
    **options
        ``unit``, ``time_column``, ``value_column``, ``time_unit``, ``date_order``,
        ``skip_bad``, as for :func:`read_samples`.

    Returns
    -------
    Samples
        Counts, columns and notes (no per-sample lists), and ``bag``.

    Raises
    ------
    CsvImportError
        The file cannot be used, or the bag cannot be written; nothing is left at ``out``.
    """
    out = Path(out)
    _check_new(out)  # before a long read
    with CsvImport(path, kind, absolute=absolute, **options) as reading:
        with _AtomicBag(out, topic or kind, storage, absolute) as bag:
            for line_no, t_ns, value in reading.samples():
                bag.write(line_no, t_ns, value)
            reading.out.bag = bag.commit(_custom_data(reading.out, absolute))
    return reading.out


def write_bag(samples: Samples, out, topic: str | None = None, absolute: bool = False,
              storage: str = 'mcap') -> Path:
    """Write samples from :func:`read_samples` to a new rosbag2, as :func:`import_csv` does.

    Parameters
    ----------
    samples : Samples
        What :func:`read_samples` returned.
    out : str or Path
        Bag directory to create; it must not exist.
    topic : str or None
        Topic name (default: the kind, ``cgm`` or ``heart_rate``).
    absolute : bool
        Stamp with the times themselves instead of relative to the first sample.
    storage : str
        ``mcap`` or ``sqlite3``.

    Returns
    -------
    Path
        The bag directory.
    """
    out = Path(out)
    with _AtomicBag(out, topic or samples.kind.name, storage, absolute) as bag:
        for line_no, t_ns, value in zip(samples.lines, samples.times_ns, samples.values):
            bag.write(line_no, t_ns, value)
        return bag.commit(_custom_data(samples, absolute))
