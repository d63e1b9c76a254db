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

from contextlib import contextmanager
import os
import socket
import tempfile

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


#: The readers of a recorder's Fast DDS profile (:func:`recorder_over_udp`), added to our
#: heartbeat profile: every reader takes its data on one UDP port of loopback
#: (:func:`recorder_port`), so no writer delivers to it through shared memory. rmw_fastrtps
#: gives each participant both transports with discovery on localhost and cannot be told
#: otherwise, but a reader's own locators decide where writers send. ``ros_discovery_info``
#: (the graph's reader) keeps the defaults: rmw asks for a port of its own there, which Fast
#: DDS refuses beside explicit locators.
RECORDER_READERS = """\
  <data_reader profile_name="t1d_ap_recorder_reader" is_default_profile="true">
    <unicastLocatorList>
      <locator><udpv4><address>127.0.0.1</address><port>{port}</port></udpv4></locator>
    </unicastLocatorList>
  </data_reader>
  <data_reader profile_name="ros_discovery_info"/>
"""


def recorder_profile(port: int) -> str:
    """Return our heartbeat profile (:data:`HEARTBEAT_MS`) with :data:`RECORDER_READERS`."""
    with open(profile_path(HEARTBEAT_MS), encoding='utf-8') as ours:
        text = ours.read()
    return text.replace('</profiles>', RECORDER_READERS.format(port=port) + '</profiles>')


#: The RTPS port formula (DDSI-RTPS 9.6.1.1, Fast DDS's defaults): a domain's ports are
#: ``PORT_BASE + DOMAIN_GAIN * domain`` plus an offset below :data:`DOMAIN_GAIN`.
PORT_BASE, DOMAIN_GAIN = 7400, 250
#: Offsets of the recorder's UDP port within its domain's block: past every port a participant
#: of any domain listens on or announces to (offsets 0, 1 multicast; 10 + 2p and 11 + 2p
#: unicast, discovery on localhost tries p < 32, so offsets up to 73). A port of the kernel's
#: choice (its ephemeral range) could be another domain's discovery port: its participants
#: would then announce themselves to the recorder.
RECORDER_PORT_OFFSETS = range(150, 200)


def recorder_port(domain_id: int) -> int:
    """Return the first free UDP port of :data:`RECORDER_PORT_OFFSETS` in ``domain_id``'s block.

    Raises OSError when all of them are taken (fifty recorders in one domain).
    """
    for offset in RECORDER_PORT_OFFSETS:
        port = PORT_BASE + DOMAIN_GAIN * domain_id + offset
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            try:
                sock.bind(('0.0.0.0', port))
            except OSError:
                continue
        return port
    raise OSError(f'no free UDP port for a recorder in domain {domain_id}\'s offsets '
                  f'{RECORDER_PORT_OFFSETS.start}..{RECORDER_PORT_OFFSETS.stop - 1}')


@contextmanager
def recorder_over_udp(environ=None):
    """Run the block with this process's readers on UDP only (:func:`recorder_profile`).

    Through shared memory, a recorder stalled for over about 1 s (starved of CPU, stopped)
    lost every later message in some runs (2 of 7 at 3 s under load): Fast DDS checks a full
    port's reader within 1 s (its health check) and stopped delivering there. Over UDP the
    stalled reader's socket overflows instead, and its reliable writers resend what it lacks
    once it runs again, from their histories (``t1d_ros.qos.RELIABLE``: 5-15 s of a
    lockstep trial).

    The profile is written to a file of its own (in ``ROS_LOG_DIR`` when set, else the
    temporary directory) named in ``FASTRTPS_DEFAULT_PROFILES_FILE`` for the block (the
    node's main, whose ``rclpy.init`` and first node read it; the heartbeat profile of
    :func:`use_fast_heartbeat` then leaves it in force, as a file not of ours), and removed
    after. A profile of the user's is left in force: yields None then, else the path.
    """
    env = os.environ if environ is None else environ
    if _users_profile(env):
        yield None
        return
    # Beside the node's ROS logs when it has a directory of them (a trial's), so a SIGKILLed
    # recorder leaves its profile there, not in the temporary directory.
    where = env.get('ROS_LOG_DIR') or None
    if where:
        os.makedirs(where, exist_ok=True)
    fd, path = tempfile.mkstemp(prefix='t1d_ap_recorder_', suffix='.xml', dir=where)
    with os.fdopen(fd, 'w') as out:
        out.write(recorder_profile(recorder_port(domain_id(env))))
    before = {name: env.pop(name, None) for name in PROFILE_VARS}
    env[PROFILE_VARS[0]] = path
    try:
        yield path
    finally:
        os.unlink(path)
        for name, value in before.items():
            env.pop(name, None)
            if value is not None:
                env[name] = value


def domain_id(env) -> int:
    """Return the ROS domain of an environment (``ROS_DOMAIN_ID``; 0, rcl's default, unset).

    A value that is no domain gives 0 here: ``rclpy.init`` then refuses it in one line.
    """
    try:
        return int(env.get('ROS_DOMAIN_ID', '').strip() or 0)
    except ValueError:
        return 0


def _users_profile(env) -> bool:
    """Whether either variable of :data:`PROFILE_VARS` names a file not of :data:`PROFILE_DIR`."""
    return any(env.get(name) and os.path.dirname(os.path.abspath(env[name])) != PROFILE_DIR
               for name in PROFILE_VARS)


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
    if _users_profile(env):
        return None
    path = env[PROFILE_VARS[0]] = profile_path(period_ms)
    return path
