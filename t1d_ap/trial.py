"""One in-silico trial of one patient through the real ROS 2 nodes, supervised.

Starts the recorder, a controller (our ``ap_controller``, or any executable: ``command``),
hr_publisher and virtual_patient as separate processes in a ROS domain of its own, waits (in
the patient) until the graph is complete, and supervises: the patient finishing ends the trial;
any child dying first fails it with its log tail; simulated time that stops advancing, or a
trial that outlasts a limit scaled by its duration, fails it; a stop request (SIGINT/SIGTERM of
the orchestrator) stops every child within the grace period with the bag closed. Shared-memory
files of dead processes are cleaned before and after. ``single_process``: our nodes in one process
instead, supervised the same way (:mod:`t1d_ap.single_process`).

The graph contract (which topic needs how many publishers and subscribers before time starts)
is derived, not written down: from the endpoint tables of our own nodes below, and from what the
controller actually subscribes to and publishes. An external controller is started first and
its endpoints are read from the graph (:mod:`t1d_ap.graph_probe`); ``ap_controller``'s are those
of :func:`ap_controller_endpoints` (a test checks them against a running node). See
docs/controllers.md.
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from t1d_ap import forkserver
from t1d_ap.processes import (
    Child, child_environment, clean_shared_memory, domain_in_use, DomainReservation, node_argv,
    STOP_GRACE_S, stop_all)
from t1d_ap.message_types import TOPICS
from t1d_ap.scenario import TrialScenario

#: Set by the orchestrator's signal handler: every running trial stops.
STOP = threading.Event()

#: Topics of the trial's bag, as ``name:type``: docs/nodes.md's table.
RECORDED_TOPICS = TOPICS

#: Topics the patient publishes once a simulated minute, minutes 0..duration.
PER_MINUTE_TOPICS = ('/bg', '/exercise/state')

# Endpoint tables of our own nodes, {topic: endpoints} (docs/nodes.md).
PATIENT_PUBLISHES = {'/cgm': 1, '/bg': 1, '/pump/delivered': 1, '/meal/announcement': 1,
                     '/exercise/state': 1, '/patient/profile': 1, '/clock': 1,
                     '/diagnostics': 1}
PATIENT_SUBSCRIBES = {'/heart_rate': 1, '/insulin/basal_rate': 1, '/insulin/bolus': 1,
                      '/glucagon/bolus': 1, '/carbs': 1}
HR_PUBLISHES = {'/heart_rate': 1, '/diagnostics': 1}
# Its time source's, and its own once heart_rate has every subscriber matched.
HR_SUBSCRIBES = {'/clock': 2}
# The heart rate known ahead (lockstep, ``hr_ahead``): hr_publisher publishes every minute's at
# once on heart_rate/ahead and answers no /clock; the patient relays one a minute on heart_rate.
PATIENT_AHEAD_PUBLISHES = {**PATIENT_PUBLISHES, '/heart_rate': 1}
PATIENT_AHEAD_SUBSCRIBES = {**{t: n for t, n in PATIENT_SUBSCRIBES.items() if t != '/heart_rate'},
                            '/heart_rate/ahead': 1}
HR_AHEAD_PUBLISHES = {'/heart_rate/ahead': 1, '/diagnostics': 1}
HR_AHEAD_SUBSCRIBES: dict = {}
#: What every lockstep controller subscribes to (it answers them; docs/controllers.md), even
#: when it creates those subscriptions only once its commands are matched.
CONTROLLER_MUST_SUBSCRIBE = ('/cgm', '/meal/announcement')
CONTROLLER_MUST_PUBLISH = '/insulin/basal_rate'
#: How long an external controller has to show its node in the graph, s.
CONTROLLER_START_S = 30.0
#: Its endpoint set must stay the same this long before it is read, s.
CONTROLLER_SETTLE_S = 0.5
#: After the graph is complete, the patient waits this long before time starts when the
#: controller is external: a controller that subscribes to cgm before its commands are matched
#: (on its side, which the patient cannot see) would lose its first answer, s.
EXTERNAL_SETTLE_S = 1.0
#: How long a domain found in use is probed to name the nodes in it (discovery of an existing
#: node took up to 2.1 s here, more under load: 8 s ran out in two fresh-clone test runs of
#: three; stops at the first node seen), s.
NAME_PROBE_S = 20.0
#: Name (and log name) of the one process of a ``single_process`` trial's nodes.
SINGLE_PROCESS = 'nodes'
#: Interpreter names that mean "this Python" in a controller command (it has the ROS wheels).
PYTHON_NAMES = ('python', 'python3')


class TrialFailed(RuntimeError):
    """A trial that did not finish: a node died, timed out, or the run was interrupted."""


@dataclass
class TrialRun:
    """Where a finished trial left its outputs."""

    patient: str
    out_dir: Path
    bag_path: Path
    domain_id: int
    wall_s: float
    controller: str = 'ap_controller'
    skipped_domains: tuple = ()


@dataclass
class Endpoints:
    """A controller's endpoints, {fully qualified topic: count}, and the nodes they belong to."""

    subscribes: dict
    publishes: dict
    nodes: tuple = ()


def _patient_slug(name: str) -> str:
    return name.replace('#', '')


def _absolute(topic: str) -> str:
    return topic if topic.startswith('/') else '/' + topic


def recorded_topics() -> dict:
    """Return {fully qualified topic: type} of the trial's bag."""
    return {_absolute(e.split(':')[0]): e.split(':')[1] for e in RECORDED_TOPICS}


def ap_controller_endpoints(params: dict) -> Endpoints:
    """Return what ``ap_controller`` subscribes to and publishes with these parameters."""
    predictive = params.get('exercise_strategy') == 'predictive'
    pubs = {'/insulin/basal_rate': 1, '/insulin/bolus': 1, '/diagnostics': 1}
    if params.get('predictor_enabled', True):
        pubs.update({'/hypo/prediction': 1, '/hypo/alert': 1})
    if predictive:
        pubs['/carbs/recommendation'] = 1
        if params.get('publish_recommended_carbs_on_carbs_topic', False):
            pubs['/carbs'] = 1
        if params.get('dual_hormone', False):
            pubs['/glucagon/bolus'] = 1
    subs = {'/cgm': 1, '/meal/announcement': 1, '/heart_rate': 1}
    if params.get('use_sim_time', False):
        subs['/clock'] = 1  # its time source
    return Endpoints(subs, pubs, ('/ap_controller',))


def graph_contract(controller: Endpoints, hr_ahead: bool = False) -> dict:
    """Derive the graph every node waits for from the nodes' endpoints.

    ``hr_ahead``: the heart rate known ahead (the patient publishes ``heart_rate``).

    Returns ``wait_for_graph`` (the patient's ``topic:publishers:subscribers`` entries, one per
    topic it publishes or subscribes), ``hr_subscribers`` (hr_publisher's
    ``wait_for_subscribers``), ``command_subscribers`` (how many of our nodes subscribe to
    the controller's commands: its own gate may wait for them) and ``ready_topics`` (the
    recorded topics with a publisher: the recorder says ready once each is matched).
    """
    recorded = recorded_topics()
    patient_pubs, patient_subs, hr_pubs, hr_subs = (
        (PATIENT_AHEAD_PUBLISHES, PATIENT_AHEAD_SUBSCRIBES, HR_AHEAD_PUBLISHES,
         HR_AHEAD_SUBSCRIBES) if hr_ahead else
        (PATIENT_PUBLISHES, PATIENT_SUBSCRIBES, HR_PUBLISHES, HR_SUBSCRIBES))
    ctrl_subs = dict(controller.subscribes)
    for topic in CONTROLLER_MUST_SUBSCRIBE:
        ctrl_subs[topic] = max(ctrl_subs.get(topic, 0), 1)

    def subscribers(topic):
        # The recorder records each topic once and has a time source of its own on /clock.
        return (patient_subs.get(topic, 0) + hr_subs.get(topic, 0)
                + (topic in recorded) + (topic == '/clock') + ctrl_subs.get(topic, 0))

    def publishers(topic):
        return (patient_pubs.get(topic, 0) + hr_pubs.get(topic, 0)
                + controller.publishes.get(topic, 0))

    patient_topics = sorted(set(patient_pubs) | set(patient_subs))
    wait = [f'{t}:{publishers(t)}:{subscribers(t)}' for t in patient_topics]
    ready = [t for t in recorded if publishers(t) > 0]
    ours = {t: patient_subs.get(t, 0) + (t in recorded)
            for t in ('/insulin/basal_rate', '/insulin/bolus')}
    return {'wait_for_graph': wait, 'hr_subscribers': subscribers('/heart_rate'),
            'command_subscribers': min(ours.values()), 'ready_topics': ready}


def time_limits(duration_min: int, speed) -> tuple[float, float]:
    """Return (total wall-clock limit, progress limit) of a trial, s.

    The total scales with the trial: lockstep ran a patient-day in 7-31 s and 14 days in 97 s
    on these machines, so 50 ms per simulated minute is a margin of 5 to 10; accelerated runs
    take duration / speed. The progress limit is how long simulated time may stand still:
    a lockstep step waits at most twice ``lockstep_timeout_s`` (5 s); an accelerated minute
    lasts 60 / speed s.
    """
    if speed == 'max':
        return 300.0 + 0.05 * duration_min, 30.0
    return 300.0 + 1.5 * duration_min * 60.0 / speed, 30.0 + 3 * 60.0 / speed


def therapy_profile(scenario: TrialScenario, patient_name: str) -> dict:
    """Return the profile the patient publishes on ``patient/profile`` (same numbers)."""
    from virtual_patient.node import therapy_profile as profile
    from virtual_patient.params import get_patient
    patient = get_patient(patient_name)
    if scenario.hr_b_bpm is not None:
        patient = patient.with_exercise(hr_b_bpm=scenario.hr_b_bpm)
    return profile(patient, patient.basal_u_per_h)


def controller_argv(command) -> list:
    """Return the argv of a controller command (a string is split like a shell does).

    ``python``/``python3`` as the first word, or a first word ending in ``.py``, runs with
    this interpreter, which has the ROS 2 wheels. Raises ValueError on an empty or unknown
    command.
    """
    argv = shlex.split(command) if isinstance(command, str) else [str(a) for a in command]
    if not argv:
        raise ValueError('controller command is empty')
    if Path(argv[0]).name in PYTHON_NAMES:
        argv[0] = sys.executable
    elif argv[0].endswith('.py'):
        argv.insert(0, sys.executable)
    program = argv[1] if argv[0] == sys.executable and len(argv) > 1 and \
        argv[1].endswith('.py') else None
    if program is not None and not Path(program).is_file():
        raise ValueError(f'controller command: {program} not found')
    if shutil.which(argv[0]) is None:
        raise ValueError(f'controller command: {argv[0]} not found')
    return argv


def node_parameters(scenario: TrialScenario, patient: str, bag_path: Path, speed,
                    controller: Endpoints | None = None,
                    progress_file: Path | None = None, hr_ahead: bool = False,
                    single_process: bool = False) -> dict:
    """Return the ``--params-file`` content of the nodes for one patient.

    ``controller``: the endpoints of an external controller (None: ``ap_controller``, whose
    section is then included). ``progress_file``: where the patient writes its minute.
    ``hr_ahead`` (lockstep only): hr_publisher publishes every minute's heart rate at once and
    the patient relays it (no round trip per minute); False: the patient waits for each
    minute's from hr_publisher (what a test that holds time by relaying heart rate needs).
    ``single_process``: our nodes run in one process (:mod:`t1d_ap.single_process`).
    """
    lockstep = speed == 'max'
    hr_ahead = hr_ahead and lockstep
    meals = scenario.meals
    leads = {m.announce_lead_min for m in meals}
    if len(leads) > 1:
        # The patient node has one announcement lead; a per-meal value would be lost silently.
        raise ValueError(f'meals: announce_lead_min must be the same for every meal in a '
                         f'trial, got {sorted(leads)}')
    bouts = scenario.bouts
    controller_params = {
        'use_sim_time': True,
        'patient': patient,
        'closed_loop': scenario.controller_mode == 'closed_loop',
        'exercise_strategy': scenario.strategy,
        # The controller knows the first scheduled bout (a patient announces planned exercise).
        'exercise_start_min': bouts[0].start_min if bouts else -1.0,
        'exercise_duration_min': bouts[0].duration_min if bouts else 0.0,
        # /clock and heart_rate taken at each answer, not one executor round each.
        'lockstep': lockstep,
    }
    hr_b = scenario.hr_b_bpm
    if hr_b is not None:
        controller_params['hr_b_bpm'] = float(hr_b)
    controller_params.update(scenario.controller_params)
    external = controller is not None
    if not external:
        controller = ap_controller_endpoints(controller_params)
    contract = graph_contract(controller, hr_ahead)
    controller_params['wait_for_subscribers'] = contract['command_subscribers']
    patient_params = {
        'use_sim_time': False,
        'patient': patient,
        'time_mode': 'lockstep' if lockstep else 'accelerated',
        'speed': 1.0 if lockstep else float(speed),
        'duration_min': scenario.duration_min,
        'seed': scenario.seed,
        'sensor_noise': bool(scenario.sensor['noise']),
        'sensor': scenario.sensor['model'],
        'pump': scenario.pump['model'],
        'meal_times_min': [float(m.t_min) for m in meals] or [0.0],
        'meal_grams': [float(m.grams) for m in meals] or [0.0],
        'meal_durations_min': [float(m.duration_min) for m in meals] or [0.0],
        'announce_lead_min': meals[0].announce_lead_min if meals else 5,
        'dextrose_times_min': [float(d.t_min) for d in scenario.dextrose] or [0.0],
        'dextrose_grams': [float(d.grams) for d in scenario.dextrose] or [0.0],
        'glucagon_times_min': [float(g.t_min) for g in scenario.glucagon] or [0.0],
        'glucagon_ug': [float(g.amount) for g in scenario.glucagon] or [0.0],
        'wait_for_graph': contract['wait_for_graph'],
        'wait_for_recorder': True,
        # A controller that does not answer is a failed lockstep trial, said at once.
        'lockstep_timeout_fatal': True,
        # Ours opens its inputs only once its commands are matched; another one may not.
        'graph_settle_s': EXTERNAL_SETTLE_S if external else 0.0,
        'progress_file': str(progress_file or ''),
        'lockstep_hr_ahead': hr_ahead,
    }
    if single_process and not external:
        # The grace covers DDS ordering across topics between processes. In one process Fast
        # DDS delivers to a reader before publish() returns, so the controller's bolus (and
        # glucagon, carbs) is queued before its basal: nothing comes after (a test checks).
        patient_params['lockstep_grace_s'] = 0.0
    for key in ('max_basal_u_per_h', 'max_bolus_u', 'max_iob_u'):
        if key in scenario.pump:
            patient_params[key] = float(scenario.pump[key])
    if hr_b is not None or not scenario.hr_file:
        # A scheduled heart rate is built on a known HR_b (hr_publisher's below); only a
        # recorded one leaves the patient to estimate HR_b online (virtual_patient.hr_baseline).
        patient_params['hr_b_bpm'] = float(hr_b if hr_b is not None else 70.0)
    patient_params['exercise_model'] = getattr(scenario, 'exercise_model', 'bench')
    hr_params = {
        'use_sim_time': True,
        'hr_b_bpm': float(hr_b if hr_b is not None else 70.0),
        'bout_start_min': [b.start_min for b in bouts] or [0.0],
        'bout_duration_min': [b.duration_min for b in bouts] or [0.0],
        'bout_rise_bpm': [b.rise_bpm for b in bouts] or [0.0],
        'bout_ramp_up_min': [b.ramp_up_min for b in bouts] or [0.0],
        'bout_ramp_down_min': [b.ramp_down_min for b in bouts] or [0.0],
        'noise_sd_bpm': float(scenario.hr_noise_sd_bpm),
        'seed': scenario.seed,
        'csv_file': scenario.hr_file,
        'wait_for_subscribers': contract['hr_subscribers'],
        # Minutes 0..duration: the patient relays the last minute's too.
        'publish_ahead_min': scenario.duration_min + 1 if hr_ahead else 0,
    }
    recorder_params = {'use_sim_time': True, 'bag_path': str(bag_path),
                       'topics': list(RECORDED_TOPICS),
                       # Our publishers are all reliable: so is every subscription (lossless).
                       'best_effort_topics': [''], 'ready_topics': contract['ready_topics']}
    params = {
        'virtual_patient': {'ros__parameters': patient_params},
        'hr_publisher': {'ros__parameters': hr_params},
        'recorder': {'ros__parameters': recorder_params},
    }
    if not external:
        params['ap_controller'] = {'ros__parameters': controller_params}
    return params


def external_controller_parameters(scenario: TrialScenario, profile: dict, speed) -> dict:
    """Return the ``--params-file`` of an external controller (``/**``: any node name)."""
    values = {'use_sim_time': True, **profile,
              'wait_for_subscribers': graph_contract(Endpoints({}, {}))['command_subscribers'],
              'lockstep': speed == 'max', 'duration_min': scenario.duration_min}
    values.update(scenario.controller_params)
    return {'/**': {'ros__parameters': values}}


def controller_environment(profile: dict, params_file: Path, speed) -> dict:
    """Return the variables an external controller gets besides ROS_DOMAIN_ID."""
    env = {f'T1D_AP_{key.upper()}': str(value) for key, value in profile.items()}
    env.update({'T1D_AP_PROFILE': json.dumps(profile), 'T1D_AP_USE_SIM_TIME': 'true',
                'T1D_AP_LOCKSTEP': 'true' if speed == 'max' else 'false',
                'T1D_AP_PARAMS_FILE': str(params_file)})
    return env


def run_trial(scenario: TrialScenario, patient: str, out_dir: Path, speed='max',
              timeout_s: float | None = None, extra_args: dict | None = None,
              controller_command=None, preferred_domain: int | None = None,
              domain_attempts: int = 8, stall_s: float | None = None,
              hr_ahead: bool = True, single_process: bool = False) -> TrialRun:
    """Run one patient's trial; return where its bag is, or raise TrialFailed.

    ``controller_command`` (argv list or string; default: the scenario's ``controller.command``,
    else ``ap_controller``) runs any executable as the controller. ``extra_args`` maps a node
    name (``controller`` for an external one) to extra ``--ros-args`` arguments (tests use
    it). ``preferred_domain`` is tried first; a domain with participants already in it is
    skipped, at most ``domain_attempts`` times. ``timeout_s`` and ``stall_s`` override
    :func:`time_limits`. ``hr_ahead`` (lockstep): the heart rate known ahead, relayed by the
    patient (:func:`node_parameters`); False: one heart-rate round trip per minute.
    ``single_process``: our nodes in one process, on one executor (:mod:`t1d_ap.single_process`;
    an external controller still runs in its own); the same parameters, topics and bag, and
    the same supervision (progress, stall and time limits, stop requests, reserved domain).
    """
    command = controller_command if controller_command is not None \
        else scenario.controller_command
    argv = controller_argv(command) if command else None
    out_dir = Path(out_dir) / _patient_slug(patient)
    try:
        out_dir.mkdir(parents=True)
    except FileExistsError:
        # Never write over an earlier run's logs and bag.
        raise TrialFailed(f'{out_dir} exists already: choose another --out directory') from None
    log_dir = out_dir / 'logs'
    log_dir.mkdir()
    bag_path = out_dir / 'bag'
    progress = out_dir / 'progress'
    total_s, limit_stall_s = time_limits(scenario.duration_min, speed)
    timeout_s = total_s if timeout_s is None else timeout_s
    stall_s = limit_stall_s if stall_s is None else stall_s
    extra_args = extra_args or {}
    started = time.monotonic()
    clean_shared_memory()
    domain, skipped = _reserve_domain(preferred_domain, domain_attempts)
    children = []
    try:
        env = child_environment(domain.domain_id, log_dir / 'ros')
        endpoints = None
        if argv is not None:
            controller, endpoints = _start_external(
                scenario, patient, argv, extra_args.get('controller', []), out_dir,
                domain.domain_id, speed)
            children.append(controller)
        params = node_parameters(scenario, patient, bag_path, speed, endpoints, progress,
                                 hr_ahead, single_process)
        params_file = out_dir / 'params.yaml'
        params_file.write_text(yaml.safe_dump(params, sort_keys=False))
        modules = [('recorder', 't1d_ap.recorder')]
        if argv is None:
            modules.append(('ap_controller', 'ap_controller.node'))
        modules += [('hr_publisher', 'hr_publisher.node'),
                    ('virtual_patient', 'virtual_patient.node')]
        if single_process:
            from t1d_ap.single_process import command_line
            ours = [Child(SINGLE_PROCESS, command_line(
                params_file, () if argv is None else ('ap_controller',),
                {name: extra_args.get(name) for name, _ in modules}),
                log_dir / f'{SINGLE_PROCESS}.log')]
        else:
            ours = [Child(name, node_argv(module, params_file, extra_args.get(name)),
                          log_dir / f'{name}.log') for name, module in modules]
        server = None if single_process else forkserver.shared()
        for child in ours:
            children.append(child)
            child.start(env, server)
        _supervise(children, timeout_s, stall_s, progress, external=argv is not None)
    finally:
        # Children stopped this way remove their own shared memory; what a SIGKILL leaves
        # is cleaned at the start of the next run.
        stop_all(children)
        domain.release()
    recorder = next(c for c in children if c.name in ('recorder', SINGLE_PROCESS))
    if recorder.returncode not in (0, None):
        raise TrialFailed(f'{patient}: recorder exited with {recorder.returncode} while '
                          f'closing the bag:\n{recorder.tail()}')
    check_bag_complete(bag_path, scenario.duration_min, inputs_taken(progress))
    name = shlex.join(argv) if argv is not None else 'ap_controller'
    return TrialRun(patient, out_dir, bag_path, domain.domain_id, time.monotonic() - started,
                    name, tuple(skipped))


def inputs_taken(progress: Path) -> dict:
    """Return the messages the patient took per input topic, from its ``.done`` file, or {}.

    {} when the patient did not finish (it writes the file last) or wrote no counts.
    """
    try:
        lines = progress.with_name(progress.name + '.done').read_text().splitlines()
        taken = json.loads(lines[1])['received']
    except (OSError, IndexError, KeyError, TypeError, ValueError):
        return {}
    return {str(topic): int(n) for topic, n in taken.items()} if isinstance(taken, dict) else {}


def check_bag_complete(bag_path: Path, minutes: int, inputs: dict | None = None) -> None:
    """Raise TrialFailed unless the bag holds every message the patient published and took.

    That is each of :data:`PER_MINUTE_TOPICS` for every minute, and on each recorded topic of
    ``inputs`` ({topic: messages the patient took}, :func:`inputs_taken`) at least as many as
    the patient took. Metrics computed from a bag that lost messages on their way to the
    recorder would be wrong without a word: a recorder stalled for 0.5 s once cost a day's bag
    35 minutes of /bg, and its time in range read 93.4 % instead of 90.5 %; one stalled for
    2.5 s lost 210 of the controller's 292 basal commands while every /bg arrived.
    """
    from t1d_ap.bag import BagError, inspect_bag
    try:
        files = inspect_bag(bag_path)
    except BagError as exc:
        raise TrialFailed(str(exc)) from None
    if files.metadata is None:
        raise TrialFailed(f'{bag_path}: no readable metadata.yaml after the recorder closed the '
                          f'bag ({files.metadata_problem or "missing"})')
    counts = {entry['topic_metadata']['name']: int(entry.get('message_count', 0))
              for entry in files.metadata.get('topics_with_message_count', [])}
    short = [f'{topic} {counts.get(topic, 0)}' for topic in PER_MINUTE_TOPICS
             if counts.get(topic, 0) != minutes + 1]
    if short:
        raise TrialFailed(f'{bag_path}: the patient published {minutes + 1} messages of each '
                          f'per-minute topic, the bag holds {", ".join(short)}: the recorder '
                          'lost messages, and metrics from this bag would be wrong')
    recorded = recorded_topics()
    fewer = [f'{topic} {counts.get(topic, 0)} of {n}'
             for topic, n in sorted((inputs or {}).items())
             if topic in recorded and counts.get(topic, 0) < n]
    if fewer:
        raise TrialFailed(f'{bag_path}: the bag holds fewer messages than the patient took on '
                          f'{", ".join(fewer)}: the recorder lost messages, and the bag would '
                          'not show what the controller did')


def _reserve_domain(preferred, attempts):
    """Reserve a domain no participant is in; return it and the skipped ones (with reasons)."""
    held, skipped = [], []
    try:
        for attempt in range(max(1, attempts)):
            reservation = DomainReservation(preferred if attempt == 0 else None)
            evidence = domain_in_use(reservation.domain_id)
            if not evidence:
                return reservation, skipped
            held.append(reservation)   # kept until the end, so it is not drawn again
            skipped.append(f'ROS domain {reservation.domain_id} is in use by '
                           f'{_name_participants(reservation.domain_id, evidence)}')
    finally:
        for reservation in held:
            reservation.release()
    raise TrialFailed(f'no free ROS domain after {len(skipped)} tries: ' + '; '.join(skipped))


def _name_participants(domain_id: int, evidence: list) -> str:
    """Name the nodes in a domain found in use (they may take seconds to be discovered)."""
    from t1d_ap.graph_probe import GraphProbe
    with GraphProbe(domain_id) as probe:
        nodes = probe.wait_for_foreign_nodes(NAME_PROBE_S)
    who = f'node(s) {", ".join(nodes)}' if nodes else 'a DDS participant with no ROS node'
    return f'{who} ({", ".join(evidence)})'


def _start_external(scenario, patient, argv, extra, out_dir, domain_id, speed):
    """Start an external controller and read its endpoints from the graph."""
    from t1d_ap.graph_probe import GraphProbe
    profile = therapy_profile(scenario, patient)
    params_file = out_dir / 'controller_params.yaml'
    params_file.write_text(yaml.safe_dump(
        external_controller_parameters(scenario, profile, speed), sort_keys=False))
    # Our --ros-args go first; the caller's extra ones may override them.
    child = Child('controller', argv + ['--ros-args', '--params-file', str(params_file), *extra],
                  out_dir / 'logs' / 'controller.log')
    env = child_environment(domain_id, out_dir / 'logs' / 'ros',
                            controller_environment(profile, params_file, speed))
    with GraphProbe(domain_id) as probe:
        child.start(env)
        seen = probe.wait_for_publisher(
            CONTROLLER_MUST_PUBLISH, CONTROLLER_START_S, CONTROLLER_SETTLE_S,
            alive=lambda: child.returncode is None and not STOP.is_set())
        last = probe.last_seen if seen is None else seen
    if seen is not None:
        return child, Endpoints(seen.subscribes, seen.publishes, tuple(seen.nodes))
    exited = child.returncode
    stop_all([child])
    if STOP.is_set():
        raise TrialFailed('interrupted: stopped every node, bag closed')
    if exited is not None:
        raise TrialFailed(f'controller exited with status {child.returncode} before the trial '
                          f'started (log {child.log_path}):\n{child.tail()}')
    raise TrialFailed(
        f'controller: no node publishes insulin/basal_rate after {CONTROLLER_START_S:g} s '
        f'(nodes seen: {", ".join(last.nodes) or "none"}; published: '
        f'{", ".join(sorted(last.publishes)) or "nothing"}): a controller must publish '
        'std_msgs/Float64 on insulin/basal_rate (docs/controllers.md)')


def _read_progress(path: Path):
    try:
        return int(path.read_text())
    except (OSError, ValueError):
        return None


_LOG_PREFIX = re.compile(r'^\[\w+\] \[[\d.]+\] \[[^\]]*\]: ')


def _log_line(child, needle: str) -> str | None:
    """Return the last line of a child's log containing ``needle``, without the ROS prefix."""
    try:
        lines = child.log_path.read_text(errors='replace').splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        if needle in line:
            return _LOG_PREFIX.sub('', line)
    return None


def _patient_failure(patient, code: int, external: bool) -> TrialFailed:
    from virtual_patient.node import EXIT_NO_ANSWER
    if code == EXIT_NO_ANSWER:
        line = _log_line(patient, 'lockstep: no insulin/basal_rate answer')
        return TrialFailed(f'the controller did not answer in lockstep: {line}')
    graph = _log_line(patient, 'graph incomplete')
    if graph is not None:
        hint = (' (a controller must subscribe to cgm and meal/announcement and publish '
                'insulin/basal_rate: docs/controllers.md)') if external else ''
        return TrialFailed(f'virtual_patient: {graph}{hint}')
    if patient.name == SINGLE_PROCESS:
        return TrialFailed(f'the nodes (one process, single-process mode) exited with status '
                           f'{code} (log {patient.log_path}):\n{patient.tail()}')
    return TrialFailed(f'virtual_patient exited with status {code}:\n{patient.tail()}')


def _supervise(children, timeout_s: float, stall_s: float, progress: Path,
               external: bool = False, startup_s: float = 90.0) -> None:
    """Wait for the patient to finish; raise TrialFailed on anything else.

    Simulated time must start within ``startup_s`` (the patient's own graph wait gives up
    after 30 s) and then advance at least every ``stall_s`` (s); the whole trial must end
    within ``timeout_s`` (s).
    """
    patient = children[-1]
    finished = progress.with_name(progress.name + '.done')
    start = time.monotonic()
    minute, changed, next_read = None, start, 0.0
    while True:
        if STOP.is_set():
            raise TrialFailed('interrupted: stopped every node, bag closed')
        code = patient.returncode
        if code is None and finished.exists():
            # The patient has published its last message and every reader has acknowledged
            # its samples; its DDS teardown may take a second on a loaded machine: the others
            # stop meanwhile. The 0.2 s lets the controller's heartbeats (every 20 ms) repair
            # what the recorder may still lack of its last answers.
            time.sleep(0.2)
            for child in children[:-1]:
                child.signal(signal.SIGINT)
            try:
                code = patient.process.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                return   # its work is saved; stop_all ends it
        if code == 0:
            # Let the recorder take the controller's last answers before it is stopped (the
            # patient itself waits for the acknowledgement of its own samples).
            if not finished.exists():
                time.sleep(0.2)
            return
        if code is not None:
            raise _patient_failure(patient, code, external)
        for child in children[:-1]:
            if child.returncode is not None:
                raise TrialFailed(f'{child.name} exited with status {child.returncode} '
                                  f'before the end of the trial (log {child.log_path}):\n'
                                  f'{child.tail()}')
        now = time.monotonic()
        if now >= next_read:
            next_read = now + 0.25
            seen = _read_progress(progress)
            if seen != minute:
                minute, changed = seen, now
        if minute is None and now - start > startup_s:
            raise TrialFailed(f'simulated time did not start within {startup_s:g} s')
        if minute is not None and now - changed > stall_s:
            raise TrialFailed(f'simulated time stopped at minute {minute}: no progress for '
                              f'{stall_s:g} s (lockstep waits for the heart rate and the '
                              "controller's answers)")
        if now - start > timeout_s:
            raise TrialFailed(f'trial did not finish within {timeout_s:g} s')
        time.sleep(0.05)
