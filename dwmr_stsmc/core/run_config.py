"""The one record of a run: :class:`RunConfig`, and ``--set NAME=VALUE`` on any field of it.

An experiment is a trajectory with its options (:class:`TrajectorySpec`), a controller's
typed gains (:mod:`dwmr_stsmc.core.controllers`), the Powerbot's physical parameters and
its uncertainties (:mod:`dwmr_stsmc.core.plant`), and how long and how often it runs. The
offline closed loop (:meth:`RunConfig.run`), the batch engine, the ROS experiment (which
hands every field to the nodes) and the study all take this record, so an option set on
the command line reaches every one of them.

Settable fields (:data:`FIELDS`) are named ``section.name``: ``trajectory.v``,
``controller.a_v``, ``plant.mass``, ``uncertainty.payload``, ``run.duration``. A name
that is unique across sections may be given alone (``payload``, ``v``, ``a_v``); ``v_max``
and ``w_max`` exist in the plant (the firmware's clamp) and the controller (its command's
saturation) and must be qualified. :func:`parse_settings` reads ``NAME=VALUE`` texts and
checks each value against its field's :class:`~dwmr_stsmc.core.params.Param` (type,
range): an unknown name or a bad value is one :class:`ConfigError` line naming the field
and its range, before anything runs.
"""

from __future__ import annotations

import difflib
import hashlib
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Mapping, NamedTuple

from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD, ClosedLoopResult, run_closed_loop
from dwmr_stsmc.core.controllers import PARAMETERS, Gains, StsmcGains, controller_for, gains_for
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.params import Param, coerce, parse
from dwmr_stsmc.core.plant import (
    POWERBOT_PARAMETERS,
    PROFILES,
    UNCERTAINTY_PARAMETERS,
    Powerbot,
    PowerbotParams,
    Uncertainty,
    profile,
)
from dwmr_stsmc.core.trajectories import DEFAULT_ACCEL_LIMIT, SHAPES, make_trajectory

# Options of the analytic shapes (make_trajectory's), with what they allow. 0 for v and w
# means the shape's own (C1: 0.5 m/s, pi/10 rad/s; C2: 1 m/s, pi/5 rad/s; line 0.5 m/s).
TRAJECTORY_PARAMETERS: dict[str, Param] = {
    "v": Param(0.0, "speed of a circle or line, top speed of an untimed x,y CSV path, m/s (0: "
                    "the shape's default; < 0 for a line driven backward)", -10.0, 10.0),
    "w": Param(0.0, "turn rate of a circle, rad/s (0: the shape's default)", -20.0, 20.0),
    "size": Param(2.0, "figure8 amplitude, m", 1e-3, 1e3),
    "period": Param(30.0, "figure8 period, s", 0.1, 1e5),
    "ramp_in": Param(True, "start at rest, the acceleration limited to accel_limit (a "
                           "half-cosine ramp of the reference)"),
    "accel_limit": Param(DEFAULT_ACCEL_LIMIT, "ramp-in acceleration limit, m/s^2", 1e-3, 100.0),
}
RUN_PARAMETERS: dict[str, Param] = {
    "duration": Param(60.0, "simulated time of the run, s", 1e-3, 1e6),
    "control_period": Param(CONTROL_PERIOD, "period of the kinematic controller, s "
                                            "(paper: 0.015)", 1e-3, 1.0),
    "predict": Param(True, "the controller predicts the pose from the odometry stamp to the "
                           "control instant"),
}


@dataclass(frozen=True)
class TrajectorySpec:
    """A core trajectory by name (:data:`~dwmr_stsmc.core.trajectories.SHAPES` or a CSV
    file) and its options (:data:`TRAJECTORY_PARAMETERS`)."""

    name: str = "C1"
    v: float = 0.0
    w: float = 0.0
    size: float = 2.0
    period: float = 30.0
    ramp_in: bool = True
    accel_limit: float = DEFAULT_ACCEL_LIMIT
    file: str = ""

    def __post_init__(self) -> None:
        for name, spec in TRAJECTORY_PARAMETERS.items():
            object.__setattr__(self, name, coerce(name, spec, getattr(self, name)))

    def build(self, *, start: float = 0.0, x0: float = 0.0, y0: float = 0.0,
              theta0: float = 0.0, duration: float | None = None):
        """The trajectory (``TrajectoryError`` if it cannot be made), starting at ``start``."""
        kwargs = dict(start=start, ramp_in=self.ramp_in, accel_limit=self.accel_limit,
                      size=self.size, period=self.period, x0=x0, y0=y0, theta0=theta0)
        if self.v != 0.0:
            kwargs["v"] = self.v
        if self.w != 0.0:
            kwargs["w"] = self.w
        if duration is not None:
            kwargs["duration"] = duration
        if self.file:
            kwargs["file"] = self.file
        return make_trajectory(self.name, **kwargs)


class Field(NamedTuple):
    """A settable field of an experiment: its section, name and description."""

    section: str
    name: str
    spec: Param

    @property
    def qualified(self) -> str:
        return f"{self.section}.{self.name}"


FIELDS: dict[str, Field] = {
    f.qualified: f for f in (
        [Field("trajectory", n, s) for n, s in TRAJECTORY_PARAMETERS.items()]
        + [Field("controller", n, s) for n, s in PARAMETERS.items()]
        + [Field("plant", n, s) for n, s in POWERBOT_PARAMETERS.items()]
        + [Field("uncertainty", n, s) for n, s in UNCERTAINTY_PARAMETERS.items()]
        + [Field("run", n, s) for n, s in RUN_PARAMETERS.items()])}


def field_named(name: str) -> Field:
    """The field ``name`` (qualified, or unique without its section), or :class:`ConfigError`."""
    if name in FIELDS:
        return FIELDS[name]
    matches = [f for f in FIELDS.values() if f.name == name]
    if len(matches) == 1:
        return matches[0]
    if matches:
        options = " or ".join(f"{f.qualified} ({f.spec.description.split(',')[0]})"
                              for f in matches)
        raise ConfigError(f"{name} is a field of several sections: say {options}")
    names = sorted({f.name for f in FIELDS.values()} | set(FIELDS))
    close = difflib.get_close_matches(name, names, n=1)
    hint = f" (did you mean {close[0]}?)" if close else ""
    raise ConfigError(f"unknown field {name!r}{hint}; the fields are those of trajectory, "
                      "controller, plant, uncertainty and run (dwmr fields lists them)")


def parse_settings(texts) -> dict[str, object]:
    """``NAME=VALUE`` texts (``--set``) as ``{qualified name: value}``, each checked."""
    out: dict[str, object] = {}
    for text in texts:
        name, sep, raw = str(text).partition("=")
        if not sep or not name.strip():
            raise ConfigError(f"--set needs NAME=VALUE, got {text!r}")
        f = field_named(name.strip())
        try:
            out[f.qualified] = parse(f.qualified, f.spec, raw)
        except ConfigError as err:
            raise ConfigError(f"--set {text}: {err}") from None
    return out


@dataclass(frozen=True)
class RunConfig:
    """One configuration of the closed loop, every field typed (see the module docstring).

    ``profile`` names where the uncertainties came from (a label for names and tables);
    ``uncertainty`` holds them, overrides included.
    """

    trajectory: TrajectorySpec = field(default_factory=TrajectorySpec)
    gains: Gains = field(default_factory=StsmcGains)
    plant: PowerbotParams = field(default_factory=PowerbotParams)
    uncertainty: Uncertainty = field(default_factory=lambda: PROFILES["nominal"])
    profile: str = "nominal"
    duration: float = 60.0
    control_period: float = CONTROL_PERIOD
    predict: bool = True

    def __post_init__(self) -> None:
        for name, spec in RUN_PARAMETERS.items():
            object.__setattr__(self, name, coerce(name, spec, getattr(self, name)))

    @classmethod
    def of(cls, trajectory: str = "C1", controller: str = "stsmc", profile_name: str = "nominal",
           duration: float = 60.0, *, settings: Mapping[str, object] | None = None,
           gains: Mapping[str, object] | None = None) -> "RunConfig":
        """An experiment by names: a shape, a controller kind, a profile; ``gains`` flat
        controller parameters, ``settings`` fields by (qualified) name (:func:`parse_settings`'s
        output or plain values)."""
        exp = cls(TrajectorySpec(trajectory), gains_for(controller, gains or {}),
                  PowerbotParams(), profile(profile_name), profile_name, duration)
        return exp.with_settings(settings or {})

    @property
    def controller(self) -> str:
        return self.gains.kind

    def with_settings(self, settings: Mapping[str, object]) -> "RunConfig":
        """A copy with fields set by (qualified) name; a controller field that this kind
        does not use is ignored (a study sets ``a_v`` for STSMC beside FOSMC-BL)."""
        by_section: dict[str, dict] = {}
        for name, value in settings.items():
            f = field_named(name)
            by_section.setdefault(f.section, {})[f.name] = coerce(f.qualified, f.spec, value)
        exp = self
        if "trajectory" in by_section:
            exp = replace(exp, trajectory=replace(exp.trajectory, **by_section["trajectory"]))
        if "controller" in by_section:
            exp = replace(exp, gains=gains_for(exp.controller,
                                               {**asdict(exp.gains), **by_section["controller"]}))
        for section in ("plant", "uncertainty"):
            if section in by_section:
                try:
                    exp = replace(exp, **{section: replace(getattr(exp, section),
                                                           **by_section[section])})
                except (TypeError, ValueError) as err:
                    raise ConfigError(f"{section}: {err}") from err
        if "run" in by_section:
            exp = replace(exp, **by_section["run"])
        return exp

    def settings(self) -> dict[str, object]:
        """The fields that differ from the defaults of its trajectory, kind and profile."""
        base = RunConfig.of(self.trajectory.name, self.controller, self.profile,
                             self.duration)
        out = {}
        for section, mine, theirs in (("trajectory", self.trajectory, base.trajectory),
                                      ("controller", self.gains, base.gains),
                                      ("plant", self.plant, base.plant),
                                      ("uncertainty", self.uncertainty, base.uncertainty)):
            for f in fields(mine):
                if f.name in ("name", "file"):
                    continue
                if getattr(mine, f.name) != getattr(theirs, f.name):
                    out[f"{section}.{f.name}"] = getattr(mine, f.name)
        for name in ("control_period", "predict"):
            if getattr(self, name) != getattr(base, name):
                out[f"run.{name}"] = getattr(self, name)
        return out

    @property
    def name(self) -> str:
        """A file-system name: ``C1_stsmc[_profile][_nopredict][_<settings>]``."""
        shape = self.trajectory.name
        if shape.lower().endswith(".csv"):      # a file: its stem, not a path of folders
            shape = shape.replace("\\", "/").rsplit("/", 1)[-1][:-4]
        base = f"{shape}_{self.controller}"
        if self.profile != "nominal":
            base += f"_{self.profile}"
        if not self.predict:
            base += "_nopredict"
        changed = {k: v for k, v in self.settings().items() if k != "run.predict"}
        if changed:
            text = "_".join(f"{k.split('.')[-1]}{v:g}" if isinstance(v, float) else
                            f"{k.split('.')[-1]}{v}" for k, v in sorted(changed.items()))
            if len(text) > 64:
                text = "set" + hashlib.sha1(text.encode()).hexdigest()[:8]
            base += "_" + text
        return base

    def build(self):
        """The trajectory, controller and plant of this configuration, robot on the start pose."""
        traj = self.trajectory.build()
        ctrl = controller_for(self.gains)
        start = traj.sample(traj.start)
        plant = Powerbot(self.plant, self.uncertainty, pose=start.pose)
        return traj, ctrl, plant

    def run(self) -> ClosedLoopResult:
        traj, ctrl, plant = self.build()
        return run_closed_loop(traj, ctrl, plant, duration=self.duration,
                               period=self.control_period, predict=self.predict)


__all__ = ["RunConfig", "FIELDS", "Field", "RUN_PARAMETERS", "SHAPES", "TRAJECTORY_PARAMETERS",
           "TrajectorySpec", "field_named", "parse_settings"]
