"""What the controller node does at each tick, without ROS: safety decisions around the core.

:class:`ControlLoop` holds the newest odometry, the reference path and the core controller;
:meth:`ControlLoop.tick` returns the command for a control instant and why. The node only
converts messages and publishes. Each tick runs the core's
:func:`dwmr_stsmc.core.closed_loop.control_step`, the sequence of the offline closed loop.

The command is zero, and the controller's state reset, whenever tracking is not possible:
no reference, a reference not started yet or ended, no odometry or odometry older than
``odom_timeout``, a non-finite input, or ``k2`` with the wrong sign for the reference's
direction (Theorem 2, when the sign rule is off). Those stops are for safety and immediate;
at the normal end of a reference of more than one pose (``GOAL_REACHED``, ``ENDED``:
:data:`BRAKING`) the command brakes to zero within the rate limits instead. When tracking
resumes the controller starts afresh (``dt = 0``) and its command ramps from the robot's
measured velocity within the rate limits. The returned command is always finite and within
``v_max``, ``w_max``.

Two stops are **latched** (:data:`LATCHING`): the robot farther than ``dist_stop`` from the
reference (``TOO_FAR``) and odometry that jumps (``ODOMETRY_JUMP``: two sources mixed on
``odom``, or a driver reset). The robot then stays stopped, whatever the error does
afterwards, until :meth:`ControlLoop.release` (the node's ``~/reset`` service) or a new
reference; if the cause persists, the next tick latches again.

The goal. Once the reference has ended, its last pose is the goal: within
``goal_xy_tolerance`` and ``goal_theta_tolerance`` of it the controller commands zero and
reports ``GOAL_REACHED`` until a new reference comes (it holds the goal: a later push does
not make it drive again). Outside the tolerance it keeps closing on the goal (the reference
at rest there, ``SETTLING``) for up to ``goal_settle_time``, then holds still (``ENDED``).
``goal_xy_tolerance: 0`` turns this off: zero command from the end on (``ENDED``).

Reference timing. A Path stamped absolutely is due at its stamps. A Path whose first stamp
is zero is *relative*: it starts at the first tick at which the controller holds it and
fresh odometry, i.e. when it can first be tracked (not on reception, which would let it run
ahead while the odometry source is still starting). A backward jump of the clock (a bag
played in a loop, a simulator restarted) drops the odometry held, resets the controller and
restarts a relative reference at the next trackable tick; absolute references keep their
stamps. A reference that has ended stays ended: its end is kept as far behind the clock as
it was, so a jump alone never drives a finished path again; a reference published again
(``dwmr play --loop`` republishes the latched one) starts again.

Speed limits. Under a speed limit (the ``speed_limit`` parameter, or a ``speed_limit``
message: :meth:`ControlLoop.set_speed_limit`; the smaller holds) the reference is followed
at a progress time ``s`` instead of the clock (:mod:`dwmr_stsmc.core.time_scaling`): its
pose, velocities and feed-forward are taken at ``s`` and its velocities scaled by ``ds/dt``,
the largest rate in [0, 1] that keeps ``|v_r|`` within the limit less
:data:`SPEED_LIMIT_HEADROOM`, reached within ``speed_limit_accel`` (and ``accel_v_max``,
``accel_w_max``). The command is capped at the limit (while the slowed reference still
brakes towards it, at the headroom above that reference), within the rate limits, and
STSMC's integral terms do not wind up against the cap. The reference's start, end and
goal shift by the delay ``t - s`` accumulated. A new reference is a new schedule: its delay
starts at zero (the rate carries over); a relative one restarted after a clock jump too.
Without a limit, and while no delay has accumulated, the tick is exactly the unscaled one.

A held robot. Something between the controller and the base may stop the robot (nav2's
collision_monitor) or slow it: the commands are then not followed, and a timed reference
would run ahead while STSMC's integral terms wind up, so that on release the robot lurched
towards a point seconds ahead or latched ``TOO_FAR``. The controller tells it from the
odometry (:mod:`dwmr_stsmc.core.following` states the rule and its figures): the robot
does not follow a command when its measured wheel speeds follow less than
``HOLD_FRACTION`` of the commanded ones (fresh odometry, the previous tick's command), and
that share has not risen by ``HOLD_GAIN`` since it stopped following (a robot closing on
its command at its torque limit is not held).
After ``hold_detect_time`` of that (0: never) it is **held** (``HELD``): the target rate
``ds/dt`` is 0 (reached within ``accel_v_max`` and ``accel_w_max``), so the reference
waits; the integral terms freeze (at their values when the robot stopped following); the
law runs on against the waiting reference, so the command keeps asking the robot towards
it (with ``ds/dt = 0`` a fixed point: the command falls as the error does). The hold ends
at the first tick at which the robot follows the command again (at ``RELEASE_FRACTION``
of it), or the command is too small to tell (the reference may
then move on; if the robot still does not follow, it is held again ``hold_detect_time``
later): the rate ramps back to 1 within ``speed_limit_accel``, the
reference resuming from the ``s`` where it waited, the delay kept. ``dist_stop`` is judged as
ever: the reference runs on only for the detection time and the braking of the rate (0.15 m
and 0.02 m on C1), far inside the default 1 m, so a hold from tracking never latches
``TOO_FAR``, while a robot that drifts off or a reference out of reach still does. A
relative reference whose robot does not move at its start (nothing drives it yet) is held
the same way and waits. A robot that follows the linear command only at a share below
``SLOW_FRACTION`` for ``hold_detect_time`` (a collision monitor's SLOWDOWN or LIMIT) is
**slowed**: the target rate is that share, and the law's feed-forward asks what at that
share makes the slowed reference's velocities; at ``SLOW_RELEASE_FRACTION`` it ends.
A collision monitor
that says STOP (:meth:`ControlLoop.set_monitor_state`) holds it at once, whatever
``hold_detect_time``; its other states release nothing themselves: the robot's following
does, as above.
"""

from __future__ import annotations

import math
from dataclasses import replace

from dwmr_stsmc.bag.state import state_row
from dwmr_stsmc.core.closed_loop import control_step, predict_pose
from dwmr_stsmc.core.controllers import gains_for, make_controller
from dwmr_stsmc.core.errors import ConfigError, NonFiniteInputError, TrajectoryError
from dwmr_stsmc.core.following import (
    HOLD_FRACTION,
    RELEASE_FRACTION,
    SLOW_FRACTION,
    SLOW_RELEASE_FRACTION,
    follows,
    gained,
    linear_share,
    shares,
)
from dwmr_stsmc.core.geometry import Pose, saturate, tracking_error, wrap_angle
from dwmr_stsmc.core.plant import Odometry
from dwmr_stsmc.core.time_scaling import TimeScaling, scale, target_rate
from dwmr_stsmc.core.timed_path import TimedPath
from dwmr_stsmc.core.trajectories import RefSample
from dwmr_stsmc.ros.nodes.control_status import (
    BRAKING,
    CLOCK_JUMP_NS,
    CONTROLLING,
    REJECT_REASONS,
    Latch,
    OdomSample,
    Status,
    Tick,
    frame_without_slash,
)
from dwmr_stsmc.ros.params import ControllerConfig

# Under a speed limit the reference is slowed to this fraction below it, and the command is
# capped at the limit: the feedback keeps room to correct (STSMC's command chatters about
# +-0.02 m/s around the reference on C1), and a robot that fell behind can catch up.
SPEED_LIMIT_HEADROOM = 0.05
# nav2_msgs/CollisionMonitorState's action_type (ROS 2 Jazzy), by value, so that this module
# needs no nav2_msgs. Only STOP holds at once: SLOWDOWN, APPROACH and LIMIT carry no share
# of the command, and are seen, as every other cause, in the robot's response.
MONITOR_ACTIONS = ("DO_NOTHING", "STOP", "SLOWDOWN", "APPROACH", "LIMIT")
MONITOR_STOP = MONITOR_ACTIONS.index("STOP")


class ControlLoop:
    """The controller's decisions, tick by tick (see the module docstring)."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.controller = make_controller(config.controller, **config.gain_dict)
        self.path: TimedPath | None = None
        # Where the path's stamps lie on the node clock: 0 for absolute stamps; None for a
        # relative path not started yet, then the tick it started at.
        self.anchor_ns: int | None = None
        self.ended = False                      # a tick has passed the reference's end
        self.odom: OdomSample | None = None
        self.latch: Latch | None = None
        self._last_tick_ns: int | None = None   # last tick that stepped the controller
        self._last_cmd = (0.0, 0.0)             # its command
        self._last_out = (0.0, 0.0)             # the command of the last tick of any kind
        self._prev_tick_ns: int | None = None   # last tick of any kind
        # Latest time seen, per stream: the ticks' instants, the odometry's receptions. A
        # tick reads its time before it takes the odometry queued meanwhile, so the two
        # streams interleave out of order by the length of a drain; each is monotonic.
        self._latest_ns: dict[str, int] = {}
        self._last_seq: int | None = None
        self.counts = {status: 0 for status in Status}
        self.rejected_odometry = 0
        self.rejected_by_reason = {reason: 0 for reason in REJECT_REASONS}
        self.last_rejection: str | None = None
        self.sequence_resets = 0                # publication numbers that went back
        self.clock_jumps = 0
        self.last_clock_jump: tuple[int, int] | None = None   # (from_ns, to_ns)
        self.goal_reached_ns: int | None = None  # when the goal of this reference was reached
        self.goal_error: tuple[float, float] | None = None   # (m, rad) from it, after the end
        self.status = Status.NO_REFERENCE
        self.scaling = TimeScaling(self.config.speed_limit_accel,
                                   self.controller.gains.accel_w_max)
        self._scaled_ns: int | None = None      # last tick at which s moved on
        self._scale_dt = 0.0                    # the time since, s
        self._progress_ns: int | None = None    # this tick's s on the node clock, or None
        # The last good speed_limit message: (limit, percentage); (0, False) is no limit.
        self.limit_message = (0.0, False)
        self.speed_limits_refused = 0
        self.held = False
        self._unfollowed_ns: int | None = None   # first tick of this spell of not following
        self._spell_integrals = (0.0, 0.0)      # the integral terms then
        self._hold_start = (0.0, 0.0)           # the shares of the command followed then
        self._slow_start = (0.0, 0.0)
        self.monitor_action = 0                 # the last collision monitor state's
        self._monitor_held = False              # held by the monitor's STOP
        self.slowed_share: float | None = None  # the share the robot is slowed to
        self._slow_since: int | None = None     # first tick of this spell below the share
        self._shares: list[float] = []          # the shares measured in it
        self.monitor_states_refused = 0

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
            self.controller.gains = gains_for(config.controller, config.gain_dict)
        self.config = config
        return rebuilt

    def set_reference(self, path: TimedPath | None) -> Latch | None:
        """Replace the reference (``None``: an unusable one, hold still). A new reference
        releases a latched stop (returned); the controller's state carries over (the same
        trajectory republished), and is reset by the stop that an unusable one causes."""
        self.path = path
        self.anchor_ns = None if path is None or path.relative else 0
        self.scaling.delay_ns = 0
        self._scaled_ns = None
        self.ended = False
        self.goal_reached_ns = None
        self.goal_error = None
        released, self.latch = self.latch, None
        return released

    def release(self) -> Latch | None:
        """Release a latched stop (an operator's or the application's decision); the
        released latch, or None. If its cause persists the next tick latches again."""
        released, self.latch = self.latch, None
        return released

    def observe_time(self, now_ns: int, stream: str = "tick") -> bool:
        """Note the node's time as seen by ``stream`` (``tick`` or ``odometry``); on a
        backward jump reset the time bookkeeping (odometry held, controller state, a
        relative reference's start) and return True."""
        latest = self._latest_ns.get(stream)
        if latest is not None and now_ns < latest - CLOCK_JUMP_NS:
            self.clock_jumps += 1
            self.last_clock_jump = (latest, now_ns)
            self.odom = None
            self._last_seq = None
            self._last_tick_ns = self._prev_tick_ns = None
            self._scaled_ns = None
            self.controller.reset()
            self._end_hold()
            if self.ended:
                # Finished stays finished: the end as far behind the clock as before.
                self.anchor_ns += now_ns - latest
            elif self.path is not None and self.path.relative:
                self.anchor_ns = None
                self.scaling.delay_ns = 0
            self._latest_ns = {s: now_ns for s in ("tick", "odometry")}  # seen once, by one
            return True
        if latest is None or now_ns > latest:
            self._latest_ns[stream] = now_ns
        return False

    def on_odometry(self, odom: OdomSample, now_ns: int | None = None, *,
                    sequence: int | None = None) -> bool:
        """Keep ``odom`` if it is usable and newer than the one held; count and drop it
        otherwise (the reason in :attr:`last_rejection`).

        Dropped: frames other than the configured ones (``check_frames``); with the
        reception time ``now_ns``, odometry stamped more than ``odom_timeout`` before it
        (very late) or after it (a clock that jumped ahead: held, a sample from the future
        would make every good one after it look old); and a pose farther than
        ``odom_jump_xy`` / ``odom_jump_theta`` from the previous sample's prediction, which
        also latches a stop (REP 105: odometry is continuous). ``sequence`` is the message's
        publication sequence number: one going back means a second publisher (or a
        restarted one), counted in :attr:`sequence_resets`.
        """
        cfg = self.config
        if now_ns is not None:
            self.observe_time(now_ns, "odometry")
        if sequence is not None:
            if self._last_seq is not None and sequence <= self._last_seq:
                self.sequence_resets += 1
            self._last_seq = sequence
        if cfg.check_frames and (
                frame_without_slash(odom.frame_id) != frame_without_slash(cfg.frame_id)
                or frame_without_slash(odom.child_frame_id)
                != frame_without_slash(cfg.base_frame_id)):
            return self.reject_odometry("frame")
        if now_ns is not None:
            age = (now_ns - odom.t_ns) * 1e-9
            if age > cfg.odom_timeout:
                return self.reject_odometry("late")
            if age < -cfg.odom_timeout:
                return self.reject_odometry("future")
        held = self.odom
        if held is not None and odom.t_ns <= held.t_ns:
            return self.reject_odometry("not_newer")
        if held is not None and self._jumped(held, odom):
            return self.reject_odometry("jump")
        self.odom = odom
        return True

    def _jumped(self, held: OdomSample, odom: OdomSample) -> bool:
        """Whether ``odom`` lies beyond the jump bounds from ``held`` predicted to its stamp
        (checked between samples at most ``odom_timeout`` apart); latches the stop."""
        cfg = self.config
        dt = (odom.t_ns - held.t_ns) * 1e-9
        if dt > cfg.odom_timeout:
            return False        # after a gap the source may have been restarted: no basis
        guess = predict_pose(Odometry(0.0, held.x, held.y, held.theta, held.v, held.w), dt)
        dxy = math.hypot(odom.x - guess.x, odom.y - guess.y)
        dth = abs(wrap_angle(odom.theta - guess.theta))
        if not ((cfg.odom_jump_xy > 0.0 and dxy > cfg.odom_jump_xy)
                or (cfg.odom_jump_theta > 0.0 and dth > cfg.odom_jump_theta)):
            return False
        if self.latch is None:
            self.latch = Latch(Status.ODOMETRY_JUMP, odom.t_ns,
                               f"odometry jumped {dxy:.3f} m / {dth:.3f} rad from the "
                               f"previous sample's prediction over {dt * 1e3:.0f} ms")
        return True

    def reject_odometry(self, reason: str = "invalid") -> bool:
        """Count a dropped odometry message; ``reason`` one of :data:`REJECT_REASONS`."""
        self.rejected_odometry += 1
        self.rejected_by_reason[reason] += 1
        self.last_rejection = reason
        return False

    def set_speed_limit(self, limit: float, percentage: bool = False) -> bool:
        """Take a ``speed_limit`` message's limit (m/s, or percent of ``v_max`` with
        ``percentage``; 0: no limit), or refuse a negative or non-finite one (counted in
        :attr:`speed_limits_refused`; the last good one stays). Whether it was taken."""
        if not (math.isfinite(limit) and limit >= 0.0):
            self.speed_limits_refused += 1
            return False
        self.limit_message = (float(limit), bool(percentage))
        return True

    def set_monitor_state(self, action_type: int) -> bool:
        """Take a collision monitor's state (:data:`MONITOR_ACTIONS`), or refuse an
        action type nav2 does not define (counted in :attr:`monitor_states_refused`; the
        last good one stays). Whether it was taken."""
        if not 0 <= action_type < len(MONITOR_ACTIONS):
            self.monitor_states_refused += 1
            return False
        self.monitor_action = int(action_type)
        return True

    @property
    def speed_limit(self) -> float:
        """The speed limit in force, m/s (0: none): the smaller of the parameter's and the
        last message's."""
        value, percentage = self.limit_message
        limits = [x for x in (self.config.speed_limit,
                              value * 0.01 * self.controller.gains.v_max if percentage
                              else value) if x > 0.0]
        return min(limits) if limits else 0.0

    @property
    def direction(self) -> int | None:
        return None if self.path is None else self.path.direction

    # --- the tick -------------------------------------------------------------------
    def prepare(self, t_ns: int) -> None:
        """Ahead of the tick at about ``t_ns``, what it needs without odometry: the
        reference's segment there (kept by :meth:`TimedPath.sample`). Changes no decision."""
        if self.path is not None:
            self._sample(t_ns)

    def tick(self, t_ns: int) -> Tick:
        self._progress_ns = None
        self.observe_time(t_ns)
        period = math.nan if self._prev_tick_ns is None else (t_ns - self._prev_tick_ns) * 1e-9
        self._prev_tick_ns = t_ns
        result = self._decide(t_ns, period)
        # A reference of one pose is not an end but a stop where the robot is (the reference
        # node's on a cancel or a failure, as nav2's zero velocity): zero at once.
        if result.status in BRAKING and self.path is not None and self.path.size > 1:
            result = self._brake(result)
        return self._record(result)

    def hold(self, t_ns: int, status: Status) -> Tick:
        """A zero command for a reason found outside the tick (a lost clock: no ticks)."""
        self._progress_ns = None
        return self._record(Tick(t_ns, status, 0.0, 0.0))

    def _brake(self, result: Tick) -> Tick:
        """``result`` with the command brought towards zero from the last one within the
        rate limits (at the nominal period after a reset, when no period is known)."""
        dt = result.period if result.period > 0.0 else self.config.period
        box = self.controller.rate_box(*self._last_out, dt)
        return replace(result, v=min(max(0.0, box.v_lo), box.v_hi),
                       w=min(max(0.0, box.w_lo), box.w_hi))

    def _record(self, result: Tick) -> Tick:
        self._last_out = (result.v, result.w)
        self.status = result.status
        self.counts[result.status] += 1
        if result.status not in CONTROLLING:
            self.controller.reset()
            self._last_tick_ns = None
            self._end_hold()
        return result

    def _end_hold(self) -> None:
        """No hold and no spell of not following (a restart judges afresh)."""
        self.held = self._monitor_held = False
        self._unfollowed_ns = None
        self._end_slowdown()

    def _end_slowdown(self) -> None:
        self.slowed_share = self._slow_since = None
        self._shares = []

    def _stop(self, t_ns, status, period, **extra) -> Tick:
        return Tick(t_ns, status, 0.0, 0.0, period=period, **extra)

    def _fresh(self, t_ns: int) -> bool:
        odom = self.odom
        return odom is not None and abs(t_ns - odom.t_ns) * 1e-9 <= self.config.odom_timeout

    def _decide(self, t_ns: int, period: float) -> Tick:
        cfg, path, odom = self.config, self.path, self.odom
        if path is None:
            return self._stop(t_ns, Status.NO_REFERENCE, period)
        if self.latch is not None:      # the reference is still shown (reference_sample)
            return self._stop(t_ns, self.latch.status, period, ref=self._sample(t_ns))
        if any(self.controller.k2_conflicts(d) for d in path.directions):
            return self._stop(t_ns, Status.K2_SIGN, period)
        if self.anchor_ns is None:
            if not self._fresh(t_ns):       # it starts when it can first be tracked
                status = Status.NO_ODOMETRY if odom is None else Status.ODOMETRY_STALE
                return self._stop(t_ns, status, period)
            self.anchor_ns = t_ns
        self._progress(t_ns)
        offset = self.anchor_ns + self.scaling.delay_ns
        start_ns, end_ns = path.start_ns + offset, path.end_ns + offset
        settling = self.ended or t_ns > end_ns
        if t_ns < start_ns and not settling:
            return self._stop(t_ns, Status.NOT_STARTED, period)
        if settling:
            self.ended = True
            done = self._at_goal(t_ns, end_ns, offset, period)
            if done is not None:
                return done
        # Times relative to the path's start keep the float seconds small and exact.
        t = (t_ns - start_ns) * 1e-9
        at_ns = max(t_ns, end_ns) if settling else t_ns
        try:         # once ended, the goal (its last pose), whatever the clock did since
            ref = path.sample(at_ns - offset, t)
        except (TrajectoryError, ValueError):
            return self._stop(t_ns, Status.NON_FINITE, period)
        self._progress_ns = at_ns - self.scaling.delay_ns
        v_limit = 0.0
        if not settling:
            self._judge_hold(t_ns)
            ref = self._scaled(ref)
            limit = self.speed_limit
            if limit > 0.0:      # the command too, with headroom over a reference still above
                v_limit = max(limit, abs(ref.v) / (1.0 - SPEED_LIMIT_HEADROOM))
        if odom is None:
            return self._stop(t_ns, Status.NO_ODOMETRY, period, ref=ref)
        age = (t_ns - odom.t_ns) * 1e-9
        if age > cfg.odom_timeout or age < -cfg.odom_timeout:
            return self._stop(t_ns, Status.ODOMETRY_STALE, period, ref=ref, odom_age=age)
        # dt <= 0 (the clock stepped back less than a jump): no integration this tick.
        dt = (0.0 if self._last_tick_ns is None or t_ns <= self._last_tick_ns
              else (t_ns - self._last_tick_ns) * 1e-9)
        core_odom = Odometry((odom.t_ns - start_ns) * 1e-9, odom.x, odom.y, odom.theta,
                             odom.v, odom.w)
        # Rate limits from the last command while tracking; after a (re)start from the
        # robot's measured velocity (the odometry's twist), so the command ramps from it.
        prev = None if self._last_tick_ns is None else self._last_cmd
        try:
            # Held, the integral terms are stepped over 0 s: they keep the values they had
            # while the robot tracked, since their rates (b sign(sigma)) would integrate an
            # error the robot cannot reduce while something else holds it, and the robot
            # would lurch by what they wound up on release. The paper has no such case;
            # the feedback terms and the feed-forward (of the waiting reference: 0) still act.
            # Slowed, the law is given the velocities that, at the share of the command the
            # robot follows at, make the slowed reference's own: its feed-forward then asks
            # what the robot needs, and the integral terms need not wind up the difference
            # (at b_v = 0.05 m/s^2 that took seconds, the robot behind all the while). The
            # pose, and so the error, is the slowed reference's. Never more than the
            # unslowed reference's: while the rate still falls towards a small share, the
            # robot coasting, 1/share would ask it several times that. The paper has no
            # such case.
            share = self.slowed_share
            law_ref = ref
            if not settling and share is not None:
                divisor = max(share, self.scaling.rate)
                if divisor > 0.0:
                    law_ref = ref._replace(v=ref.v / divisor, w=ref.w / divisor)
            err, out = control_step(self.controller, law_ref, core_odom, t, dt, prev=prev,
                                    period=cfg.period, predict=cfg.predict_odometry,
                                    v_limit=v_limit, integrate=not self.held)
        except (NonFiniteInputError, ConfigError):
            return self._stop(t_ns, Status.NON_FINITE, period, ref=ref, odom_age=age)
        distance = err.distance
        if cfg.dist_stop > 0.0 and distance > cfg.dist_stop:
            self.latch = Latch(Status.TOO_FAR, t_ns, f"robot {distance:.3f} m from the "
                                                     f"reference (dist_stop {cfg.dist_stop} m)")
            return self._stop(t_ns, Status.TOO_FAR, period, ref=ref, err=err, odom_age=age,
                              distance=distance)
        v, w = out.v, out.w
        v_max, w_max = self.controller.gains.v_max, self.controller.gains.w_max
        if not (math.isfinite(v) and math.isfinite(w)):
            return self._stop(t_ns, Status.NON_FINITE, period, ref=ref, err=err, odom_age=age)
        self._last_tick_ns = t_ns
        self._last_cmd = (v, w)
        status = (Status.SETTLING if settling else Status.HELD if self.held
                  else Status.TRACKING)
        return Tick(t_ns, status, saturate(v, v_max), saturate(w, w_max),
                    ref=ref, err=err, out=out, odom_age=age, period=period, distance=distance)

    def _progress(self, t_ns: int) -> None:
        """Move ``s`` on over the time since the last tick, while the reference is under
        way (started, not ended); before its start and after its end ``s`` does not move."""
        path = self.path
        if self.ended or t_ns < path.start_ns + self.anchor_ns + self.scaling.delay_ns:
            self._scaled_ns, self._scale_dt = None, 0.0
            return
        last = self._scaled_ns
        dt_ns = 0 if last is None or t_ns <= last else t_ns - last
        self.scaling.advance(dt_ns)
        self._scaled_ns, self._scale_dt = t_ns, dt_ns * 1e-9

    def _scaled(self, ref: RefSample) -> RefSample:
        """``ref`` (the reference at ``s``) as followed: its velocities scaled by a rate
        moved towards the target the speed limit sets; ``ref`` itself while on schedule."""
        scaling = self.scaling
        target = (0.0 if self.held else
                  target_rate(ref.v, self.speed_limit * (1.0 - SPEED_LIMIT_HEADROOM)))
        if self.slowed_share is not None:
            target = min(target, self.slowed_share)
        if target == 1.0 and scaling.idle:
            return ref
        gains = self.controller.gains
        # Held as seen in the odometry, the reference brakes as hard as the command may
        # change: it has run on for the detection time, and each metre more is one to catch
        # up on release. Otherwise, and held by a monitor's STOP (heard as the robot starts
        # to brake: a reference stopped at once would wait behind the robot, and its command
        # ask it backwards), within speed_limit_accel, as the robot follows it.
        scaling.accel_v = (gains.accel_v_max if self.held and not self._monitor_held else
                           min(self.config.speed_limit_accel, gains.accel_v_max))
        scaling.accel_w = gains.accel_w_max
        return scaling.update(ref, target, self._scale_dt)

    def _twist(self) -> tuple[float, float]:
        return self.odom.v, self.odom.w

    def _followed_shares(self) -> tuple[float, float]:
        """The linear share and the share of the last command that the newest odometry's
        twist follows."""
        linear, share = shares(self._last_cmd, self._twist())
        return float(linear), float(share)

    def _follows(self, fraction: float) -> bool | None:
        """:func:`~dwmr_stsmc.core.following.follows` for the last command and the newest
        odometry's twist."""
        return follows(self._last_cmd, self._twist(), fraction)

    def _judge_hold(self, t_ns: int) -> None:
        """Hold or release the reference for the robot's following of the last command
        (module docstring)."""
        detect = self.config.hold_detect_time
        if self.monitor_action == MONITOR_STOP:
            # The monitor says so: held at once, the integral terms kept from its first
            # tick (or from when the robot stopped following, if that came first).
            if not self.held:
                self.held = self._monitor_held = True
                if self._unfollowed_ns is None:
                    self._unfollowed_ns = t_ns
                else:
                    self.controller.int_v, self.controller.int_w = self._spell_integrals
            self._end_slowdown()
            return
        if not detect > 0.0:
            self._end_hold()
            return
        if self._last_tick_ns is None or not self._fresh(t_ns):
            return          # no command of this spell of tracking yet, or nothing measured
        if self.held:
            if self._follows(RELEASE_FRACTION) is not False:
                self.held = self._monitor_held = False
                self._unfollowed_ns = None
        elif self._follows(HOLD_FRACTION) is not False:
            self._unfollowed_ns = None
        elif self._unfollowed_ns is None or gained(self._last_cmd, self._twist(),
                                                   self._hold_start):
            self._unfollowed_ns = t_ns
            self._hold_start = self._followed_shares()
            self._spell_integrals = (self.controller.int_v, self.controller.int_w)
        elif t_ns - self._unfollowed_ns >= round(detect * 1e9):
            self.held = True
            # What they integrated since the robot stopped following is undone too.
            self.controller.int_v, self.controller.int_w = self._spell_integrals
        if self.held:
            self._end_slowdown()
        else:
            self._judge_slowdown(t_ns, round(detect * 1e9))

    def _judge_slowdown(self, t_ns: int, detect_ns: int) -> None:
        """Slow the reference to the share of the linear command the robot follows at, or
        end the slowdown (``SLOW_FRACTION``). A command too small to tell ends a spell
        below the share, and leaves a slowdown as it is."""
        share = linear_share(self._last_cmd[0], self.odom.v)
        if share is None:
            if self.slowed_share is None:
                self._slow_since, self._shares = None, []
            return
        if self.slowed_share is not None:
            if share >= SLOW_RELEASE_FRACTION:
                self._end_slowdown()
                return
        elif share >= SLOW_FRACTION:
            self._slow_since, self._shares = None, []
            return
        elif self._slow_since is None or gained(self._last_cmd, self._twist(),
                                                self._slow_start, linear=True):
            self._slow_since, self._slow_start = t_ns, self._followed_shares()
        self._shares.append(share)
        window = max(1, int(round(detect_ns / (self.config.period * 1e9))))
        del self._shares[:-window]
        if self.slowed_share is not None or t_ns - self._slow_since >= detect_ns:
            self.slowed_share = min(1.0, max(0.0, sum(self._shares) / len(self._shares)))

    def _at_goal(self, t_ns: int, end_ns: int, offset: int, period: float) -> Tick | None:
        """After the reference's end: the stop at the goal (``GOAL_REACHED``) or after the
        settle time (``ENDED``), or None to keep closing on the goal (see the module doc)."""
        cfg, odom = self.config, self.odom
        if cfg.goal_xy_tolerance <= 0.0:
            return self._stop(t_ns, Status.ENDED, period)
        goal = self.path.sample(end_ns - offset, (end_ns - self.path.start_ns - offset) * 1e-9)
        if self.goal_reached_ns is not None:
            return self._stop(t_ns, Status.GOAL_REACHED, period, ref=goal)
        if self._fresh(t_ns):
            err = tracking_error(Pose(odom.x, odom.y, odom.theta), goal.pose)
            self.goal_error = (err.distance, abs(err.theta_e))
            if (err.distance <= cfg.goal_xy_tolerance
                    and abs(err.theta_e) <= cfg.goal_theta_tolerance):
                self.goal_reached_ns = t_ns
                return self._stop(t_ns, Status.GOAL_REACHED, period, ref=goal, err=err,
                                  distance=err.distance)
        if t_ns > end_ns + int(round(cfg.goal_settle_time * 1e9)):
            return self._stop(t_ns, Status.ENDED, period, ref=goal)
        return None

    def _sample(self, t_ns: int) -> RefSample | None:
        """The reference at ``t_ns`` (at its progress time, scaled by the current rate) if it
        has started and not ended, else None."""
        path, scaling = self.path, self.scaling
        if self.anchor_ns is None:
            return None
        offset = self.anchor_ns + scaling.delay_ns
        if not path.start_ns + offset <= t_ns <= path.end_ns + offset:
            return None
        try:
            ref = path.sample(t_ns - offset, (t_ns - path.start_ns - offset) * 1e-9)
        except (TrajectoryError, ValueError):
            return None
        return ref if scaling.idle else scale(ref, scaling.rate, scaling.rate_dot)

    @property
    def reference_start(self) -> str:
        """When the reference starts, for ``/diagnostics``."""
        path = self.path
        if path is None:
            return "none"
        if self.anchor_ns is None:
            return "at the first tick with fresh odometry"
        return f"{(path.start_ns + self.anchor_ns) * 1e-9:.3f}"

    def state_values(self, tick: Tick) -> tuple[float, ...]:
        """The ``controller_state`` values of a tick, in the order of
        :data:`dwmr_stsmc.bag.state.STATE_FIELDS` (:func:`~dwmr_stsmc.bag.state.state_row`)."""
        nan = math.nan
        err, out = tick.err, tick.out
        x_e, y_e, th_e = (nan, nan, nan) if err is None else err
        e = nan if err is None else err.distance
        if out is None:
            sv = sw = iv = iw = vr = wr = nan
        else:
            sv, sw, iv, iw, vr, wr = (out.sigma_v, out.sigma_w, out.int_v, out.int_w,
                                      out.v_raw, out.w_raw)
        progress = self._progress_ns
        if progress is None:
            s_sec = s_nsec = ds_dt = nan
        else:
            s_sec, s_nsec = divmod(progress, 1_000_000_000)
            ds_dt = self.scaling.rate
        return state_row(tick.t_ns, x_e=x_e, y_e=y_e, theta_e=th_e, e=e, sigma_v=sv, sigma_w=sw,
                         int_v=iv, int_w=iw, v_raw=vr, w_raw=wr, v_cmd=tick.v, w_cmd=tick.w,
                         period=tick.period, odom_age=tick.odom_age, s_sec=s_sec,
                         s_nsec=s_nsec, ds_dt=ds_dt,
                         held=1.0 if tick.status is Status.HELD else 0.0)
