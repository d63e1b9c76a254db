"""A fork server for our node processes: their imports and the model's kernels loaded once.

A node process started as ``python -m virtual_patient.node`` spends 0.5-0.8 s of CPU importing
rclpy, numpy and its modules, and the patient 0.9 s more loading the model's kernels from
numba's cache: about 3.4 s of CPU for a trial's four nodes, paid again by every trial of a
population. The server (``python -m t1d_ap.forkserver``) imports the node modules and loads the
kernels once, then forks one process per node on request. Nothing in it has started a thread,
an rclpy context or a DDS participant when it forks, so each child starts as a fresh node
process would after its imports: it sets the node's environment, ``sys.argv`` and process
title (``ps``, ``pgrep -f`` and ``/proc/PID/cmdline`` show ``python -m MODULE ARGS``), its own
session and log file, and runs the module's ``main()``.

The server's parent is the :class:`ForkServer` client (one per orchestrator process, shared by
its trials: :func:`shared`). Protocol: JSON lines on the server's stdin (requests) and on its
stdout (``{"ready": ...}`` once; ``{"id": N, "pid": P}`` per fork or ``{"id": N, "error":
...}``; ``{"pid": P, "status": S}`` per exit, ``S`` as :attr:`subprocess.Popen.returncode`).
The server reaps its children; :class:`ForkedProcess` gives the orchestrator the
``subprocess.Popen`` calls it uses (``pid``, ``poll``, ``wait``).

Supervision is unchanged: the orchestrator signals each node's process group; a node dies
with the server (parent-death signal), and the server with its client. On SIGTERM (its own
parent-death signal: the orchestrator was killed) or at the end of its input, the server stops
its children with SIGTERM, as the orchestrator would, and leaves once they have. Set
``T1D_AP_FORKSERVER=0`` to start every node with its own interpreter instead.
"""

from __future__ import annotations

import atexit
import ctypes
import json
import os
import select
import shlex
import signal
import subprocess
import sys
import threading
import time
import traceback

try:
    import setproctitle
except ImportError:   # a workspace without it: only the title ps shows is lost
    setproctitle = None  # type: ignore[assignment]

#: The modules a trial forks; the server imports them before it serves.
NODE_MODULES = ('t1d_ap.recorder', 'ap_controller.node', 'hr_publisher.node',
                'virtual_patient.node')
#: ``T1D_AP_FORKSERVER=0`` (or ``off``, ``false``, ``no``): start nodes as plain processes.
ENABLE_VAR = 'T1D_AP_FORKSERVER'
#: Longest the server waits for its children after SIGTERM before it SIGKILLs them, s.
CHILD_GRACE_S = 8.0
#: Longest one request line may be, bytes: an environment and a command line fit easily.
MAX_REQUEST_BYTES = 1 << 20
#: Longest the client waits for the server's answer to a fork request, s (it loads the
#: kernels first: seconds on a loaded machine).
FORK_ANSWER_S = 120.0
_PR_SET_PDEATHSIG = 1
_POLL_S = 0.02


def enabled(environ=None) -> bool:
    """Tell whether nodes are forked by the server (``T1D_AP_FORKSERVER``, default on)."""
    value = (os.environ if environ is None else environ).get(ENABLE_VAR, '1')
    return value.strip().lower() not in ('0', 'off', 'false', 'no')


def die_with_parent() -> None:
    """In a child: ask Linux for SIGTERM when the parent (thread) dies (PR_SET_PDEATHSIG).

    Every process a trial starts asks for it, so that none outlives the orchestrator.
    """
    try:
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:   # not Linux: supervision still stops children on every normal exit
        pass


# ----------------------------------------------------------------------------- server side

def preload(modules=NODE_MODULES) -> float:
    """Import ``modules`` and load the patient's step kernel; return the seconds it took."""
    import importlib
    started = time.monotonic()
    if setproctitle is not None:
        # Measures the room for titles (the command line and the environment beside it) once,
        # in this process, whose environment is still the one it started with.
        setproctitle.getproctitle()
    for module in modules:
        importlib.import_module(module)
    if 'virtual_patient.node' in modules:
        from virtual_patient.params import get_patient, patient_names
        from virtual_patient.session import PatientSession
        PatientSession(get_patient(patient_names()[0])).warm_up()
    return time.monotonic() - started


def _exit_code(exc: SystemExit) -> int:
    """Return the status the interpreter would exit with on ``exc`` (printing a message)."""
    code = exc.code
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


def _run_child(request: dict, events_fd: int, server_pid: int) -> None:
    """In the forked child: become the node process of ``request`` and run it; never return."""
    code = 1
    try:
        os.setsid()
        die_with_parent()
        if os.getppid() != server_pid:   # it died before the line above
            return
        for sig in (signal.SIGTERM, signal.SIGCHLD, signal.SIGHUP):
            signal.signal(sig, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        os.close(events_fd)
        log = os.open(request['log'], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)   # the server's requests: not the node's to read
        os.dup2(log, 1)
        os.dup2(log, 2)
        os.close(log)
        os.close(devnull)
        argv = [str(arg) for arg in request['argv']]
        module = request['module']
        if setproctitle is not None:   # before the environment changes: it moves environ
            setproctitle.setproctitle(shlex.join([sys.executable, '-m', module, *argv]))
        os.environ.clear()
        os.environ.update(request['env'])
        sys.argv = [sys.modules[module].__file__ or module, *argv]
        try:
            sys.modules[module].main()
            code = 0
        except SystemExit as exc:
            code = _exit_code(exc)
        except BaseException:  # noqa: BLE001 (what an interpreter prints, then status 1)
            traceback.print_exc()
            code = 1
    finally:
        try:
            atexit._run_exitfuncs()
            sys.stdout.flush()
            sys.stderr.flush()
            ctypes.CDLL(None).fflush(None)
        finally:
            os._exit(code)


class _Server:
    """The serving loop: fork on request, reap, report; stop the children on SIGTERM or EOF."""

    def __init__(self, requests_fd: int, events_fd: int, modules=NODE_MODULES):
        self.requests_fd = requests_fd
        self.events = os.fdopen(events_fd, 'w', buffering=1)
        self.modules = frozenset(modules)
        self.children: set[int] = set()
        self.stopping = False
        self._buffer = b''

    def emit(self, **event) -> None:
        """Report ``event`` to the client; a client that has gone means: stop (as on SIGTERM)."""
        try:
            self.events.write(json.dumps(event) + '\n')
        except OSError:   # BrokenPipeError: the client died before its parent-death signal
            self.stopping = True

    def _on_sigterm(self, _sig, _frame) -> None:
        self.stopping = True

    def _reap(self) -> None:
        while self.children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                self.children.clear()
                return
            if pid == 0:
                return
            self.children.discard(pid)
            self.emit(pid=pid, status=os.waitstatus_to_exitcode(status))

    def _fork(self, request: dict) -> None:
        for stream in (sys.stdout, sys.stderr, self.events):
            try:   # nothing buffered may be written twice, by the child too
                stream.flush()
            except OSError:
                self.stopping = True
        server_pid = os.getpid()
        pid = os.fork()
        if pid == 0:
            _run_child(request, self.events.fileno(), server_pid)
        self.children.add(pid)
        self.emit(id=request.get('id'), pid=pid)

    def _handle(self, line: bytes) -> None:
        try:
            request = json.loads(line)
            if not isinstance(request, dict):
                raise ValueError('not a JSON object')
        except ValueError as exc:
            self.emit(id=None, error=f'bad request: {exc}')
            return
        missing = sorted({'id', 'module', 'argv', 'env', 'log'} - set(request))
        if missing:
            self.emit(id=request.get('id'), error=f'bad request: missing {missing}')
        elif request['module'] not in self.modules:
            self.emit(id=request['id'],
                      error=f"bad request: module {request['module']!r} was not preloaded")
        else:
            self._fork(request)

    def _read_requests(self) -> bool:
        """Serve the complete request lines available; return False at end of input."""
        chunk = os.read(self.requests_fd, 65536)
        if not chunk:
            return False
        self._buffer += chunk
        while b'\n' in self._buffer:
            line, self._buffer = self._buffer.split(b'\n', 1)
            if line.strip():
                self._handle(line)
        if len(self._buffer) > MAX_REQUEST_BYTES:
            self._buffer = b''
            self.emit(id=None, error=f'bad request: longer than {MAX_REQUEST_BYTES} bytes')
        return True

    def serve(self) -> None:
        signal.signal(signal.SIGTERM, self._on_sigterm)
        open_input = True
        while not self.stopping and open_input:
            try:
                ready, _, _ = select.select([self.requests_fd], [], [], _POLL_S)
            except InterruptedError:
                ready = []
            self._reap()
            if ready:
                open_input = self._read_requests()
        self._stop_children()

    def _stop_children(self) -> None:
        for pid in list(self.children):
            try:
                os.killpg(pid, signal.SIGTERM)
            except (ProcessLookupError, PermissionError):
                pass
        deadline = time.monotonic() + CHILD_GRACE_S
        while self.children and time.monotonic() < deadline:
            self._reap()
            time.sleep(_POLL_S)
        for pid in list(self.children):
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        while self.children:
            self._reap()
            time.sleep(_POLL_S)


def main(argv=None) -> int:
    """Run the server: preload ``argv``'s modules (default :data:`NODE_MODULES`), then serve."""
    modules = tuple(argv if argv is not None else sys.argv[1:]) or NODE_MODULES
    # The events go on the original stdout; anything else printed goes to stderr.
    events_fd = os.dup(1)
    os.dup2(2, 1)
    server = _Server(0, events_fd, modules)
    try:
        seconds = preload(modules)
    except Exception as exc:  # noqa: BLE001 (reported to the client, which falls back)
        server.emit(ready=False, error=f'{type(exc).__name__}: {exc}')
        return 1
    server.emit(ready=True, preload_s=round(seconds, 3))
    server.serve()
    return 0


# ----------------------------------------------------------------------------- client side

class ForkedProcess:
    """A node process forked by the server: the ``subprocess.Popen`` calls a trial makes."""

    #: Its stdin is /dev/null: no pipe to close.
    stdin = None

    def __init__(self, server: 'ForkServer', pid: int, args: list):
        self._server = server
        self.pid = pid
        self.args = args
        self.returncode: int | None = None

    def poll(self):
        """Return the exit status, or None while it runs."""
        if self.returncode is None:
            self.returncode = self._server.status(self.pid)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the exit; return its status (``subprocess.TimeoutExpired`` on timeout)."""
        status = self._server.wait(self.pid, timeout)
        if status is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        self.returncode = status
        return status


class ServerGone(RuntimeError):
    """The fork server is not running (it failed to start, or died)."""


class ForkServer:
    """The client: starts the server, sends fork requests, collects exit statuses.

    Its reader thread starts the server and lives as long as the server does, so the server's
    parent-death signal (sent when the thread that started it ends) comes only with this
    process's end.
    """

    def __init__(self, modules=NODE_MODULES, env: dict | None = None):
        self._lock = threading.Condition()
        self._statuses: dict[int, int] = {}
        self._answers: dict[int, dict] = {}
        self._alive = True
        self._next_id = 0
        self._popen: subprocess.Popen | None = None
        self._env = dict(os.environ if env is None else env)
        self._env.setdefault('PYTHONUNBUFFERED', '1')
        self._modules = tuple(modules)
        started = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(started,), daemon=True,
                                        name='t1d-ap fork server')
        self._thread.start()
        started.wait()
        if self._popen is None:
            raise ServerGone('the fork server did not start')

    def _run(self, started: threading.Event) -> None:
        try:
            self._popen = subprocess.Popen(
                [sys.executable, '-m', 't1d_ap.forkserver', *self._modules],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                env=self._env, start_new_session=True, preexec_fn=die_with_parent)
        except OSError:
            pass
        finally:
            started.set()
        if self._popen is None:
            self._mark_gone()
            return
        assert self._popen.stdout is not None
        for line in self._popen.stdout:
            try:
                event = json.loads(line)
            except ValueError:
                continue
            with self._lock:
                if event.get('ready') is False:   # it failed to preload, and leaves
                    self._alive = False
                elif 'status' in event:
                    self._statuses[int(event['pid'])] = int(event['status'])
                elif event.get('id') is not None:
                    self._answers[int(event['id'])] = event
                self._lock.notify_all()
        self._popen.wait()
        self._mark_gone()

    def _mark_gone(self) -> None:
        with self._lock:
            self._alive = False
            self._lock.notify_all()

    @property
    def alive(self) -> bool:
        """Tell whether the server runs (and has not said it failed to preload)."""
        with self._lock:
            return self._alive

    def spawn(self, module: str, argv: list, env: dict, log_path) -> ForkedProcess:
        """Fork ``python -m module *argv`` with ``env``, output to ``log_path``; return it."""
        with self._lock:
            if not self.alive:
                raise ServerGone('the fork server is not running')
            self._next_id += 1
            request_id = self._next_id
            line = json.dumps({'id': request_id, 'module': module, 'argv': list(argv),
                               'env': dict(env), 'log': os.fspath(log_path)}) + '\n'
            assert self._popen is not None and self._popen.stdin is not None
            try:
                self._popen.stdin.write(line.encode())
                self._popen.stdin.flush()
            except OSError as exc:   # BrokenPipeError: it has died
                raise ServerGone(f'the fork server is not running ({exc})') from None
            deadline = time.monotonic() + FORK_ANSWER_S
            while request_id not in self._answers:
                left = deadline - time.monotonic()
                if not self._alive or left <= 0:
                    raise ServerGone('the fork server did not answer a fork request')
                self._lock.wait(min(left, 1.0))
            answer = self._answers.pop(request_id)
        if 'error' in answer:
            raise ServerGone(f"the fork server refused: {answer['error']}")
        return ForkedProcess(self, int(answer['pid']),
                             [sys.executable, '-m', module, *argv])

    def status(self, pid: int) -> int | None:
        """Return ``pid``'s exit status, None while it runs (-SIGTERM: gone with the server)."""
        with self._lock:
            if pid in self._statuses:
                return self._statuses[pid]
            if not self._alive:
                # The server's children die with it (parent-death signal): report it so.
                return -signal.SIGTERM if _gone(pid) else None
            return None

    def wait(self, pid: int, timeout: float | None) -> int | None:
        """Wait up to ``timeout`` s (None: no limit) for ``pid``'s exit status."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._lock:
            while True:
                status = self.status(pid)
                if status is not None:
                    return status
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._lock.wait(_POLL_S * 10 if left is None else min(left, _POLL_S * 10))

    def close(self) -> None:
        """Stop the server: it stops what still runs (SIGTERM, as the orchestrator would)."""
        if self._popen is not None:
            try:
                if self._popen.stdin is not None:
                    self._popen.stdin.close()
            except OSError:
                pass
            if self._popen.poll() is None:
                try:
                    self._popen.terminate()
                except ProcessLookupError:
                    pass
        self._thread.join(timeout=CHILD_GRACE_S + 2.0)


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


_SHARED: ForkServer | None = None
_SHARED_LOCK = threading.Lock()


def shared() -> ForkServer | None:
    """Return this process's fork server, started on first use (None when disabled or broken).

    One serves every trial of the process (a population's ``--jobs``, a test session's
    trials); one that died is replaced.
    """
    global _SHARED
    if not enabled():
        return None
    with _SHARED_LOCK:
        if _SHARED is None or not _SHARED.alive:
            try:
                _SHARED = ForkServer()
            except ServerGone:
                _SHARED = None
            else:
                # Waited for at exit: stopped in order, and its CPU time is this process's
                # children's (what a benchmark reads).
                atexit.register(_SHARED.close)
        return _SHARED


if __name__ == '__main__':
    raise SystemExit(main())
