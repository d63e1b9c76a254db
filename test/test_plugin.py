"""The pytest plugin's patient_graph fixture: real node processes in lockstep, held by the test.

Each graph is checked against the closed-loop Python API (the same PatientSession without ROS):
the inputs a test publishes while time is held, and a controller callback answering over
topics, must give the BG the API gives, to 1e-9.
"""

import importlib.metadata
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from t1d_ap.closed_loop import Action, ApControllerPolicy, run_closed_loop
from virtual_patient.params import get_patient

pytestmark = pytest.mark.ros

pytest_plugins = ('pytester',)
ROOT = Path(__file__).resolve().parents[1]
SCENARIO = {
    'version': 1, 'name': 'plugin', 'description': 'meal, exercise, noisy HR', 'patients':
    'adult#003', 'duration_min': 150, 'seed': 4,
    'meals': [{'t_min': 40, 'grams': 50, 'announce_lead_min': 5}],
    'exercise': {'bouts': [{'start_min': 70, 'duration_min': 30, 'rise_bpm': 45}],
                 'noise_sd_bpm': 2.0},
}


def test_importing_the_plugin_starts_nothing_and_changes_no_environment():
    env = {k: v for k, v in os.environ.items() if k != 'ROS_AUTOMATIC_DISCOVERY_RANGE'}
    out = subprocess.run([sys.executable, ROOT / 'test' / 'scripts' / 'import_probe.py',
                          't1d_ap.testing'], env=env, capture_output=True, text=True,
                         check=True, timeout=60)
    probe = json.loads(out.stdout.strip().splitlines()[-1])
    assert 'rclpy' not in probe['loaded'] and probe['env_changed'] is False
    assert [e.value for e in importlib.metadata.entry_points(group='pytest11')
            if e.name == 't1d_ap.testing'] == ['t1d_ap.testing']


def test_the_docs_example_passes_through_the_installed_plugin(pytester):
    text = (ROOT / 'docs' / 'testing.md').read_text()
    example = re.search(r'## Example.*?```python\n(.*?)```', text, re.S).group(1)
    pytester.makepyfile(test_my_controller=example)
    # A fresh pytest process: the fixture must come from the installed entry point, not from
    # this suite's conftest.
    result = pytester.runpytest_subprocess('-q', '-p', 'no:cacheprovider', timeout=600)
    result.assert_outcomes(passed=2)


@pytest.mark.patient_graph(patient='adult#002', duration_min=90)
def test_inputs_published_while_held_act_in_that_minute(patient_graph):
    graph = patient_graph()
    assert (graph.patient.name, graph.duration_min, graph.minute) == ('adult#002', 90, 0)
    graph.advance_to(30)
    assert len(graph.messages('bg')) == 30 and len(graph.messages('cgm')) == 6
    graph.publish('carbs', 20.0)
    graph.advance_to(40)
    for _ in range(10):
        graph.publish('heart_rate', 140.0)   # the test exercises the patient for 10 min
        graph.advance_to(graph.minute + 1)
    graph.publish('insulin/basal_rate', 0.3)
    graph.advance_to(60)
    graph.publish('insulin/bolus', 1.0)
    with pytest.raises(ValueError, match='only moves forward'):
        graph.advance_to(59)
    with pytest.raises(ValueError, match='cannot publish on'):
        graph.publish('cgm', 100.0)
    codes = graph.finish()
    assert codes == {'hr_publisher': 0, 'virtual_patient': 0}

    assert graph.stamped('carbs') == [(30, 20.0)]
    assert graph.stamped('insulin/basal_rate') == [(50, 0.3)]
    # pump/delivered sent at minute t reports minute t-1: the basal held from minute 50.
    delivered = dict(graph.stamped('pump/delivered'))
    assert delivered[50] == pytest.approx(get_patient('adult#002').basal_u_per_h, abs=1e-3)
    assert delivered[51] == pytest.approx(0.3, abs=1e-9)
    assert delivered[61] == pytest.approx(0.3 + 60.0, abs=1e-9)   # 1 U within one minute
    hr = np.full(91, 70.0)
    hr[40:50] = 140.0
    assert graph.messages('heart_rate') == list(hr[:90])

    def same_inputs(obs):
        return {30: Action(carbs_g=20.0), 50: Action(basal_u_per_h=0.3),
                60: Action(bolus_u=1.0)}.get(obs.t_min)
    api = run_closed_loop('adult#002', same_inputs, minutes=90, every_minute=True, hr=hr)
    bg = np.array(graph.messages('bg'))
    assert bg.shape == (91,)
    assert np.max(np.abs(bg - api.bg_mgdl)) < 1e-9
    # Each input mattered: without the carbs, or without the exercise, BG differs.
    no_carbs = run_closed_loop('adult#002', lambda obs: None if obs.t_min == 30
                               else same_inputs(obs), minutes=90, every_minute=True, hr=hr)
    rest = run_closed_loop('adult#002', same_inputs, minutes=90, every_minute=True,
                           hr=np.full(91, 70.0))
    assert np.max(bg - no_carbs.bg_mgdl) > 10
    assert np.max(rest.bg_mgdl - bg) > 5


def _policy():
    """A stateful basal-plus-bolus rule: the same callable drives ROS and the Python API."""
    cr = get_patient('adult#003').cr_g_per_u
    basal = {'u_per_h': None}

    def policy(obs):
        if obs.cgm_mgdl is not None:
            basal['u_per_h'] = round(max(0.0, 1.2 + 0.02 * (obs.cgm_mgdl - 130.0)), 3)
        bolus = sum(obs.announced_meals_g) / cr
        return Action(basal_u_per_h=basal['u_per_h'], bolus_u=bolus)
    return policy


def test_the_test_as_controller_gives_the_closed_loop_api_bg(patient_graph):
    seen = []
    policy = _policy()

    def controller(obs):
        seen.append(obs)
        return policy(obs)
    graph = patient_graph(patient='adult#003', scenario=SCENARIO, controller=controller)
    graph.finish()
    api = run_closed_loop('adult#003', _policy(), scenario=SCENARIO)
    assert graph.messages('heart_rate') == pytest.approx(list(api.hr_bpm[:150]), abs=1e-12)
    assert [(o.t_min, o.cgm_mgdl, o.hr_bpm) for o in seen if o.cgm_mgdl is not None] == [
        (t, pytest.approx(api.cgm_mgdl[t], abs=1e-9), pytest.approx(api.hr_bpm[t], abs=1e-12))
        for t in range(0, 150, 5)]
    bg = np.array(graph.messages('bg'))
    assert bg.shape == api.bg_mgdl.shape == (151,)
    assert np.max(np.abs(bg - api.bg_mgdl)) < 1e-9
    # One answer per cgm sample of minutes 0..145 and one for the announcement at 35.
    assert len(seen) == 30 + 1
    assert [o.t_min for o in seen if o.announced_meals_g] == [35]
    assert max(o.hr_bpm for o in seen) > 110    # the bout reached the controller
    boluses = graph.stamped('insulin/bolus')
    assert boluses == [(35, pytest.approx(50.0 / get_patient('adult#003').cr_g_per_u))]


def test_a_controller_error_fails_the_wait_that_needed_its_answer(patient_graph):
    graph = patient_graph(duration_min=20, controller=lambda obs: 'not an action')
    with pytest.raises(TypeError, match='not an Action'):
        graph.advance_to(10)


def test_ap_controller_and_recorder_in_the_graph(patient_graph):
    from t1d_ap.bag import read_trial_bag
    scenario = dict(SCENARIO, duration_min=120)
    graph = patient_graph(patient='adult#001', scenario=scenario, with_controller=True,
                          with_recorder=True)
    graph.advance_to(60)
    # The controller's answers to minutes < 60 are in: 12 samples and one announcement.
    assert len(graph.messages('insulin/basal_rate')) >= 13
    assert [t for t, _ in graph.stamped('insulin/bolus')] == [35]
    codes = graph.finish()
    assert set(codes) == {'recorder', 'ap_controller', 'hr_publisher', 'virtual_patient'}
    answers = graph.stamped('insulin/basal_rate')
    cgm_minutes = list(range(0, 120, 5))
    assert sorted(t for t, _ in answers)[:len(cgm_minutes) + 1] == sorted(cgm_minutes + [35])
    bag = read_trial_bag(graph.bag_path, namespace='/')
    t_ns, bg = bag['bg']
    assert np.array_equal(bg, np.array(graph.messages('bg')))
    assert np.array_equal(t_ns // 60_000_000_000, np.arange(121))
    assert len(bag['heart_rate'][1]) == 120
    # The ap_controller node is its core: the same core as a policy gives the same BG.
    api = run_closed_loop('adult#001', ApControllerPolicy('adult#001'), scenario=scenario,
                          every_minute=True)
    assert np.max(np.abs(bg - api.bg_mgdl)) < 1e-9
    api_basal = {t: a.basal_u_per_h for t, a in api.actions if a is not None}
    ros_basal = dict(answers)      # the last answer of a minute (cgm and meal at minute 35)
    assert [ros_basal[t] for t in cgm_minutes] == pytest.approx(
        [api_basal[t] for t in cgm_minutes], abs=1e-12)
