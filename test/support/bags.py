"""Bags written and read for the tests: odometry written like the recorder, a killed writer,
and independent readers (rosbags' ``AnyReader``, ``metadata.yaml``).

The package's own synthetic recordings (:mod:`dwmr_stsmc.testing.synthetic_bags`, which ``dwmr bench
eval`` uses too) stay in the package; what only the tests need is here.
"""

from __future__ import annotations

import os
from pathlib import Path

import yaml
from rosbags.typesys import Stores, get_typestore

from dwmr_stsmc.bag import McapBagWriter, qos_dict
from dwmr_stsmc.testing.synthetic_bags import message_builders

STORE = get_typestore(Stores.ROS2_JAZZY)
B = message_builders(STORE)
STEP_NS = 10_000_000


def odom_bytes(k: int) -> bytes:
    """Odometry number ``k``: ``pose.position.x = k``, stamped ``k * STEP_NS``."""
    return bytes(STORE.serialize_cdr(B["odometry"](k * STEP_NS, float(k), 0, 0, 0, 0),
                                     "nav_msgs/msg/Odometry"))


def numbered_odometry(k: int) -> tuple[int, bytes]:
    return k * STEP_NS, odom_bytes(k)


def write_odometry(path: Path, n: int, *, flush_every: int = 0, killed: bool = False,
                   message=numbered_odometry, **options) -> tuple[McapBagWriter, int]:
    """``n`` messages ``message(k) -> (t_ns, cdr)`` on ``/odom``, written by the recorder's
    writer (``options``: its options), flushed every ``flush_every`` messages; closed, or
    ``killed``: left as a SIGKILLed recorder leaves it (:func:`die`). Returns the writer and
    how many messages were flushed."""
    w = McapBagWriter(path, **options)
    w.add_topic("/odom", "nav_msgs/msg/Odometry", qos=[qos_dict()])
    flushed = 0
    for k in range(n):
        w.write("/odom", *message(k))
        if flush_every and (k + 1) % flush_every == 0:
            w.flush()
            flushed = k + 1
    if killed:
        w._stream.flush()   # what the OS has of the last chunk builder: nothing past the flush
        die(w)
    else:
        w.close()
    return w, flushed


def die(writer: McapBagWriter) -> None:
    """What the kernel does for a SIGKILLed writer: its file is closed and its recording
    lock released (the lock file stays). A writer merely left open is a live recording,
    which repair refuses (test_faults_bag_in_use.py)."""
    writer._stream.close()
    os.close(writer._lock)


def anyreader_values(bag: Path, topic: str = "/odom",
                     field=lambda m: m.pose.pose.position.x) -> list:
    """``field`` of each message on ``topic``, as rosbags' ``AnyReader`` reads the bag."""
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [field(reader.deserialize(raw, c.msgtype))
                for c, _, raw in reader.messages(connections=conns)]


def anyreader_counts(bag: Path) -> dict:
    """Messages per topic, as rosbags' ``AnyReader`` reads the bag."""
    from rosbags.highlevel import AnyReader

    counts = {}
    with AnyReader([bag]) as reader:
        for conn, _, _ in reader.messages(connections=reader.connections):
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    return counts


def bag_info(bag: Path) -> dict:
    """``metadata.yaml``'s ``rosbag2_bagfile_information``."""
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def metadata_counts(bag: Path) -> dict:
    """Messages per topic, as ``metadata.yaml`` counts them."""
    return {t["topic_metadata"]["name"]: t["message_count"]
            for t in bag_info(bag)["topics_with_message_count"]}
