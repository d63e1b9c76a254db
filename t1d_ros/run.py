"""A node's main: ``--help``, the environment, ``rclpy.init``, spin, and a clean exit.

"Nodes never die of a message": :func:`run_node` checks ``--params-file`` before rclpy reads
it and spins with :func:`spin_once`, which contains an exception escaping any callback (logged,
counted, handed to the node's ``report_callback_error``).
"""

from __future__ import annotations

import os
import sys
import threading

import rclpy
import rclpy.executors
from rclpy.callback_groups import CallbackGroup
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.executors import ExternalShutdownException

from t1d_common.parameters import text_table
from t1d_ros.diagnostics import log_counted
from t1d_ros.environment import use_project_dds
from t1d_ros.errors import ConfigurationError, one_line
from t1d_ros.params_file import check_params_file, params_files

#: Longest a node's DDS teardown may take after its work is saved, s.
EXIT_WATCHDOG_S = 3.0
#: Exit status of a bad configuration (one line on stderr).
EXIT_CONFIGURATION = 2


def node_name(node_factory) -> str:
    """Return the name a node class runs under (``NODE_NAME``, else the class name)."""
    return getattr(node_factory, 'NODE_NAME', None) or getattr(node_factory, '__name__', 'node')


def wants_help(argv) -> bool:
    """Tell whether the user arguments (before ``--ros-args``) ask for ``-h``/``--help``."""
    user = []
    for arg in list(argv)[1:]:
        if arg == '--ros-args':
            break
        user.append(arg)
    return bool({'-h', '--help'} & set(user))


def help_text(node_factory) -> str:
    """Return ``<node> --help``: usage, the node's summary and its parameter table.

    The table is the node's ``PARAMETER_SPECS`` (:class:`t1d_common.parameters.ParamSpec`),
    the very specs it declares from.
    """
    name = node_name(node_factory)
    module = sys.modules.get(getattr(node_factory, '__module__', ''), None)
    doc = (getattr(module, '__doc__', None) or node_factory.__doc__ or '').strip()
    summary = doc.split('\n\n')[0].replace('``', '')
    specs = getattr(node_factory, 'PARAMETER_SPECS', ())
    return (f'usage: {name} [-h] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] '
            f'[-r FROM:=TO ...]]\n\n{summary}\n\nparameters (-p NAME:=VALUE; besides rclpy\'s '
            f'use_sim_time):\n{text_table(specs)}\n')


def spin_once(executor, node, timeout_sec=None) -> bool:
    """Run one callback; an exception escaping it is contained (return False), not fatal.

    Our callbacks catch their own errors; this is the last line for the ones we do not write
    (rclpy's services, a bug). The node's ``report_callback_error(exc)``, if any, reports it.
    """
    try:
        executor.spin_once(timeout_sec=timeout_sec)
        return True
    except (KeyboardInterrupt, ExternalShutdownException, ConfigurationError):
        raise
    except Exception as exc:  # noqa: BLE001 (never die of a message)
        contain_callback_error(node, exc)
        return False


def contain_callback_error(node, exc: Exception) -> None:
    """Count, log and report (``report_callback_error``) an exception a callback raised."""
    n = node.__dict__['callback_errors'] = node.__dict__.get('callback_errors', 0) + 1
    log_counted(node, n, f'callback failed: {exc!r}', error=True)
    report = getattr(node, 'report_callback_error', None)
    if report is not None:
        try:
            report(exc)
        except Exception:  # noqa: BLE001
            pass


class HeldGroup(CallbackGroup):
    """A callback group the executor never runs: its messages wait in their readers.

    For inputs a node needs only when another one comes (a lockstep controller needs ``/clock``
    and ``heart_rate`` only at a CGM sample): it takes them then, by hand, and saves the
    executor round each would cost (about a millisecond of Python here). Only subscriptions
    belong in it, with a reader queue deep enough for what comes between two takes.
    """

    def can_execute(self, entity) -> bool:
        """Return False: the executor neither waits on nor runs a held entity."""
        return False

    def beginning_execution(self, entity) -> bool:
        """Return False (never runs)."""
        return False

    def ending_execution(self, entity) -> None:
        """Do nothing (never runs)."""


def take_one(sub):
    """Return the next ``(message, info)`` queued on subscription ``sub``, or None.

    None also for a destroyed handle: nothing is left to take from it.
    """
    try:
        with sub.handle:
            return sub.handle.take_message(sub.msg_type, sub.raw)
    except Exception:  # noqa: BLE001 (a destroyed handle has no public exception type)
        return None


def take_queued(node, subscriptions) -> int:
    """Serve every message queued on ``subscriptions`` now, without an executor round.

    An executor round (wait set of every endpoint, timer and service) costs about a millisecond
    of Python here; taking from the readers directly costs microseconds, which matters once a
    minute of a lockstep trial. Callbacks take the message only (no message info); one that
    raises is contained like in :func:`spin_once`. Returns how many messages were served.
    """
    served = 0
    for sub in subscriptions:
        while (taken := take_one(sub)) is not None:
            served += 1
            try:
                sub.callback(taken[0])
            except Exception as exc:  # noqa: BLE001 (never die of a message)
                contain_callback_error(node, exc)
    return served


def run_node(node_factory, args=None) -> int:
    """Run a node until shutdown: the main() of every node (Jazzy's ``rclpy.spin`` idiom).

    ``-h``/``--help`` prints the node's parameters and returns 0 without starting ROS.
    Otherwise the DDS environment is set (:mod:`t1d_ros.environment`) before ``rclpy.init``;
    ``node_factory`` builds the node after it; a node may define ``run()`` to drive its own
    loop instead of spinning. SIGINT and SIGTERM end it cleanly with status 0; a bad
    ``--params-file``, parameter or name ends it with one line on stderr and status 2.
    """
    argv = list(args if args is not None else sys.argv)
    if wants_help(argv):
        sys.stdout.write(help_text(node_factory))
        return 0
    use_project_dds()
    try:
        for path in params_files(argv):
            check_params_file(path)
        rclpy.init(args=argv)
    except Exception as exc:  # noqa: BLE001 (rcl's argument errors are RCLError tracebacks)
        print(f'{node_name(node_factory)}: error: {one_line(exc)}', file=sys.stderr)
        return EXIT_CONFIGURATION
    node = None
    code = 0
    try:
        node = node_factory()
        if hasattr(node, 'run'):
            code = int(node.run() or 0)
        else:
            executor = rclpy.executors.SingleThreadedExecutor()
            executor.add_node(node)
            while rclpy.ok():
                spin_once(executor, node, timeout_sec=1.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, ParameterException, NameValidationException) as exc:
        # Bad parameters or names: one line, not a traceback.
        name = node.get_name() if node is not None else node_name(node_factory)
        print(f'{name}: error: {one_line(exc)}', file=sys.stderr)
        code = EXIT_CONFIGURATION
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
        # Our work is saved; DDS teardown has been seen to hang for tens of seconds on a loaded
        # machine. A stop request must end the process in seconds, so a watchdog ends it if
        # the teardown does not.
        watchdog = threading.Timer(EXIT_WATCHDOG_S, os._exit, args=(code,))
        watchdog.daemon = True
        watchdog.start()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        watchdog.cancel()
    return code
