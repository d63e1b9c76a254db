"""The DDS environment every node of this project runs with, set by explicit calls.

These machines allow no multicast on the network interface (ROS_NOTES.md), so discovery stays
on loopback: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``. rcl reads the variable in
``rclpy.init``, so :func:`use_localhost_discovery` must run before that call, not before the
import of rclpy: :func:`t1d_ros.run.run_node` calls it first thing, the ``t1d-ap`` command line
at its start, and the orchestrator's child environment sets it for every process it starts.

The same three places call :func:`use_fast_heartbeat` (both through :func:`use_project_dds`):
a Fast DDS profile whose reliable writers heartbeat every :data:`HEARTBEAT_MS` instead of every
3 s. A reliable reader asks for a lost message again only in answer to a heartbeat (or to one
piggybacked on a burst of data), so with the default a message dropped on the way to a
CPU-starved recorder (its shared-memory port full) came back 3 s later, or never when its
writer left sooner: a lockstep trial runs a simulated hour in a fraction of a second. Measured
before the change (a day of adult#004, the recorder stopped with SIGSTOP for 0.3 s at minute
1328): the bag lacked the last 5 samples of /cgm, /insulin/basal_rate and /hypo/*. A profile
of the user's own (``FASTRTPS_DEFAULT_PROFILES_FILE``) is left in force.
"""

from __future__ import annotations

import os

#: The variable rcl reads in ``rclpy.init`` and the value of this project.
DISCOVERY_RANGE_VAR = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
LOCALHOST = 'LOCALHOST'


def use_localhost_discovery(environ=None) -> str:
    """Set localhost-only discovery unless the caller chose a range; return the range in force.

    Parameters
    ----------
    environ : MutableMapping or None
        The environment to change (None: ``os.environ``, this process's).

    Returns
    -------
    str
        The value of ``ROS_AUTOMATIC_DISCOVERY_RANGE`` now.
    """
    env = os.environ if environ is None else environ
    return env.setdefault(DISCOVERY_RANGE_VAR, LOCALHOST)


#: Heartbeat period (ms) of our nodes' reliable writers: a lost sample is repaired within about
#: this once the reader runs (one file of ``PROFILE_DIR`` per period). 5 ms cost about 1 s of a
#: 9-s lockstep day in the measurement that chose it (20 ms: within the noise of the default).
HEARTBEAT_MS = 20
#: Heartbeat period (ms) of the replay's writers: each ``wait_for_all_acked`` takes about one.
REPLAY_HEARTBEAT_MS = 5
#: The variables Fast DDS reads its profile file from (Fast DDS 2 and 3).
PROFILE_VARS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
#: Where our profiles are, one per period: ``heartbeat_<ms>ms.xml`` (package data).
PROFILE_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'fastdds')


def use_project_dds(environ=None) -> None:
    """Set both parts of this project's DDS environment (loopback discovery, fast heartbeat)."""
    use_localhost_discovery(environ)
    use_fast_heartbeat(environ=environ)


def profile_path(period_ms: int) -> str:
    """Return the path of our Fast DDS profile for a heartbeat of ``period_ms`` (must exist)."""
    path = os.path.join(PROFILE_DIR, f'heartbeat_{int(period_ms)}ms.xml')
    if not os.path.isfile(path):
        raise ValueError(f'no Fast DDS profile for a {period_ms}-ms heartbeat in {PROFILE_DIR}')
    return path


def use_fast_heartbeat(period_ms: int = HEARTBEAT_MS, environ=None) -> str | None:
    """Point Fast DDS at our profile of ``period_ms`` unless the user has one of their own.

    Must run before the process's first node: Fast DDS reads the file when it creates the
    participant. A profile of the user's (either variable of :data:`PROFILE_VARS` naming a file
    outside :data:`PROFILE_DIR`) is left in force, and None returned; otherwise the path of
    ours. Nothing is written: the profiles are files of the package.

    Parameters
    ----------
    period_ms : int
        Heartbeat period of the reliable writers, ms (:data:`HEARTBEAT_MS` or
        :data:`REPLAY_HEARTBEAT_MS`).
    environ : MutableMapping or None
        The environment to change (None: ``os.environ``).
    """
    env = os.environ if environ is None else environ
    if any(env.get(name) and os.path.dirname(os.path.abspath(env[name])) != PROFILE_DIR
           for name in PROFILE_VARS):
        return None
    path = env[PROFILE_VARS[0]] = profile_path(period_ms)
    return path
