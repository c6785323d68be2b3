"""The paper's figures of merit from recorded runs (``dwmr eval``, :mod:`dwmr_stsmc.cli.eval`).

For each bag: the odometry (``nav_msgs/Odometry``, e.g. ``odom`` or RosAria's
``/RosAria/pose``), the reference -- the sampled-reference stream (``reference_sample``,
``nav_msgs/Odometry`` or ``geometry_msgs/PoseStamped``), a time-parameterised
``nav_msgs/Path`` (``reference``; each pose due at its ``header.stamp``, stamps relative to
reception when the first is zero), or a core trajectory named on the command line
(``--trajectory C2 --start T``) -- and the commands, for the chattering index and the
plots: the controller node's ``controller_state`` (its stamp, ``v_cmd``, ``w_cmd``: exact
control instants, :mod:`dwmr_stsmc.bag.state`) when recorded, else ``cmd_vel``. The
reference is interpolated linearly (heading unwrapped) at each odometry stamp inside its
time span; the tracking error (10) follows from
:func:`dwmr_stsmc.core.geometry.tracking_errors` and the metrics from
:func:`dwmr_stsmc.core.metrics.summarize`, the same code the offline closed loop uses.
Times are header stamps (sim time in simulation) when messages carry them, log times
otherwise. The controller slows and holds its reference (speed limits, a held robot), and
what it records on ``reference_sample`` is the reference as followed, so the error is the
tracking error against the slowed reference; from ``controller_state`` come the delay the
reference had accumulated at the last tick (``delay_s``: how much later than scheduled the
run ended) and the ticks at which the robot was held (``held_ticks``), NaN for a bag
without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dwmr_stsmc.bag import (
    PATH_TYPE,
    POSE_TYPES,
    STATE_TYPE,
    TWIST_TYPES,
    Bag,
    BagError,
    CmdSeries,
    PoseSeries,
    decode_controller_state,
    decode_path,
    decode_poses,
    decode_twists,
    open_bag,
)
from dwmr_stsmc.bag.reader import describe_topics
from dwmr_stsmc.bag.state import HELD_FIELD, PROGRESS_FIELDS, state_delay_ns
from dwmr_stsmc.core.errors import DwmrError
from dwmr_stsmc.core.geometry import tracking_errors
from dwmr_stsmc.core.metrics import STEADY_WINDOW_S, command_metrics, summarize
from dwmr_stsmc.core.trajectories import make_trajectory, sample_many

# Topics tried after the one asked for, when that one is missing (RosAria, ROS 1).
ODOM_ALIASES = ("/RosAria/pose",)
REFERENCE_ALIASES = ("reference",)
CMD_ALIASES = ("/RosAria/cmd_vel",)


@dataclass(frozen=True)
class Run:
    """The time series of one recorded run, at the odometry samples where it is evaluated.

    ``t`` in seconds since ``t0_ns`` (bag time); poses, reference and errors (10) as arrays;
    ``cmd_t`` / ``v_cmd`` / ``w_cmd`` the commands (seconds on the same axis).
    """

    bag: str
    t0_ns: int
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    x_r: np.ndarray
    y_r: np.ndarray
    theta_r: np.ndarray
    x_e: np.ndarray
    y_e: np.ndarray
    theta_e: np.ndarray
    cmd_t: np.ndarray
    v_cmd: np.ndarray
    w_cmd: np.ndarray
    odom_topic: str
    reference: str
    cmd_topic: str | None
    truncated: bool = False
    warnings: tuple = field(default_factory=tuple)
    # From controller_state, where the bag has it: the delay t - s the reference had
    # accumulated at the last tick (speed limits, holds), s, and the ticks held.
    delay_s: float = math.nan
    held_ticks: float = math.nan

    @property
    def e(self) -> np.ndarray:
        """The paper's linear error ``e = sqrt(x_e^2 + y_e^2)``."""
        return np.hypot(self.x_e, self.y_e)

    @property
    def label(self) -> str:
        p = Path(self.bag)
        return p.stem if p.suffix in (".mcap", ".db3", ".bag") else p.name


def find_topic(bag: Bag, name: str, aliases=(), types=None) -> str | None:
    """The bag's topic for ``name``: as given, absolute, namespaced (a unique ``*/name``),
    else one of ``aliases``; only topics of ``types`` count (all if ``None``)."""
    def ok(topic):
        return topic in bag.topics and (types is None or bag.topics[topic] in types)

    candidates = [name, "/" + name.lstrip("/")]
    for c in candidates:
        if ok(c):
            return c
    base = name.strip("/")
    ends = [t for t in bag.topics if t.endswith("/" + base) and ok(t)]
    if len(ends) == 1:
        return ends[0]
    for alias in aliases:
        for c in (alias, "/" + alias.lstrip("/")):
            if ok(c):
                return c
    return None


MATCH_NS = 1_000   # an older controller_state's t (float s, 0.2 us steps at epoch times)


def snap_times(t_ns: np.ndarray, stamps: np.ndarray, tol_ns: int = MATCH_NS) -> np.ndarray:
    """Each of ``t_ns`` replaced by the nearest of the sorted ``stamps`` within ``tol_ns``.

    Only for bags recorded before ``controller_state`` carried its stamp exactly (a float
    field ``t``, :data:`dwmr_stsmc.bag.state.LEGACY_TIME_FIELD`): their control instants
    are off the stamps they stand for by up to a few hundred ns, and are snapped to them.
    Newer bags' instants are exact integer ns and are used as they are."""
    if stamps.size == 0:
        return t_ns
    j = np.clip(np.searchsorted(stamps, t_ns), 1, max(stamps.size - 1, 1))
    last = stamps.size - 1
    left, right = stamps[j - 1], stamps[np.minimum(j, last)]
    near = np.where(np.abs(t_ns - left) <= np.abs(right - t_ns), left, right)
    return np.where(np.abs(near - t_ns) <= tol_ns, near, t_ns)


def _sorted_unique(t_ns: np.ndarray, *cols):
    order = np.argsort(t_ns, kind="stable")
    t_ns = t_ns[order]
    cols = [c[order] for c in cols]
    keep = np.ones(t_ns.size, dtype=bool)
    keep[:-1] = t_ns[1:] != t_ns[:-1]      # of equal stamps keep the last
    return (t_ns[keep], *[c[keep] for c in cols])


def _reference_at(ref: PoseSeries, t_ns: np.ndarray):
    rt, rx, ry, rth = _sorted_unique(ref.t_ns, ref.x, ref.y, ref.theta)
    if rt.size < 2:
        raise BagError("the reference has fewer than two distinct samples")
    inside = (t_ns >= rt[0]) & (t_ns <= rt[-1])
    # Interpolate in float seconds relative to the reference's start (exact enough: ns
    # resolution over days) -- integer ns would overflow nothing but numpy wants floats.
    q = (t_ns[inside] - rt[0]) / 1e9
    s = (rt - rt[0]) / 1e9
    return (inside, np.interp(q, s, rx), np.interp(q, s, ry), np.interp(q, s, np.unwrap(rth)))


def load_run(path: str | Path, *, odom_topic: str = "odom",
             reference_topic: str = "reference_sample", cmd_topic: str | None = "cmd_vel",
             trajectory: str | None = None, start: float | None = None,
             origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
             trajectory_params: dict | None = None, state_topic: str = "controller_state",
             cmd_source: str = "auto") -> Run:
    """Read a bag and line odometry, reference and commands up (see the module doc).

    Commands (``cmd_source``): ``controller_state`` -- its stamp, ``v_cmd``, ``w_cmd``, exact
    control instants whatever the recorder's log times; ``cmd_vel`` -- ``cmd_topic``;
    ``auto`` -- the first when the bag has it. ``cmd_topic=None`` reads no commands.
    """
    if cmd_source not in ("auto", "controller_state", "cmd_vel"):
        raise DwmrError("cmd_source must be auto, controller_state or cmd_vel, "
                        f"got {cmd_source!r}")
    warnings: list[str] = []
    with open_bag(path) as bag:
        warnings.extend(bag.warnings)
        odom_name = find_topic(bag, odom_topic, ODOM_ALIASES, POSE_TYPES)
        if odom_name is None:
            raise BagError(f"{path}: no odometry topic {odom_topic!r} (nav_msgs/Odometry or "
                           f"a pose type); the bag has: {describe_topics(bag)}")
        ref_name = None
        if trajectory is None:
            ref_name = find_topic(bag, reference_topic, REFERENCE_ALIASES,
                                  (*POSE_TYPES, PATH_TYPE))
            if ref_name is None:
                raise BagError(f"{path}: no reference topic {reference_topic!r} (nor 'reference'); "
                               f"give --trajectory NAME --start T; "
                               f"the bag has: {describe_topics(bag)}")
        cmd_name = state_name = None
        delay_s = held_ticks = math.nan
        if cmd_topic and cmd_source != "cmd_vel":
            state_name = find_topic(bag, state_topic, (), (STATE_TYPE,))
            if state_name is None and cmd_source == "controller_state":
                raise BagError(f"{path}: no {STATE_TYPE} topic {state_topic!r}; "
                               f"the bag has: {describe_topics(bag)}")
        if cmd_topic and state_name is None:
            cmd_name = find_topic(bag, cmd_topic, CMD_ALIASES, TWIST_TYPES)
            if cmd_name is None:
                warnings.append(f"{path}: no command topic {cmd_topic!r}; no chattering index")
        raw = bag.read([n for n in (odom_name, ref_name, cmd_name, state_name) if n])
        odom = decode_poses(raw[odom_name], bag)
        if ref_name is None:
            ref = None
        elif bag.topics[ref_name] == PATH_TYPE:
            if len(raw[ref_name].data) > 1:
                warnings.append(f"{path}: {len(raw[ref_name].data)} paths on {ref_name}; "
                                "using the last")
            ref = decode_path(raw[ref_name], bag)
        else:
            ref = decode_poses(raw[ref_name], bag)
        cmds = decode_twists(raw[cmd_name], bag) if cmd_name else None
        slack = 0
        if state_name:
            state = decode_controller_state(raw[state_name], bag, names=("v_cmd", "w_cmd"),
                                            optional=PROGRESS_FIELDS)
            ct = state.t_ns
            delay = state_delay_ns(ct, state.columns)
            delay = delay[np.isfinite(delay)]
            delay_s = float(delay[-1]) * 1e-9 if delay.size else math.nan
            held = state.columns.get(HELD_FIELD)
            held_ticks = 0.0 if held is None else float(np.count_nonzero(held == 1.0))
            if not state.exact:                   # an older bag: its float seconds ...
                slack = MATCH_NS
                if ref is not None:               # ... snapped to the ticks' stamps
                    ct = snap_times(ct, np.sort(ref.t_ns))
            cmds = CmdSeries(ct, state.columns["v_cmd"], state.columns["w_cmd"], True)
            cmd_name = f"{state_name} (v_cmd, w_cmd)"
        truncated = bag.truncated
    if odom.t_ns.size < 2:
        raise BagError(f"{path}: {odom_name} has {odom.t_ns.size} message(s); need at least two")
    if not odom.stamped:
        warnings.append(f"{path}: {odom_name} carries no header stamps; using log times")
    t_ns, x, y, theta = _sorted_unique(odom.t_ns, odom.x, odom.y, odom.theta)

    if ref is None:
        # Sample on times relative to the first odometry stamp (float seconds since the
        # epoch would keep only ~0.2 us of resolution).
        t_start = t_ns[0] / 1e9 if start is None else float(start)
        traj = make_trajectory(trajectory, start=t_start - t_ns[0] / 1e9, x0=origin[0],
                               y0=origin[1], theta0=origin[2], **dict(trajectory_params or {}))
        samples = sample_many(traj, (t_ns - t_ns[0]) / 1e9)
        inside = np.ones(t_ns.size, dtype=bool)
        x_r, y_r, th_r = samples[:, 1], samples[:, 2], samples[:, 3]
        reference = f"trajectory {trajectory} from t={t_start:.3f} s"
    else:
        inside, x_r, y_r, th_r = _reference_at(ref, t_ns)
        reference = ref_name
        dropped = int(t_ns.size - np.count_nonzero(inside))
        if dropped:
            warnings.append(f"{path}: {dropped} odometry sample(s) outside the reference's "
                            "time span are not evaluated")
        if not np.any(inside):
            raise BagError(f"{path}: the odometry ({t_ns[0] / 1e9:.3f}..{t_ns[-1] / 1e9:.3f} s) "
                           f"and the reference on {ref_name} ({ref.t_ns.min() / 1e9:.3f}.."
                           f"{ref.t_ns.max() / 1e9:.3f} s) do not overlap in time")
    t_ns, x, y, theta = t_ns[inside], x[inside], y[inside], theta[inside]
    x_e, y_e, th_e = tracking_errors(x, y, theta, x_r, y_r, th_r)
    t0 = int(t_ns[0])
    cmd_t = np.zeros(0)
    v_cmd = w_cmd = np.zeros(0)
    if cmds is not None and cmds.t_ns.size:
        # Sorted, but every command kept: under sim time a recorder may log several
        # commands at one instant, and the chattering index counts them all.
        order = np.argsort(cmds.t_ns, kind="stable")
        ct, v_cmd, w_cmd = cmds.t_ns[order], cmds.v[order], cmds.w[order]
        # Slack only for an older controller_state's float seconds (0.2 us steps)
        window = (ct >= t0 - slack) & (ct <= t_ns[-1] + slack)
        if np.any(window):
            ct, v_cmd, w_cmd = ct[window], v_cmd[window], w_cmd[window]
            cmd_t = (ct - t0) / 1e9
        else:
            warnings.append(f"{path}: {cmd_name} times do not overlap the odometry stamps "
                            "(recorder not on sim time?); commands shown on their own time axis")
            cmd_t = (ct - ct[0]) / 1e9
    return Run(str(path), t0, (t_ns - t0) / 1e9, x, y, theta, np.asarray(x_r), np.asarray(y_r),
               np.asarray(th_r), x_e, y_e, th_e, cmd_t, v_cmd, w_cmd, odom_name, reference,
               cmd_name, truncated, tuple(warnings), delay_s, held_ticks)


def metrics_of(run: Run, *, steady_window: float = STEADY_WINDOW_S) -> dict:
    """:func:`summarize` of a run, chattering from the commands on their own sample times."""
    out = summarize(run.t, run.e, run.theta_e, steady_window=steady_window)
    out.update(delay_s=run.delay_s, held_ticks=(int(run.held_ticks) if math.isfinite(
        run.held_ticks) else math.nan))
    for channel, u in (("v", run.v_cmd), ("w", run.w_cmd)):
        figures = command_metrics(run.cmd_t, u, channel)
        out.update(figures if run.cmd_t.size >= 2 else dict.fromkeys(figures, math.nan))
    return out


def evaluate_bag(path, *, odom_topic: str = "odom", reference_topic: str = "reference_sample",
                 cmd_topic: str | None = "cmd_vel", trajectory: str | None = None,
                 start: float | None = None, steady_window: float = STEADY_WINDOW_S,
                 origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 trajectory_params: dict | None = None, state_topic: str = "controller_state",
                 cmd_source: str = "auto") -> dict:
    """Figures of one bag: the keys of :func:`summarize` plus where they came from.

    Extra keys: ``bag``, ``odom_topic``, ``reference``, ``cmd_topic``, ``start_ns`` (bag
    time of the first evaluated sample), ``truncated``, ``warnings`` (list of str).
    Raises :class:`BagError` (one line) for a missing, empty or corrupt bag or missing topics.
    """
    run = load_run(path, odom_topic=odom_topic, reference_topic=reference_topic,
                   cmd_topic=cmd_topic, trajectory=trajectory, start=start, origin=origin,
                   trajectory_params=trajectory_params, state_topic=state_topic,
                   cmd_source=cmd_source)
    out = {"bag": str(path), **metrics_of(run, steady_window=steady_window)}
    out.update(odom_topic=run.odom_topic, reference=run.reference, cmd_topic=run.cmd_topic,
               start_ns=run.t0_ns, truncated=run.truncated, warnings=list(run.warnings))
    return out
