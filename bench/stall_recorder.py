"""Stop a lockstep trial's recorder (SIGSTOP) for a while and count what its bag kept.

Runs ``t1d-ap trial scenarios/day_24h.yaml --patients PATIENT`` ``--runs`` times; in each,
once the patient's progress reaches ``--at-minute`` the recorder is stopped for ``--stall-s``
s of wall time, then continued. Prints one line per run: the trial's exit status, the minutes
the patient reached at the stop and at the continue, and the bag's count of each topic that
fell short of what a whole day holds (1441 per-minute samples; the controller's commands as
many as the patient took, from its ``progress.done``). BENCHMARKS.md, "A recorder stalled for
seconds".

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

from t1d_ap.testing.bags import message_counts
from t1d_ap.trial import inputs_taken, PER_MINUTE_TOPICS

ROOT = Path(__file__).resolve().parents[1]


def _minute(progress: Path) -> int:
    try:
        return int(progress.read_text())
    except (OSError, ValueError):
        return -1


def stall_once(out: Path, patient: str, at_minute: int, stall_s: float) -> str:
    """Run one trial into ``out`` with its recorder stopped; return the line to print."""
    proc = subprocess.Popen([sys.executable, '-m', 't1d_ap.cli', 'trial',
                             str(ROOT / 'scenarios' / 'day_24h.yaml'), '--patients', patient,
                             '--out', str(out)],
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
    os.kill(recorder, signal.SIGCONT)
    proc.communicate(timeout=300)
    counts = message_counts(progress.parent / 'bag')
    whole = {topic: 1441 for topic in PER_MINUTE_TOPICS + ('/clock', '/bg')}
    whole.update(inputs_taken(progress))
    short = {t: f'{counts.get(t, 0)} of {n}' for t, n in whole.items() if counts.get(t, 0) < n}
    return (f'exit {proc.returncode}, stopped at minute {stopped}, continued at {resumed}: '
            + (', '.join(f'{t} {c}' for t, c in short.items()) or 'nothing lost'))


def main(argv=None) -> int:
    """Run the stalls and print a line for each."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--stall-s', type=float, default=2.5)
    p.add_argument('--at-minute', type=int, default=300)
    p.add_argument('--runs', type=int, default=3)
    p.add_argument('--patient', default='adult#001')
    args = p.parse_args(argv)
    print(f'load average {os.getloadavg()[0]:.1f}; FASTRTPS_DEFAULT_PROFILES_FILE='
          f'{os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE", "(ours)")}')
    for run in range(args.runs):
        with tempfile.TemporaryDirectory() as out:
            print(f'run {run + 1}: ' + stall_once(Path(out) / 'out', args.patient,
                                                  args.at_minute, args.stall_s), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
