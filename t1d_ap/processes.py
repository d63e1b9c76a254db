"""Child processes of a trial: environment, ROS domain reservation, start, supervision, stop.

Each trial runs in a ROS domain of its own, reserved with a lock file so parallel trials (and
parallel test workers) never share one; the lock dies with the process that holds it, so a
SIGKILLed orchestrator leaves nothing reserved. The lock files only know our own trials: a
domain is also checked for DDS participants already in it (:func:`domain_in_use`: the UDP ports
and shared-memory ports the RTPS port mapping gives that domain on this machine), and one in use
is skipped. Every child gets the inherited environment (the ROS wheels need it, ROS_NOTES.md)
plus localhost-only discovery and its domain. An output directory is held with a lock file too
(:class:`OutputLock`), so two runs never write into the same one at once.
"""

from __future__ import annotations

import fcntl
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from t1d_ap.forkserver import (
    die_with_parent, ForkedProcess, ForkServer, NODE_MODULES, ServerGone)
from t1d_ros.environment import DISCOVERY_RANGE_VAR, LOCALHOST, use_fast_heartbeat

DOMAIN_LOCK_DIR = Path(os.environ.get('T1D_AP_DOMAIN_LOCKS', '/tmp/t1d_ap_domains'))
DOMAIN_RANGE = (10, 230)  # IDs above 232 fail at node creation (ROS_NOTES.md)
STOP_GRACE_S = 4.0
# RTPS well-known ports (DDSI-RTPS 9.6.1.1): domain d owns PB + DG d .. PB + DG (d + 1) - 1.
RTPS_PORT_BASE = 7400
RTPS_DOMAIN_GAIN = 250
OUTPUT_LOCK_NAME = '.t1d_ap_trial.lock'


class OutputBusy(ValueError):
    """Another run holds the output directory."""


class _Held:
    """A lock file held (flock'ed) for the lifetime of this object; released on exit."""

    _fd: int | None = None

    @staticmethod
    def _try_lock(path: Path) -> int | None:
        """Return the descriptor of ``path`` flock'ed by us, or None when another holds it."""
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            return None
        return fd

    def release(self) -> None:
        """Give the lock back."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


class OutputLock(_Held):
    """An output directory held for one run (an flock'ed file in it)."""

    def __init__(self, out: Path):
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        self.path = out / OUTPUT_LOCK_NAME
        self._fd = self._try_lock(self.path)
        if self._fd is None:
            raise OutputBusy(f'{out}: another trial is writing there now; choose another --out '
                             'directory')


def _bound_udp_ports() -> set:
    ports = set()
    for table in ('/proc/net/udp', '/proc/net/udp6'):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local = line.split()[1]
            ports.add(int(local.rsplit(':', 1)[1], 16))
    return ports


def domain_in_use(domain_id: int, shm_dir: Path = Path('/dev/shm')) -> list[str]:
    """Return evidence of DDS participants in ``domain_id`` on this machine ([] if none).

    A participant of domain d binds, on loopback as on any interface, the unicast ports
    PB + DG d + 10 + 2 i and + 11 + 2 i (i: its participant index), and Fast DDS's shared-memory
    transport opens ``fastrtps_port<port>`` files for the same numbers. Reading them is
    immediate, whereas DDS discovery of an existing participant took 0 to 2.1 s here. A port
    file counts only while a process maps it: a SIGKILLed process leaves its files behind.
    """
    low = RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * domain_id
    high = low + RTPS_DOMAIN_GAIN
    udp = _bound_udp_ports()
    # Discovery multicast (PB + DG d), or a pair of unicast ports of one participant index:
    # a lone ephemeral socket of some other program in the range is not a participant.
    pairs = sorted(p for p in udp if low + 10 <= p < high and (p - low) % 2 == 0 and p + 1 in udp)
    evidence = [f'UDP ports {p}/{p + 1}' for p in pairs]
    if low in udp:
        evidence.append(f'UDP port {low} (discovery multicast)')
    try:
        shm = sorted(int(f.name[len('fastrtps_port'):]) for f in shm_dir.glob('fastrtps_port*')
                     if f.name[len('fastrtps_port'):].isdigit())
    except OSError:
        shm = []
    mapped = _mapped_shm_files()
    evidence += [f'shared-memory port {p}' for p in shm if low <= p < high
                 and (mapped is None or f'{shm_dir}/fastrtps_port{p}' in mapped)]
    return evidence


def _mapped_shm_files() -> set[str] | None:
    """Return the /dev/shm files some process maps now (None where /proc cannot tell).

    A live participant maps its shared-memory port; a dead one's file stays behind, and
    ``fastdds shm clean`` was seen to leave them (44 ports of SIGKILLed nodes here, which made
    trials skip free domains), so a port counts only while mapped.
    """
    proc = Path('/proc')
    if not (proc / 'self' / 'maps').exists():
        return None
    mapped: set[str] = set()
    for maps in proc.glob('[0-9]*/maps'):
        try:
            text = maps.read_text()
        except OSError:   # the process has gone, or is not ours to read
            continue
        mapped.update(line.rsplit(None, 1)[-1] for line in text.splitlines()
                      if 'fastrtps_port' in line)
    return mapped


class DomainReservation(_Held):
    """A ROS domain id held for the lifetime of this object (an flock'ed file)."""

    def __init__(self, preferred: int | None = None):
        DOMAIN_LOCK_DIR.mkdir(parents=True, exist_ok=True)
        low, high = DOMAIN_RANGE
        ids = list(range(low, high + 1))
        random.Random(os.getpid() ^ time.monotonic_ns()).shuffle(ids)
        if preferred is not None:
            ids.insert(0, preferred)
        for domain in ids:
            fd = self._try_lock(DOMAIN_LOCK_DIR / f'{domain}.lock')
            if fd is not None:
                self.domain_id, self._fd = domain, fd
                return
        raise RuntimeError(f'no free ROS domain in {low}..{high}')


def child_environment(domain_id: int, log_dir: Path, extra: dict | None = None) -> dict:
    """Return the environment of a node process: inherited, plus domain and loopback DDS.

    ``extra`` adds variables (a controller's therapy profile, for instance).
    """
    env = dict(os.environ)
    env.update(extra or {})
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env[DISCOVERY_RANGE_VAR] = LOCALHOST
    use_fast_heartbeat(environ=env)   # a controller of the user's too (t1d_ros.environment)
    env['ROS_LOG_DIR'] = str(log_dir)
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


@dataclass
class Child:
    """One supervised node process."""

    name: str
    argv: list
    log_path: Path
    process: subprocess.Popen | ForkedProcess | None = None
    _log: IO[bytes] | None = field(default=None, repr=False)

    def start(self, env: dict, server: ForkServer | None = None) -> None:
        """Start the process in a session of its own, output to its log file.

        Its own session keeps a terminal's Ctrl-C from reaching it before the orchestrator
        decides; the parent-death signal makes it stop (SIGTERM: bag closed) if the
        orchestrator itself is killed, so no node outlives it. With ``server``, a node module
        of ours (``python -m MODULE ...``, :data:`t1d_ap.forkserver.NODE_MODULES`) is forked
        by it, its imports and kernels already loaded; a server that has gone is replaced by
        a plain start.
        """
        self.process = fork_node(server, self.argv, env, self.log_path)
        if self.process is not None:
            return
        self._log = open(self.log_path, 'wb')
        self.process = subprocess.Popen(self.argv, env=env, stdout=self._log,
                                        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        start_new_session=True, preexec_fn=die_with_parent)

    @property
    def returncode(self):
        """Return the exit status, or None while running."""
        return None if self.process is None else self.process.poll()

    def signal(self, sig) -> None:
        """Send ``sig`` to the child's process group (the node and anything it started)."""
        if self.process is not None and self.process.poll() is None:
            try:
                os.killpg(self.process.pid, sig)
            except ProcessLookupError:
                pass

    def close_log(self) -> None:
        """Close the log file."""
        if self._log is not None:
            self._log.close()
            self._log = None

    def tail(self, lines: int = 5) -> str:
        """Return the last lines of the log."""
        try:
            text = self.log_path.read_text(errors='replace').strip().splitlines()
        except OSError:
            return ''
        return '\n'.join(text[-lines:])


def fork_node(server: ForkServer | None, argv, env: dict, log_path) -> ForkedProcess | None:
    """Fork ``argv`` from ``server`` if it is a node of ours; None otherwise, or if it has gone.

    A node of ours: ``[sys.executable, '-m', MODULE, ...]`` with MODULE in
    :data:`t1d_ap.forkserver.NODE_MODULES`. Its output goes to ``log_path``.
    """
    if server is None or len(argv) < 3 or argv[0] != sys.executable or argv[1] != '-m' \
            or argv[2] not in NODE_MODULES:
        return None
    try:
        return server.spawn(argv[2], argv[3:], env, log_path)
    except ServerGone:   # started as a plain process instead
        return None


#: A node module's own flags in a trial, before ``--ros-args``. The recorder's subscriptions
#: are all reliable there, so its readers take UDP (a stall over 1 s lost every later message
#: through shared memory: t1d_ap.recorder).
NODE_FLAGS = {'t1d_ap.recorder': ('--udp',)}


def node_argv(module: str, params_file: Path, extra: list | None = None) -> list:
    """Return the command line of a node module of a trial run with this interpreter.

    The module's :data:`NODE_FLAGS`, then ``--ros-args``, the params file and ``extra``.
    """
    return [sys.executable, '-m', module, *NODE_FLAGS.get(module, ()), '--ros-args',
            '--params-file', str(params_file), *(extra or [])]


def stop_all(children, grace_s: float = STOP_GRACE_S) -> None:
    """SIGINT every running child, wait up to ``grace_s``, then SIGKILL what is left."""
    for child in children:
        child.signal(signal.SIGINT)
    deadline = time.monotonic() + grace_s
    for child in children:
        if child.process is None:
            continue
        try:
            child.process.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            child.signal(signal.SIGKILL)
            child.process.wait()
    for child in children:
        child.close_log()


def clean_shared_memory() -> None:
    """Remove Fast DDS shared-memory files left by dead processes (``fastdds shm clean``)."""
    beside = Path(sys.executable).parent / 'fastdds'
    tool = str(beside) if beside.exists() else shutil.which('fastdds')
    if tool:
        subprocess.run([tool, 'shm', 'clean'], stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, timeout=30, check=False)
