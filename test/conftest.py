"""Test-session environment: every ROS process of the suite stays on loopback, checks fields.

Set here, centrally, before any test module imports rclpy: localhost-only DDS discovery (these
machines allow no multicast on the network interface), ROS_PYTHON_CHECK_FIELDS (an int in a
float field is an error, not a silent 5e-324), and logs under a temporary directory.
"""

import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, settings

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_PYTHON_CHECK_FIELDS'] = '1'
os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='t1d_ap_roslog_'))

ROOT = Path(__file__).resolve().parents[1]
#: Session fixtures that tests of several modules share: those tests run on one xdist worker.
SHARED_SESSION_FIXTURES = ('reference_trial',)


@pytest.fixture
def ros_domain():
    """Reserve a ROS domain for one test (released at the end) and return its id."""
    from t1d_ap.processes import DomainReservation
    with DomainReservation() as reservation:
        yield reservation.domain_id


# Property tests: `ci` (the default, `make test` and CI) draws the same examples on every run
# (derandomized, no example database), prints the blob that reproduces a failure, and has no
# explain phase (it traces a failing run line by line, which took 10 minutes on one long run).
# HYPOTHESIS_PROFILE=explore draws new random examples; pin what it finds with @example.
_PHASES = (Phase.explicit, Phase.reuse, Phase.generate, Phase.target, Phase.shrink)
settings.register_profile('ci', derandomize=True, database=None, print_blob=True,
                          max_examples=150, deadline=None, phases=_PHASES,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile('explore', derandomize=False, max_examples=2000, deadline=None,
                          print_blob=True, phases=_PHASES,
                          suppress_health_check=[HealthCheck.too_slow])
_PROFILE = os.environ.get('HYPOTHESIS_PROFILE', 'ci')
if _PROFILE not in ('ci', 'explore'):
    raise pytest.UsageError(f'HYPOTHESIS_PROFILE={_PROFILE!r}: use ci (default) or explore')
settings.load_profile(_PROFILE)


def pytest_collection_modifyitems(config, items):
    """Tests that share a module-scoped fixture run on one xdist worker (``--dist loadgroup``).

The same for a fixture of :data:`SHARED_SESSION_FIXTURES`, whatever module uses it.

    With plain load balancing, each worker that gets one such test builds the fixture again:
    `t1d-ap paper` ran twice (74 s and 66 s of a worker), the Dask cluster and the trial bags too.
    """
    for item in items:
        shared = [name for name in SHARED_SESSION_FIXTURES if name in item.fixturenames]
        if shared:
            item.add_marker(pytest.mark.xdist_group(shared[0]))
            continue
        defs = getattr(item, '_fixtureinfo', None)
        if defs is None:
            continue
        if any(fixturedefs[-1].scope in ('module', 'package')
               for fixturedefs in defs.name2fixturedefs.values() if fixturedefs):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


@pytest.fixture
def procs(tmp_path, ros_domain):
    """Start processes in this test's reserved domain; every one is stopped at the end.

    A :class:`t1d_ap.testing.processes.Processes`: ``procs.start(name, argv)``, ``procs.env``
    (the children's environment), logs in ``tmp_path``.
    """
    from t1d_ap.testing.processes import Processes
    with Processes(ros_domain, tmp_path) as group:
        yield group


@pytest.fixture(scope='session')
def reference_trial(tmp_path_factory):
    """Return (scenario, TrialRun) of one four-process lockstep trial, run once per session.

    The tests that compare another run with a four-process one (the same run again, the heart
    rate by round trip, the single-process mode) compare with this one. adult#004, the day
    scenario cut to 240 min with seed 7, its meal at minute 40 and its bout at minute 90: the
    controller answers 49 CGM samples and one announcement, boluses and predicts.
    """
    from dataclasses import replace
    from t1d_ap.scenario import load_scenario
    from t1d_ap.trial import run_trial
    day = load_scenario(ROOT / 'scenarios' / 'day_24h.yaml')
    scenario = replace(day, duration_min=240, seed=7, meals=(replace(day.meals[0], t_min=40),),
                       bouts=(replace(day.bouts[0], start_min=90.0),))
    return scenario, run_trial(scenario, 'adult#004', tmp_path_factory.mktemp('reference'))
