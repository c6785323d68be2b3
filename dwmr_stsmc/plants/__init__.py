"""Plants beside the core's emulation: one module per physics engine, each offering the
interface of :class:`dwmr_stsmc.core.plant.Powerbot` on the same records.

=====================  ===============================================================
:mod:`.mujoco`         :class:`~.mujoco.MujocoPowerbot`, the Powerbot on MuJoCo's contact
                       physics, and its :class:`~.mujoco.World`
=====================  ===============================================================

:func:`make_plant` builds a plant by name, :func:`run` runs a
:class:`~dwmr_stsmc.core.run_config.RunConfig` on one. The engines are optional extras,
imported only when their plant is built.
"""

from __future__ import annotations

import math

import numpy as np

from dwmr_stsmc.core.closed_loop import ClosedLoopResult, run_closed_loop
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.geometry import Pose, wrap_angle
from dwmr_stsmc.core.plant import Powerbot, PowerbotParams, Uncertainty

PLANTS = ("emulated", "mujoco")


def check_plant(name: str) -> str:
    """``name`` if it is one of :data:`PLANTS`, else a :class:`ConfigError` naming it."""
    if name not in PLANTS:
        raise ConfigError(f"unknown plant {name!r}; known: {', '.join(PLANTS)}")
    return name


def make_plant(name: str, params: PowerbotParams, uncertainty: Uncertainty, pose: Pose,
               world=None) -> Powerbot:
    """The plant ``name`` (:data:`PLANTS`) on the start ``pose``; ``world`` (a
    :class:`~.mujoco.World`, flat floor if None) is MuJoCo's only."""
    check_plant(name)
    if name == "emulated":
        if world is not None:
            raise ConfigError("a world needs the mujoco plant; the emulated one has no floor")
        return Powerbot(params, uncertainty, pose=pose)
    from dwmr_stsmc.plants.mujoco import MujocoPowerbot, World

    return MujocoPowerbot(params, uncertainty, pose=pose, world=world or World())


def run(config, plant: str = "emulated", world=None) -> ClosedLoopResult:
    """``config`` (a :class:`~dwmr_stsmc.core.run_config.RunConfig`) run on ``plant``:
    the same trajectory, controller and start as :meth:`RunConfig.run`. On a plant other
    than the emulated one the metrics gain how far the odometry ended from the truth,
    ``odom_drift_m`` and ``odom_drift_rad`` (the errors are the truth's; the controller
    sees only the odometry), and ``stalled_s``: how long the robot truly moved at less than
    a tenth of a commanded speed above 0.05 m/s (stuck on a ramp, or its wheels spinning)."""
    if plant == "emulated" and world is None:
        return config.run()
    traj, ctrl, _ = config.build()
    body = make_plant(plant, config.plant, config.uncertainty, traj.sample(traj.start).pose,
                      world)
    result = run_closed_loop(traj, ctrl, body, duration=config.duration,
                             period=config.control_period, predict=config.predict)
    result.metrics["odom_drift_m"] = math.hypot(body.pose.x - body.odom_pose.x,
                                                body.pose.y - body.odom_pose.y)
    result.metrics["odom_drift_rad"] = abs(wrap_angle(body.pose.theta - body.odom_pose.theta))
    result.metrics["stalled_s"] = stalled_time(result)
    return result


def stalled_time(result: ClosedLoopResult) -> float:
    """Seconds between control instants in which the true speed stayed below a tenth of a
    commanded ``|v_c|`` above 0.05 m/s (the thresholds are this package's choice: a robot
    that moves at 10 % of what it is told is not following, a command below 5 cm/s is
    none)."""
    t = result.column("t")
    dt = np.diff(t)
    speed = np.hypot(np.diff(result.column("x")), np.diff(result.column("y"))) / dt
    asked = np.abs(result.column("v_c")[:-1])
    return float(np.sum(dt[(asked > 0.05) & (speed < 0.1 * asked)]))


__all__ = ["PLANTS", "check_plant", "make_plant", "run", "stalled_time"]
