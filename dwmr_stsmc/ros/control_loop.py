"""What the controller node does at each tick, without ROS: safety decisions around the core.

:class:`ControlLoop` holds the newest odometry, the reference path and the core controller;
:meth:`ControlLoop.tick` returns the command for a control instant and why. The node only
converts messages and publishes. Each tick runs the core's
:func:`dwmr_stsmc.core.closed_loop.control_step`, the sequence of the offline closed loop.

The command is zero, and the controller's state reset, whenever tracking is not possible:
no reference, a reference not started yet or ended, no odometry or odometry older than
``odom_timeout``, a non-finite input, the robot farther than ``dist_stop`` from the
reference, or ``k2`` with the wrong sign for the reference's direction (Theorem 2, when the
sign rule is off). When tracking resumes the controller starts afresh (``dt = 0``). The
returned command is always finite and within ``v_max``, ``w_max``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from dwmr_stsmc.core.closed_loop import control_step
from dwmr_stsmc.core.controllers import ControlOutput, make_controller
from dwmr_stsmc.core.errors import ConfigError, NonFiniteInputError, TrajectoryError
from dwmr_stsmc.core.geometry import TrackingError
from dwmr_stsmc.core.plant import Odometry
from dwmr_stsmc.core.trajectories import RefSample

from .adapters import OdomSample
from .params import ControllerConfig
from .timed_path import TimedPath


# Why odometry is dropped (counted per reason on /diagnostics as odom_rejected_<reason>).
REJECT_REASONS = {
    "invalid": "unusable content (non-finite, not a rotation)",
    "not_newer": "stamp not newer than the odometry held (backwards or duplicate)",
    "late": "stamped more than odom_timeout before its arrival",
    "future": "stamped more than odom_timeout after its arrival (a clock jump)",
}


class Status(enum.Enum):
    """Why the controller commands what it does; value = (diagnostic level, message)."""

    TRACKING = ("OK", "tracking the reference")
    NO_REFERENCE = ("WARN", "no reference yet: holding still")
    NOT_STARTED = ("OK", "reference not started yet: holding still")
    ENDED = ("OK", "reference ended: holding still")
    NO_ODOMETRY = ("ERROR", "no odometry yet: zero command")
    ODOMETRY_STALE = ("ERROR", "odometry older than odom_timeout: zero command")
    TOO_FAR = ("ERROR", "robot farther than dist_stop from the reference: zero command")
    NON_FINITE = ("ERROR", "non-finite input: zero command")
    K2_SIGN = ("ERROR", "k2 has the wrong sign for the reference's direction (Theorem 2): "
                        "zero command")

    @property
    def level(self) -> str:
        return self.value[0]

    @property
    def message(self) -> str:
        return self.value[1]


@dataclass(frozen=True)
class Tick:
    """The outcome of one control instant."""

    t_ns: int
    status: Status
    v: float
    w: float
    ref: RefSample | None = None
    err: TrackingError | None = None
    out: ControlOutput | None = None
    odom_age: float = math.nan
    period: float = math.nan
    distance: float = math.nan


class ControlLoop:
    """The controller's decisions, tick by tick (see the module docstring)."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.controller = make_controller(config.controller, **config.gain_dict)
        self.path: TimedPath | None = None
        self.odom: OdomSample | None = None
        self._last_tick_ns: int | None = None   # last tick that stepped the controller
        self._last_cmd = (0.0, 0.0)             # its command
        self._prev_tick_ns: int | None = None   # last tick of any kind
        self.counts = {status: 0 for status in Status}
        self.rejected_odometry = 0
        self.rejected_by_reason = {reason: 0 for reason in REJECT_REASONS}
        self.last_rejection: str | None = None
        self.status = Status.NO_REFERENCE

    # --- inputs ---------------------------------------------------------------------
    def configure(self, config: ControllerConfig) -> bool:
        """Apply a validated configuration; a new controller kind resets its state.

        Returns whether the controller was rebuilt.
        """
        rebuilt = config.controller != self.config.controller
        if rebuilt:
            self.controller = make_controller(config.controller, **config.gain_dict)
            self._last_tick_ns = None
        else:
            self.controller.p = make_controller(config.controller, **config.gain_dict).p
        self.config = config
        return rebuilt

    def set_reference(self, path: TimedPath | None) -> None:
        """Replace the reference; the controller's state carries over (same trajectory
        republished), and is reset by the stop that an unusable one causes."""
        self.path = path

    def on_odometry(self, odom: OdomSample, now_ns: int | None = None) -> bool:
        """Keep ``odom`` if it is newer than the one held; count and drop it otherwise.

        With the reception time ``now_ns``, odometry stamped more than ``odom_timeout``
        before it (very late) or after it (a clock that jumped ahead) is dropped too: held,
        a sample from the future would make every good one after it look old, and the
        robot would stay stopped until the clock caught up with the bad stamp.
        """
        if now_ns is not None:
            age = (now_ns - odom.t_ns) * 1e-9
            if age > self.config.odom_timeout:
                self.reject_odometry("late")
                return False
            if age < -self.config.odom_timeout:
                self.reject_odometry("future")
                return False
        if self.odom is not None and odom.t_ns <= self.odom.t_ns:
            self.reject_odometry("not_newer")
            return False
        self.odom = odom
        return True

    def reject_odometry(self, reason: str = "invalid") -> None:
        """Count a dropped odometry message; ``reason`` one of :data:`REJECT_REASONS`."""
        self.rejected_odometry += 1
        self.rejected_by_reason[reason] += 1
        self.last_rejection = reason

    @property
    def direction(self) -> int | None:
        return None if self.path is None else self.path.direction

    # --- the tick -------------------------------------------------------------------
    def tick(self, t_ns: int) -> Tick:
        period = math.nan if self._prev_tick_ns is None else (t_ns - self._prev_tick_ns) * 1e-9
        self._prev_tick_ns = t_ns
        result = self._decide(t_ns, period)
        self.status = result.status
        self.counts[result.status] += 1
        if result.status is not Status.TRACKING:
            self.controller.reset()
            self._last_tick_ns = None
        return result

    def _stop(self, t_ns, status, period, **extra) -> Tick:
        return Tick(t_ns, status, 0.0, 0.0, period=period, **extra)

    def _decide(self, t_ns: int, period: float) -> Tick:
        cfg, path, odom = self.config, self.path, self.odom
        if path is None:
            return self._stop(t_ns, Status.NO_REFERENCE, period)
        if t_ns < path.start_ns:
            return self._stop(t_ns, Status.NOT_STARTED, period)
        if t_ns > path.end_ns:
            return self._stop(t_ns, Status.ENDED, period)
        p = self.controller.p
        if not p["k2_sign_rule"] and p["k2"] * path.direction < 0:
            return self._stop(t_ns, Status.K2_SIGN, period)
        # Times relative to the path's start keep the float seconds small and exact.
        epoch = path.start_ns
        t = (t_ns - epoch) * 1e-9
        try:
            ref = path.sample(t_ns, t)
        except (TrajectoryError, ValueError):
            return self._stop(t_ns, Status.NON_FINITE, period)
        if odom is None:
            return self._stop(t_ns, Status.NO_ODOMETRY, period, ref=ref)
        age = (t_ns - odom.t_ns) * 1e-9
        if age > cfg.odom_timeout or age < -cfg.odom_timeout:
            return self._stop(t_ns, Status.ODOMETRY_STALE, period, ref=ref, odom_age=age)
        dt = 0.0 if self._last_tick_ns is None else (t_ns - self._last_tick_ns) * 1e-9
        core_odom = Odometry((odom.t_ns - epoch) * 1e-9, odom.x, odom.y, odom.theta,
                             odom.v, odom.w)
        # Rate limits from the last command while tracking; after a (re)start from the
        # robot's measured velocity (the odometry's twist), so the command ramps from it.
        prev = None if self._last_tick_ns is None else self._last_cmd
        try:
            err, out = control_step(self.controller, ref, core_odom, t, dt, prev=prev,
                                    period=cfg.period, predict=cfg.predict_odometry)
        except (NonFiniteInputError, ConfigError):
            return self._stop(t_ns, Status.NON_FINITE, period, ref=ref, odom_age=age)
        distance = err.distance
        if cfg.dist_stop > 0.0 and distance > cfg.dist_stop:
            return self._stop(t_ns, Status.TOO_FAR, period, ref=ref, err=err, odom_age=age,
                              distance=distance)
        v, w = out.v, out.w
        v_max, w_max = p["v_max"], p["w_max"]
        if not (math.isfinite(v) and math.isfinite(w)):
            return self._stop(t_ns, Status.NON_FINITE, period, ref=ref, err=err, odom_age=age)
        self._last_tick_ns = t_ns
        self._last_cmd = (v, w)
        return Tick(t_ns, Status.TRACKING, max(-v_max, min(v_max, v)), max(-w_max, min(w_max, w)),
                    ref=ref, err=err, out=out, odom_age=age, period=period, distance=distance)

    def state_values(self, tick: Tick) -> tuple[float, ...]:
        """The ``controller_state`` fields of a tick (:data:`adapters.STATE_FIELDS`)."""
        nan = math.nan
        err, out = tick.err, tick.out
        x_e, y_e, th_e = (nan, nan, nan) if err is None else err
        e = nan if err is None else err.distance
        if out is None:
            sv = sw = iv = iw = vr = wr = nan
        else:
            sv, sw, iv, iw, vr, wr = (out.sigma_v, out.sigma_w, out.int_v, out.int_w,
                                      out.v_raw, out.w_raw)
        return (tick.t_ns * 1e-9, x_e, y_e, th_e, e, sv, sw, iv, iw, vr, wr, tick.v, tick.w,
                tick.period, tick.odom_age)
