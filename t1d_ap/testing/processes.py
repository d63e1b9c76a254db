"""Processes of a test: started in a ROS domain, awaited on conditions with deadlines, stopped.

The one harness of every test that runs processes (the ``patient_graph`` fixture, the node,
recorder, replay, trial and safety tests). A child gets the trial's environment
(:func:`t1d_ap.processes.child_environment`: its domain, loopback discovery, a log directory),
a session of its own, its output in a log file that can be read while it runs, and it dies
with the test process. Waits are on a condition with a deadline (:func:`wait_until`), never on
a guessed duration; stopping is a signal (SIGTERM unless told), a wait, and SIGKILL after a
timeout. Imports no rclpy.
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path
from signal import SIGKILL, SIGTERM

from t1d_ap.forkserver import die_with_parent, ForkedProcess, ForkServer
from t1d_ap.processes import child_environment, fork_node

#: Interval of a poll of a condition without a spin of its own, s.
POLL_S = 0.02
#: How long a stopped process may take to exit before it is SIGKILLed, s: generous, since a
#: node on a loaded 2-core machine took seconds to leave (rclpy's DDS teardown).
STOP_S = 20.0


def poll_until(predicate, timeout: float, step=None) -> bool:
    """Call ``step`` until ``predicate()`` holds or ``timeout`` s pass; return the predicate.

    Parameters
    ----------
    predicate : callable
        The condition, ``predicate() -> bool``.
    timeout : float
        Deadline, s from now.
    step : callable, optional
        Called between two checks (a spin of a test node, say); default: sleep ``POLL_S``.
    """
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() >= deadline:
            return bool(predicate())
        if step is None:
            time.sleep(POLL_S)   # a poll of the condition, under the deadline above
        else:
            step()
    return True


def wait_until(predicate, timeout: float, what: str, step=None, watch=()) -> None:
    """Return once ``predicate()`` holds; fail naming ``what`` after ``timeout`` s.

    Parameters
    ----------
    predicate : callable
        The condition, ``predicate() -> bool``.
    timeout : float
        Deadline, s from now.
    what : str
        What is awaited, for the failure message.
    step : callable, optional
        As in :func:`poll_until`.
    watch : iterable of Proc
        Processes that must keep running until the condition holds: one that exits first
        fails the wait at once, with its output.

    Raises
    ------
    AssertionError
        The deadline passed, or a watched process exited.
    """
    watch = tuple(watch)

    def held():
        if predicate():
            return True
        for proc in watch:
            assert proc.returncode is None, (
                f'{proc.name} exited with status {proc.returncode} while waiting for '
                f'{what}:\n{proc.tail(30)}')
        return False
    if not poll_until(held, timeout, step):
        tails = ''.join(f'\n--- {proc.name}:\n{proc.tail(15)}' for proc in watch)
        raise AssertionError(f'timed out after {timeout:g} s waiting for {what}{tails}')


class Proc:
    """One child process, its output (stdout and stderr) in ``log_dir/<name>.log``.

    Parameters
    ----------
    name : str
        Names the log file and the process in failure messages.
    argv : list
        Command line (items are turned into str).
    env : dict
        Its environment (:func:`t1d_ap.processes.child_environment`).
    log_dir : Path
        Where the log file goes.
    stdin : bool
        Give it a pipe on stdin (:meth:`close_stdin` then tells it to leave); default: none.
    stderr_apart : bool
        Write stderr to ``<name>.err`` (:meth:`errors`), not into the log.
    server : ForkServer, optional
        Fork a node of ours (``python -m MODULE``, :data:`t1d_ap.forkserver.NODE_MODULES`)
        from this server instead of starting an interpreter (not with ``stdin`` or
        ``stderr_apart``).
    """

    def __init__(self, name: str, argv, env: dict, log_dir, stdin: bool = False,
                 stderr_apart: bool = False, server: ForkServer | None = None):
        self.name = name
        self.argv = [str(arg) for arg in argv]
        self.log_path = Path(log_dir) / f'{name}.log'
        self.err_path = Path(log_dir) / f'{name}.err' if stderr_apart else None
        self._files = [open(self.log_path, 'wb')]
        if self.err_path is not None:
            self._files.append(open(self.err_path, 'wb'))
        popen: subprocess.Popen | ForkedProcess | None = None
        if not stdin and not stderr_apart:   # a node of ours, forked with its imports done
            popen = fork_node(server, self.argv, env, self.log_path)
        if popen is None:
            # Its own session: a signal reaches its process group (the node and what it
            # started), not the test's; the parent-death signal ends it should the test die.
            popen = subprocess.Popen(
                self.argv, env=env, stdout=self._files[0],
                stderr=self._files[-1] if stderr_apart else subprocess.STDOUT,
                stdin=subprocess.PIPE if stdin else subprocess.DEVNULL, start_new_session=True,
                preexec_fn=die_with_parent)
        self.popen = popen

    @property
    def pid(self) -> int:
        """Return the process id."""
        return self.popen.pid

    @property
    def returncode(self):
        """Return the exit status, or None while it runs."""
        return self.popen.poll()

    def output(self) -> str:
        """Return everything it has written so far (without stderr if that goes apart)."""
        return _read(self.log_path)

    def errors(self) -> str:
        """Return what it has written on stderr so far (``stderr_apart`` only)."""
        return _read(self.err_path)

    def tail(self, lines: int = 8) -> str:
        """Return the last ``lines`` lines of its output."""
        return '\n'.join(self.output().strip().splitlines()[-lines:])

    def wait_for_line(self, prefix: str, timeout: float) -> str:
        """Wait until it has written a line starting with ``prefix``; return that line.

        Fails at once if it exits first, and after ``timeout`` s.
        """
        found = []

        def written():
            found[:] = [ln for ln in self.output().splitlines() if ln.startswith(prefix)][:1]
            return bool(found)
        wait_until(written, timeout, f'{self.name} to print {prefix!r}', watch=[self])
        return found[0]

    def wait(self, timeout: float) -> int:
        """Wait up to ``timeout`` s for it to exit; return its status (fail if it runs on)."""
        try:
            return self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f'{self.name} still running after {timeout:g} s:\n'
                                 f'{self.tail(30)}') from None

    def signal(self, sig) -> None:
        """Send ``sig`` to its process group, if it still runs."""
        if self.popen.poll() is None:
            try:
                os.killpg(self.popen.pid, sig)
            except ProcessLookupError:
                pass

    def close_stdin(self) -> None:
        """Close its stdin pipe (the scripts that stay until then leave)."""
        if self.popen.stdin is not None and not self.popen.stdin.closed:
            self.popen.stdin.close()

    def stop(self, sig=SIGTERM, timeout: float = STOP_S):
        """Signal it (if it runs), wait up to ``timeout`` s, SIGKILL it then; return its status."""
        return stop_all([self], sig, timeout)[self.name]

    def close_log(self) -> None:
        """Close the log file (the process keeps running, if it does)."""
        self.close_stdin()
        for file in self._files:
            file.close()


def parent_pid(pid: int) -> int:
    """Return the parent of process ``pid`` (``/proc/PID/stat``; OSError once it has gone)."""
    return int(Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[1])


def udp_queued_bytes(pid: int) -> int:
    """Return the bytes waiting in the receive queues of process ``pid``'s UDP (IPv4) sockets.

    From ``/proc/net/udp`` (its ``rx_queue``) and the sockets among ``/proc/PID/fd``: what has
    arrived over UDP and not been read, a stopped recorder's data, say.
    """
    inodes = set()
    for fd in Path(f'/proc/{pid}/fd').iterdir():
        try:
            target = os.readlink(fd)
        except OSError:   # closed meanwhile
            continue
        if target.startswith('socket:['):
            inodes.add(target[len('socket:['):-1])
    queued = 0
    for line in Path('/proc/net/udp').read_text().splitlines()[1:]:
        fields = line.split()
        if fields[9] in inodes:
            queued += int(fields[4].split(':')[1], 16)
    return queued


def _read(path) -> str:
    try:
        return path.read_text(errors='replace')
    except OSError:
        return ''


def stop_all(procs, sig=SIGTERM, timeout: float = STOP_S) -> dict:
    """Signal every running process, wait up to ``timeout`` s, SIGKILL the rest.

    Returns ``{name: exit status}`` (negative: ended by that signal).
    """
    procs = list(procs)
    for proc in procs:
        proc.signal(sig)
    deadline = time.monotonic() + timeout
    for proc in procs:
        try:
            proc.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.signal(SIGKILL)
            proc.popen.wait()
        proc.close_log()
    return {proc.name: proc.returncode for proc in procs}


class Processes:
    """The processes of one test, in one ROS domain; :meth:`close` stops every one.

    Parameters
    ----------
    domain_id : int
        The ROS domain of every child (reserved by the caller).
    log_dir : Path
        Where the logs go (the ROS logs under ``ros/``).
    """

    def __init__(self, domain_id: int, log_dir):
        self.domain_id = domain_id
        self.log_dir = Path(log_dir)
        self.env = child_environment(domain_id, self.log_dir / 'ros')
        self.started: list[Proc] = []

    def start(self, name: str, argv, stdin: bool = False, env: dict | None = None,
              stderr_apart: bool = False) -> Proc:
        """Start ``argv`` as :class:`Proc` ``name`` (environment: :attr:`env` unless given)."""
        proc = Proc(name, argv, self.env if env is None else env, self.log_dir, stdin,
                    stderr_apart)
        self.started.append(proc)
        return proc

    def close(self, sig=SIGTERM, timeout: float = STOP_S) -> dict:
        """Stop every process still running (:func:`stop_all`); return the exit statuses."""
        return stop_all(self.started, sig, timeout)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
