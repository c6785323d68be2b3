"""Writing bags: :class:`McapBagWriter`, a rosbag2 directory of MCAP files (``mcap`` library).

``metadata.yaml`` beside ``<name>_0.mcap``, ``<name>_1.mcap`` ... when split; the MCAP
files use the ``ros2`` profile, ``ros2msg`` schemas (:mod:`.definitions`) and CDR
messages, stored as the bytes received (no serializer of this package). Every
:meth:`McapBagWriter.flush` closes the chunk in progress, writes it and fsyncs the file,
so a SIGKILL or a power loss loses only what came after. The bag's recording lock
(:mod:`.lock`) is held from the directory's creation to ``close()``.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import yaml

from dwmr_stsmc.bag.definitions import MessageDefinition, message_definition
from dwmr_stsmc.bag.errors import BagError
from dwmr_stsmc.bag.lock import recording_lock, release_recording_lock
from dwmr_stsmc.bag.metadata import FileStats, TopicMeta, bag_metadata, write_metadata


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
    (:data:`.lock.RECORDING_LOCK`, :func:`.lock.recording_lock`): ``dwmr repair`` refuses
    the bag and ``dwmr eval`` says it is being recorded.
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

