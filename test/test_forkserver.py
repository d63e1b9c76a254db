"""The fork server (t1d_ap.forkserver): real servers forking real node processes.

Each test's server preloads hr_publisher only (the patient's kernels are not needed to check
the mechanics); a trial forked by the full server is compared byte for byte with one started
plainly in test_trial.py.
"""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from t1d_ap import forkserver
from t1d_ap.processes import DomainReservation
from t1d_ap.testing.processes import parent_pid, wait_until

pytestmark = [pytest.mark.ros]

MODULE = 'hr_publisher.node'


@pytest.fixture
def server():
    s = forkserver.ForkServer(modules=(MODULE,))
    yield s
    s.close()


def _cmdline(pid: int) -> str:
    return Path(f'/proc/{pid}/cmdline').read_bytes().rstrip(b'\0').decode()


def _wait_titled(pid: int) -> None:
    """Wait until ``pid`` shows its node's command line (it then runs in its own session)."""
    wait_until(lambda: _cmdline(pid).startswith(f'{sys.executable} -m {MODULE}'), 10,
               'the node to take its title')


def test_a_forked_node_runs_named_in_its_session_with_its_environment(server, tmp_path):
    """ps shows ``python -m MODULE ARGS``; own session; the request's environment; SIGINT: 0."""
    with DomainReservation() as domain:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain.domain_id),
                   ROS_LOG_DIR=str(tmp_path / 'ros_logs'))
        args = ['--ros-args', '-p', 'rate_hz:=5.0']
        node = server.spawn(MODULE, args, env, tmp_path / 'hr.log')
        assert node.poll() is None
        _wait_titled(node.pid)
        assert _cmdline(node.pid) == ' '.join([sys.executable, '-m', MODULE, *args])
        assert parent_pid(node.pid) == server._popen.pid
        assert os.getpgid(node.pid) == node.pid and os.getsid(node.pid) == node.pid
        # rcl writes its log file where the request's ROS_LOG_DIR says: its environment.
        wait_until(lambda: list((tmp_path / 'ros_logs').glob('*.log')), 30, 'a ROS log file')
        with pytest.raises(subprocess.TimeoutExpired):
            node.wait(timeout=0.1)
        os.killpg(node.pid, signal.SIGINT)
        assert node.wait(timeout=10) == 0
    assert node.poll() == 0


def test_exit_statuses_and_output_are_the_plain_processes(server, tmp_path):
    """--help: 0 and the table in its log; a missing params file: 2 and one line; SIGKILL: -9."""
    ok = server.spawn(MODULE, ['--help'], dict(os.environ), tmp_path / 'help.log')
    assert ok.wait(timeout=30) == 0
    assert 'usage: hr_publisher' in (tmp_path / 'help.log').read_text()
    bad = server.spawn(MODULE, ['--ros-args', '--params-file', str(tmp_path / 'nope.yaml')],
                       dict(os.environ), tmp_path / 'bad.log')
    assert bad.wait(timeout=30) == 2
    plain = subprocess.run([sys.executable, '-m', MODULE, '--ros-args', '--params-file',
                            str(tmp_path / 'nope.yaml')], capture_output=True, text=True)
    assert plain.returncode == 2
    assert (tmp_path / 'bad.log').read_text() == plain.stderr
    with DomainReservation() as domain:
        killed = server.spawn(MODULE, [], dict(os.environ, ROS_DOMAIN_ID=str(domain.domain_id)),
                              tmp_path / 'killed.log')
        _wait_titled(killed.pid)
        os.killpg(killed.pid, signal.SIGKILL)
        assert killed.wait(timeout=10) == -signal.SIGKILL


def test_a_module_not_preloaded_is_refused_and_the_server_serves_on(server, tmp_path):
    """And lines that are not a request: refused with a reason, nothing forked."""
    with pytest.raises(forkserver.ServerGone, match="'virtual_patient.node' was not preloaded"):
        server.spawn('virtual_patient.node', ['--help'], dict(os.environ), tmp_path / 'vp.log')
    server._popen.stdin.write(b'not json\n[1, 2]\n{"id": 99}\n')
    server._popen.stdin.flush()
    wait_until(lambda: 99 in server._answers, 10, 'the answer to request 99')
    assert server._answers[99]['error'] == "bad request: missing ['argv', 'env', 'log', 'module']"
    assert server.spawn(MODULE, ['--help'], dict(os.environ),
                        tmp_path / 'hr.log').wait(timeout=30) == 0


def test_a_killed_server_takes_its_nodes_and_shared_starts_a_new_one(
        server, tmp_path, monkeypatch):
    """The nodes end with it (parent-death signal); a dead shared server is replaced."""
    with DomainReservation() as domain:
        node = server.spawn(MODULE, [], dict(os.environ, ROS_DOMAIN_ID=str(domain.domain_id)),
                            tmp_path / 'hr.log')
        _wait_titled(node.pid)
        os.kill(server._popen.pid, signal.SIGKILL)
        assert node.wait(timeout=15) == -signal.SIGTERM
    assert not server.alive
    with pytest.raises(forkserver.ServerGone):
        server.spawn(MODULE, ['--help'], dict(os.environ), tmp_path / 'late.log')
    monkeypatch.setattr(forkserver, '_SHARED', server)
    fresh = forkserver.shared()
    assert fresh is not server and fresh.alive
    assert fresh.spawn(MODULE, ['--help'], dict(os.environ),
                       tmp_path / 'fresh.log').wait(timeout=60) == 0
    monkeypatch.setenv(forkserver.ENABLE_VAR, '0')
    assert forkserver.shared() is None


def test_the_orchestrators_death_stops_the_server_and_its_nodes(tmp_path):
    """A client SIGKILLed: its server SIGTERMs the nodes (bags close), then leaves."""
    script = tmp_path / 'client.py'
    script.write_text(
        'import os, sys, time\n'
        'from t1d_ap import forkserver\n'
        f's = forkserver.ForkServer(modules=({MODULE!r},))\n'
        f'n = s.spawn({MODULE!r}, [], dict(os.environ), {str(tmp_path / "hr.log")!r})\n'
        'print(s._popen.pid, n.pid, flush=True)\n'
        'time.sleep(600)\n')
    with DomainReservation() as domain:
        client = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                                  text=True, env=dict(os.environ,
                                                      ROS_DOMAIN_ID=str(domain.domain_id)))
        server_pid, node_pid = map(int, client.stdout.readline().split())
        _wait_titled(node_pid)
        client.kill()
        client.wait(timeout=10)
        wait_until(lambda: _state(server_pid) in ('gone', 'Z') and _state(node_pid) in
                   ('gone', 'Z'), 15, 'the server and the node to end')


def _state(pid: int) -> str:
    try:
        return Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return 'gone'


def test_a_server_whose_client_has_gone_stops_serving():
    """Its events pipe closed (the client died before its parent-death signal came): stop."""
    requests_r, requests_w = os.pipe()
    events_r, events_w = os.pipe()
    os.close(events_r)
    server = forkserver._Server(requests_r, events_w)
    server.emit(pid=1, status=0)
    assert server.stopping
    for fd in (requests_r, requests_w):
        os.close(fd)
