"""The clock of ``dwmr replay --node``: when the node's timer fires, which odometry is due,
and shifting a recording's time so that its ticks meet the node's timer.

Pure (numpy, and rosbags for a Path's stamps); :mod:`dwmr_stsmc.analysis.replay.node` drives
the node with it. A node on ``use_sim_time`` creates its timer at time 0, so the timer is
due on the multiples of its period (:func:`timer_fires`). A recording made in sim time by
this package's nodes has its ticks there too. A recording made on wall time (on the robot)
has its ticks wherever its timer started, some time after each due instant: its time is then
shifted by less than one period (:func:`tick_shift`) so that the node's due instants fall
where the recorded timer's did, and every stamp the node sees -- odometry headers, an absolute
reference Path, ``/clock`` -- moves by the same integer nanoseconds
(:func:`shift_inputs`). The node computes only with differences of times (the error of
(10) at ``t - t_start``, ``dt`` between ticks, the odometry's age), so the shift changes
none of its commands.
"""

from __future__ import annotations

import struct

import numpy as np

# How far after the node's timer instants the shifted ticks' phases may start (the best is
# taken): a little (a tick is never early) to a few ms (a system clock that stepped back).
SHIFT_MARGINS_NS = (1_000_000, 100_000, 500_000, 2_000_000, 4_000_000)
MAX_CANDIDATE_PHASES = 256


def timer_fires(clocks_ns, period_ns: int, created_ns: int = 0) -> np.ndarray:
    """How often a node's ``period_ns`` timer on ROS time fires at each ``/clock`` value of
    ``clocks_ns`` (in the order published), as rcl's timer does: created at ``created_ns``
    (0 for a node on ``use_sim_time`` before any ``/clock``), next due one period later;
    ready once the clock has reached its due instant; each call moves that instant on by
    one period, and when the clock is further ahead, to the first period boundary at or
    after the clock (``rcl_timer_call``) -- at which it is ready again at once (counted
    twice); a clock that goes back before the last call restarts it, due one period after
    the new time (rcl's time-jump callback)."""
    period = int(period_ns)
    due = int(created_ns) + period
    last = int(created_ns)
    out = np.zeros(len(clocks_ns), dtype=np.int64)
    for k, c in enumerate(clocks_ns):
        c = int(c)
        if c < last:                  # the clock went back: the timer starts over from it
            due, last = c + period, c
        while c >= due:
            out[k] += 1
            last = c
            due += period
            if due < c:
                due += (1 + (c - due - 1) // period) * period
    return out


def odometry_due(ticks_ns: np.ndarray, odom_age_s: np.ndarray | None) -> np.ndarray:
    """For each tick, the newest odometry stamp the recorded node had used by then:
    ``t_k - odom_age_k`` where the age is recorded, else ``t_k``; never going back."""
    due = np.asarray(ticks_ns, dtype=np.int64).copy()
    if odom_age_s is not None:
        age = np.asarray(odom_age_s, dtype=float)
        ok = np.isfinite(age)
        due[ok] = due[ok] - np.round(age[ok] * 1e9).astype(np.int64)
    return np.maximum.accumulate(due) if due.size else due


def tick_shift(ticks_ns, period_ns: int) -> int:
    """The shift (ns, ``0 <= shift < period``) to take off every time of a recording so that
    the node's timer fires once at each of its ticks: 0 when it does as they are.

    The node's timer fires once at each tick exactly when consecutive ticks lie in
    consecutive-or-later periods of its grid (the multiples of the period, after the shift):
    after firing in one period it is next due at the start of the following one
    (:func:`timer_fires`). The recorded node's own grid has that property (its ticks are
    never early, and its timer skips what it missed), so the shift sought puts the node's
    grid on it: a period boundary just before some tick. Candidates are, first, the start of
    the cluster the ticks' phases form (a little late, all of them), then each tick's phase
    (at most :data:`MAX_CANDIDATE_PHASES`), each minus each of :data:`SHIFT_MARGINS_NS`; the
    first with no two ticks in one period wins, or the one with the fewest."""
    ticks = np.asarray(ticks_ns, dtype=np.int64)
    period = int(period_ns)

    def shared(shift: int) -> int:
        slots = np.floor_divide(ticks - shift, period)
        return int(np.count_nonzero(np.diff(slots) <= 0))

    if ticks.size < 2 or shared(0) == 0:
        return 0
    phases = np.unique(ticks % period)
    # First where the phases' cluster starts (after the widest gap between them): the
    # recorded grid when the ticks were a little late; then every phase.
    gaps = np.diff(np.concatenate((phases, [phases[0] + period])))
    first = int(phases[(int(np.argmax(gaps)) + 1) % phases.size])
    if phases.size > MAX_CANDIDATE_PHASES:
        phases = phases[np.linspace(0, phases.size - 1, MAX_CANDIDATE_PHASES).astype(int)]
    best, fewest = 0, shared(0)
    for phase in [first, *phases.tolist()]:
        for margin in SHIFT_MARGINS_NS:
            shift = (phase - margin) % period
            n = shared(shift)
            if n < fewest:
                best, fewest = shift, n
                if n == 0:
                    return best
    return best


def shift_stamp(data: bytes, shift_ns: int) -> bytes:
    """A CDR message that starts with a ``std_msgs/Header`` with its stamp moved back by
    ``shift_ns`` (a zero stamp, "no time", is left alone)."""
    sec, nsec = struct.unpack_from("<iI", data, 4)
    t = sec * 1_000_000_000 + nsec
    if t == 0 or shift_ns == 0:
        return data
    out = bytearray(data)
    struct.pack_into("<iI", out, 4, *divmod(t - shift_ns, 1_000_000_000))
    return bytes(out)


def shift_path(data: bytes, shift_ns: int) -> bytes:
    """A serialized ``nav_msgs/Path`` with its absolute stamps moved back by ``shift_ns``;
    a relative one (first pose stamped 0) is left alone."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    msg = store.deserialize_cdr(data, "nav_msgs/msg/Path")
    if shift_ns == 0 or not msg.poses or _ns(msg.poses[0].header.stamp) == 0:
        return data
    T = store.types["builtin_interfaces/msg/Time"]

    def moved(stamp):
        t = _ns(stamp)
        return stamp if t == 0 else T(*divmod(t - shift_ns, 1_000_000_000))

    msg.header.stamp = moved(msg.header.stamp)
    for pose in msg.poses:
        pose.header.stamp = moved(pose.header.stamp)
    return bytes(store.serialize_cdr(msg, "nav_msgs/msg/Path", little_endian=True))


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def shift_inputs(inputs: dict, shift_ns: int) -> dict:
    """The lockstep's inputs (``ticks``, ``due``, ``odom_stamps``, ``odom_data``,
    ``ref_log``, ``ref_data``) with every time moved back by ``shift_ns``."""
    if shift_ns == 0:
        return dict(inputs)
    out = dict(inputs)
    for key in ("ticks", "due", "odom_stamps", "ref_log"):
        out[key] = np.asarray(inputs[key], dtype=np.int64) - shift_ns
    out["odom_data"] = [shift_stamp(d, shift_ns) for d in inputs["odom_data"]]
    out["ref_data"] = [shift_path(d, shift_ns) for d in inputs["ref_data"]]
    if inputs.get("recorded_age") is not None:
        out["recorded_age"] = {t - shift_ns: a for t, a in inputs["recorded_age"].items()}
    return out


# --- what the recording says about its clock and its reference ---------------------

def recorded_clock_jumps(bag) -> int:
    """How often the recorded controller saw its clock go back during the recording: the
    change of ``clock_jumps`` in its ``/diagnostics`` between the first and the last status
    (0 when they were not recorded)."""
    from dwmr_stsmc.bag.playback import bag_topic

    name = bag_topic(bag, "/diagnostics")
    if name is None or bag.topics[name] != "diagnostic_msgs/msg/DiagnosticArray":
        return 0
    data = bag.read([name])[name].data

    def jumps(msg) -> float | None:
        for status in msg.status:
            if status.name.endswith("trajectory tracking"):
                for kv in status.values:
                    if kv.key == "clock_jumps":
                        return float(kv.value)
        return None

    def first(indices) -> float | None:
        for i in indices:
            value = jumps(bag.deserialize(data[i], "diagnostic_msgs/msg/DiagnosticArray",
                                          bag.kind != "ros1"))
            if value is not None:
                return value
        return None

    lo, hi = first(range(len(data))), first(range(len(data) - 1, -1, -1))
    return 0 if lo is None or hi is None else int(hi - lo)


def relative_path(data: bytes) -> bool:
    """Whether a serialized Path's stamps are relative (its first pose stamped 0)."""
    from dwmr_stsmc.bag import CdrError, path_columns
    from dwmr_stsmc.core.timed_path import stamps_are_relative

    try:
        return stamps_are_relative(path_columns(data).stamps_ns[0])
    except CdrError:
        from rosbags.typesys import Stores, get_typestore

        msg = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(data, "nav_msgs/msg/Path")
        return bool(msg.poses) and stamps_are_relative(
            msg.poses[0].header.stamp.sec * 1_000_000_000 + msg.poses[0].header.stamp.nanosec)


def reference_ticks(ref_log: np.ndarray, ticks: np.ndarray, live: np.ndarray,
                    relative: bool) -> np.ndarray:
    """Before which tick each recorded Path goes out (-1: before the clock starts). The
    first: before the clock, if its stamps are absolute; if relative, before the first
    tick the recorded node tracked at (a relative reference starts at the first tick with
    it and fresh odometry: earlier would start it earlier). The others: before the first
    tick at or after their log time (``ticks.size``: after the last, never)."""
    at = np.searchsorted(ticks, ref_log, side="left").astype(np.int64)
    first_live = int(np.flatnonzero(live)[0]) if np.any(live) else 0
    at[0] = first_live if relative else -1
    return np.maximum.accumulate(at)


__all__ = ["SHIFT_MARGINS_NS", "odometry_due", "recorded_clock_jumps", "reference_ticks",
           "relative_path", "shift_inputs", "shift_path", "shift_stamp",
           "tick_shift", "timer_fires"]
