"""Stop a lockstep trial's recorder (SIGSTOP) for a while and count what its bag kept.

Runs ``t1d-ap trial scenarios/day_24h.yaml --patients PATIENT`` ``--runs`` times (``--days``
N: the same scenario N days long, its meals and bout on the first day); in each,
once the patient's progress reaches ``--at-minute`` the recorder is stopped for ``--stall-s``
s of wall time, then continued. Prints one line per run: the trial's exit status, the minutes
the patient reached at the stop and at the continue, and the bag's count of each topic that
fell short of what a whole day holds (1441 per-minute samples; the controller's commands as
many as the patient took, from its ``progress.done``), and the bytes queued on the recorder's
UDP sockets just before it continued (what arrived over UDP meanwhile). ``--shared-memory``
runs every node with a copy of our heartbeat profile as the user's own, so the recorder's
readers take shared memory as before they took UDP only (the baseline).
``--busy N`` keeps N processes spinning beside each run (a loaded machine: the test suite runs
three workers). BENCHMARKS.md, "A recorder stalled for seconds".

Usage::

    .venv/bin/python bench/stall_recorder.py --stall-s 2.5 --at-minute 300 --runs 3
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

import yaml

from t1d_ap.testing.bags import message_counts
from t1d_ap.testing.processes import udp_queued_bytes
from t1d_ap.trial import inputs_taken, PER_MINUTE_TOPICS
from t1d_ros.environment import HEARTBEAT_MS, profile_path

ROOT = Path(__file__).resolve().parents[1]


def _minute(progress: Path) -> int:
    try:
        return int(progress.read_text())
    except (OSError, ValueError):
        return -1


def stall_once(scenario: Path, out: Path, patient: str, at_minute: int, stall_s: float) -> str:
    """Run one trial into ``out`` with its recorder stopped; return the line to print."""
    proc = subprocess.Popen([sys.executable, '-m', 't1d_ap.cli', 'trial', str(scenario),
                             '--patients', patient, '--out', str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    progress = out / patient.replace('#', '') / 'progress'
    while _minute(progress) < at_minute and proc.poll() is None:
        time.sleep(0.01)
    pids = subprocess.run(['pgrep', '-f', str(out)], capture_output=True, text=True).stdout
    recorder = next(int(p) for p in pids.split()
                    if 't1d_ap.recorder' in Path(f'/proc/{p}/cmdline').read_text())
    os.kill(recorder, signal.SIGSTOP)
    stopped = _minute(progress)
    time.sleep(stall_s)   # the stall's length is what is measured
    resumed = _minute(progress)
    queued = udp_queued_bytes(recorder)
    os.kill(recorder, signal.SIGCONT)
    proc.communicate(timeout=300)
    counts = message_counts(progress.parent / 'bag')
    samples = yaml.safe_load(scenario.read_text())['duration_min'] + 1
    whole = {topic: samples for topic in PER_MINUTE_TOPICS + ('/clock', '/bg')}
    whole.update(inputs_taken(progress))
    short = {t: f'{counts.get(t, 0)} of {n}' for t, n in whole.items() if counts.get(t, 0) < n}
    return (f'exit {proc.returncode}, stopped at minute {stopped}, continued at {resumed} '
            f'({queued} B queued on UDP): '
            + (', '.join(f'{t} {c}' for t, c in short.items()) or 'nothing lost'))


def main(argv=None) -> int:
    """Run the stalls and print a line for each."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--stall-s', type=float, default=2.5)
    p.add_argument('--at-minute', type=int, default=300)
    p.add_argument('--runs', type=int, default=3)
    p.add_argument('--patient', default='adult#001')
    p.add_argument('--days', type=int, default=1)
    p.add_argument('--shared-memory', action='store_true',
                   help="the recorder's readers on shared memory, as before (the baseline)")
    p.add_argument('--busy', type=int, default=0, help='processes spinning beside each run')
    args = p.parse_args(argv)
    if args.shared_memory:
        own = Path(tempfile.mkdtemp()) / 'heartbeat.xml'
        own.write_text(Path(profile_path(HEARTBEAT_MS)).read_text())
        os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(own)
    print(f'load average {os.getloadavg()[0]:.1f}; FASTRTPS_DEFAULT_PROFILES_FILE='
          f'{os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE", "(ours)")}; {args.days} day(s), '
          f'{args.busy} busy')
    for run in range(args.runs):
        busy = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
                for _ in range(args.busy)]
        with tempfile.TemporaryDirectory() as out:
            scenario = ROOT / 'scenarios' / 'day_24h.yaml'
            if args.days != 1:
                spec = yaml.safe_load(scenario.read_text())
                spec['duration_min'] = 1440 * args.days
                scenario = Path(out) / 'days.yaml'
                scenario.write_text(yaml.safe_dump(spec))
            try:
                line = stall_once(scenario, Path(out) / 'out', args.patient, args.at_minute,
                                  args.stall_s)
            finally:
                for proc in busy:
                    proc.kill()
                    proc.wait()
            print(f'run {run + 1}: {line}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
