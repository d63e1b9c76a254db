"""A trial's nodes in one process: one rclpy context, one executor (``--single-process``).

The same node classes as the four processes of :func:`t1d_ap.trial.run_trial` (recorder,
``ap_controller``, ``hr_publisher``, ``virtual_patient``, constructed in that order), the same
``--params-file`` (keyed by node name, read from this process's ``--ros-args``), the same
topics over DDS (Fast DDS delivers between endpoints of one process without a network hop),
the same bag. What changes is the number of interpreters started (one, not four) and the
discovery between processes (none: the endpoints are matched within one participant).

One :class:`TrialExecutor` runs every node's callbacks; ``virtual_patient`` drives it, as it
drives its own executor in a process of its own (``VirtualPatient.run(executor)``). The
recorder's subscriptions are held (:class:`t1d_ros.run.HeldGroup`): before each executor round
the recorder takes what is queued (:meth:`t1d_ap.recorder.Recorder.poll`), microseconds a topic
against an executor round per message; at the end :meth:`Recorder.close` drains the rest and
finalises the bag. An exception escaping a callback is contained and reported by the node whose
callback it was, as in a process of its own.

Exit status: the patient's (0; 3 graph incomplete or another run error; 4 the controller did
not answer), 2 with ``<node>: error: ...`` on stderr for a node refusing its configuration
(even mid-run), 1 with ``<node>: failed: ...`` and the traceback for anything else a node
raises. SIGINT and SIGTERM stop the run between two executor rounds (never inside a bag write);
the bag is closed and the status is 0, as for a node process.

Usage (what :func:`t1d_ap.trial.run_trial` starts)::

    python -m t1d_ap.single_process [--without NODE] [--node-args NODE=JSON_LIST ...]
        --ros-args --params-file params.yaml
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
import traceback

#: The nodes, in the order of construction (the recorder listens before anything is said).
NODES = ('recorder', 'ap_controller', 'hr_publisher', 'virtual_patient')
#: Module run as the process (``python -m``).
MODULE = 't1d_ap.single_process'
#: Wall time between two takes of the recorder's queues, s.
POLL_S = 0.02
#: Exit status of a node that raised something other than a configuration error.
EXIT_NODE_FAILED = 1


def command_line(params_file, without=(), node_args=None) -> list:
    """Return the argv of the single-process trial: ``python -m t1d_ap.single_process ...``.

    ``without``: nodes not started here (``ap_controller`` when an external controller runs);
    ``node_args``: {node: [extra --ros-args arguments of that node only]}.
    """
    argv = [sys.executable, '-m', MODULE]
    for name in without:
        argv += ['--without', name]
    for name, extra in (node_args or {}).items():
        if extra:
            argv += ['--node-args', f'{name}={json.dumps(list(extra))}']
    return argv + ['--ros-args', '--params-file', str(params_file)]


def parse_command_line(argv) -> tuple[list, dict]:
    """Return (nodes to start, {node: extra --ros-args}) from the arguments before --ros-args.

    Raises ValueError on an unknown node or argument.
    """
    own = []
    for arg in list(argv)[1:]:
        if arg == '--ros-args':
            break
        own.append(arg)
    nodes, node_args = list(NODES), {}
    it = iter(own)
    for arg in it:
        value = next(it, None)
        if arg not in ('--without', '--node-args') or value is None:
            raise ValueError(f'unexpected argument {arg!r} (usage: [--without NODE] '
                             '[--node-args NODE=JSON_LIST] --ros-args ...)')
        name, _, extra = value.partition('=')
        if name not in NODES:
            raise ValueError(f'{arg} {value}: unknown node {name!r} (one of {", ".join(NODES)})')
        if arg == '--without':
            nodes.remove(name)
        else:
            try:
                node_args[name] = [str(a) for a in json.loads(extra)]
            except (ValueError, TypeError):
                raise ValueError(f'--node-args {value}: expected NODE=["arg", ...]') from None
    if 'virtual_patient' not in nodes or 'recorder' not in nodes:
        raise ValueError('virtual_patient and the recorder always run')
    return nodes, node_args


class _Stop:
    """SIGINT/SIGTERM: at once while the nodes are built, else at the next executor round.

    A KeyboardInterrupt at any bytecode could fall inside a bag write; once the trial runs, the
    signal only asks :meth:`check` (called between rounds) to raise it, once.
    """

    def __init__(self):
        self.requested = False
        self.immediate = True
        self._raised = False

    def __call__(self, signum, _frame):
        self.requested = True
        if self.immediate:
            self.immediate = False
            raise KeyboardInterrupt

    def check(self):
        """Raise KeyboardInterrupt once, if a stop was requested."""
        if self.requested and not self._raised:
            self._raised = True
            raise KeyboardInterrupt

    def disarm(self):
        """Raise nothing from now on (the bag is being closed)."""
        self.immediate, self._raised = False, True


def _never() -> bool:
    return False


def trial_executor(before_round):
    """Return a SingleThreadedExecutor that calls ``before_round()`` first in each round.

    Each ready callback runs like in :class:`rclpy.executors.SingleThreadedExecutor`; an
    exception escaping it is contained by the node that owns the callback
    (:func:`t1d_ros.run.contain_callback_error`), not by the caller of ``spin_once``.
    Configuration errors (:class:`t1d_ros.errors.ConfigurationError`) and shutdowns still end
    the run.
    """
    from rclpy.executors import (
        ConditionReachedException, ExternalShutdownException, ShutdownException,
        SingleThreadedExecutor, TimeoutException)

    from rclpy.subscription import Subscription

    from t1d_ros.errors import ConfigurationError
    from t1d_ros.run import contain_callback_error, take_one

    class TrialExecutor(SingleThreadedExecutor):
        """One executor for every node of a single-process trial."""

        def wait_for_ready_callbacks(self, *args, **kwargs):
            """Serve what the last wait found ready before waiting again, whatever the timeout.

            rclpy's executor throws the rest of a wait's ready callbacks away when the next
            ``spin_once`` has another timeout, as every deadline-bound wait of the patient has,
            and builds a new wait set (the costliest part of a round here) to find them again.
            """
            if self._cb_iter is not None:
                self._last_args, self._last_kwargs = args, kwargs
            return super().wait_for_ready_callbacks(*args, **kwargs)

        def spin_once(self, timeout_sec=None) -> None:
            """Run ``before_round``, then at most one ready callback (its node contains it).

            A message already queued on a subscription is served first, taken straight from
            its reader: building a wait set of the four nodes' endpoints, services and timers
            costs about a millisecond of Python, a take microseconds. Only when no message is
            queued does the round wait (timers, services, and messages yet to come).
            """
            before_round()
            if self._serve_queued():
                return
            try:
                handler, _entity, node = self.wait_for_ready_callbacks(timeout_sec, None,
                                                                       _never)
            except (ShutdownException, TimeoutException, ConditionReachedException):
                return
            handler()
            self._contain(node, handler.exception())

        def _serve_queued(self) -> bool:
            """Run the callback of the first queued message, node by node; False if none."""
            for node in self.get_nodes():
                for sub in node.subscriptions:
                    if not sub.callback_group.can_execute(sub):
                        continue   # held (t1d_ros.run.HeldGroup): its node takes it
                    taken = take_one(sub)
                    if taken is None:
                        continue
                    try:
                        if sub._callback_type is Subscription.CallbackType.MessageOnly:
                            sub.callback(taken[0])
                        else:
                            sub.callback(*taken)
                    except Exception as exc:  # noqa: BLE001 (contained as in a wait round)
                        self._contain(node, exc)
                    return True
            return False

        @staticmethod
        def _contain(node, exc) -> None:
            if exc is None:
                return
            if isinstance(exc, ExternalShutdownException):
                raise exc
            if isinstance(exc, ConfigurationError):
                # A ConfigurationError still (t1d_ros.run.spin_once lets it through), named.
                raise node_error(node.get_name(), exc)
            contain_callback_error(node, exc)

    return TrialExecutor()


def node_error(name: str, error: Exception):
    """Return a ConfigurationError that ends the run, naming the node (``.node_name``)."""
    from t1d_ros.errors import ConfigurationError

    class NodeRefused(ConfigurationError):
        node_name = name
    return NodeRefused(str(error))


def _node_classes() -> dict:
    from ap_controller.node import ApController
    from hr_publisher.node import HeartRatePublisher
    from t1d_ap.recorder import Recorder
    from virtual_patient.node import VirtualPatient
    return {'recorder': Recorder, 'ap_controller': ApController,
            'hr_publisher': HeartRatePublisher, 'virtual_patient': VirtualPatient}


def run(argv=None) -> int:
    """Build the nodes, run the trial until the patient is done, close the bag; return status."""
    argv = list(sys.argv if argv is None else argv)
    try:
        names, node_args = parse_command_line(argv)
    except ValueError as exc:
        print(f'single_process: error: {exc}', file=sys.stderr)
        return 2
    from t1d_ros.environment import use_project_dds
    from t1d_ros.errors import one_line
    from t1d_ros.params_file import check_params_file, params_files
    use_project_dds()
    import rclpy
    from rclpy.exceptions import NameValidationException, ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions
    try:
        for path in params_files(argv):
            check_params_file(path)
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 (rcl's argument errors are RCLError tracebacks)
        print(f'single_process: error: {one_line(exc)}', file=sys.stderr)
        return 2
    stop = _Stop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop)
    classes = _node_classes()
    nodes: dict = {}
    code, current = 0, None
    try:
        for current in names:
            extra = node_args.get(current)
            kwargs: dict = {'cli_args': ['--ros-args', *extra]} if extra else {}
            if current == 'recorder':
                kwargs['held'] = True
            nodes[current] = classes[current](**kwargs)
        recorder, patient = nodes['recorder'], nodes['virtual_patient']
        stop.immediate = False
        stop.check()   # a signal that came as the last node was built

        polled = [0.0]

        def before_round():
            stop.check()
            # A take of an empty queue costs microseconds, times 16 topics a round; every
            # POLL_S of wall time is enough (a few simulated minutes: the queues hold 1000).
            now = time.monotonic()
            if now - polled[0] >= POLL_S:
                polled[0] = now
                recorder.poll()
        executor = trial_executor(before_round)
        for name, node in nodes.items():
            if node is not patient:
                executor.add_node(node)
        current = 'virtual_patient'
        code = int(patient.run(executor) or 0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, ParameterException, NameValidationException) as exc:
        # Bad parameters or names, or a configuration refused mid-run: one line, no traceback.
        name = getattr(exc, 'node_name', current)
        print(f'{name}: error: {one_line(exc)}', file=sys.stderr, flush=True)
        code = 2
    except Exception as exc:  # noqa: BLE001 (any node's bug: named, with its traceback)
        traceback.print_exc()
        print(f'{current}: failed: {one_line(exc)}', file=sys.stderr)
        code = EXIT_NODE_FAILED
    finally:
        stop.disarm()
        _close(nodes, code)
    return code


def _close(nodes: dict, code: int) -> None:
    """Close the bag (drain, finalise), destroy the nodes, shut rclpy down (bounded)."""
    import rclpy
    from t1d_ros.run import EXIT_WATCHDOG_S
    recorder = nodes.get('recorder')
    try:
        if recorder is not None:
            recorder.close()
    finally:
        # As in t1d_ros.run.run_node: the bag is saved; a DDS teardown that hangs must not
        # keep the process (and the trial's supervisor) waiting.
        watchdog = threading.Timer(EXIT_WATCHDOG_S, os._exit, args=(code,))
        watchdog.daemon = True
        watchdog.start()
        for node in reversed(list(nodes.values())):
            node.destroy_node()
        rclpy.try_shutdown()
        watchdog.cancel()


def main(argv=None):
    """Run a single-process trial (console entry and ``python -m``)."""
    raise SystemExit(run(argv))


if __name__ == '__main__':
    main()
