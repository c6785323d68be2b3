"""Playing a bag back: which messages go out, on which topics, with which QoS, and when.

The half of ``dwmr play`` that needs no ROS (:mod:`dwmr_stsmc.ros.player` publishes).
:func:`load_playlist` reads the messages of the topics asked for -- from every bag kind
:func:`.reader.open_bag` opens, a truncated MCAP file as far as it goes -- in log-time order,
as the recorded bytes:

- **ROS 2 bags** (rosbag2 MCAP or sqlite3, a bare ``.mcap``): the CDR bytes as recorded;
- **ROS 1 bags** (a RosAria ``.bag``): each message converted to CDR of its ROS 2 (Jazzy)
  type by rosbags (:func:`ros1_converter`: a byte-level copy where the wire formats agree,
  ``nav_msgs/Odometry``, ``geometry_msgs/Twist``, ... with the header's ``seq`` dropped, a
  field-by-field migration where they differ, ``tf/tfMessage`` renamed to
  ``tf2_msgs/TFMessage``); a topic whose type has no ROS 2 counterpart in rosbags' Jazzy
  store is left out and named in :attr:`Playlist.skipped`.

QoS (:func:`play_qos`, the rule of ``ros2 bag play``): a topic is played reliable unless one
of its recorded publishers offered best effort, and transient-local (latched) only when all
of them offered it; ROS 1 latched connections are transient-local. The depth is the
player's: what a late subscriber of a latched topic gets (the recorded depth, at least 1),
:data:`PLAY_DEPTH` for the others. Messages of a latched topic logged before ``--start``
are not lost: the last one goes out first, at the start of the window, as a subscriber
joining the recording then would have received it.

Time (:func:`timeline`): each message at its log time (or with ``header_time`` at its
header stamp, where it has one: :func:`load_playlist`); with a clock period, ``/clock``
events every period of bag time from the first message and at each message's log time
before the message (when it is later than the last clock), so a node on ``use_sim_time``
sees the message's time when the message arrives. All times are integer nanoseconds, and
every time that follows from an option (``--start``, ``--duration``, the clock period) is
checked to lie in the bag or in int64 before it is made one (:data:`MAX_NS`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from functools import partial
from typing import NamedTuple

import numpy as np

from dwmr_stsmc.bag.errors import BagError
from dwmr_stsmc.bag.reader import Bag, describe_topics, open_bag
from dwmr_stsmc.core.errors import ConfigError

PLAY_DEPTH = 1000          # history of a volatile topic's publisher
DEFAULT_CLOCK_HZ = 100.0   # /clock every 10 ms of bag time (``--clock`` without a value)
MAX_NS = 2**63 - 1         # the longest time in int64 nanoseconds (292 years)
_NAME = re.compile(r"^[~/A-Za-z_{][A-Za-z0-9_/{}~]*$")


class PlayQos(NamedTuple):
    """How a topic is published: reliable or best effort, latched or not, history depth."""

    reliable: bool
    transient_local: bool
    depth: int

    def __str__(self) -> str:
        return (f"{'reliable' if self.reliable else 'best effort'}, "
                f"{'transient-local' if self.transient_local else 'volatile'}, depth {self.depth}")


class PlayTopic(NamedTuple):
    """A topic played: its name in the bag, the name it is published as (``--remap``), the
    ROS 2 type of the bytes published, its QoS, and its type in the bag (a ROS 1 type for a
    converted topic)."""

    name: str
    out: str
    msgtype: str
    qos: PlayQos
    recorded_type: str


def play_qos(profiles) -> PlayQos:
    """The QoS a topic is played with, from the profiles its publishers offered (dicts as in
    ``metadata.yaml``; see the module docstring)."""
    profiles = list(profiles or [])
    reliable = not any(str(p.get("reliability", "")).lower() == "best_effort" for p in profiles)
    latched = bool(profiles) and all(str(p.get("durability", "")).lower() == "transient_local"
                                     for p in profiles)
    if latched:
        depths = [int(p.get("depth") or 0) for p in profiles
                  if str(p.get("history", "")).lower() == "keep_last"]
        return PlayQos(reliable, True, max([1, *depths]))
    return PlayQos(reliable, False, PLAY_DEPTH)


@dataclass
class Playlist:
    """The messages to play, in order: ``log_ns`` (int64, non-decreasing), ``topic`` (index
    into :attr:`topics`) and ``data`` (bytes) per message.

    ``bag_start_ns`` / ``bag_end_ns`` span the whole bag (``--start`` counts from the
    first); ``start_ns`` / ``end_ns`` the window played, to its last message;
    ``window_end_ns`` the end of the window asked for (the bag's last message, or
    ``--start`` + ``--duration``), where a pass of ``--loop`` ends. ``skipped``: topics
    left out, and why; ``latched_first``: latched messages from before the window, played
    first.
    """

    path: str
    kind: str
    topics: list
    log_ns: np.ndarray
    topic: np.ndarray
    data: list
    bag_start_ns: int
    bag_end_ns: int
    start_ns: int
    end_ns: int
    window_end_ns: int
    skipped: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    truncated: bool = False
    latched_first: int = 0

    def __len__(self) -> int:
        return len(self.data)

    def counts(self) -> dict[str, int]:
        """Messages per topic (by the name in the bag)."""
        n = np.bincount(self.topic, minlength=len(self.topics))
        return {t.name: int(n[i]) for i, t in enumerate(self.topics)}

    def drop(self, names, reason: str) -> "Playlist":
        """The playlist without the topics ``names`` (named in :attr:`skipped`)."""
        names = set(names)
        if not names:
            return self
        keep_topics = [t for t in self.topics if t.name not in names]
        new_index = np.full(len(self.topics), -1, dtype=np.int64)
        for i, t in enumerate(self.topics):
            if t.name not in names:
                new_index[i] = len([u for u in self.topics[:i] if u.name not in names])
        mask = new_index[self.topic] >= 0
        idx = np.flatnonzero(mask)
        skipped = dict(self.skipped)
        skipped.update({t.name: reason.format(type=t.msgtype) for t in self.topics
                        if t.name in names})
        return replace(self, topics=keep_topics, log_ns=self.log_ns[idx],
                       topic=new_index[self.topic[idx]], data=[self.data[i] for i in idx],
                       skipped=skipped,
                       latched_first=int(np.count_nonzero(mask[:self.latched_first])))


def parse_remap(text: str) -> tuple[str, str]:
    """``FROM:=TO`` as ``(FROM, TO)``; :class:`ConfigError` (one line) otherwise."""
    src, sep, dst = str(text).partition(":=")
    src, dst = src.strip(), dst.strip()
    if not sep or not src or not dst:
        raise ConfigError(f"--remap needs FROM:=TO, got {text!r}")
    if not _NAME.match(dst) or "//" in dst or (dst.endswith("/") and dst != "/"):
        raise ConfigError(f"--remap {text}: {dst!r} is not a valid topic name")
    return src, dst


def bag_topic(bag: Bag, name: str) -> str | None:
    """The bag's topic ``name`` (given with or without its leading slash), or None."""
    for candidate in (name, "/" + name.lstrip("/")):
        if candidate in bag.topics:
            return candidate
    return None


def ros1_converter(bag: Bag, msgtype: str, store, cache: dict):
    """``(ros2_type, convert)`` for a ROS 1 type of ``bag``: ``convert(bytes) -> CDR bytes``
    of the ROS 2 (Jazzy) type in ``store``; ``(None, reason)`` where rosbags knows no ROS 2
    type for it."""
    from rosbags.convert.converter import STATIC_MSGTYPE_RENAMES, is_same_wireformat, migrate_bytes

    target = STATIC_MSGTYPE_RENAMES.get(msgtype, msgtype)
    if target not in store.fielddefs:
        return None, f"no ROS 2 type {target} in rosbags' Jazzy store"
    src = bag.typestore
    try:
        same = is_same_wireformat(src, store, msgtype, target)
    except (KeyError, TypeError, AssertionError) as err:
        return None, f"its definition does not match ROS 2's {target} ({err})"
    if same:
        return target, partial(store.ros1_to_cdr, typename=target)
    return target, partial(migrate_bytes, src, store, msgtype, target, cache, src_is2=False,
                           dst_is2=True)


def jazzy_store():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _seconds(value, what: str, *, positive: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0 or (positive and v == 0):
        raise ConfigError(f"{what} must be {'> 0' if positive else '>= 0'} s, got {value}")
    return v


def clock_period_ns(hz: float) -> int:
    """The ``/clock`` period of ``--clock HZ`` in ns (0 for none); :class:`ConfigError`
    (one line) for a rate that is not one or whose period is not a whole number of ns
    that int64 holds."""
    hz = float(hz)
    if not (math.isfinite(hz) and hz >= 0):
        raise ConfigError(f"--clock must be a finite rate >= 0 Hz, got {hz:g}")
    if hz == 0:
        return 0
    period = 1e9 / hz
    if period < 1:
        raise ConfigError(f"--clock {hz:g} Hz is more than one message a nanosecond")
    if period > MAX_NS:
        raise ConfigError(f"--clock {hz:g} Hz is less than one message in 292 years "
                          "(the longest period the player times)")
    return int(round(period))


def has_header(store, msgtype: str) -> bool:
    """Whether ``msgtype`` starts with a ``std_msgs/Header`` (its stamp then lies at bytes
    4 to 12 of the CDR: after the encapsulation, int32 seconds and uint32 nanoseconds)."""
    fields = store.fielddefs.get(msgtype)
    if not fields or not fields[1]:
        return False
    name, desc = fields[1][0]
    return name == "header" and desc[0].name == "NAME" and desc[1] == "std_msgs/msg/Header"


def header_stamps(data: list) -> np.ndarray:
    """The header stamps (int64 ns) of CDR messages that start with a ``std_msgs/Header``;
    0 for one too short to hold it."""
    heads = b"".join(d[4:12] if len(d) >= 12 else bytes(8) for d in data)
    a = np.frombuffer(heads, dtype=np.dtype([("sec", "<i4"), ("nsec", "<u4")]))
    return a["sec"].astype(np.int64) * 1_000_000_000 + a["nsec"].astype(np.int64)


def load_playlist(path, *, topics=None, start: float = 0.0, duration: float | None = None,
                  remap=None, exclude_types=(), header_time: bool = False) -> Playlist:
    """The messages of the bag at ``path`` to play (see the module docstring).

    ``topics``: names to play (all if None; an unknown one is a :class:`BagError` naming the
    bag's topics); ``start`` / ``duration``: the window, s from the bag's first message;
    ``remap``: ``{bag name: published name}`` (or ``FROM:=TO`` texts); ``header_time``:
    time each message that has a header by its stamp (a stamp of 0: by its log time), not
    by its log time -- for a bag recorded on sim time, whose log times are the recorder's
    clock when it took the message, which can lag the stamps by tenths of a second. Raises
    :class:`BagError` for a missing, empty or corrupt bag and :class:`ConfigError` for bad
    options, each in one line.
    """
    start = _seconds(start, "--start")
    if duration is not None:
        duration = _seconds(duration, "--duration", positive=True)
    if isinstance(remap, dict):
        pairs = list(remap.items())
    else:
        pairs = [parse_remap(r) for r in (remap or [])]
    with open_bag(path) as bag:
        warnings = list(bag.warnings)
        if topics:
            names = []
            for t in topics:
                found = bag_topic(bag, t)
                if found is None:
                    raise BagError(f"{path}: no topic {t}; the bag has: {describe_topics(bag)}")
                names.append(found)
            names = list(dict.fromkeys(names))
        else:
            names = list(bag.topics)
        out = {n: n for n in names}
        for src, dst in pairs:
            found = bag_topic(bag, src)
            if found is None:
                raise BagError(f"{path}: --remap {src}:={dst}: no topic {src}; the bag has: "
                               f"{describe_topics(bag)}")
            if found in out:
                out[found] = dst if dst.startswith(("/", "~")) else "/" + dst
        skipped: dict[str, str] = {}
        bag_start, bag_end = bag.span_ns()
        raw = bag.read(names) if names else {}
        ros1 = bag.kind == "ros1"
        store = jazzy_store() if (ros1 or header_time) else None
        cache: dict = {}
        play_topics, times, datas = [], [], []
        for name in names:
            r = raw[name]
            msgtype = r.msgtype
            if msgtype in exclude_types:
                skipped[name] = f"{msgtype} is not played"
                continue
            data = r.data
            if ros1:
                target, convert = ros1_converter(bag, msgtype, store, cache)
                if target is None:
                    skipped[name] = f"{msgtype}: {convert}"
                    continue
                try:
                    data = [bytes(convert(d)) for d in data]
                except Exception as err:  # noqa: BLE001 - rosbags raises several kinds
                    raise BagError(f"{path}: cannot convert a {msgtype} message on {name} "
                                   f"to ROS 2: {err}") from err
                msgtype = target
            else:
                data = [d if type(d) is bytes else bytes(d) for d in data]
            play_topics.append(PlayTopic(name, out[name], msgtype,
                                         play_qos(bag.qos.get(name)), r.msgtype))
            t = np.asarray(r.log_ns, dtype=np.int64)
            if header_time and data and (has_header(store, msgtype)
                                         or has_header(bag.typestore, msgtype)):
                stamps = header_stamps(data)
                t = np.where(stamps != 0, stamps, t)
            times.append(t)
            datas.append(data)
        kind, truncated = bag.kind, bag.truncated
    if not play_topics:
        why = "; ".join(f"{n} ({w})" for n, w in skipped.items()) or describe_topics(bag)
        raise BagError(f"{path}: nothing to play: {why}")
    log = np.concatenate(times) if times else np.zeros(0, dtype=np.int64)
    index = np.concatenate([np.full(t.size, i, dtype=np.int64) for i, t in enumerate(times)])
    flat = [d for ds in datas for d in ds]
    order = np.argsort(log, kind="stable")   # equal times: in the order of the bag's topics
    log, index = log[order], index[order]
    if (header_time or not bag_start) and log.size:
        bag_start, bag_end = int(log[0]), int(log[-1])
    # The window in ns, made of the options only where it lies in the bag: a start or a
    # duration beyond its end (1e300 s) is the bag's end, not an int64 overflow.
    span_ns = bag_end - bag_start
    lo_ns = bag_start + int(round(start * 1e9)) if start * 1e9 <= span_ns else bag_end + 1
    hi_ns = (bag_end if duration is None or duration * 1e9 >= bag_end - lo_ns
             else lo_ns + int(round(duration * 1e9)))
    lo, hi = np.searchsorted(log, lo_ns, side="left"), np.searchsorted(log, hi_ns, side="right")
    if hi <= lo:
        span = (bag_end - bag_start) * 1e-9
        raise BagError(f"{path}: no message to play between {start:g} s and "
                       f"{'the end' if duration is None else f'{start + duration:g} s'} "
                       f"(the bag spans {span:.3f} s)")
    # The last message of each latched topic before the window goes out first.
    first = []
    for i, t in enumerate(play_topics):
        if t.qos.transient_local:
            before = np.flatnonzero(index[:lo] == i)
            if before.size:
                first.append(int(before[-1]))
    sel = np.concatenate([np.asarray(sorted(first), dtype=np.int64),
                          np.arange(lo, hi, dtype=np.int64)])
    log_sel = log[sel].copy()
    log_sel[:len(first)] = lo_ns
    return Playlist(str(path), kind, play_topics, log_sel, index[sel],
                    [flat[order[j]] for j in sel], bag_start, bag_end, lo_ns,
                    int(log[hi - 1]), hi_ns, skipped, warnings, truncated, len(first))


def timeline(log_ns: np.ndarray, clock_period_ns: int = 0, end_ns: int | None = None):
    """``(bag_ns, i)`` in the order to publish: message ``i`` at its log time and, with
    ``clock_period_ns`` > 0, clock events (``i == -1``) every period from the first message
    and at each message's time before it (see the module docstring); with ``end_ns``,
    clock events go on after the last message up to it (a pass of ``--loop`` lasts to the
    window's end, and the clock keeps going meanwhile)."""
    n = len(log_ns)
    if n == 0:
        return
    if clock_period_ns <= 0:
        for i in range(n):
            yield int(log_ns[i]), i
        return
    period = int(clock_period_ns)
    grid = int(log_ns[0])
    last = None
    for i in range(n):
        t = int(log_ns[i])
        while grid < t:
            if last is None or grid > last:
                yield grid, -1
                last = grid
            grid += period
        if last is None or t > last:
            yield t, -1
            last = t
        if grid <= t:
            grid += period * ((t - grid) // period + 1)
        yield t, i
    if end_ns is not None:
        while grid < end_ns:
            yield grid, -1
            grid += period
        if end_ns > last:
            yield int(end_ns), -1


__all__ = ["DEFAULT_CLOCK_HZ", "MAX_NS", "PLAY_DEPTH", "PlayQos", "PlayTopic", "Playlist",
           "bag_topic", "clock_period_ns", "describe_topics", "has_header", "header_stamps",
           "load_playlist", "parse_remap", "play_qos", "ros1_converter", "timeline"]
