"""A test's view of a bag, read with rosbags' AnyReader (a reader we did not write).

The product reads bags through :mod:`t1d_ap.bag`; tests that check what a trial recorded read
them with the ecosystem's reader instead, so that a bug shared by our writer and our reader
cannot hide. Every bag of the suite is read through these three functions.
"""

from __future__ import annotations

from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores


def _reader(bag: Path) -> AnyReader:
    return AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY))


def message_counts(bag: Path) -> dict[str, int]:
    """Return {topic: number of messages} from the bag's metadata."""
    with _reader(bag) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


def decoded_streams(bag: Path) -> dict[str, list]:
    """Return {topic: [(stamp ns, decoded message)]} of every topic, in recording order."""
    got: dict[str, list] = {}
    with _reader(bag) as reader:
        for conn in reader.connections:
            got.setdefault(conn.topic, [])
        for conn, stamp, raw in reader.messages():
            got[conn.topic].append((stamp, reader.deserialize(raw, conn.msgtype)))
    return got


def raw_streams(bag: Path, topics, end_ns: int, stamps: bool = False) -> dict[str, list]:
    """Return {topic: [serialized message]} of ``topics`` stamped before ``end_ns`` (ns).

    ``stamps``: [(stamp ns, serialized message)] instead.
    """
    got: dict[str, list] = {t: [] for t in topics}
    with _reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic in got]
        for conn, stamp, raw in reader.messages(connections=conns):
            if stamp < end_ns:
                got[conn.topic].append((stamp, bytes(raw)) if stamps else bytes(raw))
    return got
