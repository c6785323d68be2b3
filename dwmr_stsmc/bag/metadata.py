"""``metadata.yaml`` of a rosbag2 directory (version 9, MCAP), and which files a bag holds.

:func:`qos_dict` is one offered QoS profile as rosbag2 writes it; :class:`TopicMeta` and
:class:`FileStats` are what the writer and ``dwmr repair`` know of a topic and a file;
:func:`write_metadata` replaces ``metadata.yaml`` atomically; :func:`bag_files` lists a
bag directory's storage files in metadata order.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import yaml

ROSBAG2_VERSION = 9  # rosbag2 metadata version written by Jazzy
ROS_DISTRO = "jazzy"
INFINITE_NS = 2 ** 63 - 1


def qos_dict(*, reliability: str = "reliable", durability: str = "volatile",
             history: str = "unknown", depth: int = 0, deadline_ns: int = INFINITE_NS,
             lifespan_ns: int = INFINITE_NS, liveliness: str = "automatic",
             lease_ns: int = INFINITE_NS, avoid_ros_namespace_conventions: bool = False) -> dict:
    """One offered QoS profile as rosbag2 (metadata version 9) writes it."""

    def t(ns: int) -> dict:
        return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}

    return {"history": history, "depth": int(depth), "reliability": reliability,
            "durability": durability, "deadline": t(deadline_ns), "lifespan": t(lifespan_ns),
            "liveliness": liveliness, "liveliness_lease_duration": t(lease_ns),
            "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions)}


LATCHED = qos_dict(durability="transient_local", depth=1)   # a ROS 1 latched topic


def qos_from_rosbags(profile) -> dict:
    """A rosbags ``Qos`` record (what its readers parse from ``offered_qos_profiles``) as a
    :func:`qos_dict`; policies rosbags could not parse read ``unknown``."""

    def ns(t) -> int:
        return min(int(t.sec) * 1_000_000_000 + int(t.nsec), INFINITE_NS)

    return qos_dict(reliability=profile.reliability.name.lower(),
                    durability=profile.durability.name.lower(),
                    history=profile.history.name.lower(), depth=int(profile.depth),
                    deadline_ns=ns(profile.deadline), lifespan_ns=ns(profile.lifespan),
                    liveliness=profile.liveliness.name.lower(),
                    lease_ns=ns(profile.liveliness_lease_duration),
                    avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


@dataclass(frozen=True)
class TopicMeta:
    """A recorded topic: what ``metadata.yaml`` and the MCAP channel say about it."""

    name: str
    msgtype: str
    qos: list = field(default_factory=list)        # list of :func:`qos_dict`
    digest: str = ""                               # RIHS01 type hash
    serialization_format: str = "cdr"

    def qos_yaml(self) -> str:
        return yaml.safe_dump(self.qos, default_flow_style=False).strip() if self.qos else ""


@dataclass
class FileStats:
    """Per-file figures of ``metadata.yaml``: log-time span, counts per topic (an
    accumulator: :meth:`add` counts each message written or found)."""

    name: str
    start_ns: int = INFINITE_NS
    end_ns: int = 0
    counts: dict = field(default_factory=dict)     # topic -> messages

    @property
    def count(self) -> int:
        return sum(self.counts.values())

    def add(self, topic: str, log_ns: int, n: int = 1) -> None:
        self.counts[topic] = self.counts.get(topic, 0) + n
        if log_ns < self.start_ns:
            self.start_ns = log_ns
        if log_ns > self.end_ns:
            self.end_ns = log_ns


def bag_metadata(files: list[FileStats], topics: list[TopicMeta], *,
                 custom_data: dict | None = None) -> dict:
    """The ``rosbag2_bagfile_information`` dict of ``metadata.yaml`` (version 9, MCAP)."""
    total: dict[str, int] = {}
    for f in files:
        for name, n in f.counts.items():
            total[name] = total.get(name, 0) + n
    counted = [f for f in files if f.count]
    start = min((f.start_ns for f in counted), default=0)
    end = max((f.end_ns for f in counted), default=0)

    def span(f: FileStats) -> tuple[int, int]:
        return (f.start_ns, f.end_ns - f.start_ns) if f.count else (0, 0)

    info = {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "relative_file_paths": [f.name for f in files],
        "duration": {"nanoseconds": max(0, end - start)},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(total.values()),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.msgtype,
                                "serialization_format": t.serialization_format,
                                "offered_qos_profiles": list(t.qos),
                                "type_description_hash": t.digest},
             "message_count": total.get(t.name, 0)}
            for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "files": [{"path": f.name,
                   "starting_time": {"nanoseconds_since_epoch": span(f)[0]},
                   "duration": {"nanoseconds": span(f)[1]},
                   "message_count": f.count} for f in files],
        "custom_data": {str(k): str(v) for k, v in (custom_data or {}).items()} or None,
        "ros_distro": ROS_DISTRO,
    }
    return info


def write_metadata(bag_dir: Path, files: list[FileStats], topics: list[TopicMeta], *,
                   custom_data: dict | None = None) -> Path:
    """Write ``metadata.yaml`` atomically (temporary file, then rename)."""
    info = bag_metadata(files, topics, custom_data=custom_data)
    path = Path(bag_dir) / "metadata.yaml"
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info},
                                  default_flow_style=False, sort_keys=False), encoding="utf-8")
    os.replace(tmp, path)
    return path


def bag_files(path: Path) -> list[Path]:
    """The storage files of a bag directory, in metadata order when it can be read."""
    meta = path / "metadata.yaml"
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            files = [path / Path(p).name for p in info["relative_file_paths"]]
            existing = [f for f in files if f.exists()]
            extra = sorted(set(path.glob("*.mcap")) - set(existing), key=_file_index)
            return existing + extra
        except (yaml.YAMLError, KeyError, TypeError, OSError):
            pass
    return sorted([*path.glob("*.mcap"), *path.glob("*.db3")], key=_file_index)


def _file_index(path: Path):
    m = re.search(r"_(\d+)\.\w+$", path.name)
    return (int(m.group(1)) if m else -1, path.name)

