"""Any controller in a trial: the examples/ controllers through `t1d-ap trial --controller-cmd`,
the graph contract derived from the controller's endpoints, the profile and exercise topics.

Every trial here is real: node processes over DDS, a real bag read back with rosbags.
"""

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from t1d_ap import trial
from t1d_ap.processes import child_environment, Child, stop_all
from t1d_ap.scenario import load_scenario
from t1d_ap.testing.bags import decoded_streams
from t1d_ap.trial import (
    ap_controller_endpoints, Endpoints, graph_contract, run_trial, TrialFailed)
from virtual_patient.params import get_patient

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / 'examples'
PATIENT = 'adult#002'


def _scenario_file(tmp_path, minutes=60, bout=True):
    text = (f'duration_min: {minutes}\nseed: 4\npatients: {PATIENT}\n'
            'meals:\n  - {t_min: 20, grams: 40}\n')
    if bout:
        text += 'exercise:\n  bouts:\n    - {start_min: 30, duration_min: 20, rise_bpm: 50}\n'
    path = tmp_path / 'short.yaml'
    path.write_text(text)
    return path


def _messages(bag):
    return {topic: [msg for _, msg in messages]
            for topic, messages in decoded_streams(bag).items()}


def _trial_cli(tmp_path, command, minutes=60, bout=True):
    out = tmp_path / 'out'
    start = time.monotonic()
    proc = subprocess.run([sys.executable, '-m', 't1d_ap.cli', 'trial',
                           str(_scenario_file(tmp_path, minutes, bout)), '--out', str(out),
                           '--controller-cmd', command],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    return out, proc, time.monotonic() - start


def _imports(path: Path) -> set:
    import ast
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split('.')[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            names.add(node.module.split('.')[0])
    return names


@pytest.mark.parametrize('example', sorted(EXAMPLES.glob('*.py')), ids=lambda p: p.name)
def test_examples_import_nothing_from_this_package(example):
    ours = {'t1d_ap', 'virtual_patient', 'ap_controller', 'hr_publisher'}
    assert not _imports(example) & ours


def test_basal_correction_example_runs_as_the_trial_controller(tmp_path):
    """`--controller-cmd "python examples/basal_correction_controller.py"`: the trial records,
    reports and tabulates it; it answered every cgm sample and the announcement."""
    out, proc, wall = _trial_cli(tmp_path, 'python examples/basal_correction_controller.py')
    patient_dir = out / 'adult002'
    assert json.loads((out / 'failures.json').read_text()) == {}
    summary = json.loads((out / 'summary.json').read_text())
    assert PATIENT in summary['patients'] and PATIENT in proc.stdout
    # The reports name the controller as it was run: metrics.json, summary.json, the table.
    metrics = json.loads((patient_dir / 'metrics.json').read_text())
    assert metrics['controller'].endswith(' examples/basal_correction_controller.py')
    assert summary['controller'] == metrics['controller']
    assert f'controller {metrics["controller"]}' in proc.stdout
    # `t1d-ap report` on the trial's bag finds the bout (30-50 min, +50 bpm) in the heart
    # rate, against the HR_b of the recorded patient/profile.
    report = subprocess.run([sys.executable, '-m', 't1d_ap.cli', 'report',
                             str(patient_dir / 'bag'), '--out', str(tmp_path / 'report')],
                            capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert report.returncode == 0, report.stderr
    found = json.loads((tmp_path / 'report' / 'metrics.json').read_text())
    assert found['hr_b_source'] == 'patient/profile'
    [(start, end)] = found['exercise_windows']
    assert abs(start - 30) <= 1 and abs(end - 50) <= 1   # the recorder's stamps race by 1
    msgs = _messages(patient_dir / 'bag')
    cgm = [m.data for m in msgs['/cgm']]
    basal = [m.data for m in msgs['/insulin/basal_rate']]
    assert len(cgm) == 13 and len(basal) == len(cgm) + 1   # + the announcement's answer
    p = get_patient(PATIENT)
    assert [m.data for m in msgs['/insulin/bolus']] == pytest.approx([40 / p.cr_g_per_u])
    expected = np.clip(p.basal_u_per_h + (np.array(cgm) - 120.0) / p.cf_mgdl_per_u / 2.0, 0,
                       3 * p.basal_u_per_h)
    cgm_answers = [b for i, b in enumerate(basal) if i != 4]   # the meal's answer follows cgm 15
    assert cgm_answers == pytest.approx(list(expected))
    # The profile it read from its parameters is the patient's.
    log = (patient_dir / 'logs' / 'controller.log').read_text()
    assert f'basal {p.basal_u_per_h:g} U/h' in log and f'CR {p.cr_g_per_u:g} g/U' in log
    # Derived contract: it does not subscribe to heart_rate, which the patient publishes (the
    # heart rate known ahead): only the recorder is awaited.
    params = (patient_dir / 'params.yaml').read_text()
    assert '/heart_rate:1:1' in params and 'wait_for_subscribers: 1' in params
    print(f'basal_correction trial wall {wall:.1f} s')


def test_oref0_like_example_reads_the_profile_topic_and_the_bag_has_exercise_state(tmp_path):
    out, _proc, wall = _trial_cli(tmp_path, 'python examples/oref0_like_controller.py')
    patient_dir = out / 'adult002'
    msgs = _messages(patient_dir / 'bag')
    # patient/profile: one latched JSON message with the therapy profile.
    [profile_msg] = msgs['/patient/profile']
    profile = json.loads(profile_msg.data)
    p = get_patient(PATIENT)
    assert profile == {'patient': PATIENT, 'cr_g_per_u': p.cr_g_per_u,
                       'cf_mgdl_per_u': p.cf_mgdl_per_u, 'basal_u_per_h': p.basal_u_per_h,
                       'weight_kg': p.bw_kg, 'hr_b_bpm': p.hr_b_bpm}
    log = (patient_dir / 'logs' / 'controller.log').read_text()
    assert f'profile from patient/profile: {profile_msg.data}' in log
    # exercise/state every sim-minute: h follows the heart rate up during the bout.
    states = msgs['/exercise/state']
    assert len(states) == 61 and all(len(s.data) == 3 for s in states)
    assert states[0].layout.dim[0].label == 'h_bpm,theta,w_bpm'
    h = np.array([s.data[0] for s in states])
    assert h[:30].max() == 0 and h[50] > 30 and states[50].data[2] > 0
    # It subscribes heart_rate and patient/profile: the contract waits for both.
    params = (patient_dir / 'params.yaml').read_text()
    assert '/heart_rate:1:2' in params and '/patient/profile:1:2' in params
    assert '/heart_rate/ahead:1:1' in params   # from hr_publisher, every minute's at once
    basal = np.array([m.data for m in msgs['/insulin/basal_rate']])
    assert len(basal) == len(msgs['/cgm']) + 1 and basal.min() >= 0
    print(f'oref0_like trial wall {wall:.1f} s')


def test_the_contract_of_ap_controller_is_the_one_measured_before():
    """Derived from ap_controller's endpoints: the counts the trial used to hard-code."""
    contract = graph_contract(ap_controller_endpoints({'use_sim_time': True}))
    wait = {e.rsplit(':', 2)[0]: ':'.join(e.rsplit(':', 2)[1:])
            for e in contract['wait_for_graph']}
    assert wait['/heart_rate'] == '1:3' and wait['/cgm'] == '1:2'
    assert wait['/meal/announcement'] == '1:2' and wait['/insulin/basal_rate'] == '1:2'
    assert wait['/insulin/bolus'] == '1:2' and wait['/clock'] == '1:5' and wait['/bg'] == '1:1'
    assert contract['hr_subscribers'] == 3 and contract['command_subscribers'] == 2
    # A controller that publishes only basal and subscribes nothing yet (it gates its inputs):
    bare = graph_contract(Endpoints({}, {'/insulin/basal_rate': 1}))
    wait = {e.rsplit(':', 2)[0]: e for e in bare['wait_for_graph']}
    assert wait['/heart_rate'] == '/heart_rate:1:2' and wait['/cgm'] == '/cgm:1:2'
    assert wait['/clock'] == '/clock:1:4' and wait['/insulin/bolus'] == '/insulin/bolus:0:2'
    assert '/hypo/prediction' not in bare['ready_topics']


def test_the_contract_with_the_heart_rate_known_ahead():
    """The patient publishes heart_rate; hr_publisher publishes heart_rate/ahead, no /clock."""
    contract = graph_contract(ap_controller_endpoints({'use_sim_time': True}), hr_ahead=True)
    wait = {e.rsplit(':', 2)[0]: ':'.join(e.rsplit(':', 2)[1:])
            for e in contract['wait_for_graph']}
    # heart_rate: the recorder and the controller; /clock: theirs, and the recorder records it.
    assert wait['/heart_rate'] == '1:2' and wait['/heart_rate/ahead'] == '1:1'
    assert wait['/clock'] == '1:3' and wait['/cgm'] == '1:2'
    assert contract['command_subscribers'] == 2


def test_ap_controller_endpoints_match_a_running_node(tmp_path, ros_domain):
    """The table the trial derives ap_controller's contract from is what the node creates."""
    from t1d_ap.graph_probe import GraphProbe
    for params in ({}, {'exercise_strategy': 'predictive', 'dual_hormone': True,
                        'publish_recommended_carbs_on_carbs_topic': True}):
        args = ['-p', 'use_sim_time:=true', '-p', 'wait_for_subscribers:=0']
        for key, value in params.items():
            args += ['-p', f'{key}:={str(value).lower()}']
        child = Child('ap_controller', [sys.executable, '-m', 'ap_controller.node',
                                        '--ros-args', *args], tmp_path / 'c.log')
        with GraphProbe(ros_domain) as probe:
            child.start(child_environment(ros_domain, tmp_path / 'ros'))
            try:
                seen = probe.wait_for_publisher('/insulin/basal_rate', 30, 0.5)
            finally:
                stop_all([child])
        expected = ap_controller_endpoints({'use_sim_time': True, **params})
        assert seen is not None and seen.nodes == ['/ap_controller']
        assert seen.publishes == expected.publishes
        assert seen.subscribes == expected.subscribes


def test_a_controller_that_never_publishes_basal_is_named_quickly(tmp_path, monkeypatch):
    script = tmp_path / 'mute.py'
    script.write_text('import rclpy\nrclpy.init()\nn = rclpy.create_node("mute")\n'
                      'from std_msgs.msg import Float64\n'
                      'n.create_subscription(Float64, "cgm", lambda m: None, 10)\n'
                      'try:\n    rclpy.spin(n)\nexcept BaseException:\n    pass\n')
    monkeypatch.setattr(trial, 'CONTROLLER_START_S', 8.0)
    scenario = load_scenario(_scenario_file(tmp_path))
    with pytest.raises(TrialFailed, match=r'controller: no node publishes insulin/basal_rate '
                                          r'after 8 s \(nodes seen: /mute'):
        run_trial(scenario, PATIENT, tmp_path / 'out', controller_command=['python', script])


def test_a_controller_that_exits_before_the_trial_is_reported_with_its_log(tmp_path):
    script = tmp_path / 'crash.py'
    script.write_text('import sys\nprint("cannot reach the pump", flush=True)\nsys.exit(7)\n')
    scenario = load_scenario(_scenario_file(tmp_path))
    with pytest.raises(TrialFailed, match=r'controller exited with status 7 before the trial '
                                          r'started[\s\S]*cannot reach the pump'):
        run_trial(scenario, PATIENT, tmp_path / 'out', controller_command=f'python {script}')


@pytest.mark.parametrize('command, message', [
    ('no-such-controller --fast', 'controller command: no-such-controller not found'),
    ('python examples/missing.py', 'controller command: examples/missing.py not found'),
    ('"unbalanced', '--controller-cmd: No closing quotation'),
])
def test_a_bad_controller_command_is_one_line_and_exit_2(tmp_path, command, message):
    proc = subprocess.run([sys.executable, '-m', 't1d_ap.cli', 'trial',
                           str(_scenario_file(tmp_path)), '--out', str(tmp_path / 'o'),
                           '--controller-cmd', command],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 2
    assert proc.stderr.strip().count('\n') == 0 and message in proc.stderr
