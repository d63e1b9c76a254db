"""A trial never joins a ROS domain where someone else's node already is.

The foreign node is a real rclpy process on the domain; the trials are real.
"""

import sys
from dataclasses import replace
from pathlib import Path

import pytest

from t1d_ap.processes import clean_shared_memory, domain_in_use, DomainReservation
from t1d_ap.report import bag_traces
from t1d_ap.scenario import load_scenario
from t1d_ap.testing.processes import poll_until, Processes
from t1d_ap.trial import run_trial, TrialFailed

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = Path(__file__).resolve().parent / 'scripts'


@pytest.fixture
def foreign_domain(tmp_path):
    """Start a foreign node in a domain no trial holds; yield the domain id (lock released)."""
    with DomainReservation() as reservation:
        domain = reservation.domain_id
    with Processes(domain, tmp_path) as procs:
        _start_foreign(procs)
        yield domain


def _start_foreign(procs):
    """Start the foreign node (scripts/foreign_node.py); return its process once it is up."""
    proc = procs.start('users_own_node', [sys.executable, SCRIPTS / 'foreign_node.py'])
    proc.wait_for_line('up', 60)
    return proc


def _short(minutes=30):
    scenario = load_scenario(ROOT / 'scenarios' / 'paper_control.yaml')
    return replace(scenario, duration_min=minutes,
                   meals=tuple(m for m in scenario.meals if m.t_min < minutes))


def test_a_domain_with_a_participant_is_seen_at_once_and_free_after_it_left(tmp_path):
    with DomainReservation() as reservation:
        domain = reservation.domain_id
        clean_shared_memory()
        assert domain_in_use(domain) == []
        with Processes(domain, tmp_path) as procs:
            _start_foreign(procs)
            evidence = domain_in_use(domain)
            assert evidence and any('UDP ports' in e for e in evidence)
        poll_until(lambda: not domain_in_use(domain), 10, step=clean_shared_memory)
        assert domain_in_use(domain) == []


def test_a_trial_skips_a_domain_with_a_foreign_node(foreign_domain, tmp_path):
    """Offered the foreign node's domain first, the trial names the node and runs elsewhere;
    its bag holds only its own cgm stream."""
    run = run_trial(_short(), 'adult#001', tmp_path, preferred_domain=foreign_domain)
    assert run.domain_id != foreign_domain
    # Offered first, so skipped first. A domain of another test running beside this one (its
    # nodes still tearing down, seen in CI) may be skipped after it, for its own evidence.
    assert f'ROS domain {foreign_domain} is in use by node(s) /users_own_node' in \
        run.skipped_domains[0]
    assert all(f'ROS domain {foreign_domain} ' not in skip and 'is in use by' in skip
               for skip in run.skipped_domains[1:]), run.skipped_domains
    traces = bag_traces(run.bag_path)
    assert len(traces['bg'][1]) == 31 and len(traces['cgm'][1]) == 7


def test_a_trial_refuses_when_every_domain_tried_is_in_use(foreign_domain, tmp_path):
    with pytest.raises(TrialFailed, match=rf'no free ROS domain after 1 tries: ROS domain '
                                          rf'{foreign_domain} is in use by node\(s\) '
                                          r'/users_own_node'):
        run_trial(_short(), 'adult#001', tmp_path, preferred_domain=foreign_domain,
                  domain_attempts=1)
    # Nothing was started: no log of any node.
    assert not list((tmp_path / 'adult001' / 'logs').glob('*.log'))


def test_a_shared_memory_port_counts_only_while_a_process_maps_it(tmp_path):
    """A dead participant's port file (fastdds shm clean left 44 here) is no evidence; a
    mapped one is."""
    import mmap
    domain = 77
    port = 7400 + 250 * domain + 11
    stale = tmp_path / f'fastrtps_port{port}'
    stale.write_bytes(b'\0' * 4096)
    assert domain_in_use(domain, shm_dir=tmp_path) == []
    with open(stale, 'r+b') as f, mmap.mmap(f.fileno(), 4096):
        assert domain_in_use(domain, shm_dir=tmp_path) == [f'shared-memory port {port}']
    assert domain_in_use(domain, shm_dir=tmp_path) == []
