"""Core experiments from the fields a test varies (the batch and uncertainty tests)."""

from __future__ import annotations

from dataclasses import replace

from dwmr_stsmc.core.run_config import RunConfig


def run_config(trajectory="C1", controller="stsmc", profile="nominal", duration=60.0, *,
               controller_params=(), uncertainty_params=(), plant_params=(),
               trajectory_params=(), ramp_in=True, period=None, predict=True) -> RunConfig:
    """An :class:`RunConfig` from the fields a test varies, by section."""
    settings = {**{f"uncertainty.{k}": v for k, v in uncertainty_params},
                **{f"plant.{k}": v for k, v in plant_params},
                **{f"trajectory.{k}": v for k, v in trajectory_params}}
    if not ramp_in:
        settings["trajectory.ramp_in"] = False
    if period is not None:
        settings["run.control_period"] = period
    if not predict:
        settings["run.predict"] = False
    file = dict(trajectory_params).get("file")
    if file is not None:
        settings.pop("trajectory.file")
    exp = RunConfig.of(trajectory, controller, profile, duration,
                        gains=dict(controller_params), settings=settings)
    return exp if file is None else replace(exp, trajectory=replace(exp.trajectory, file=file))
