"""Bags in and out: rosbag2-style MCAP writing, reading every bag kind, fast field decoding.

Writing (:class:`McapBagWriter`): a rosbag2 bag directory (``metadata.yaml`` beside
``<name>_0.mcap``, ``<name>_1.mcap`` ... when split) whose MCAP files use the ``ros2``
profile, ``ros2msg`` schemas and CDR messages, written with the ``mcap`` library's
``Writer``. Every :meth:`McapBagWriter.flush` closes the chunk in progress, writes it and
fsyncs the file, so a SIGKILL or a power loss loses only what came after; messages
are stored as the CDR bytes received (no serializer of this package). Message
definitions and RIHS01 hashes come from rosbags' type store (ROS 2 Jazzy), or from the
``.msg`` files of an installed ROS for types it lacks.

A bag being recorded is locked: the writer holds an exclusive ``flock`` on
``<bag>/.dwmr-recording.lock`` (the file holds its pid) from the directory's creation to
``close()``, when it removes it; the kernel releases the lock of a killed writer, so a
leftover lock file that nobody holds means a killed recorder. :func:`bag_in_use` says
whether a bag is being recorded: its lock is held, or (for any recorder: ``ros2 bag
record``, rosbags' writer) some process has one of its files open for writing
(``/proc/<pid>/fd`` and ``fdinfo`` on Linux; what cannot be read is skipped).

Reading (:func:`open_bag`): rosbags' ``AnyReader`` for rosbag2 directories (MCAP, sqlite3),
single ``.mcap`` / ``.db3`` files and ROS 1 ``.bag`` files; an MCAP file without summary
(recorder killed) is salvaged record by record with the ``mcap`` library's
``StreamReader`` as far as it goes, and the bag says so in :attr:`Bag.warnings` (as
truncated, or as being recorded when :func:`bag_in_use`).

Decoding (:func:`decode_poses`, :func:`decode_twists`, :func:`decode_path`): the few
fields evaluation needs (stamp, x, y, yaw, v, w) straight from CDR bytes with numpy over
all messages at once -- rosbags' per-message deserializer is what makes reading slow --
with rosbags' deserializer as the fallback for anything unusual (ROS 1, big endian,
unknown types); ``test/test_eval_decode.py`` checks one against the other.
"""

from __future__ import annotations

import fcntl
import functools
import os
import re
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import yaml

from dwmr_stsmc.core.errors import DwmrError

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS1_MAGIC = b"#ROSBAG"
SQLITE_MAGIC = b"SQLite format 3\x00"
ROSBAG2_VERSION = 9  # rosbag2 metadata version written by Jazzy
ROS_DISTRO = "jazzy"


class BagError(DwmrError):
    """A bag cannot be written, opened or read (missing, empty, corrupt, no such topic).

    The message is always one line (lower layers' multi-line messages are folded).
    """

    def __init__(self, msg: str) -> None:
        super().__init__(" ".join(str(msg).split()))


def one_line(err) -> str:
    """An error's text on one line (YAML errors span several), for warnings: the CLI
    prints each on one line, as it does errors (:class:`BagError` folds its own)."""
    return " ".join(str(err).split())


# --------------------------------------------------------------------------- definitions

class MessageDefinition(NamedTuple):
    """A message type's ``ros2msg`` definition text (with dependencies) and RIHS01 hash."""

    msgtype: str
    text: str
    rihs01: str
    encoding: str = "ros2msg"


_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
               "uint16", "int32", "uint32", "int64", "uint64", "string", "wstring"}


@functools.lru_cache(maxsize=1)
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _share_dirs() -> list[Path]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / "share" for p in prefixes]


def _find_msg_file(msgtype: str) -> Path | None:
    pkg, _, name = msgtype.partition("/msg/")
    for share in _share_dirs():
        candidate = share / pkg / "msg" / f"{name}.msg"
        if candidate.is_file():
            return candidate
    return None


def _msg_dependencies(text: str, pkg: str) -> set[str]:
    deps = set()
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        token = re.split(r"[\[<\s]", line, maxsplit=1)[0]
        if token in _PRIMITIVES or "=" in token:
            continue
        if token == "Header":
            deps.add("std_msgs/msg/Header")
        elif "/" in token:
            dpkg, dname = token.split("/")[0], token.split("/")[-1]
            deps.add(f"{dpkg}/msg/{dname}")
        else:
            deps.add(f"{pkg}/msg/{token}")
    return deps


def _register_from_share(msgtype: str) -> None:
    """Load ``msgtype`` and what it depends on from installed ``.msg`` files into the store."""
    from rosbags.typesys import get_types_from_msg

    store = _typestore()
    pending, seen, types = [msgtype], set(), {}
    while pending:
        name = pending.pop()
        if name in seen or name in store.fielddefs:
            continue
        seen.add(name)
        path = _find_msg_file(name)
        if path is None:
            where = ", ".join(map(str, _share_dirs()))
            raise BagError(f"no message definition for {name}: not in rosbags' Jazzy store "
                           f"and no {name.split('/')[-1]}.msg under {where}")
        text = path.read_text(encoding="utf-8")
        types.update(get_types_from_msg(text, name))
        pending.extend(_msg_dependencies(text, name.split("/")[0]))
    store.register(types)


@functools.lru_cache(maxsize=None)
def message_definition(msgtype: str) -> MessageDefinition:
    """``ros2msg`` definition and RIHS01 hash of a ROS 2 type (``pkg/msg/Name``).

    Raises :class:`BagError` if neither rosbags nor the installed ROS knows the type.
    """
    from rosbags.typesys import TypesysError

    store = _typestore()
    if msgtype not in store.fielddefs:
        try:
            _register_from_share(msgtype)
        except (TypesysError, OSError) as err:
            raise BagError(f"cannot load the definition of {msgtype}: {err}") from err
    try:
        text, _ = store.generate_msgdef(msgtype, ros_version=2)
        return MessageDefinition(msgtype, text, store.hash_rihs01(msgtype))
    except (TypesysError, KeyError) as err:
        raise BagError(f"cannot build the definition of {msgtype}: {err}") from err


# ------------------------------------------------------------------------------ metadata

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


@dataclass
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
    """Per-file figures of ``metadata.yaml``: log-time span, counts per topic."""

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


# --------------------------------------------------------------------- bags in use

RECORDING_LOCK = ".dwmr-recording.lock"


def recording_lock(bag_dir: str | Path) -> int:
    """Create ``bag_dir``'s lock file, lock it (exclusive) and write this process's pid in
    it; the open descriptor, held for as long as the bag is written
    (:func:`release_recording_lock`). :class:`BagError` if another process holds it."""
    path = Path(bag_dir) / RECORDING_LOCK
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as err:
        raise BagError(f"cannot create the lock file {path}: {err.strerror}") from err
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        os.close(fd)
        raise BagError(f"{bag_dir} is being recorded ({_holder(path)} holds its lock)") from err
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return fd


def release_recording_lock(bag_dir: str | Path, fd: int) -> None:
    """Remove the lock file, then release the lock (whoever opens it later finds it gone
    or, if they opened it before, finds it free)."""
    try:
        os.unlink(Path(bag_dir) / RECORDING_LOCK)
    except OSError:
        pass
    os.close(fd)


def _holder(lock_path: Path) -> str:
    try:
        text = lock_path.read_text(encoding="ascii", errors="replace").strip()
    except OSError:
        text = ""
    return f"pid {text}" if text.isdigit() else "a process"


def lock_holder(bag_dir: str | Path, *, exclusive: bool = False):
    """Who holds ``bag_dir``'s recording lock (``"pid N"``), or ``None`` if nobody does.

    With ``exclusive`` the lock is taken and kept: the return value is then ``None`` and
    the open descriptor (close it to release), ``(holder, None)`` if it is held, or
    ``(None, None)`` if the bag has no lock file. Without it the lock is only tried
    (shared, so that readers never exclude each other) and released at once.
    """
    path = Path(bag_dir) / RECORDING_LOCK
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return (None, None) if exclusive else None
    try:
        fcntl.flock(fd, (fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        holder = _holder(path)
        return (holder, None) if exclusive else holder
    if exclusive:
        return None, fd
    os.close(fd)
    return None


def _writes(pid: str, fd: str) -> bool:
    """Whether descriptor ``fd`` of process ``pid`` is open for writing (``fdinfo`` flags)."""
    with open(f"/proc/{pid}/fdinfo/{fd}", encoding="ascii") as f:
        for line in f:
            if line.startswith("flags:"):
                return int(line.split()[1], 8) & os.O_ACCMODE in (os.O_WRONLY, os.O_RDWR)
    return False


def open_for_writing(files) -> list[tuple[int, Path]]:
    """``(pid, file)`` for each process that has one of ``files`` open for writing, from
    ``/proc/*/fd`` (Linux; elsewhere, or for processes whose descriptors this user cannot
    read, nothing is found)."""
    targets = {os.path.realpath(f): Path(f) for f in files}
    found: list[tuple[int, Path]] = []
    try:
        pids = [d for d in os.listdir("/proc") if d.isdigit()]
    except OSError:
        return found
    for pid in pids:
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if target in targets and _writes(pid, fd):
                    found.append((int(pid), targets[target]))
            except (OSError, ValueError, IndexError):
                continue
    return found


def bag_in_use(path: str | Path, files=None) -> str | None:
    """Why the bag (directory or file) ``path`` is being recorded -- ``"pid N holds its
    lock"`` or ``"pid N has x.mcap open for writing"`` -- or ``None``. ``files``: its
    storage files (default: those in it)."""
    path = Path(path)
    bag_dir = path if path.is_dir() else path.parent
    holder = lock_holder(bag_dir)
    if holder:
        return f"{holder} holds its lock"
    if files is None:
        files = _bag_files(path) if path.is_dir() else [path]
    writers = open_for_writing(files)
    if writers:
        pid, file = writers[0]
        return f"pid {pid} has {file.name} open for writing"
    return None


# -------------------------------------------------------------------------------- writer

class McapBagWriter:
    """Write a rosbag2 bag directory of MCAP files with the ``mcap`` library.

    ``add_topic`` once per topic, then ``write(topic, log_ns, cdr_bytes)``; ``flush()`` at
    least once a second bounds what a crash loses; ``close()`` writes each file's summary
    and ``metadata.yaml``. ``max_duration_ns`` / ``max_size_bytes`` (0: never) start a new
    file ``<name>_<i>.mcap`` when exceeded, as ``ros2 bag record`` splits.

    ``fsync``: ``True`` fsyncs in ``flush()``; ``"background"`` hands the fsync to a thread
    of the writer, so a slow disk never stalls the caller (the data is in the kernel when
    ``flush()`` returns, safe from a SIGKILL; on disk once the thread's fsync is done);
    ``False`` never fsyncs (files are still fsynced when they are closed).

    From the directory's creation to ``close()`` the writer holds the bag's recording lock
    (:data:`RECORDING_LOCK`, :func:`recording_lock`): ``dwmr repair`` refuses the bag and
    ``dwmr eval`` says it is being recorded.
    """

    def __init__(self, path: str | Path, *, max_duration_ns: int = 0, max_size_bytes: int = 0,
                 compression: str = "none", chunk_size: int = 4 * 1024 * 1024,
                 fsync: bool = True, library: str = "dwmr_stsmc recorder",
                 custom_data: dict | None = None) -> None:
        from mcap.writer import CompressionType

        self.path = Path(path)
        kinds = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD,
                 "lz4": CompressionType.LZ4}
        if compression not in kinds:
            raise BagError(f"compression must be one of {', '.join(kinds)}, got {compression!r}")
        if fsync not in (True, False, "background"):
            raise BagError(f"fsync must be true, false or 'background', got {fsync!r}")
        try:
            self.path.mkdir(parents=True, exist_ok=False)
        except FileExistsError as err:
            raise BagError(f"{self.path} exists already; not overwriting a bag") from err
        except OSError as err:
            raise BagError(f"cannot create bag directory {self.path}: {err}") from err
        self._lock = recording_lock(self.path)   # before the first file: never unlocked
        self._compression = kinds[compression]
        self._chunk_size = int(chunk_size)
        self._fsync = fsync
        self._sync_lock = threading.Lock()
        self._sync_wanted = threading.Event()
        self._syncer = None
        if fsync == "background":
            self._syncer = threading.Thread(target=self._sync_loop, name="bag-fsync",
                                            daemon=True)
        self._library = library
        self.max_duration_ns = int(max_duration_ns)
        self.max_size_bytes = int(max_size_bytes)
        self.custom_data = dict(custom_data or {})
        self.topics: list[TopicMeta] = []
        self._schemas: dict[str, MessageDefinition] = {}
        self.files: list[FileStats] = []
        self._writer = None
        self._stream = None
        self._channel_ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self.closed = False
        try:
            self._open_file()
        except BaseException:
            release_recording_lock(self.path, self._lock)
            raise
        if self._syncer is not None:
            self._syncer.start()

    # -- files
    def _open_file(self) -> None:
        from mcap.writer import Writer

        name = f"{self.path.name}_{len(self.files)}.mcap"
        self._stream = open(self.path / name, "xb")  # noqa: SIM115 - closed in _close_file
        self._writer = Writer(self._stream, chunk_size=self._chunk_size,
                              compression=self._compression)
        self._writer.start(profile="ros2", library=self._library)
        self.files.append(FileStats(name))
        self._channel_ids = {}
        self._schema_ids = {}
        for topic in self.topics:
            self._register(topic)
        self._sync()
        write_metadata(self.path, self.files, self.topics, custom_data=self.custom_data)

    def _close_file(self) -> None:
        info = bag_metadata(self.files, self.topics, custom_data=self.custom_data)
        # As rosbag2_storage_mcap does: the bag's metadata inside each file, too.
        self._writer.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(
            info, default_flow_style=False, sort_keys=False)})
        self._writer.finish()
        self._stream.flush()
        with self._sync_lock:
            os.fsync(self._stream.fileno())
            self._stream.close()
            self._writer = self._stream = None

    def _register(self, topic: TopicMeta) -> None:
        if topic.msgtype not in self._schema_ids:
            d = self._schemas[topic.msgtype]
            self._schema_ids[topic.msgtype] = self._writer.register_schema(
                name=topic.msgtype, encoding=d.encoding, data=d.text.encode())
        meta = {"offered_qos_profiles": topic.qos_yaml()}
        if topic.digest:
            meta["topic_type_hash"] = topic.digest
        self._channel_ids[topic.name] = self._writer.register_channel(
            topic=topic.name, message_encoding="cdr",
            schema_id=self._schema_ids[topic.msgtype], metadata=meta)

    # -- public
    def add_topic(self, name: str, msgtype: str, *, qos: list | None = None,
                  definition: MessageDefinition | None = None) -> TopicMeta:
        """Declare a topic (its schema from :func:`message_definition` unless given)."""
        if self.closed:
            raise BagError("bag writer is closed")
        if any(t.name == name for t in self.topics):
            raise BagError(f"topic {name} added twice")
        d = definition or message_definition(msgtype)
        self._schemas.setdefault(msgtype, d)
        topic = TopicMeta(name, msgtype, list(qos or []), d.rihs01)
        self.topics.append(topic)
        self._register(topic)
        return topic

    def write(self, topic: str, log_ns: int, data: bytes, *, publish_ns: int | None = None,
              sequence: int = 0) -> None:
        """Store one message's CDR bytes under ``topic`` at log time ``log_ns``."""
        stats = self.files[-1]
        if stats.count and self._should_split(stats, log_ns):
            self._close_file()
            self._open_file()
            stats = self.files[-1]
        self._writer.add_message(self._channel_ids[topic], int(log_ns), data,
                                 int(log_ns if publish_ns is None else publish_ns),
                                 int(sequence) & 0xFFFFFFFF)
        stats.add(topic, int(log_ns))

    def _should_split(self, stats: FileStats, log_ns: int) -> bool:
        if self.max_duration_ns and log_ns - stats.start_ns >= self.max_duration_ns:
            return True
        return bool(self.max_size_bytes and self._stream.tell() >= self.max_size_bytes)

    def _sync(self) -> None:
        self._writer.flush()
        if self._fsync == "background":
            self._sync_wanted.set()
        elif self._fsync:
            os.fsync(self._stream.fileno())

    def _sync_loop(self) -> None:
        while not self.closed:
            if not self._sync_wanted.wait(0.5):
                continue
            self._sync_wanted.clear()
            with self._sync_lock:
                if self._stream is not None:
                    try:
                        os.fsync(self._stream.fileno())
                    except (OSError, ValueError):
                        pass  # closed meanwhile: closing fsyncs itself

    def flush(self) -> None:
        """Write the chunk in progress and fsync: a crash after this loses nothing before it."""
        if not self.closed:
            self._sync()

    def close(self) -> None:
        """Finish the current file (summary, index) and write ``metadata.yaml``."""
        if self.closed:
            return
        self.closed = True
        try:
            self._close_file()
            write_metadata(self.path, self.files, self.topics, custom_data=self.custom_data)
            if self._syncer is not None:
                self._sync_wanted.set()
                self._syncer.join(2.0)
        finally:
            release_recording_lock(self.path, self._lock)

    @property
    def message_count(self) -> int:
        return sum(f.count for f in self.files)


# -------------------------------------------------------------------------------- reader

class RawTopic(NamedTuple):
    """The raw messages of one topic, in log-time order."""

    name: str
    msgtype: str
    log_ns: np.ndarray          # int64
    data: list                  # bytes per message
    cdr: bool                   # ROS 2 CDR (True) or ROS 1 serialization


@dataclass
class Bag:
    """An opened bag: its topics, and reading raw messages of some of them.

    ``kind`` is one of ``rosbag2`` (directory), ``mcap``, ``sqlite3``, ``ros1``;
    ``truncated`` is set when an MCAP file lacked its summary and was salvaged, and
    ``being_recorded`` too when that is because its recorder is still writing it.
    """

    path: Path
    kind: str
    topics: dict                # name -> msgtype
    counts: dict                # name -> messages
    warnings: list = field(default_factory=list)
    truncated: bool = False
    _reader: object = None      # rosbags AnyReader (open) or None after salvage
    _salvaged: dict | None = None   # name -> RawTopic
    _typestore: object = None
    being_recorded: str = ""    # why, when its recorder has not finished it (bag_in_use)

    def read(self, names) -> dict[str, RawTopic]:
        """Raw messages of the topics ``names`` (each must be in :attr:`topics`)."""
        names = list(dict.fromkeys(names))
        for name in names:
            if name not in self.topics:
                raise BagError(f"{self.path}: no topic {name}")
        if self._salvaged is not None:
            return {n: self._salvaged[n] for n in names}
        reader = self._reader
        conns = [c for c in reader.connections if c.topic in names]
        times: dict[str, list] = {n: [] for n in names}
        datas: dict[str, list] = {n: [] for n in names}
        # One storage reader: take its messages without AnyReader's heap merge.
        source = (reader.readers[0].messages(connections=conns) if len(reader.readers) == 1
                  else reader.messages(connections=conns))
        try:
            for conn, ts, raw in source:
                times[conn.topic].append(ts)
                datas[conn.topic].append(raw)
        except Exception as err:  # rosbags raises a few kinds on damaged storage
            raise BagError(f"{self.path}: cannot read messages: {err}") from err
        cdr = self.kind != "ros1"
        return {n: RawTopic(n, self.topics[n], np.asarray(times[n], dtype=np.int64), datas[n], cdr)
                for n in names}

    def deserialize(self, raw: bytes, msgtype: str, cdr: bool = True):
        """One message as a rosbags object (slow; the fallback of the decoders)."""
        try:
            if self._reader is not None:
                return self._reader.deserialize(raw, msgtype)
            if cdr:
                return self._typestore.deserialize_cdr(raw, msgtype)
            return self._typestore.deserialize_ros1(raw, msgtype)
        except Exception as err:
            raise BagError(f"{self.path}: cannot decode a {msgtype} message: {err}") from err

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _sniff(path: Path) -> bytes:
    with open(path, "rb") as f:
        return f.read(16)


def _bag_files(path: Path) -> list[Path]:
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


def open_bag(path: str | Path) -> Bag:
    """Open any bag this package reads; raise :class:`BagError` with one line if it can't.

    rosbags' ``AnyReader`` first; an MCAP file it refuses (no summary, another profile) is
    salvaged with the ``mcap`` library's stream reader, with a warning if it was truncated.
    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if path.is_dir():
        files = _bag_files(path)
        if not files:
            raise BagError(f"{path}: not a bag (no metadata.yaml, .mcap or .db3 file in it)")
        empty = [f for f in files if f.stat().st_size == 0]
        if empty:
            raise BagError(f"{path}: empty storage file {empty[0].name}")
        target, kind = path, "rosbag2"
        if not (path / "metadata.yaml").is_file():
            if all(f.suffix == ".mcap" for f in files):
                return _salvage(path, files, reason="it has no metadata.yaml")
            target, kind = files[0], files[0].suffix.lstrip(".").replace("db3", "sqlite3")
    else:
        if path.stat().st_size == 0:
            raise BagError(f"{path}: empty file")
        head = _sniff(path)
        if head.startswith(MCAP_MAGIC):
            kind = "mcap"
        elif head.startswith(ROS1_MAGIC):
            kind = "ros1"
        elif head.startswith(SQLITE_MAGIC):
            kind = "sqlite3"
        else:
            raise BagError(f"{path}: not a bag (neither MCAP, ROS 1 bag nor sqlite3)")
        suffix = {"mcap": ".mcap", "ros1": ".bag", "sqlite3": ".db3"}[kind]
        if path.suffix != suffix:
            raise BagError(f"{path}: looks like a {kind} file; name it *{suffix} to read it")
        target, files = path, [path]
    reader = AnyReader([target])
    try:
        reader.open()
    except Exception as err:  # noqa: BLE001 - rosbags raises several kinds
        mcaps = [f for f in files if f.suffix == ".mcap"]
        if mcaps and len(mcaps) == len(files):
            return _salvage(path, mcaps, reason=f"rosbags refused it ({one_line(err)})")
        raise BagError(f"{path}: cannot open bag: {err}") from err
    topics, counts = {}, {}
    for conn in reader.connections:
        topics.setdefault(conn.topic, conn.msgtype)
        counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
    return Bag(path, kind, topics, counts, _reader=reader)


def scan_mcap(file: Path):
    """Records of an MCAP file in file order, as far as they can be read.

    Returns ``(records, complete, error)``: ``records`` are the mcap library's Header,
    Schema, Channel, Message and Metadata records (chunks broken up); ``complete`` is
    whether the footer was reached; ``error`` describes where reading stopped otherwise.
    """
    from mcap.records import Channel, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    records, complete, error = [], False, ""
    keep = (Header, Schema, Channel, Message, Metadata)
    size = file.stat().st_size
    with open(file, "rb") as f:
        reader = StreamReader(f, record_size_limit=max(size, 1))
        try:
            for record in reader.records:
                if isinstance(record, keep):
                    records.append(record)
            complete = True
        except Exception as err:  # noqa: BLE001 - truncation shows up as several kinds
            error = f"{type(err).__name__}: {one_line(err)}" if str(err) else type(err).__name__
    if not records or not isinstance(records[0], Header):
        raise BagError(f"{file}: not a readable MCAP file ({error or 'no header'})")
    return records, complete, error


def _salvage(path: Path, files: list[Path], *, reason: str) -> Bag:
    """Read MCAP files record by record (no index needed), as far as each goes."""
    from mcap.records import Channel, Message, Schema
    from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    types: dict = {}
    times: dict[str, list] = {}
    datas: dict[str, list] = {}
    topics: dict[str, str] = {}
    warnings: list[str] = []
    cut: list[str] = []
    truncated = False
    for file in files:
        records, complete, error = scan_mcap(file)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        last_ns = None
        for rec in records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
                if rec.encoding == "ros2msg" and rec.name not in types:
                    try:
                        types.update(get_types_from_msg(rec.data.decode(), rec.name))
                    except (TypesysError, UnicodeDecodeError) as err:
                        warnings.append(f"{file.name}: bad schema {rec.name}: {one_line(err)}")
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
                schema = schemas.get(rec.schema_id)
                topics.setdefault(rec.topic, schema.name if schema else "")
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                times.setdefault(ch.topic, []).append(rec.log_time)
                datas.setdefault(ch.topic, []).append(rec.data)
                last_ns = rec.log_time if last_ns is None else max(last_ns, rec.log_time)
        if not complete:
            truncated = True
            upto = "" if last_ns is None else f" up to log time {last_ns / 1e9:.3f} s"
            cut.append(f"{file} is truncated (recorder killed?); read "
                       f"{sum(1 for r in records if isinstance(r, Message))} messages{upto}; "
                       f"`dwmr repair {path}` rebuilds its index")
    live = bag_in_use(path, files) if truncated else None
    if live:
        # Not damaged: its recorder has not finished it (and repairing it would be wrong).
        read = sum(len(d) for d in datas.values())
        warnings.append(f"{path} is being recorded ({live}): read up to the last flush "
                        f"({read} messages)")
    else:
        warnings.extend(cut)
    if not truncated:
        warnings.append(f"{path}: read without index because {reason}")
    try:
        store.register(types)
    except TypesysError as err:
        warnings.append(f"{path}: message definitions do not register: {one_line(err)}")
    salvaged = {}
    for name, msgtype in topics.items():
        t = np.asarray(times.get(name, []), dtype=np.int64)
        data = datas.get(name, [])
        order = np.argsort(t, kind="stable")
        if t.size and np.any(np.diff(t) < 0):
            t, data = t[order], [data[i] for i in order]
        salvaged[name] = RawTopic(name, msgtype, t, data, True)
    counts = {n: len(r.data) for n, r in salvaged.items()}
    return Bag(path, "rosbag2" if path.is_dir() else "mcap", topics, counts, warnings,
               truncated, None, salvaged, store, live or "")


# ------------------------------------------------------------------------------ decoding

class PoseSeries(NamedTuple):
    """Planar poses over time: ``t_ns`` (int64), ``x``, ``y``, ``theta`` and, for odometry,
    the body twist ``v``, ``w`` (else ``None``). ``stamped``: times are header stamps."""

    t_ns: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    v: np.ndarray | None
    w: np.ndarray | None
    stamped: bool


class CmdSeries(NamedTuple):
    """Velocity commands over time: ``t_ns`` (int64), ``v`` (m/s), ``w`` (rad/s)."""

    t_ns: np.ndarray
    v: np.ndarray
    w: np.ndarray
    stamped: bool


def yaw_from_quaternion(qx, qy, qz, qw):
    """Heading (rotation about z) of unit quaternions, REP 103."""
    return np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


class _CdrColumns:
    """Read the same fields of many little-endian CDR messages at once with numpy.

    Positions are kept per message, so strings of different lengths are fine; alignment is
    relative to the end of the 4-byte encapsulation header, as in ROS 2's CDR (XCDR1).
    """

    def __init__(self, data: list) -> None:
        lengths = np.fromiter(map(len, data), dtype=np.int64, count=len(data))
        self.ends = np.cumsum(lengths)
        self.starts = self.ends - lengths
        self.buf = np.frombuffer(b"".join(data), dtype=np.uint8)
        if np.any(lengths < 4):
            raise ValueError("message shorter than its CDR header")
        # Encapsulation: 0x00 0x01 is CDR little endian (0x00 0x00 would be big endian).
        if np.any(self.buf[self.starts] != 0) or np.any(self.buf[self.starts + 1] != 1):
            raise ValueError("not little-endian CDR")
        self.base = self.starts + 4
        self.pos = self.base.copy()

    def align(self, n: int) -> None:
        self.pos = self.base + (self.pos - self.base + n - 1) // n * n

    def take(self, dtype: str, size: int, count: int = 1) -> np.ndarray:
        self.align(size)
        if np.any(self.pos + size * count > self.ends):
            raise ValueError("message too short for its type")
        idx = self.pos[:, None] + np.arange(size * count)
        values = self.buf[idx].view(dtype)          # (n, count)
        self.pos = self.pos + size * count
        return values

    def skip(self, size: int, count: int = 1) -> None:
        """Step over ``count`` primitives of ``size`` bytes without reading them."""
        self.align(size)
        self.pos = self.pos + size * count
        if np.any(self.pos > self.ends):
            raise ValueError("message too short for its type")

    def skip_string(self) -> None:
        n = self.take("<u4", 4)[:, 0].astype(np.int64)
        self.pos = self.pos + n
        if np.any(self.pos > self.ends):
            raise ValueError("string runs past the message")

    def stamp(self) -> np.ndarray:
        """``std_msgs/Header``: stamp (as int64 ns), then skip the frame id."""
        sec = self.take("<i4", 4)[:, 0].astype(np.int64)
        nsec = self.take("<u4", 4)[:, 0].astype(np.int64)
        self.skip_string()
        return sec * 1_000_000_000 + nsec


class _UniformColumns(_CdrColumns):
    """:class:`_CdrColumns` for messages that all have one length, hence one layout.

    For the types decoded here (fixed-size fields after the strings) equal lengths mean
    equal field offsets: the offsets come from the first message, and each field is cut
    from every message by slicing -- no copy of the whole data, no index arrays.
    """

    def __init__(self, data: list) -> None:
        self.data = data
        self.first = _CdrColumns(data[:1])

    def align(self, n: int) -> None:
        self.first.align(n)

    def take(self, dtype: str, size: int, count: int = 1) -> np.ndarray:
        self.first.align(size)
        a = int(self.first.pos[0])
        b = a + size * count
        if b > int(self.first.ends[0]):
            raise ValueError("message too short for its type")
        self.first.pos = self.first.pos + size * count
        return np.frombuffer(b"".join([d[a:b] for d in self.data]), dtype=dtype).reshape(
            len(self.data), count)

    def skip(self, size: int, count: int = 1) -> None:
        self.first.skip(size, count)

    def skip_string(self) -> None:
        self.first.skip_string()


def _columns(data: list) -> _CdrColumns:
    """A column reader: by slicing when all messages are as long as the first."""
    n = len(data[0])
    if all(len(d) == n for d in data):
        head = bytes(data[0][:2])
        if head == b"\x00\x01" and all(d[:2] == head for d in data):
            return _UniformColumns(data)
    return _CdrColumns(data)


def _fast_poses(raw: RawTopic) -> tuple:
    c = _columns(raw.data)
    kind = raw.msgtype
    v = w = None
    if kind == "nav_msgs/msg/Odometry":
        t = c.stamp()
        c.skip_string()                       # child_frame_id
        pose = c.take("<f8", 8, 7)            # position xyz, orientation xyzw
        c.skip(8, 36)                         # covariance
        twist = c.take("<f8", 8, 6)
        v, w = twist[:, 0].copy(), twist[:, 5].copy()
    elif kind in ("geometry_msgs/msg/PoseStamped",):
        t = c.stamp()
        pose = c.take("<f8", 8, 7)
    elif kind == "geometry_msgs/msg/PoseWithCovarianceStamped":
        t = c.stamp()
        pose = c.take("<f8", 8, 7)
    else:
        raise ValueError(f"no fast decoder for {kind}")
    return t, pose, v, w


def _slow_poses(raw: RawTopic, bag: Bag) -> tuple:
    n = len(raw.data)
    t = np.zeros(n, dtype=np.int64)
    pose = np.zeros((n, 7))
    v = w = None
    if raw.msgtype == "nav_msgs/msg/Odometry":
        v, w = np.zeros(n), np.zeros(n)
    for i, data in enumerate(raw.data):
        msg = bag.deserialize(data, raw.msgtype, raw.cdr)
        if raw.msgtype == "nav_msgs/msg/Odometry":
            p = msg.pose.pose
            v[i], w[i] = msg.twist.twist.linear.x, msg.twist.twist.angular.z
        elif raw.msgtype == "geometry_msgs/msg/PoseStamped":
            p = msg.pose
        elif raw.msgtype == "geometry_msgs/msg/PoseWithCovarianceStamped":
            p = msg.pose.pose
        else:
            raise BagError(f"topic {raw.name} has type {raw.msgtype}; expected nav_msgs/Odometry, "
                           "geometry_msgs/PoseStamped or PoseWithCovarianceStamped")
        t[i] = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        pose[i] = (p.position.x, p.position.y, p.position.z, p.orientation.x,
                   p.orientation.y, p.orientation.z, p.orientation.w)
    return t, pose, v, w


POSE_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped",
              "geometry_msgs/msg/PoseWithCovarianceStamped")
TWIST_TYPES = ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped")


def decode_poses(raw: RawTopic, bag: Bag, *, fast: bool = True) -> PoseSeries:
    """Poses of an Odometry / PoseStamped / PoseWithCovarianceStamped topic.

    Times are the header stamps, or the log times if no message carries a stamp.
    """
    if raw.msgtype not in POSE_TYPES:
        raise BagError(f"topic {raw.name} has type {raw.msgtype}; expected one of "
                       f"{', '.join(POSE_TYPES)}")
    if not raw.data:
        return PoseSeries(*(np.zeros(0),) * 4, None, None, False)
    try:
        if not (fast and raw.cdr):
            raise ValueError("slow path requested")
        t, pose, v, w = _fast_poses(raw)
    except ValueError:
        t, pose, v, w = _slow_poses(raw, bag)
    stamped = bool(np.any(t != 0))
    theta = yaw_from_quaternion(pose[:, 3], pose[:, 4], pose[:, 5], pose[:, 6])
    return PoseSeries(t if stamped else raw.log_ns.copy(), pose[:, 0].copy(), pose[:, 1].copy(),
                      theta, v, w, stamped)


def _fast_twists(raw: RawTopic) -> tuple:
    c = _columns(raw.data)
    stamped = raw.msgtype.endswith("TwistStamped")
    t = c.stamp() if stamped else np.zeros(len(raw.data), dtype=np.int64)
    twist = c.take("<f8", 8, 6)
    return t, twist[:, 0].copy(), twist[:, 5].copy()


def _slow_twists(raw: RawTopic, bag: Bag) -> tuple:
    n = len(raw.data)
    stamped = raw.msgtype.endswith("TwistStamped")
    t = np.zeros(n, dtype=np.int64)
    v, w = np.zeros(n), np.zeros(n)
    for i, data in enumerate(raw.data):
        msg = bag.deserialize(data, raw.msgtype, raw.cdr)
        if stamped:
            t[i] = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            msg = msg.twist
        v[i], w[i] = msg.linear.x, msg.angular.z
    return t, v, w


def decode_twists(raw: RawTopic, bag: Bag, *, fast: bool = True) -> CmdSeries:
    """Commands of a Twist (log times) or TwistStamped (header stamps) topic."""
    if raw.msgtype not in TWIST_TYPES:
        raise BagError(f"topic {raw.name} has type {raw.msgtype}; expected geometry_msgs/Twist "
                       "or TwistStamped")
    stamped_type = raw.msgtype.endswith("TwistStamped")
    if not raw.data:
        return CmdSeries(np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0), False)
    try:
        if not (fast and raw.cdr):
            raise ValueError("slow path requested")
        t, v, w = _fast_twists(raw)
    except ValueError:
        t, v, w = _slow_twists(raw, bag)
    stamped = stamped_type and bool(np.any(t != 0))
    return CmdSeries(t if stamped else raw.log_ns.copy(), v, w, stamped)


def decode_path(raw: RawTopic, bag: Bag, *, index: int = -1) -> PoseSeries:
    """A time-parameterised ``nav_msgs/Path`` (one message, the last by default).

    Each pose is due at its ``header.stamp``; if the first stamp is zero the stamps are
    relative to the message's reception (its log time), the package's convention.
    """
    if raw.msgtype != "nav_msgs/msg/Path":
        raise BagError(f"topic {raw.name} has type {raw.msgtype}; expected nav_msgs/Path")
    if not raw.data:
        raise BagError(f"topic {raw.name} has no messages")
    msg = bag.deserialize(raw.data[index], raw.msgtype, raw.cdr)
    n = len(msg.poses)
    if n < 2:
        raise BagError(f"the path on {raw.name} has {n} pose(s); need at least two")
    t = np.array([p.header.stamp.sec * 1_000_000_000 + p.header.stamp.nanosec
                  for p in msg.poses], dtype=np.int64)
    pose = np.array([(p.pose.position.x, p.pose.position.y, p.pose.orientation.x,
                      p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w)
                     for p in msg.poses])
    if t[0] == 0:
        t = t + int(raw.log_ns[index])
    theta = yaw_from_quaternion(pose[:, 2], pose[:, 3], pose[:, 4], pose[:, 5])
    return PoseSeries(t, pose[:, 0], pose[:, 1], theta, None, None, True)


STATE_TYPE = "std_msgs/msg/Float64MultiArray"
STATE_COLUMNS = ("t", "x_e", "v_cmd", "w_cmd", "odom_age")


def decode_controller_state(raw: RawTopic, bag: Bag, names=STATE_COLUMNS) -> dict:
    """Columns of the controller node's ``controller_state`` (``Float64MultiArray`` whose
    one dimension's label lists the field names), by name, as float arrays."""
    if raw.msgtype != STATE_TYPE:
        raise BagError(f"topic {raw.name} has type {raw.msgtype}; expected {STATE_TYPE}")
    rows = []
    for data in raw.data:
        msg = bag.deserialize(data, raw.msgtype, raw.cdr)
        if not msg.layout.dim:
            raise BagError(f"{raw.name}: a message without layout labels")
        labels = msg.layout.dim[0].label.split(",")
        missing = [n for n in names if n not in labels]
        if missing or len(labels) != len(msg.data):
            raise BagError(f"{raw.name}: labels {labels} lack {missing} or do not match the data")
        rows.append([msg.data[labels.index(n)] for n in names])
    a = np.array(rows, dtype=float).reshape(-1, len(names))
    return {n: a[:, i] for i, n in enumerate(names)}


__all__ = ["Bag", "BagError", "CmdSeries", "FileStats", "McapBagWriter", "MessageDefinition",
           "PoseSeries", "RECORDING_LOCK", "RawTopic", "TopicMeta", "bag_in_use", "bag_metadata",
           "decode_controller_state", "lock_holder", "open_for_writing",
           "decode_path", "decode_poses",
           "decode_twists", "message_definition", "open_bag", "qos_dict", "scan_mcap",
           "write_metadata", "yaw_from_quaternion"]
