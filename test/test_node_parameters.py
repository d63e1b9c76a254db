"""Node parameters come from one definition: specs, declarations, ``--help`` and the docs agree.

The specs (:mod:`t1d_common.parameters`) are generated from the core dataclasses' field metadata
plus each node's own settings; the nodes declare from them, ``<node> --help`` prints them
without starting ROS, and docs/nodes.md holds their tables.
"""

import dataclasses
import os
import socket
import subprocess
import sys
from pathlib import Path
from xml.etree import ElementTree

import pytest
import rclpy

from ap_controller.controller_params import ControllerParams
from ap_controller.node import ApController
from ap_controller.parameters import CORE, PARAMETERS, SPECS as CONTROLLER_SPECS
from hr_publisher.node import HeartRatePublisher
from t1d_ap import cli, params_cmd
from t1d_ap.recorder import Recorder
from t1d_common.parameters import param, ParamSpec, specs_of, text_table
from t1d_ros.environment import (
    DISCOVERY_RANGE_VAR, HEARTBEAT_MS, PROFILE_VARS, recorder_over_udp, recorder_port,
    use_fast_heartbeat,
    use_localhost_discovery)
from t1d_ros.run import help_text
from virtual_patient.node import VirtualPatient
from virtual_patient.parameters import SESSION, SPECS as PATIENT_SPECS
from virtual_patient.session import SessionConfig

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
#: The parameters rclpy declares on every node.
RCLPY_OWN = {'use_sim_time', 'start_type_description_service'}
NODES = {'virtual_patient': VirtualPatient, 'hr_publisher': HeartRatePublisher,
         'ap_controller': ApController, 'recorder': Recorder}


def test_docs_tables_are_the_generated_ones():
    """Regenerate with `t1d-ap params --docs docs/nodes.md` if this fails."""
    text = (ROOT / 'docs' / 'nodes.md').read_text()
    start = text.index(params_cmd.DOCS_BEGIN)
    end = text.index(params_cmd.DOCS_END) + len(params_cmd.DOCS_END)
    assert text[start:end] == params_cmd.docs_block()
    for node in NODES:
        for spec in params_cmd.node_specs(node):
            assert f'| `{spec.name}` |' in text, (node, spec.name)


@pytest.mark.parametrize('node', sorted(NODES))
def test_help_prints_the_parameters_and_starts_no_ros(node, tmp_path):
    """``<node> --help``: exit 0, the table of the specs it declares from, no rclpy.init.

    A started node writes its log file into ROS_LOG_DIR at rclpy.init; --help leaves it empty
    (before, ``virtual_patient --help`` started a 24-h simulation).
    """
    logs = tmp_path / 'ros_log'
    env = dict(os.environ, ROS_LOG_DIR=str(logs), ROS_DOMAIN_ID='0')
    proc = subprocess.run([str(BIN / node), '--help'], env=env, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == help_text(NODES[node])
    assert proc.stdout.startswith(f'usage: {node} ')
    assert text_table(NODES[node].PARAMETER_SPECS) in proc.stdout
    assert not logs.exists() or not any(logs.iterdir())


def test_t1d_ap_params_prints_the_help_table(capsys):
    assert cli.main(['params', 'virtual_patient']) == 0
    assert capsys.readouterr().out == text_table(PATIENT_SPECS) + '\n'
    assert cli.main(['params', 'ap_controller', '--markdown']) == 0
    out = capsys.readouterr().out
    assert '| `max_iob_u` | float | `0.0` | U | 0.0..200.0 |' in out
    assert cli.main(['params', 'no_such_node']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'unknown node' in err and 'ap_controller' in err


@pytest.fixture
def ros(ros_domain):
    rclpy.init(domain_id=ros_domain)
    yield
    rclpy.try_shutdown()


def _declared(node, specs):
    """Return the problems of ``node``'s declarations against ``specs`` (empty: they agree)."""
    problems = []
    for spec in specs:
        value = node.get_parameter(spec.name).value
        d = node.describe_parameter(spec.name)
        ranges = [(r.from_value, r.to_value) for r in
                  list(d.floating_point_range) + list(d.integer_range)]
        want = [spec.range] if spec.range is not None else []
        if (list(value) if isinstance(value, (list, tuple)) else value) != spec.default:
            problems.append(f'{spec.name}: default {value!r} != {spec.default!r}')
        if d.description != spec.text or ranges != want:
            problems.append(f'{spec.name}: {d.description!r} {ranges} != {spec.text!r} {want}')
    return problems


def test_every_node_declares_exactly_its_specs(ros, tmp_path):
    """What rclpy holds (value, description, range) is what the specs say, for every node."""
    made = [VirtualPatient(), HeartRatePublisher(), ApController(),
            Recorder(parameter_overrides=[rclpy.parameter.Parameter(
                'bag_path', value=str(tmp_path / 'bag'))])]
    try:
        for node in made:
            specs = type(node).PARAMETER_SPECS
            own = set(node.list_parameters([], 0).names) - RCLPY_OWN
            assert own == {s.name for s in specs}, type(node).__name__
            problems = _declared(node, [s for s in specs if s.name != 'bag_path'])
            assert not problems, '\n'.join(problems)
    finally:
        for node in made:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            node.destroy_node()


def test_node_defaults_give_the_core_defaults():
    """The node's defaults, mapped back, are the core dataclasses' own defaults: one default.

    Differences are the documented ones: the therapy fields (the patient's profile), the
    derived Nones the node resolves itself (the predictor's transfer function), and
    ``predictor_enabled``, where None ("only with the predictive strategy") has no ROS bool.
    """
    p = {name: default for name, default, *_ in PARAMETERS}
    params = ApController._controller_params(p)
    fields = {f.name: f for f in dataclasses.fields(ControllerParams)}
    for name, spec in CORE.items():
        core = fields[name].default
        if spec.from_profile or core is None or name == 'predictor_enabled':
            continue
        got = getattr(params, name)
        assert (list(got) if isinstance(got, tuple) else got) == spec.default == (
            list(core) if isinstance(core, tuple) else core), name
    assert params.predictor_enabled is True and fields['predictor_enabled'].default is None
    defaults = {s.name: s.default for s in PATIENT_SPECS}
    config = SessionConfig(**{n: s.core_value(defaults[n]) for n, s in SESSION.items()})
    assert config == SessionConfig()
    assert set(SESSION) <= set(defaults)


def test_the_scenario_table_is_the_node_table():
    """scenario.py's interface: (name, default, description with unit, low, high) per spec."""
    assert PARAMETERS == tuple((s.name, s.default, s.text, s.low, s.high)
                               for s in CONTROLLER_SPECS)
    row = dict((r[0], r) for r in PARAMETERS)['carbs_target_mgdl']
    assert row == ('carbs_target_mgdl', 0.0, 'predictive: carbs = (target - predicted nadir) / '
                   '(CF/CR), mg/dL (0: hypo_threshold_mgdl)', 0.0, 200.0)


def test_unset_values_and_missing_ros_defaults():
    spec = ParamSpec('tf_T_min', -1.0, 'time constant T', 'min', (-1.0, 5000.0), unset=-1.0)
    assert spec.core_value(-1.0) is None and spec.core_value(-0.5) is None
    assert spec.core_value(0.0) == 0.0 and spec.core_value(40.0) == 40.0
    zero = ParamSpec('kp', 0.0, 'gain', unset=0.0)
    assert zero.core_value(0.0) is None and zero.core_value(0.01) == 0.01
    assert ParamSpec('x', True, 'flag').core_value(False) is False

    @dataclasses.dataclass
    class Derived:
        gain: float | None = param(None, description='a gain without a ROS stand-in for None')

    with pytest.raises(TypeError, match='Derived.gain: no ROS default'):
        specs_of(Derived)


def test_localhost_discovery_is_set_by_the_node_main_not_by_imports():
    """Importing the shells leaves the environment alone; run_node sets it before rclpy.init.

    In scripts/discovery_probe.py, rclpy.init is replaced by a probe that prints the variable
    and fails: run_node then ends with one line and status 2, as on a bad argument.
    """
    proc = subprocess.run([sys.executable, ROOT / 'test' / 'scripts' / 'discovery_probe.py',
                           DISCOVERY_RANGE_VAR], capture_output=True, text=True, timeout=60,
                          cwd=ROOT)
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout.splitlines() == ['after import: None', 'at init: LOCALHOST']
    assert proc.stderr == 'virtual_patient: error: probe\n'
    env = {}
    assert use_localhost_discovery(env) == 'LOCALHOST' and env == {DISCOVERY_RANGE_VAR:
                                                                   'LOCALHOST'}
    chosen = {DISCOVERY_RANGE_VAR: 'SUBNET'}
    assert use_localhost_discovery(chosen) == 'SUBNET'   # an explicit choice is kept


def test_the_fast_heartbeat_profile_is_set_by_the_node_main_and_a_user_profile_wins(tmp_path):
    """run_node points Fast DDS at our profile before rclpy.init; a user's own stays in force."""
    proc = subprocess.run([sys.executable, ROOT / 'test' / 'scripts' / 'discovery_probe.py',
                           PROFILE_VARS[0]], capture_output=True, text=True, timeout=60,
                          cwd=ROOT)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0] == 'after import: None'
    path = Path(lines[1].removeprefix('at init: '))
    assert path.name == f'heartbeat_{HEARTBEAT_MS}ms.xml'
    ns = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    writer = ElementTree.parse(path).getroot().find('p:data_writer', ns)
    assert writer.get('is_default_profile') == 'true'
    assert writer.find('p:times/p:heartbeatPeriod/p:nanosec', ns).text == str(
        HEARTBEAT_MS * 1_000_000)
    # A replay asks for its own period: ours is replaced, the user's never.
    env = {PROFILE_VARS[0]: str(path)}
    replay = use_fast_heartbeat(5, env)
    assert replay is not None and replay.endswith('_5ms.xml') and env[PROFILE_VARS[0]] == replay
    user = {PROFILE_VARS[1]: str(tmp_path / 'mine.xml')}
    assert use_fast_heartbeat(environ=user) is None and PROFILE_VARS[0] not in user


def test_the_recorders_profile_puts_its_readers_on_one_udp_port_for_the_block_only(tmp_path):
    """recorder_over_udp: a default reader profile with one loopback UDP locator (a port free
    now), the graph's reader left to the defaults, our heartbeat; the environment and the file
    are as before once the block ends; a user's profile is never replaced."""
    logs = tmp_path / 'logs'
    ours = {PROFILE_VARS[0]: use_fast_heartbeat(environ={}), 'ROS_DOMAIN_ID': '201',
            'ROS_LOG_DIR': str(logs)}
    before = dict(ours)
    ns = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    with recorder_over_udp(ours) as path:
        assert ours == {**before, PROFILE_VARS[0]: path} and Path(path).parent == logs
        root = ElementTree.parse(path).getroot()
        readers = {r.get('profile_name'): r for r in root.findall('p:data_reader', ns)}
        default = next(r for r in readers.values() if r.get('is_default_profile') == 'true')
        locator, = default.findall('p:unicastLocatorList/p:locator/p:udpv4', ns)
        assert locator.find('p:address', ns).text == '127.0.0.1'
        port = int(locator.find('p:port', ns).text)
        # In its domain's block of ports, past those of discovery on localhost (offsets up
        # to 73), so no participant of any domain announces itself there.
        assert 7400 + 250 * 201 + 150 <= port < 7400 + 250 * 201 + 200 <= 65535
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(('0.0.0.0', port))   # free: Fast DDS can open it
        assert list(readers['ros_discovery_info']) == []
        assert root.find('p:data_writer/p:times/p:heartbeatPeriod/p:nanosec', ns).text == str(
            HEARTBEAT_MS * 1_000_000)
        # The node's main then sets the heartbeat profile: it leaves this one in force.
        assert use_fast_heartbeat(environ=ours) is None and ours[PROFILE_VARS[0]] == path
    assert ours == before and not Path(path).exists()
    first = 7400 + 250 * 37 + 150
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(('0.0.0.0', first))
        assert recorder_port(37) == first + 1   # a taken port is skipped
    user = {PROFILE_VARS[1]: str(tmp_path / 'mine.xml')}
    with recorder_over_udp(user) as path:
        assert path is None and user == {PROFILE_VARS[1]: str(tmp_path / 'mine.xml')}
