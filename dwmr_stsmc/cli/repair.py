"""``dwmr repair BAG``: make a bag whole again after its recorder was killed.

A recorder killed by SIGKILL or a power loss leaves MCAP files without summary, index
and footer (and a ``metadata.yaml`` that predates the data). Each such file is read record
by record with the ``mcap`` library as far as it goes, rewritten with ``mcap.writer.Writer``
(schemas, channels, every complete message, metadata records) into a temporary file that
then replaces it; ``metadata.yaml`` is rebuilt from all files of the bag. Complete files
are left untouched. The result opens in rosbags' ``AnyReader``, the mcap tools and
``ros2 bag info``.

Two cases are not a killed recorder's, and their original is kept as ``<file>.orig``
beside the rewritten file, ``--backup`` or not: a file that ends in a valid footer but
cannot be read through (damaged in the middle, not cut short: the rewrite holds only what
comes before the damage), and a file with no complete message before the damage (the
rewrite is an empty bag; ``dwmr repair`` then fails, saying so).

A bag that is still being recorded is refused with one line, and nothing is touched: its
recording lock is held (this package's recorder, :data:`~dwmr_stsmc.bag.lock.RECORDING_LOCK`)
or a process has one of its files open for writing (any recorder; checked again before each
file is replaced). Rewriting it would replace the file under the recorder, and everything
recorded after would be lost. A lock left by a killed recorder is free: the bag is
repaired, holding the lock meanwhile, and the stale lock file removed.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

import yaml

from dwmr_stsmc.analysis.strict_json import dumps
from dwmr_stsmc.bag import (
    MCAP_MAGIC,
    RECORDING_LOCK,
    BagError,
    FileStats,
    TopicMeta,
    bag_files,
    lock_holder,
    open_for_writing,
    scan_mcap,
    write_metadata,
)


@dataclass
class FileRepair:
    """What repair found and did for one MCAP file."""

    file: str
    was_complete: bool
    messages: int
    rewritten: bool
    stopped_at: str = ""
    original: str = ""          # where the original was kept, if it was


def _qos_from_channel(metadata: dict) -> list:
    text = metadata.get("offered_qos_profiles", "")
    if not text:
        return []
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return []
    return value if isinstance(value, list) else []


def _rewrite(file: Path, records, *, backup: bool) -> None:
    from mcap.records import Channel, Header, Message, Metadata, Schema
    from mcap.writer import CompressionType, Writer

    tmp = file.with_name(file.name + ".repair")
    header = records[0]
    assert isinstance(header, Header)
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    with open(tmp, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.NONE)
        writer.start(profile=header.profile, library=header.library or "dwmr repair")
        for rec in records[1:]:
            if isinstance(rec, Schema):
                if rec.id not in schema_ids:
                    schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                if rec.id not in channel_ids:
                    channel_ids[rec.id] = writer.register_channel(
                        rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0),
                        dict(rec.metadata))
            elif isinstance(rec, Message):
                if rec.channel_id in channel_ids:
                    writer.add_message(channel_ids[rec.channel_id], rec.log_time, rec.data,
                                       rec.publish_time, rec.sequence)
            elif isinstance(rec, Metadata):
                writer.add_metadata(rec.name, dict(rec.metadata))
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())
    try:
        _refuse_if_written(file, [file])      # opened by a writer while this one was read
    except BagError:
        os.unlink(tmp)
        raise
    if backup:
        os.replace(file, file.with_name(file.name + ".orig"))
    os.replace(tmp, file)


def _stats(file: Path, records) -> tuple[FileStats, list[TopicMeta]]:
    from mcap.records import Channel, Message, Schema

    stats = FileStats(file.name)
    schemas: dict[int, Schema] = {}
    topics: dict[int, TopicMeta] = {}
    for rec in records:
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            schema = schemas.get(rec.schema_id)
            topics[rec.id] = TopicMeta(rec.topic, schema.name if schema else "",
                                       _qos_from_channel(rec.metadata),
                                       rec.metadata.get("topic_type_hash", ""),
                                       rec.message_encoding)
        elif isinstance(rec, Message) and rec.channel_id in topics:
            stats.add(topics[rec.channel_id].name, rec.log_time)
    for topic in topics.values():
        stats.counts.setdefault(topic.name, 0)
    return stats, list(topics.values())


def _refuse_if_written(bag: Path, files) -> None:
    """:class:`BagError` if a process has one of ``files`` open for writing."""
    writers = open_for_writing(files)
    if writers:
        pid, file = writers[0]
        raise BagError(f"{bag} is being recorded (pid {pid} has {file.name} open for "
                       "writing): stop the recorder first")


def repair_bag(path: str | Path, *, backup: bool = False) -> list[FileRepair]:
    """Repair a bag directory or a single ``.mcap`` file in place; return what was done.

    :class:`BagError` (and nothing touched) if it is being recorded (see the module doc).
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    files = bag_files(path) if path.is_dir() else [path]
    files = [f for f in files if f.suffix == ".mcap"]
    if not files:
        raise BagError(f"{path}: no MCAP file to repair (only MCAP bags can be repaired)")
    bag_dir = path if path.is_dir() else path.parent
    holder, lock = lock_holder(bag_dir, exclusive=True)
    if holder:
        raise BagError(f"{path} is being recorded ({holder} holds its lock): stop the recorder "
                       "first")
    try:
        _refuse_if_written(path, [*files, *bag_dir.glob("*.db3")])
        report = _repair(path, files, backup=backup)
        if lock is not None:      # a killed recorder's: the bag is whole now
            try:
                os.unlink(bag_dir / RECORDING_LOCK)
            except OSError:
                pass              # harmless: nobody holds it
    finally:
        if lock is not None:
            os.close(lock)
    return report


def _repair(path: Path, files: list[Path], *, backup: bool) -> list[FileRepair]:
    report: list[FileRepair] = []
    all_stats: list[FileStats] = []
    all_topics: dict[str, TopicMeta] = {}
    for file in files:
        if file.stat().st_size == 0:
            raise BagError(f"{file}: empty file, nothing to recover")
        records, complete, error = scan_mcap(file)
        stats, topics = _stats(file, records)
        original = ""
        if not complete:
            keep = backup or stats.count == 0 or _ends_in_footer(file)
            _rewrite(file, records, backup=keep)
            original = file.name + ".orig" if keep else ""
        report.append(FileRepair(file.name, complete, stats.count, not complete, error,
                                 original))
        all_stats.append(stats)
        for topic in topics:
            all_topics.setdefault(topic.name, topic)
    if path.is_dir():
        custom = None
        meta = path / "metadata.yaml"
        if meta.is_file():
            try:
                custom = yaml.safe_load(meta.read_text(encoding="utf-8"))[
                    "rosbag2_bagfile_information"].get("custom_data")
            except (yaml.YAMLError, KeyError, TypeError, AttributeError):
                custom = None
        custom = dict(custom or {})
        if any(r.rewritten for r in report):
            custom["dwmr_repaired"] = ",".join(r.file for r in report if r.rewritten)
        kept = meta.with_name(meta.name + ".orig")
        if meta.is_file() and any(r.original for r in report) and not kept.exists():
            os.replace(meta, kept)      # with the originals it describes
        write_metadata(path, all_stats, list(all_topics.values()), custom_data=custom)
    return report


def _ends_in_footer(file: Path) -> bool:
    """Whether ``file`` ends like a finished MCAP file (its closing magic)."""
    with open(file, "rb") as f:
        f.seek(max(file.stat().st_size - len(MCAP_MAGIC), 0))
        return f.read() == MCAP_MAGIC


def hopeless(report: list[FileRepair]) -> list[FileRepair]:
    """The files of a report that were damaged before their first complete message."""
    return [r for r in report if r.rewritten and r.messages == 0]


def add_arguments(parser) -> None:
    parser.add_argument("bag", help="bag directory or .mcap file whose recorder was killed")
    parser.add_argument("--backup", action="store_true",
                        help="keep each rewritten file's original as <file>.orig")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args) -> int:
    report = repair_bag(args.bag, backup=args.backup)
    lost = hopeless(report)
    if args.json:
        print(dumps({"bag": str(args.bag), "files": [asdict(r) for r in report]}, indent=2))
    else:
        for r in report:
            if r.rewritten:
                kept = f"; the original is kept as {r.original}" if r.original else ""
                print(f"{r.file}: truncated or damaged ({r.stopped_at or 'no footer'}); "
                      f"rewrote {r.messages} messages with summary and index{kept}")
            else:
                print(f"{r.file}: complete, {r.messages} messages, left as is")
        if Path(args.bag).is_dir():
            print(f"{Path(args.bag) / 'metadata.yaml'}: rebuilt")
    if lost:
        r = lost[0]
        raise BagError(f"{r.file}: nothing recovered, damaged before its first complete "
                       f"message ({r.stopped_at}); the original is kept as {r.original}")
    return 0
