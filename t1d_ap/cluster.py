"""Populations and batch sweeps on a Dask distributed cluster (docs/scale.md).

``--scheduler ADDRESS`` connects to a running scheduler (``tcp://host:8786``); ``local:N``
starts a :class:`distributed.LocalCluster` of N single-threaded worker processes here. Each
trial is one task: the worker runs :func:`t1d_ap.trial.run_trial` (its ROS children, its ROS
domain reserved by the lock files of the worker's machine) and writes the bag, logs,
metrics.json and trial.png straight into ``--out``, which must be the same path on every
machine (a shared filesystem). Only the metrics come back to the client.

Retries: a task whose worker is lost is rescheduled once by the scheduler (``allowed-failures``
1 on a local cluster; set it on yours, docs/scale.md), and a trial that fails is submitted once
more by the client. Before a second attempt runs, the first attempt's directory is moved to
``--out/attempts/<patient>-<n>`` (its logs say what happened), so the second one writes where
a ``--jobs`` run would. A stop request reaches the workers as a file in ``--out``
(:data:`STOP_FILE`): every running trial stops with its bag closed.

Batch sweeps: :func:`simulate_on_cluster` runs ``virtual_patient.simulator.simulate`` in chunks
of patients and returns the same arrays one call would; :func:`sweep_metrics` returns per-patient
glucose metrics instead (no arrays travel: a million patient-days fit in memory).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import shutil
import threading
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from t1d_ap.sweep import DEFAULT_CHUNK, SWEEP_COLUMNS

LOCAL_PREFIX = 'local:'
#: The most worker processes ``local:N`` starts.
LOCAL_WORKERS_MAX = 256
#: Times the scheduler reschedules a task whose worker was lost before it gives up on it.
ALLOWED_FAILURES = 1
#: Times the client submits a failed trial again.
TRIAL_RETRIES = 1
#: Connecting to a remote scheduler gives up after this long, s.
CONNECT_TIMEOUT_S = 20.0
#: A file in --out that tells every worker's trials of this run to stop.
STOP_FILE = '.t1d_ap_stop'
#: Where earlier attempts of retried trials are kept, under --out.
ATTEMPTS_DIR = 'attempts'
#: How long a second attempt waits for the first attempt's node processes on its machine to
#: exit (they get SIGTERM when their worker dies and close the bag), s.
EARLIER_NODES_WAIT_S = 15.0
#: Per-patient BG metrics of a sweep, in the order of the metrics CSV.
SWEEP_METRICS = SWEEP_COLUMNS


def parse_scheduler(text: str):
    """Return ``('local', N)`` or ``('address', ADDRESS)``; raise ValueError on bad input."""
    text = (text or '').strip()
    if text.startswith(LOCAL_PREFIX):
        count = text[len(LOCAL_PREFIX):]
        if not count.isdigit() or not 1 <= int(count) <= LOCAL_WORKERS_MAX:
            raise ValueError(f'--scheduler {text!r}: local:N needs N in 1..{LOCAL_WORKERS_MAX}')
        return 'local', int(count)
    if not text or any(c.isspace() for c in text):
        raise ValueError(f'--scheduler {text!r}: expected local:N or a scheduler address such '
                         'as tcp://host:8786')
    if '://' not in text:
        text = 'tcp://' + text
    scheme, _, rest = text.partition('://')
    if scheme not in ('tcp', 'tls', 'ws', 'wss', 'inproc') or not rest:
        raise ValueError(f'--scheduler {text!r}: expected local:N or a scheduler address such '
                         'as tcp://host:8786')
    return 'address', text


@contextlib.contextmanager
def connect(scheduler: str, timeout_s: float = CONNECT_TIMEOUT_S):
    """Yield a :class:`distributed.Client` of ``scheduler`` (``local:N`` or an address)."""
    import dask
    from distributed import Client, LocalCluster
    kind, value = parse_scheduler(scheduler)
    cluster = None
    # The scheduler reads its configuration when it starts: only a local one gets ours.
    with dask.config.set({'distributed.scheduler.allowed-failures': ALLOWED_FAILURES}):
        if kind == 'local':
            # Processes, one thread each: every trial starts child processes and the stop flag
            # of t1d_ap.trial is one per process.
            cluster = LocalCluster(n_workers=value, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.CRITICAL)
            client = Client(cluster)
        else:
            try:
                client = Client(value, timeout=timeout_s)
            except (OSError, TimeoutError) as exc:
                raise ValueError(f'--scheduler {value}: cannot connect ({exc})') from None
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def worker_count(client) -> int:
    """Return the number of workers the scheduler has now."""
    return len(client.scheduler_info(n_workers=-1)['workers'])


# --------------------------------------------------------------------------- trials

@dataclass
class TrialOutcome:
    """What became of one patient's trial on the cluster."""

    patient: str
    report: dict | None = None
    failure: str | None = None
    skipped_domains: tuple = ()
    #: One line per retry: why and where the earlier attempt's outputs are.
    retries: list = field(default_factory=list)


def _wait_for_earlier_nodes(trial_dir: Path, timeout_s: float) -> None:
    """Wait until no process on this machine runs with ``trial_dir``'s parameter files."""
    needles = [str(trial_dir / 'params.yaml').encode(),
               str(trial_dir / 'controller_params.yaml').encode()]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        alive = False
        for proc in Path('/proc').glob('[0-9]*'):
            try:
                cmdline = (proc / 'cmdline').read_bytes()
            except OSError:
                continue
            if any(n in cmdline for n in needles):
                alive = True
                break
        if not alive:
            return
        time.sleep(0.1)


def set_aside_earlier_attempts(out: Path, patient: str) -> int:
    """Move an earlier attempt's ``out/<patient>`` to ``out/attempts``; return this attempt.

    The client checked that ``out`` held no patient directory when the run started and holds
    it, so one that exists now is this run's own earlier attempt.
    """
    from t1d_ap.trial import _patient_slug
    slug = _patient_slug(patient)
    trial_dir = out / slug
    attempts = out / ATTEMPTS_DIR
    earlier = len(list(attempts.glob(f'{slug}-*'))) if attempts.is_dir() else 0
    if trial_dir.exists():
        _wait_for_earlier_nodes(trial_dir, EARLIER_NODES_WAIT_S)
        attempts.mkdir(exist_ok=True)
        earlier += 1
        shutil.move(str(trial_dir), str(attempts / f'{slug}-{earlier}'))
    return earlier + 1


def attempts_made(out: Path, patient: str) -> int:
    """Return how many attempts of ``patient``'s trial have written into ``out``."""
    from t1d_ap.trial import _patient_slug
    slug = _patient_slug(patient)
    attempts = out / ATTEMPTS_DIR
    earlier = len(list(attempts.glob(f'{slug}-*'))) if attempts.is_dir() else 0
    return earlier + (out / slug).exists()


@contextlib.contextmanager
def _stop_watch(stop_file: Path, stop_event: threading.Event):
    """Set ``stop_event`` when ``stop_file`` appears, while the block runs."""
    done = threading.Event()

    def watch():
        while not done.wait(0.25):
            if stop_file.exists():
                stop_event.set()
                return
    thread = threading.Thread(target=watch, name='t1d-ap-stop-watch', daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()


def trial_task(scenario, patient: str, out: str, speed) -> dict:
    """Run one trial on a worker and write its report into ``out``; return the report.

    Raises :class:`t1d_ap.trial.TrialFailed` like :func:`t1d_ap.trial.run_trial`.
    """
    from t1d_ap import report
    from t1d_ap.trial import run_trial, STOP, TrialFailed
    out = Path(out)
    stop_file = out / STOP_FILE
    if stop_file.exists():
        raise TrialFailed('interrupted: stopped every node, bag closed')
    # A worker runs one task at a time (threads_per_worker 1): a stop of an earlier run that
    # this worker served is not this run's.
    STOP.clear()
    attempt = set_aside_earlier_attempts(out, patient)
    with _stop_watch(stop_file, STOP):
        run = run_trial(scenario, patient, out, speed)
    result = report.trial_report(run, scenario)
    return {'report': result, 'skipped_domains': tuple(run.skipped_domains), 'attempt': attempt,
            'host': os.uname().nodename}


def _reason(exc: BaseException) -> str:
    from distributed import KilledWorker
    if isinstance(exc, KilledWorker):
        return f'its worker was lost {ALLOWED_FAILURES + 1} times (the task killed it?)'
    text = str(exc) or type(exc).__name__
    from t1d_ap.trial import TrialFailed
    return text if isinstance(exc, TrialFailed) else f'{type(exc).__name__}: {text}'


def run_trials(client, scenario, patients, out: Path, speed, on_outcome=None,
               retries: int = TRIAL_RETRIES, stopping=lambda: False) -> dict:
    """Run every patient's trial as a task on ``client``'s cluster; return {patient: outcome}.

    ``on_outcome(outcome)`` is called as each trial ends (the client's progress bar).
    ``stopping()`` true: no more retries (the run was interrupted).
    """
    from distributed import as_completed
    from t1d_ap.trial import _patient_slug
    out = Path(out).resolve()
    outcomes = {name: TrialOutcome(name) for name in patients}
    submitted = {name: 0 for name in patients}

    def submit(name):
        submitted[name] += 1
        key = f'trial-{_patient_slug(name)}-{submitted[name]}-{os.urandom(4).hex()}'
        future = client.submit(trial_task, scenario, name, str(out), speed, key=key,
                               pure=False)
        futures[future] = name
        return future

    futures = {}
    pending = as_completed([submit(name) for name in patients])
    for future in pending:
        name = futures.pop(future)
        outcome = outcomes[name]
        try:
            value = future.result()
        except Exception as exc:  # noqa: BLE001 - every failure is reported, none is lost
            reason = _reason(exc)
            if submitted[name] <= retries and not stopping() and 'interrupted' not in reason:
                first = reason.splitlines()[0] if reason else 'no reason'
                outcome.retries.append(f'attempt {attempts_made(out, name)} failed ({first}); '
                                       'retried')
                pending.add(submit(name))
                continue
            outcome.failure = reason
        else:
            outcome.report = value['report']
            outcome.skipped_domains = value['skipped_domains']
        made = attempts_made(out, name)
        lost = made - submitted[name]
        if lost > 0:
            # The scheduler rescheduled these itself: the client learns it from the outputs.
            outcome.retries.insert(0, f'a worker running it was lost {lost} time(s); '
                                      'rescheduled')
        if made > 1:
            outcome.retries.append(f'{made} attempts; the earlier ones are in '
                                   f'{out / ATTEMPTS_DIR}')
        if on_outcome is not None:
            on_outcome(outcome)
    return outcomes


# --------------------------------------------------------------------------- batch sweeps

@dataclass(frozen=True)
class PatientSpec:
    """One simulated subject of a sweep: a population patient, renamed, with changes.

    ``name`` seeds its CGM noise (a replicate of a patient is a patient with another name);
    ``exercise`` holds replaced :class:`virtual_patient.exercise.ExerciseParams` fields.
    """

    base: str
    name: str
    exercise: tuple = ()

    def build(self):
        """Return the :class:`virtual_patient.params.Patient` record."""
        from virtual_patient.params import get_patient
        patient = get_patient(self.base)
        if self.name != patient.name:
            patient = replace(patient, name=self.name)
        return patient.with_exercise(**dict(self.exercise)) if self.exercise else patient


def exercise_fields() -> tuple:
    """Return the names of the exercise parameters a sweep may vary."""
    from virtual_patient.exercise import ExerciseParams
    return tuple(f.name for f in fields(ExerciseParams))


def sweep_specs(names, repeat: int = 1, vary=()) -> list:
    """Return the subjects of a sweep: every patient x every ``vary`` combination x ``repeat``.

    ``vary`` is a sequence of (exercise field, values). Replicate 0 of a combination keeps the
    combination's name; replicate r is named ``...~rR`` (its own CGM noise).
    """
    import itertools
    combos = list(itertools.product(*[[(f, v) for v in values] for f, values in vary]))
    specs = []
    for base in names:
        for combo in combos:
            label = base + ''.join(f'~{f}={v:g}' for f, v in combo)
            for r in range(repeat):
                specs.append(PatientSpec(base, label if r == 0 else f'{label}~r{r}',
                                         tuple(combo)))
    return specs


def _chunks(items, size: int):
    return [items[k:k + size] for k in range(0, len(items), size)]


def batch_metrics(bg_mgdl: np.ndarray) -> dict:
    """Return {metric: (n,) array} of per-minute BG rows (n, M + 1), mg/dL.

    A complete per-minute trace weighs every sample one minute, so these equal
    :func:`t1d_ap.metrics.glucose_metrics` of each row (a test checks it) at a fraction of the
    cost. Percentages are of time; sd is the population standard deviation.
    """
    bg = np.asarray(bg_mgdl, dtype=float)
    mean = bg.mean(axis=1)
    sd = bg.std(axis=1)
    return {
        'tir_pct': 100.0 * ((bg >= 70) & (bg <= 180)).mean(axis=1),
        'tbr70_pct': 100.0 * (bg < 70).mean(axis=1),
        'tbr54_pct': 100.0 * (bg < 54).mean(axis=1),
        'tar180_pct': 100.0 * (bg > 180).mean(axis=1),
        'tar250_pct': 100.0 * (bg > 250).mean(axis=1),
        'mean_mgdl': mean, 'sd_mgdl': sd, 'cv_pct': 100.0 * sd / mean,
        'min_mgdl': bg.min(axis=1), 'max_mgdl': bg.max(axis=1),
    }


def _simulate_chunk(specs, scenario, sensor_noise, seed, full_states=True):
    from virtual_patient.simulator import simulate
    patients = [s.build() for s in specs]
    return simulate([p.name for p in patients], scenario, sensor_noise=sensor_noise, seed=seed,
                    patients=patients, full_states=full_states)


def sweep_chunk_task(specs, scenario, sensor_noise: bool, seed: int, want: str):
    """Simulate one chunk on a worker; return its Result (``arrays``) or its metrics.

    Metrics need glucose only, so the kernel keeps no other state (x1.7-1.9 at 1000 patients,
    BENCHMARKS.md, batch core round 4).
    """
    result = _simulate_chunk(specs, scenario, sensor_noise, seed, full_states=want == 'arrays')
    if want == 'arrays':
        return result
    return [s.name for s in specs], batch_metrics(result.bg_mgdl), result.warnings


def _as_specs(patients) -> list:
    specs = []
    for p in patients:
        if isinstance(p, PatientSpec):
            specs.append(p)
        elif isinstance(p, str):
            specs.append(PatientSpec(p, p))
        else:
            raise TypeError(f'patients: expected names or PatientSpec, got {type(p).__name__}')
    return specs


def _map_chunks(client, specs, scenario, sensor_noise, seed, chunk_size, want):
    """Return the chunk results in order (on the cluster, or here when ``client`` is None)."""
    if chunk_size < 1:
        raise ValueError(f'chunk size must be >= 1, got {chunk_size}')
    chunks = _chunks(specs, chunk_size)
    if client is None:
        return [sweep_chunk_task(c, scenario, sensor_noise, seed, want) for c in chunks]
    scattered = client.scatter(scenario, broadcast=True, hash=False)
    futures = [client.submit(sweep_chunk_task, c, scattered, sensor_noise, seed, want,
                             pure=False, retries=1) for c in chunks]
    return client.gather(futures)


def simulate_on_cluster(patients, scenario, client=None, sensor_noise: bool = True,
                        seed: int = 0, chunk_size: int = DEFAULT_CHUNK):
    """Simulate ``patients`` (names or :class:`PatientSpec`) in chunks; return one Result.

    The arrays equal those of one :func:`virtual_patient.simulator.simulate` call over the same
    patients (each patient is integrated on its own; its CGM noise is seeded by its name).
    ``client`` None runs the chunks here, one after another.
    """
    from virtual_patient.simulator import Result
    specs = _as_specs(patients)
    parts = _map_chunks(client, specs, scenario, sensor_noise, seed, chunk_size, 'arrays')
    warnings = []
    for part in parts:
        warnings += [w for w in part.warnings if w not in warnings]
    return Result(
        patients=[p for part in parts for p in part.patients], t_min=parts[0].t_min,
        states=np.concatenate([p.states for p in parts]),
        bg_mgdl=np.concatenate([p.bg_mgdl for p in parts]),
        cgm_mgdl=np.concatenate([p.cgm_mgdl for p in parts]),
        hr_bpm=np.concatenate([p.hr_bpm for p in parts]),
        insulin_u_per_h=np.concatenate([p.insulin_u_per_h for p in parts]),
        km0_saturated_min=np.concatenate([p.km0_saturated_min for p in parts]),
        hr_gaps_filled=parts[0].hr_gaps_filled, warnings=warnings)


def sweep_metrics(patients, scenario, client=None, sensor_noise: bool = True, seed: int = 0,
                  chunk_size: int = DEFAULT_CHUNK):
    """Simulate ``patients`` in chunks; return (names, {metric: (n,) array}, warnings).

    Only :func:`batch_metrics` of each chunk comes back, so the size of a sweep is bounded by
    time, not memory.
    """
    specs = _as_specs(patients)
    parts = _map_chunks(client, specs, scenario, sensor_noise, seed, chunk_size, 'metrics')
    names = [n for part in parts for n in part[0]]
    metrics = {k: np.concatenate([part[1][k] for part in parts]) for k in SWEEP_METRICS}
    warnings = []
    for part in parts:
        warnings += [w for w in part[2] if w not in warnings]
    return names, metrics, warnings


def patient_days(n_patients: int, minutes: int) -> float:
    """Return the patient-days of ``n_patients`` simulated for ``minutes``."""
    return n_patients * minutes / 1440.0


def projected_hours(days: float, rate_per_worker_s: float, workers: int) -> float:
    """Return the wall hours of ``days`` patient-days at a per-worker rate (days/s)."""
    return days / (rate_per_worker_s * max(1, workers)) / 3600.0 if rate_per_worker_s > 0 \
        else math.inf
