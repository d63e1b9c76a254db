"""Read a trial's rosbag2 (MCAP or sqlite3) back into numpy arrays; open and repair broken bags.

Timestamps are the bag's, in nanoseconds: for bags of :mod:`t1d_ap.recorder`, the sim time of
each message with ``use_sim_time`` (wall-clock reception time otherwise).

A bag whose recorder died (SIGKILL, power cut) has an MCAP without its summary and footer, and
no metadata.yaml: rosbags cannot open it. The recorder flushes a complete MCAP chunk at least
every half second, so such a file holds every message but those of its last moments, as
complete records followed by at most one torn one. :func:`open_bag` then reads a repaired copy
(the messages of the complete records, re-written with rosbags into a temporary bag) and says
so through its ``note`` callback; :func:`repair_bag` repairs the bag on disk, keeping the
original file beside it. A metadata.yaml that does not parse is an error (:class:`BagError`),
not a guess: :func:`repair_bag` rebuilds it from the MCAP.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import struct
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection
from rosbags.rosbag2 import ReaderError, StoragePlugin, Writer, WriterError
from rosbags.rosbag2.metadata import parse_qos
from rosbags.rosbag2.storage_mcap import decompress
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
from rosbags.typesys.store import Typestore

#: std_msgs types whose single ``data`` field becomes a float array.
SCALAR_TYPES = frozenset(f'std_msgs/msg/{name}' for name in (
    'Float64', 'Float32', 'Int8', 'Int16', 'Int32', 'Int64', 'UInt8', 'UInt16', 'UInt32',
    'UInt64', 'Byte', 'Char'))
MCAP_MAGIC = b'\x89MCAP0\r\n'
#: The last bytes of a finished MCAP: the Footer record (opcode 2, 20 bytes) and the magic.
FOOTER_LEN = 9 + 20 + len(MCAP_MAGIC)
STORAGE_SUFFIXES = ('.mcap', '.db3')
#: Errors of rosbags (and of the bytes under it) when a bag is damaged.
READ_ERRORS = (AnyReaderError, ReaderError, OSError, KeyError, ValueError, EOFError,
               struct.error, IndexError, AssertionError, UnicodeDecodeError, OverflowError,
               MemoryError)


class BagError(ValueError):
    """A bag that cannot be read: the message names the file and the problem (one line)."""


def reason(exc: BaseException) -> str:
    """Return the text of a reading error, never empty (a MemoryError has none)."""
    text = ' '.join(str(exc).split())
    if isinstance(exc, (MemoryError, OverflowError)):
        return f'a corrupt record length ({text or type(exc).__name__})'
    return text or type(exc).__name__


def _typestore():
    """Return the typestore for bags that carry no message definitions (ROS 2 Jazzy)."""
    return get_typestore(Stores.ROS2_JAZZY)


def _stderr_note(text: str) -> None:
    print(f't1d-ap: note: {text}', file=sys.stderr, flush=True)


# -- what a path holds ---------------------------------------------------------------------------
@dataclass
class BagFiles:
    """What :func:`inspect_bag` found at a path.

    Attributes
    ----------
    path : Path
        The path as given.
    storage : Path or None
        The storage file (.mcap or .db3); None for a directory of several files.
    metadata : dict or None
        The ``rosbag2_bagfile_information`` of metadata.yaml; None without one.
    metadata_problem : str or None
        Why metadata.yaml cannot be used (it exists but does not parse).
    unfinished : str or None
        Why the MCAP needs a repair (no footer: its writer never closed it); None if finished.
    recording : bool
        The MCAP is still open for writing by a recorder (it holds a lock on it).
    """

    path: Path
    storage: Path | None
    metadata: dict | None = None
    metadata_problem: str | None = None
    unfinished: str | None = None
    recording: bool = False

    @property
    def healthy(self) -> bool:
        """Tell whether rosbags can read the bag as it is."""
        return self.metadata_problem is None and self.unfinished is None

    def reader_path(self) -> Path:
        """Return what to give rosbags: the directory with its metadata.yaml, or the file."""
        if self.path.is_dir() and self.metadata is not None:
            return self.path
        # Only a split bag has no single storage file, and it has its metadata.yaml.
        assert self.storage is not None, f'{self.path}: no storage file and no metadata'
        return self.storage


def _load_metadata(meta: Path) -> tuple[dict | None, str | None]:
    """Return (rosbag2_bagfile_information, None) or (None, what is wrong with the file)."""
    try:
        text = meta.read_text(encoding='utf-8')
    except (OSError, UnicodeDecodeError) as exc:
        return None, f'unreadable ({exc})'
    if not text.strip():
        return None, 'empty'
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        where = getattr(exc, 'problem_mark', None)
        at = f' at line {where.line + 1}' if where is not None else ''
        return None, f'not YAML{at} ({getattr(exc, "problem", None) or exc})'
    info = doc.get('rosbag2_bagfile_information') if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        return None, 'no rosbag2_bagfile_information mapping'
    files = info.get('relative_file_paths')
    if (not isinstance(files, list) or not files
            or not all(isinstance(f, str) and f for f in files)):
        return None, 'no relative_file_paths list'
    if info.get('storage_identifier') not in ('mcap', 'sqlite3'):
        return None, (f'storage_identifier {info.get("storage_identifier")!r} is not mcap or '
                      'sqlite3')
    topics = info.get('topics_with_message_count', [])
    if not isinstance(topics, list) or not all(
            isinstance(t, dict) and isinstance(t.get('topic_metadata'), dict)
            and isinstance(t['topic_metadata'].get('name'), str)
            and isinstance(t['topic_metadata'].get('type'), str) for t in topics):
        return None, 'a topics_with_message_count entry lacks its topic name or type'
    return info, None


def _is_locked(path: Path) -> bool:
    """Tell whether a process holds the recorder's lock on ``path`` (it is being written)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        os.close(fd)
    return False


def _mcap_state(path: Path) -> str | None:
    """Return None for a finished MCAP, else why it is unfinished; BagError if not an MCAP."""
    try:
        size = path.stat().st_size
        with open(path, 'rb') as f:
            head = f.read(len(MCAP_MAGIC))
            f.seek(max(0, size - FOOTER_LEN))
            tail = f.read()
    except OSError as exc:
        raise BagError(f'{path}: cannot read: {exc.strerror}') from None
    if size == 0:
        raise BagError(f'{path}: empty file (0 bytes): the recorder wrote nothing before it '
                       'died, or this is not a bag')
    if head != MCAP_MAGIC[:len(head)] or size < len(MCAP_MAGIC):
        if head == MCAP_MAGIC[:len(head)]:
            raise BagError(f'{path}: truncated MCAP ({size} bytes): nothing to read')
        raise BagError(f'{path}: not an MCAP file (no MCAP magic at its start)')
    if (size < len(MCAP_MAGIC) + FOOTER_LEN or tail[-len(MCAP_MAGIC):] != MCAP_MAGIC
            or tail[:9] != b'\x02' + (20).to_bytes(8, 'little')):
        return f'no MCAP footer ({size} bytes: recorder killed, or file truncated)'
    return None


def inspect_bag(path) -> BagFiles:
    """Find a bag's storage file and metadata at ``path`` and tell what state they are in.

    ``path`` is a bag directory (with or without metadata.yaml) or a bare .mcap/.db3 file.
    Raises BagError when there is no bag there: a missing path, a directory without a storage
    file, a file that is neither MCAP nor sqlite3, an empty or headless MCAP.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f'bag {path} does not exist')
    metadata = problem = None
    if path.is_dir():
        meta = path / 'metadata.yaml'
        if meta.exists():
            metadata, problem = _load_metadata(meta)
        if metadata is not None:
            names = metadata['relative_file_paths']
            storages = [path / name for name in names]
            missing = [s.name for s in storages if not s.is_file()]
            if missing:
                raise BagError(f'{path}: metadata.yaml lists {", ".join(missing)}, which is '
                               'not in the bag')
        else:
            storages = sorted(p for p in path.iterdir()
                              if p.suffix in STORAGE_SUFFIXES and p.is_file())
            if not storages and problem is not None:
                raise BagError(f'{meta} is broken ({problem}) and no .mcap or .db3 file is '
                               'beside it')
            if not storages:
                raise BagError(f'{path}: not a bag (no metadata.yaml, no .mcap or .db3 file)')
        if len(storages) > 1:
            if problem is not None or metadata is None:
                raise BagError(f'{path}: {len(storages)} storage files and no usable '
                               'metadata.yaml: give one file')
            files = BagFiles(path, None, metadata)
            for storage in storages:  # a split bag: each file must be finished
                if storage.suffix == '.mcap' and _mcap_state(storage):
                    raise BagError(f'{storage}: {_mcap_state(storage)}; repair of split bags '
                                   'is not supported: give the file itself')
            return files
        storage = storages[0]
    else:
        storage = path
    files = BagFiles(path, storage, metadata, problem)
    with open(storage, 'rb') as f:
        head = f.read(16)
    if storage.suffix == '.mcap' or head.startswith(MCAP_MAGIC[:4]):
        files.unfinished = _mcap_state(storage)
        files.recording = bool(files.unfinished) and _is_locked(storage)
    elif not head.startswith(b'SQLite format 3\x00'):
        raise BagError(f'{storage}: not a bag (neither MCAP nor sqlite3)')
    return files


# -- reading the complete records of an unfinished MCAP ------------------------------------------
def _u16(b, o):
    return struct.unpack_from('<H', b, o)[0], o + 2


def _u32(b, o):
    return struct.unpack_from('<I', b, o)[0], o + 4


def _u64(b, o):
    return struct.unpack_from('<Q', b, o)[0], o + 8


def _str(b, o):
    n, o = _u32(b, o)
    if o + n > len(b):
        raise struct.error('string past the end of its record')
    return bytes(b[o:o + n]).decode('utf-8'), o + n


def _string_map(b, o):
    n, o = _u32(b, o)
    end, out = o + n, {}
    while o < end:
        key, o = _str(b, o)
        out[key], o = _str(b, o)
    return out, end


def _records(data, start: int = 0):
    """Yield (opcode, body) of the consecutive MCAP records in ``data``; stop before a torn one."""
    o = start
    while o + 9 <= len(data):
        op = data[o]
        (n,) = struct.unpack_from('<Q', data, o + 1)
        if n > len(data) - o - 9:
            return
        yield op, memoryview(data)[o + 9:o + 9 + n]
        o += 9 + n


def _file_records(f, offset: int, size: int):
    """Yield (offset, opcode, body bytes) of the records of file ``f`` from ``offset`` on.

    Stops before a record that ends past ``size`` (bytes): the torn last write of a writer
    that died. Memory: one record at a time.
    """
    while offset + 9 <= size:
        f.seek(offset)
        head = f.read(9)
        (n,) = struct.unpack_from('<Q', head, 1)
        if n > size - offset - 9:
            return
        yield offset, head[0], f.read(n)
        offset += 9 + n


@dataclass
class Salvage:
    """The outcome of re-writing the complete records of an MCAP (:func:`salvage_mcap`)."""

    messages: int = 0
    topics: int = 0
    read_bytes: int = 0
    file_bytes: int = 0
    data_end: bool = False
    dropped: list = field(default_factory=list)

    def describe(self, expected: int | None = None) -> str:
        """Return one phrase: what was kept (of ``expected`` messages, when known)."""
        where = ('the whole data section' if self.data_end else
                 f'{self.read_bytes} of {self.file_bytes} bytes')
        of = f' of {expected}' if expected is not None else ''
        extra = f'; {"; ".join(self.dropped)}' if self.dropped else ''
        topics = f'{self.topics} topic{"" if self.topics == 1 else "s"}'
        return f'{self.messages}{of} messages on {topics} kept ({where}){extra}'


class _Salvager:
    """Re-write the schemas, channels and messages of MCAP records into a rosbags Writer."""

    def __init__(self, writer: Writer):
        self.writer = writer
        self.hashes: dict[str, str] = {}
        self.store = _typestore()
        self.schemas: dict[int, tuple[str, str, str]] = {}
        self.conns: dict[int, Connection | None] = {}  # None: a channel without a schema
        self.result = Salvage()
        self._unknown_channel = 0

    def _rihs01(self, topic: str, msgtype: str, msgdef: str) -> str:
        if self.hashes.get(topic):
            return self.hashes[topic]
        with contextlib.suppress(Exception):
            if msgtype in self.store.fielddefs:
                return self.store.hash_rihs01(msgtype)
            # A type of the bag's own: hashed from its definition in a store of its own (the
            # shared Jazzy store must not change).
            own = Typestore()
            own.register(get_types_from_msg(msgdef, msgtype))
            return own.hash_rihs01(msgtype)
        return 'RIHS01_' + '0' * 64  # a type without a usable definition: no hash to give

    def schema(self, body) -> None:
        sid, o = _u16(body, 0)
        name, o = _str(body, o)
        encoding, o = _str(body, o)
        n, o = _u32(body, o)
        self.schemas[sid] = (name, encoding, bytes(body[o:o + n]).decode('utf-8'))

    def channel(self, body) -> None:
        cid, o = _u16(body, 0)
        if cid in self.conns:
            return  # repeated in every chunk by some writers
        sid, o = _u16(body, o)
        topic, o = _str(body, o)
        encoding, o = _str(body, o)
        metadata, o = _string_map(body, o)
        msgtype, _, msgdef = self.schemas.get(sid, ('', '', ''))
        if not msgtype:
            self.result.dropped.append(f'channel {topic} has no schema')
            self.conns[cid] = None
            return
        try:
            qos = parse_qos(metadata.get('offered_qos_profiles', ''))
        except (ReaderError, KeyError, TypeError):
            qos = []
        try:
            conn = self.writer.add_connection(
                topic, msgtype, msgdef=msgdef, rihs01=self._rihs01(topic, msgtype, msgdef),
                serialization_format=encoding or 'cdr', offered_qos_profiles=qos)
        except WriterError:  # the same topic, type and QoS again: one connection for both
            conn = next(c for c in self.writer.connections
                        if c.topic == topic and c.msgtype == msgtype)
        self.conns[cid] = conn
        self.result.topics = len(self.writer.connections)

    def message(self, body) -> None:
        if len(body) < 22:
            raise struct.error(f'a message record of {len(body)} bytes')
        cid, o = _u16(body, 0)
        log_time = struct.unpack_from('<Q', body, o + 4)[0]
        conn = self.conns.get(cid)
        if conn is None:
            self._unknown_channel += 1
            return
        self.writer.write(conn, log_time, bytes(body[22:]))
        self.result.messages += 1

    def feed(self, op: int, body) -> bool:
        """Take one top-level record; return False at the end of the data section."""
        if op == 0x0F or op == 0x02:  # DataEnd, Footer: the summary follows
            return False
        if op == 0x03:
            self.schema(body)
        elif op == 0x04:
            self.channel(body)
        elif op == 0x05:
            self.message(body)
        elif op == 0x06:
            self.chunk(body)
        return True  # anything else (indexes, attachments, metadata) is not needed

    def chunk(self, body) -> None:
        _, o = _u64(body, 0)
        _, o = _u64(body, o)
        size, o = _u64(body, o)
        crc, o = _u32(body, o)
        compression, o = _str(body, o)
        n, o = _u64(body, o)
        if o + n > len(body):
            raise struct.error('chunk records past the end of the chunk')
        raw = decompress(bytes(body[o:o + n]), compression, size, crc)
        for op, inner in _records(raw):
            self.feed(op, inner)

    def finish(self) -> Salvage:
        if self._unknown_channel:
            self.result.dropped.append(f'{self._unknown_channel} messages of undefined channels')
        return self.result


def salvage_mcap(src: Path, dst: Path, hashes: dict | None = None,
                 custom_data: dict | None = None) -> Salvage:
    """Write the messages of the complete records of MCAP ``src`` as a new bag at ``dst``.

    ``dst`` (a directory that must not exist) becomes a rosbag2 bag (version 9, MCAP) with a
    metadata.yaml, its file named ``dst.name + '.mcap'``. Every channel is kept, silent ones
    too; ``hashes`` ({topic: RIHS01}, e.g. from an old metadata.yaml) are used before those of
    the typestore; ``custom_data`` goes to the new metadata.yaml. Reading stops at the end of
    the data section or before the first torn or damaged record.
    """
    try:
        f = open(src, 'rb')
    except OSError as exc:
        raise BagError(f'{src}: cannot read: {exc.strerror}') from None
    with f:
        size = os.fstat(f.fileno()).st_size  # a file still being written: what is there now
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise BagError(f'{src}: not an MCAP file (no MCAP magic at its start)')
        records = _file_records(f, len(MCAP_MAGIC), size)
        offset, op, header = next(records, (0, None, b''))
        if op != 0x01:
            raise BagError(f'{src}: truncated MCAP ({size} bytes): no complete header')
        try:
            profile, _ = _str(header, 0)
        except (struct.error, UnicodeDecodeError):
            raise BagError(f'{src}: damaged MCAP header') from None
        if profile != 'ros2':
            raise BagError(f'{src}: MCAP profile {profile!r}, not a ROS 2 bag')
        writer = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
        for key, value in (custom_data or {}).items():
            writer.set_custom_data(str(key), str(value))
        writer.open()
        salvager = _Salvager(writer)
        salvager.hashes = hashes or {}
        offset += 9 + len(header)
        data_end = False
        try:
            for offset, op, body in records:
                try:
                    if not salvager.feed(op, body):
                        data_end = True
                        break
                except READ_ERRORS as exc:  # a damaged record: what came before it is kept
                    salvager.result.dropped.append(
                        f'stopped at a damaged record at byte {offset} ({reason(exc)})')
                    break
                offset += 9 + len(body)
        except BaseException:
            writer.abort()
            raise
        writer.close()
    out = salvager.finish()
    out.read_bytes, out.file_bytes, out.data_end = offset, size, data_end
    return out


# -- opening and repairing ----------------------------------------------------------------------
def _old_hashes(files: BagFiles) -> dict:
    return {t['topic_metadata']['name']: t['topic_metadata'].get('type_description_hash', '')
            for t in (files.metadata or {}).get('topics_with_message_count', [])}


def _old_count(files: BagFiles) -> int | None:
    count = (files.metadata or {}).get('message_count')
    return count if isinstance(count, int) else None


def _why(files: BagFiles) -> str:
    if files.unfinished:
        # Only a single MCAP is inspected for a footer: a storage file is there.
        assert files.storage is not None
        return f'{files.storage.name} is unfinished: {files.unfinished}'
    return f'metadata.yaml is broken: {files.metadata_problem}'


@contextlib.contextmanager
def open_bag(path, note=None, repair: bool = True):
    """Yield the path to give rosbags for the bag at ``path``, reading a repaired copy if needed.

    A healthy bag is read as it is. An unfinished MCAP (its recorder was killed, or the file was
    cut) is re-written into a temporary bag, deleted on exit; ``note`` (default: one line on
    stderr) is told once, naming what was kept. Raises BagError for what is not a bag, for a
    broken metadata.yaml (``t1d-ap repair`` rebuilds it), and without ``repair``.
    """
    files = inspect_bag(path)
    if files.metadata_problem is not None:
        raise BagError(f'{files.path}/metadata.yaml is broken ({files.metadata_problem}): '
                       f'`t1d-ap repair {files.path}` rebuilds it from the storage file')
    if files.healthy:
        yield files.reader_path()
        return
    if not repair:
        raise BagError(f'{files.path}: {_why(files)}')
    # Not healthy, metadata fine: an unfinished MCAP, so a single storage file.
    storage = files.storage
    assert storage is not None
    with tempfile.TemporaryDirectory(prefix='t1d_ap_repaired_') as tmp:
        copy = Path(tmp) / storage.stem
        salvage = salvage_mcap(storage, copy, _old_hashes(files))
        if not salvage.messages:
            raise BagError(f'{files.path}: {_why(files)}; no complete message in it')
        live = ' (still being recorded)' if files.recording else ''
        (note or _stderr_note)(f'{files.path}: {_why(files)}{live}: read a repaired copy, '
                               f'{salvage.describe(_old_count(files))}; '
                               f'`t1d-ap repair {files.path}` repairs it on disk')
        # The file, not the directory: its summary is complete, and rosbags' YAML parser
        # would take longer than the rest of the read.
        yield copy / f'{copy.name}.mcap'


@dataclass
class RepairReport:
    """What :func:`repair_bag` did: ``repaired`` False when there was nothing to do."""

    path: Path
    repaired: bool
    salvage: Salvage | None = None
    kept: list = field(default_factory=list)

    def describe(self) -> str:
        """Return one line for the user."""
        if not self.repaired:
            return f'{self.path}: nothing to repair (a finished bag with a valid metadata.yaml)'
        kept = ', '.join(str(k) for k in self.kept)
        assert self.salvage is not None, 'a repair always salvages'
        return (f'repaired {self.path}: {self.salvage.describe()}; the original is kept as '
                f'{kept}')


def repair_bag(path) -> RepairReport:
    """Repair the bag at ``path`` on disk: a finished MCAP and a matching metadata.yaml.

    The MCAP's complete records are re-written (:func:`salvage_mcap`); the original file is kept
    as ``<name>.mcap.orig`` and a replaced metadata.yaml as ``metadata.yaml.orig``. A bare .mcap
    gets no metadata.yaml (it reads alone). Refuses a bag still being recorded and a bag
    repaired before whose ``.orig`` files are still there. Returns what was done.
    """
    files = inspect_bag(path)
    if files.healthy:
        return RepairReport(files.path, False)
    storage = files.storage
    if storage is None or (storage.suffix == '.db3' and not files.unfinished):
        raise BagError(f'{files.path}: metadata.yaml is broken ({files.metadata_problem}) and '
                       'only MCAP bags can be repaired')
    if files.recording:
        raise BagError(f'{storage}: a recorder is still writing it: stop it first')
    in_dir = files.path.is_dir()
    meta = files.path / 'metadata.yaml' if in_dir else None
    backups = [storage.with_name(storage.name + '.orig')]
    if meta is not None and meta.exists():
        backups.append(meta.with_name('metadata.yaml.orig'))
    clash = [b for b in backups if b.exists()]
    if clash:
        raise BagError(f'{clash[0]} exists already (an earlier repair): move it away first')
    custom = dict((files.metadata or {}).get('custom_data') or {})
    custom['t1d_ap.repaired'] = _why(files)
    work = Path(tempfile.mkdtemp(prefix=f'.{storage.name}.repair-', dir=storage.parent))
    try:
        fresh = work / storage.stem
        salvage = salvage_mcap(storage, fresh, _old_hashes(files), custom)
        new_mcap = fresh / f'{storage.stem}.mcap'
        if new_mcap.name != storage.name:  # e.g. bag.MCAP: keep the file's own name
            new_mcap = new_mcap.rename(fresh / storage.name)
            _rename_in_metadata(fresh / 'metadata.yaml', f'{storage.stem}.mcap', storage.name)
        os.replace(storage, backups[0])
        os.replace(new_mcap, storage)
        if meta is not None:
            if meta.exists():
                os.replace(meta, backups[1])
            os.replace(fresh / 'metadata.yaml', meta)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return RepairReport(files.path, True, salvage, backups)


def _rename_in_metadata(meta: Path, old: str, new: str) -> None:
    doc = yaml.safe_load(meta.read_text())
    info = doc['rosbag2_bagfile_information']
    info['relative_file_paths'] = [new if p == old else p for p in info['relative_file_paths']]
    for entry in info.get('files', []):
        if entry.get('path') == old:
            entry['path'] = new
    meta.write_text(yaml.safe_dump(doc, sort_keys=False))


# -- decoding ------------------------------------------------------------------------------------
def relative_name(topic: str, namespace: str | None) -> str:
    """Return ``topic`` relative to ``namespace`` (unchanged if outside it or no namespace).

    With namespace ``/p1``, ``/p1/cgm`` becomes ``cgm`` and ``/clock`` stays ``/clock``; with
    namespace ``/`` every leading slash goes.
    """
    if not namespace:
        return topic
    prefix = namespace.rstrip('/') + '/'
    return topic[len(prefix):] if topic.startswith(prefix) else topic


def _status(status) -> tuple[int, str, str, dict[str, str]]:
    """Return (level, name, message, {key: value}) of a diagnostic_msgs/DiagnosticStatus."""
    level = status.level
    level = level[0] if isinstance(level, (bytes, bytearray)) else int(level)
    return level, status.name, status.message, {kv.key: kv.value for kv in status.values}


def _decode(msgtype: str, stamps: list[int], msgs: list) -> tuple[np.ndarray, object]:
    """Turn one topic's messages into (t_ns int64 array, values); see :func:`read_trial_bag`."""
    t_ns = np.asarray(stamps, dtype=np.int64)
    if msgtype in SCALAR_TYPES:
        return t_ns, np.array([float(m.data) if not isinstance(m.data, (bytes, bytearray))
                               else float(m.data[0]) for m in msgs], dtype=float)
    if msgtype == 'std_msgs/msg/Bool':
        return t_ns, np.array([bool(m.data) for m in msgs], dtype=bool)
    if msgtype.startswith('std_msgs/msg/') and msgtype.endswith('MultiArray'):
        return t_ns, [np.asarray(m.data) for m in msgs]
    if msgtype == 'std_msgs/msg/String':
        return t_ns, [m.data for m in msgs]
    if msgtype == 'rosgraph_msgs/msg/Clock':
        return t_ns, np.array([m.clock.sec + m.clock.nanosec * 1e-9 for m in msgs], dtype=float)
    if msgtype == 'diagnostic_msgs/msg/DiagnosticArray':
        # One entry per status, so an array holding several statuses repeats its stamp.
        pairs = [(t, _status(s)) for t, m in zip(stamps, msgs) for s in m.status]
        return np.array([t for t, _ in pairs], dtype=np.int64), [v for _, v in pairs]
    return t_ns, msgs


@contextlib.contextmanager
def _reader(path, note):
    """Yield an open AnyReader of the bag at ``path`` (repaired if needed); errors: BagError."""
    with open_bag(path, note) as readable:
        try:
            reader = AnyReader([Path(readable)], default_typestore=_typestore())
            reader.open()
        except READ_ERRORS as exc:
            raise BagError(f'{path}: cannot read the bag: {reason(exc)}') from None
        try:
            yield reader
        except READ_ERRORS as exc:
            if isinstance(exc, BagError):
                raise
            raise BagError(f'{path}: damaged bag: {reason(exc)}') from None
        finally:
            reader.close()


def read_trial_bag(path: str | Path, namespace: str | None = None,
                   topics=None, note=None) -> dict[str, tuple[np.ndarray, object]]:
    """Read a rosbag2 into ``{topic: (t_ns, values)}``.

    Parameters
    ----------
    path : str or Path
        The bag directory (MCAP or sqlite3 storage; metadata.yaml inside) or storage file. An
        unfinished MCAP (recorder killed) is read through a repaired copy (:func:`open_bag`).
    namespace : str, optional
        Strip this namespace from topic names (``/p1/cgm`` -> ``cgm``); topics outside it keep
        their full name.
    topics : iterable of str, optional
        Only these topics (names as returned, i.e. relative when ``namespace`` is given).
    note : callable, optional
        Told (one str) when the bag had to be repaired to be read; default: a line on stderr.

    Returns
    -------
    dict
        For each topic with messages, ``(t_ns, values)``: ``t_ns`` the bag timestamps (int64,
        ns) and ``values``: a float array for std_msgs numeric scalars (their unit); a bool
        array for Bool; sim seconds (float array, s) for rosgraph_msgs/Clock; a list of arrays
        for the std_msgs MultiArray types; a list of str for String; for
        diagnostic_msgs/DiagnosticArray a list of ``(level, name, message, {key: value})``, one
        per status, ``t_ns`` repeating the array's stamp; other types: the decoded messages.

    Raises
    ------
    BagError
        Not a bag, a broken metadata.yaml, or a damaged bag (a message that does not decode).
    """
    wanted = None if topics is None else set(topics)
    stamps: dict[str, list[int]] = {}
    msgs: dict[str, list] = {}
    types: dict[str, str] = {}
    with _reader(path, note) as reader:
        conns = [c for c in reader.connections
                 if wanted is None or relative_name(c.topic, namespace) in wanted]
        read = {id(c): [c, 0] for c in conns}
        for conn, t_ns, raw in reader.messages(connections=conns):
            name = relative_name(conn.topic, namespace)
            types[name] = conn.msgtype
            stamps.setdefault(name, []).append(t_ns)
            read[id(conn)][1] += 1
            try:
                msgs.setdefault(name, []).append(reader.deserialize(raw, conn.msgtype))
            except Exception as exc:  # noqa: BLE001  (any decoding error of damaged bytes)
                raise BagError(f'{path}: a {conn.topic} message does not decode as '
                               f'{conn.msgtype}: {exc!r}') from None
        check_counts(path, read.values())
    return {name: _decode(types[name], stamps[name], msgs[name]) for name in stamps}


def check_counts(path, read) -> None:
    """Raise BagError when a connection yielded fewer or more messages than the bag lists.

    ``read`` holds (connection, messages read) pairs. rosbags skips a chunk whose records are
    torn without a word; the counts of the summary (or metadata.yaml) are what tells.
    """
    for conn, n in read:
        if n != conn.msgcount:
            raise BagError(f'{path}: damaged bag: {n} {conn.topic} messages read of the '
                           f'{conn.msgcount} it lists')


def bag_topics(path: str | Path, namespace: str | None = None,
               note=None) -> list[tuple[str, str, int]]:
    """Return ``(topic, msgtype, message count)`` for every topic of a bag, sorted by topic.

    Topics that were recorded but stayed silent are listed with a count of 0. ``namespace`` is
    stripped from the names as in :func:`read_trial_bag`; ``note`` as there.
    """
    with _reader(path, note) as reader:
        return sorted((relative_name(topic, namespace), info.msgtype or '', info.msgcount)
                      for topic, info in reader.topics.items())


def find_topic(names, wanted: str) -> str | None:
    """Return the one name of ``names`` that is topic ``wanted`` in some namespace, or None.

    ``cgm`` matches ``cgm``, ``/cgm`` and ``/p1/cgm``; an exact match wins; two namespaces
    holding it raise BagError (say which one with a namespace).
    """
    names = list(names)
    for exact in (wanted, '/' + wanted.lstrip('/')):
        if exact in names:
            return exact
    found = [n for n in names if n.endswith('/' + wanted.lstrip('/'))]
    if len(found) > 1:
        raise BagError(f'topic {wanted} is in several namespaces: {", ".join(sorted(found))}')
    return found[0] if found else None
