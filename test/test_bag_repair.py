"""Bags whose recorder was killed, cut or damaged bags, broken metadata: read, repaired, refused.

The SIGKILL tests run the real recorder and a real publisher (test/scripts) as processes over
DDS; the other tests cut and damage bags written by rosbags the way the recorder writes them (a
chunk closed and flushed every few messages), and check the repair against the independent
``mcap`` reader.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

from t1d_ap import cli
from t1d_ap.bag import (
    BagError, find_topic, inspect_bag, open_bag, read_trial_bag, repair_bag)
from t1d_ap.testing.processes import wait_until

pytestmark = pytest.mark.ros

VENV_BIN = Path(sys.executable).parent
T1D_AP = VENV_BIN / 't1d-ap'
NS = '/t'
STORE = get_typestore(Stores.ROS2_JAZZY)
FLOAT64 = 'std_msgs/msg/Float64'
SCRIPTS = Path(__file__).resolve().parent / 'scripts'


def confirmed(log: Path) -> list[tuple[int, int]]:
    """Return the publisher's (messages confirmed, wall ns) lines written so far."""
    if not log.exists():
        return []
    lines = [line.split() for line in log.read_text().splitlines()]
    return [(int(k), int(t)) for k, t in (line for line in lines if len(line) == 2)]


def run_cli(*args, env=None) -> subprocess.CompletedProcess:
    """Run ``t1d-ap ARGS`` in its own process."""
    return subprocess.run([str(T1D_AP), *map(str, args)], capture_output=True, text=True,
                          timeout=120, env=env)


def sent_indices(bag: Path, notes: list) -> np.ndarray:
    """Return the k of every /t/insulin/basal_rate message of ``bag`` (its value is k / 1000)."""
    topic = 'insulin/basal_rate'
    _, values = read_trial_bag(bag, NS, topics=[topic], note=notes.append)[topic]
    return np.round(values * 1000.0).astype(int)


@pytest.mark.timeout(120)
def test_sigkill_of_the_recorder_loses_at_most_its_last_second(procs, tmp_path):
    """SIGKILL mid-recording: every message confirmed 1 s before the kill is in the bag.

    Also: while it records, the bag reads as a live one and is not repaired under the recorder;
    after the kill, report and replay read it (one note each), ``t1d-ap repair`` fixes it on
    disk and rosbags then opens it directly.
    """
    bag = tmp_path / 'bag'
    recorder = procs.start('recorder', [VENV_BIN / 'recorder', '--ros-args', '-r',
                                        f'__ns:={NS}', '-p', f'bag_path:={bag}'])
    log = tmp_path / 'confirmed.txt'
    publisher = procs.start('publisher', [sys.executable, SCRIPTS / 'killed_recorder_feed.py',
                                          log, 100])

    def long_enough():
        lines = confirmed(log)
        return lines and lines[-1][0] >= 150 and lines[-1][1] - lines[0][1] >= 2e9
    wait_until(long_enough, 60.0, '150 confirmed messages over 2 s', watch=[recorder])

    live = []
    assert len(sent_indices(bag, live)) > 0
    assert len(live) == 1 and 'still being recorded' in live[0]
    with pytest.raises(BagError, match='still writing'):
        repair_bag(bag)

    os.kill(recorder.pid, signal.SIGKILL)
    killed_ns = time.time_ns()
    assert recorder.wait(10) == -signal.SIGKILL
    assert publisher.returncode is None, publisher.output()  # it ran all along
    publisher.signal(signal.SIGKILL)
    publisher.wait(10)

    mcap = bag / 'bag.mcap'
    assert not (bag / 'metadata.yaml').exists()
    with pytest.raises(Exception):  # noqa: B017  (no summary, no footer: rosbags gives up)
        with AnyReader([mcap]):
            pass
    lines = confirmed(log)
    old = max(k for k, t in lines if t < killed_ns - 1e9)
    notes = []
    got = sent_indices(bag, notes)
    assert len(notes) == 1 and 'repaired copy' in notes[0], notes
    np.testing.assert_array_equal(got, np.arange(len(got)))  # in order, none missing
    assert old <= len(got) <= lines[-1][0] + 10, (old, len(got), lines[-1])
    assert old >= 50  # the bound is not vacuous: at least 0.5 s of messages

    report = run_cli('report', bag, '--out', tmp_path / 'report')
    assert report.returncode == 0, report.stderr
    assert report.stderr.count('\n') == 1 and 'repaired copy' in report.stderr
    replay = run_cli('replay', bag, '--rate', 'max', '--no-progress', env=procs.env)
    assert replay.returncode == 0, replay.stderr
    assert 'repaired copy' in replay.stderr and 'Traceback' not in replay.stderr
    assert f'  {NS}/insulin/basal_rate: {len(got)}' in replay.stdout

    n_bg = len(read_trial_bag(bag, NS, topics=['bg'], note=notes.append)['bg'][0])
    assert abs(n_bg - len(got) // 10) <= 1  # one per burst of 10
    repaired = run_cli('repair', bag)
    assert repaired.returncode == 0, repaired.stderr
    assert f'{len(got) + n_bg} messages on 2 topics' in repaired.stdout, repaired.stdout
    assert (bag / 'bag.mcap.orig').stat().st_size > 0
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts[f'{NS}/insulin/basal_rate'] == len(got) and counts[f'{NS}/bg'] == n_bg
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == len(got) + n_bg
    assert meta['custom_data']['t1d_ap.repaired'].startswith('bag.mcap is unfinished')
    notes.clear()
    np.testing.assert_array_equal(sent_indices(bag, notes), got)
    assert notes == []  # a finished bag now: read as it is
    assert 'nothing to repair' in run_cli('repair', bag).stdout


@pytest.mark.timeout(60)
def test_sigkill_before_any_message_leaves_a_headed_file(procs, tmp_path):
    """Killed before any message: the MCAP header is on disk; reading says there is nothing."""
    bag = tmp_path / 'bag'
    recorder = procs.start('recorder', [VENV_BIN / 'recorder', '--ros-args', '-p',
                                        f'bag_path:={bag}'])
    wait_until(lambda: 'recording' in recorder.output(), 30.0, 'the recorder',
               watch=[recorder])
    recorder.signal(signal.SIGKILL)
    recorder.wait(10)
    assert (bag / 'bag.mcap').read_bytes().startswith(b'\x89MCAP0\r\n')
    with pytest.raises(BagError, match='no complete message'):
        read_trial_bag(bag, note=lambda text: None)


# -- bags written the way the recorder writes them ------------------------------------------
def write_chunked_bag(path: Path, n: int, per_chunk: int, metadata: bool = True) -> Path:
    """Write /p/bg (value k at t = k s, k < n) and a silent /p/cgm, a chunk per ``per_chunk``.

    Chunks are closed and flushed as the recorder does (rosbags' own writer would keep them all
    in memory). Without ``metadata`` the bag is left as a SIGKILL leaves it: no summary, no
    footer, no metadata.yaml. Returns the MCAP file.
    """
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    bg = writer.add_connection('/p/bg', FLOAT64, typestore=STORE)
    writer.add_connection('/p/cgm', FLOAT64, typestore=STORE)
    msg = STORE.types[FLOAT64]
    for k in range(n):
        writer.write(bg, k * 10**9, STORE.serialize_cdr(msg(data=float(k)), FLOAT64))
        if k % per_chunk == per_chunk - 1:
            writer.storage.close_chunk()
    mcap = writer.storage.path
    if metadata:
        writer.close()
    else:
        writer.storage.bio.flush()
        writer.abort()  # closes the file as it is: the open chunk is lost, no footer written
    return mcap


def test_every_cut_keeps_exactly_the_complete_chunks(tmp_path):
    """A bag cut at any byte reads as the messages of the chunks wholly before the cut."""
    mcap = write_chunked_bag(tmp_path / 'whole', 60, per_chunk=7)
    data = mcap.read_bytes()
    with open(mcap, 'rb') as f:  # the independent reader's view of where each chunk ends
        chunks = make_reader(f).get_summary().chunk_indexes
    ends = [(c.chunk_start_offset + c.chunk_length, c.message_end_time // 10**9) for c in chunks]
    assert len(ends) == 9
    # Around every chunk's end, and in the header.
    for cut in sorted({0, 8, 20, 40} | {end + d for end, _ in ends for d in (-1, 0, 1)}):
        bag = tmp_path / f'cut{cut}'
        bag.mkdir()
        (bag / 'bag.mcap').write_bytes(data[:cut])
        complete = [last for end, last in ends if end <= cut]
        if not complete:
            with pytest.raises(BagError):
                read_trial_bag(bag, note=lambda text: None)
            continue
        notes = []
        trial = read_trial_bag(bag, '/p', note=notes.append)
        np.testing.assert_array_equal(trial['bg'][1], np.arange(max(complete) + 1.0))
        assert len(notes) == 1 and f'{max(complete) + 1} messages' in notes[0]
        shutil.rmtree(bag)


def test_repair_on_disk_keeps_the_original_and_refuses_to_overwrite_it(tmp_path):
    """`t1d-ap repair`: a finished MCAP and metadata.yaml, silent topics kept, originals beside."""
    mcap = write_chunked_bag(tmp_path / 'bag', 50, per_chunk=8, metadata=False)
    bag = mcap.parent
    before = mcap.read_bytes()
    assert not inspect_bag(bag).healthy
    report = repair_bag(bag)
    assert report.repaired and report.salvage.messages == 48  # the open chunk was lost
    assert (bag / 'bag.mcap.orig').read_bytes() == before
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts == {'/p/bg': 48, '/p/cgm': 0}
    assert inspect_bag(bag).healthy and not repair_bag(bag).repaired
    # Cut again: a second repair would overwrite the kept original, so it is refused.
    mcap.write_bytes(mcap.read_bytes()[:-100])
    with pytest.raises(BagError, match='exists already'):
        repair_bag(bag)


def test_repair_rebuilds_a_broken_metadata_yaml(tmp_path):
    """A finished MCAP with a broken metadata.yaml: refused with a hint, then repaired whole."""
    mcap = write_chunked_bag(tmp_path / 'bag', 30, per_chunk=8)
    bag = mcap.parent
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: [1, 2\n')
    with pytest.raises(BagError, match=r'metadata.yaml is broken .*t1d-ap repair'):
        read_trial_bag(bag)
    salvage = repair_bag(bag).salvage
    assert salvage.messages == 30 and salvage.data_end
    assert (bag / 'metadata.yaml.orig').read_text().startswith('rosbag2_bagfile_information: [')
    np.testing.assert_array_equal(read_trial_bag(bag, '/p')['bg'][1], np.arange(30.0))


def test_open_bag_without_repair_and_a_bare_file(tmp_path):
    """open_bag reads a finished bare .mcap as it is and refuses an unfinished one on request."""
    finished = write_chunked_bag(tmp_path / 'done', 10, per_chunk=4)
    with open_bag(finished) as path:
        assert path == finished
    unfinished = write_chunked_bag(tmp_path / 'killed', 10, per_chunk=4, metadata=False)
    with pytest.raises(BagError, match='no MCAP footer'):
        with open_bag(unfinished.parent, repair=False):
            pass
    notes = []
    with open_bag(unfinished, note=notes.append) as path:
        copy = path
        with AnyReader([path]) as reader:  # a finished MCAP
            assert [c.msgcount for c in reader.connections] == [8, 0]
    assert not copy.exists() and len(notes) == 1  # the copy is temporary


def test_find_topic_in_any_namespace():
    """A topic is found by its relative name; two namespaces holding it are an error."""
    assert find_topic(['/clock', '/bg'], 'bg') == '/bg'
    assert find_topic(['/p1/bg', '/clock'], 'bg') == '/p1/bg'
    assert find_topic(['bg', '/p1/bg'], 'bg') == 'bg'
    assert find_topic(['/p1/cgm'], 'bg') is None
    assert find_topic(['/p1/hypo/alert'], 'hypo/alert') == '/p1/hypo/alert'
    with pytest.raises(BagError, match='several namespaces'):
        find_topic(['/p1/bg', '/p2/bg'], 'bg')


# -- bad bags: one line, exit 2 ---------------------------------------------------------------
def _bad_bag(kind: str, tmp_path: Path) -> Path:
    """Make a bag damaged in the way ``kind`` names; return the path to give the commands."""
    good = write_chunked_bag(tmp_path / 'good', 40, per_chunk=10)
    data = good.read_bytes()
    bag = tmp_path / kind
    bag.mkdir()
    if kind == 'not_a_bag_file':
        (bag / 'notes.txt').write_text('patient,t_min\n')
        return bag / 'notes.txt'
    if kind == 'not_a_bag_dir':
        (bag / 'notes.txt').write_text('nothing here\n')
        return bag
    if kind == 'zero_bytes':
        (bag / 'bag.mcap').write_bytes(b'')
        return bag
    if kind == 'truncated_header':
        (bag / 'bag.mcap').write_bytes(data[:20])
        return bag
    if kind == 'truncated_first_chunk':
        (bag / 'bag.mcap').write_bytes(data[:300])
        return bag
    if kind == 'corrupt_length':  # a finished file whose first chunk's first record is torn
        damaged = bytearray(data)
        with open(good, 'rb') as f:
            start = make_reader(f).get_summary().chunk_indexes[0].chunk_start_offset
        # Opcode and length of a chunk, its 3 times, CRC, empty compression name, records size.
        first = start + 9 + 3 * 8 + 4 + 4 + 8
        damaged[first + 1:first + 9] = (2**62).to_bytes(8, 'little')
        (bag / 'bag.mcap').write_bytes(bytes(damaged))
        return bag / 'bag.mcap'
    (bag / 'bag.mcap').write_bytes(data)
    (bag / 'metadata.yaml').write_text({'empty_metadata': '', 'broken_metadata':
                                        'rosbag2_bagfile_information: {version: 9\n  : [',
                                        'metadata_without_files':
                                        'rosbag2_bagfile_information: {version: 9}\n'}[kind])
    return bag


BAD = ['not_a_bag_file', 'not_a_bag_dir', 'zero_bytes', 'truncated_header',
       'truncated_first_chunk', 'corrupt_length', 'empty_metadata', 'broken_metadata',
       'metadata_without_files']


@pytest.mark.parametrize('kind', BAD)
def test_report_and_identify_on_a_bad_bag_say_one_line(kind, tmp_path, capsys):
    """report and identify (in process): exit 2 and one line naming the problem."""
    path = _bad_bag(kind, tmp_path)
    for argv in (['report', str(path), '--out', str(tmp_path / 'out')],
                 ['identify', str(path)]):
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count('\n') == 1 and err.startswith(f't1d-ap {argv[0]}: error: '), err
    assert not (tmp_path / 'out').exists()


@pytest.mark.parametrize('kind', BAD)
def test_replay_on_a_bad_bag_says_one_line(kind, tmp_path):
    """replay (its own process, rclpy loaded): exit 2 and one error line, no traceback.

    A damaged chunk that rosbags skips is found at the end of the pass (the counts differ), so
    the notes of the plan may come before the error.
    """
    proc = run_cli('replay', _bad_bag(kind, tmp_path), '--rate', 'max', '--no-progress')
    assert proc.returncode == 2, proc.stderr
    *notes, error = proc.stderr.splitlines()
    assert error.startswith('t1d-ap replay: error: '), proc.stderr
    assert all(line.startswith('t1d-ap replay: note: ') for line in notes), proc.stderr


def test_report_of_a_wall_clock_bag_with_glucose_samples_sharing_a_time(tmp_path):
    """Receive times of a wall-clock bag can tie, or lie 30 ms apart (under load, the SIGKILL
    test's bag did): the report keeps the last sample of each time and says so."""
    start = 1_797_000_000 * 10**9
    bg_ns = [0, 30_000_000, 30_000_000, 60 * 10**9, 120 * 10**9]   # a tie, and 30 ms apart
    bag = tmp_path / 'bag'
    msg = STORE.types[FLOAT64]
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection(f'{NS}/bg', FLOAT64, typestore=STORE)
        for k, t in enumerate(bg_ns):
            writer.write(conn, start + t, STORE.serialize_cdr(msg(data=100.0 + k), FLOAT64))
    report = run_cli('report', bag, '--out', tmp_path / 'report')
    assert report.returncode == 0, report.stderr
    assert 'bg: 1 sample(s) sharing a time' in report.stderr
    metrics = yaml.safe_load((tmp_path / 'report' / 'metrics.json').read_text())
    assert metrics['bg']['n_samples'] == 4   # 0 ms, 30 ms (the later of the tie), 1 min, 2 min
