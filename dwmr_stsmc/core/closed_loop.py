"""The closed loop without ROS: kinematic controller every 15 ms (ZOH) around the Powerbot.

At each control instant ``t_k = k T`` the controller takes the newest odometry sample,
optionally predicts the pose from the sample's stamp to ``t_k`` (the Powerbot's SIP
packets come every 100 ms by default), computes the tracking error (10) against the
reference at ``t_k`` and issues ``eta_c``; the plant then runs its 5 ms loops up to
``t_{k+1}``. Metrics use the true pose at the control instants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dwmr_stsmc.core.controllers import Controller, ControlOutput, check_k2_direction
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.following import spell_ticks
from dwmr_stsmc.core.geometry import Pose, TrackingError, tracking_error, unicycle_step
from dwmr_stsmc.core.metrics import summarize
from dwmr_stsmc.core.plant import Odometry, Powerbot

CONTROL_PERIOD = 0.015  # s, paper Section 4.1

# Columns of ClosedLoopResult.data, one row per control instant.
COLUMNS = ("t", "x", "y", "theta", "v", "w", "x_r", "y_r", "theta_r", "v_r", "w_r",
           "x_e", "y_e", "theta_e", "v_c", "w_c", "v_raw", "w_raw", "sigma_v", "sigma_w",
           "int_v", "int_w", "odom_age")


@dataclass(frozen=True)
class ClosedLoopResult:
    """Time series of a run (``data[:, COLUMNS.index(name)]``) and its metrics."""

    data: np.ndarray
    metrics: dict

    def column(self, name: str) -> np.ndarray:
        return self.data[:, COLUMNS.index(name)]


def predict_pose(odom: Odometry, t: float) -> Pose:
    """Propagate an odometry pose from its stamp to ``t`` with its own twist (1)."""
    pose = Pose(odom.x, odom.y, odom.theta)
    dt = t - odom.t
    return unicycle_step(pose, odom.v, odom.w, dt) if dt > 0.0 else pose


def control_step(controller: Controller, ref, odom: Odometry, t: float, dt: float, *,
                 prev: tuple[float, float] | None = None, period: float = CONTROL_PERIOD,
                 predict: bool = True, v_limit: float = 0.0, integrate: bool = True
                 ) -> tuple[TrackingError, ControlOutput]:
    """One control instant ``t``: the pose the controller believes (the odometry sample,
    predicted to ``t`` when ``predict``), the tracking error (10) against the reference
    sample ``ref`` and the controller's step over ``dt``. Shared by :func:`run_closed_loop`
    and the controller node, so both run the same sequence.

    The command stays within the rate limits of the previous command ``prev`` (the first
    step after a (re)start has ``dt = 0`` and ``prev`` the robot's measured velocity: the
    command then ramps from what the robot does, over one ``period``); ``prev=None`` is
    the odometry's own twist.

    ``v_limit > 0`` (a speed limit) narrows the box to ``|v_c| <= v_limit`` as far as the
    rate limits allow (from above it, the nearest edge they reach), so that the integral
    terms do not wind up against it either; 0 leaves the box as it is. ``integrate=False``
    leaves the integral terms where they are (:meth:`Controller.step`)."""
    measured = predict_pose(odom, t) if predict else Pose(odom.x, odom.y, odom.theta)
    err = tracking_error(measured, ref.pose)
    prev_v, prev_w = (odom.v, odom.w) if prev is None else prev
    box = controller.rate_box(prev_v, prev_w, dt if dt > 0.0 else period)
    if v_limit > 0.0:
        box = box._replace(v_lo=max(box.v_lo, min(-v_limit, box.v_hi)),
                           v_hi=min(box.v_hi, max(v_limit, box.v_lo)))
    return err, controller.step(err, ref, dt, box=box, integrate=integrate)


def control_steps(duration: float, period: float) -> int:
    """Number of control periods in ``duration`` (the run has one instant more), or
    :class:`ConfigError` for a period or duration that is not finite and > 0."""
    if not (period > 0.0 and math.isfinite(period)):
        raise ConfigError(f"control period must be > 0, got {period!r}")
    if not (duration > 0.0 and math.isfinite(duration)):
        raise ConfigError(f"duration must be finite and > 0, got {duration!r}")
    return int(round(duration / period))


def run_closed_loop(trajectory, controller: Controller, plant: Powerbot, *,
                    duration: float, period: float = CONTROL_PERIOD,
                    predict: bool = True) -> ClosedLoopResult:
    """Run ``duration`` seconds and return the time series and :func:`summarize` metrics."""
    steps = control_steps(duration, period)
    if controller.k2_conflicts(trajectory.direction):
        check_k2_direction(controller.gains.k2, trajectory.direction, False)
    rows = np.empty((steps + 1, len(COLUMNS)))
    twist = np.empty((steps + 1, 2))     # the odometry's, as the controller node judges it
    odom = None  # the plant emits its first odometry sample at its start time
    t0 = plant.t
    last_t = None
    out = None
    for k in range(steps + 1):
        t = t0 + k * period
        samples = plant.take_odometry()
        if samples:
            odom = samples[-1]
        twist[k] = odom.v, odom.w
        ref = trajectory.sample(t)
        _, out = control_step(controller, ref, odom, t, 0.0 if last_t is None else t - last_t,
                              prev=None if out is None else (out.v, out.w), period=period,
                              predict=predict)
        last_t = t
        plant.command(t, out.v, out.w)
        true_err = tracking_error(plant.pose, ref.pose)
        rows[k] = (t, *plant.pose, plant.v, plant.w, ref.x, ref.y, ref.theta, ref.v, ref.w,
                   *true_err, *out, t - odom.t)
        plant.advance(t + period)
    result_t = rows[:, 0]
    e = np.hypot(rows[:, COLUMNS.index("x_e")], rows[:, COLUMNS.index("y_e")])
    metrics = summarize(result_t - t0, e, rows[:, COLUMNS.index("theta_e")],
                        rows[:, COLUMNS.index("v_c")], rows[:, COLUMNS.index("w_c")])
    metrics["torque_saturated_s"] = plant.saturated_loops * plant.params.loop_period
    metrics.update(spell_ticks(rows[:, COLUMNS.index("v_c")], rows[:, COLUMNS.index("w_c")],
                               twist[:, 0], twist[:, 1], period))
    return ClosedLoopResult(rows, metrics)


__all__ = ["COLUMNS", "CONTROL_PERIOD", "ClosedLoopResult", "control_step", "control_steps",
           "predict_pose", "run_closed_loop"]
