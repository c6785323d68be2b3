"""Reading bags: :func:`open_bag` for every bag kind, salvage of MCAP files cut short.

rosbags' ``AnyReader`` for rosbag2 directories (MCAP, sqlite3), single ``.mcap`` /
``.db3`` files and ROS 1 ``.bag`` files; an MCAP file without summary (recorder killed)
is salvaged record by record with the ``mcap`` library's ``StreamReader``
(:func:`scan_mcap`) as far as it goes, and the bag says so in :attr:`Bag.warnings` (as
truncated, or as being recorded when :func:`.lock.bag_in_use`). A :class:`Bag` hands out
the raw messages of topics (:class:`RawTopic`); :mod:`.decode` turns them into arrays;
:func:`describe_topics` says what a bag holds, in the error messages of every command.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from dwmr_stsmc.bag.errors import BagError, one_line
from dwmr_stsmc.bag.lock import bag_in_use
from dwmr_stsmc.bag.metadata import LATCHED, bag_files, qos_from_rosbags

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS1_MAGIC = b"#ROSBAG"
SQLITE_MAGIC = b"SQLite format 3\x00"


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
    qos: dict = field(default_factory=dict)   # name -> offered profiles (metadata.qos_dict)

    @property
    def typestore(self):
        """rosbags' type store of the bag's own message definitions (ROS 1 ones for a ROS 1
        bag): what :meth:`deserialize` uses."""
        return self._reader.typestore if self._reader is not None else self._typestore

    def span_ns(self) -> tuple[int, int]:
        """Log times of the bag's first and last message, ns (``(0, 0)`` if it has none)."""
        if self._salvaged is not None:
            times = [r.log_ns for r in self._salvaged.values() if r.log_ns.size]
            if not times:
                return 0, 0
            return (min(int(t[0]) for t in times), max(int(t[-1]) for t in times))
        if not any(self.counts.values()):
            return 0, 0
        # rosbags' end_time is one past the last message's log time.
        return int(self._reader.start_time), int(self._reader.end_time) - 1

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


def describe_topics(bag: Bag) -> str:
    """The bag's topics with their types and counts, for an error message; for a bag
    without any, why (being recorded, or cut short before anything could be read)."""
    if not bag.topics:
        if bag.being_recorded:
            return "no topics yet (it is being recorded: nothing flushed so far)"
        return "no topics at all" + (" (it is cut short before its first complete chunk; "
                                     "nothing could be read)" if bag.truncated else "")
    return ", ".join(f"{n} [{t.split('/')[-1]}, {bag.counts.get(n, 0)}]"
                     for n, t in sorted(bag.topics.items()))


def _sniff(path: Path) -> bytes:
    with open(path, "rb") as f:
        return f.read(16)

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
        files = bag_files(path)
        if not files and (path / "metadata.yaml").is_file():
            raise BagError(f"{path}: no storage file: it has a metadata.yaml but no .mcap or "
                           ".db3 file")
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
    topics, counts, qos = {}, {}, {}
    for conn in reader.connections:
        topics.setdefault(conn.topic, conn.msgtype)
        counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
        qos.setdefault(conn.topic, []).extend(_offered_qos(conn.ext))
    return Bag(path, kind, topics, counts, _reader=reader, qos=qos)


def _offered_qos(ext) -> list[dict]:
    """The QoS a connection was offered with: rosbag2's recorded profiles, or for a ROS 1
    connection one latched profile if it was latched."""
    profiles = getattr(ext, "offered_qos_profiles", None)
    if profiles is not None:
        return [qos_from_rosbags(p) for p in profiles]
    return [dict(LATCHED)] if getattr(ext, "latching", None) else []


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
    from rosbags.rosbag2.metadata import parse_qos
    from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    types: dict = {}
    times: dict[str, list] = {}
    datas: dict[str, list] = {}
    topics: dict[str, str] = {}
    qos: dict[str, list] = {}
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
                if rec.topic not in qos:      # (each file of a split bag repeats it)
                    try:
                        profiles = parse_qos(rec.metadata.get("offered_qos_profiles", ""))
                    except Exception:  # noqa: BLE001 - unreadable QoS: the defaults
                        profiles = []
                    qos[rec.topic] = [qos_from_rosbags(p) for p in profiles]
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
               truncated, None, salvaged, store, live or "", qos)

