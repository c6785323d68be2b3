"""What a Monte Carlo study runs: :class:`StudySpec` and its sampled robots.

A study runs every trajectory with every controller variant on the same sampled robots
(common random numbers). :mod:`dwmr_stsmc.analysis.study.parse` reads it from the command
line or a study file, checking every name and value.

- ``--vary NAME=LO:HI``: ``NAME`` uniform on ``[LO, HI)``, a real-valued field whose range
  holds both ends (``LO < HI``); ``--vary NAME=a,b,c``: a grid. The grids form a full
  factorial; ``runs`` robots are sampled once and run in every cell of it, so a study of
  ``runs`` robots and grids of 3 and 4 values has ``12 runs`` robots per controller.
- Sampling: one ``numpy.random.Generator(PCG64(seed))`` draws the uniform fields of every
  robot (``uniform(lows, highs, size=(runs, fields))``, the fields in the order given),
  then each robot's odometry-noise seed (``integers(0, 2**31 - 1, runs)``), unless
  ``uncertainty.seed`` is set or varied. The harsh class of ``dwmr bench study``, varied in
  its order, gives the benchmark's robots.
- A controller variant is ``[LABEL=]KIND[:NAME=VALUE...]``: ``stsmc``,
  ``fosmc_bl:eps_v=0:eps_w=0``, ``tuned=stsmc:a_v=1.2``; ``ff=none|reference`` is the
  kind's own feed-forward option (``feedforward``, ``feedforward_bl``,
  ``feedforward_kanayama``). Its settings win over ``--set``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from dwmr_stsmc.core import paper
from dwmr_stsmc.core.controllers import check_k2_direction
from dwmr_stsmc.core.errors import ConfigError, DwmrError
from dwmr_stsmc.core.run_config import RunConfig, Field, field_named
from dwmr_stsmc.core.plant import PROFILES

ENGINES = ("batch", "scalar")

SEED_FIELD = "uncertainty.seed"

# The kind's own name for the reference feed-forward (core.controllers.PARAMETERS).
FEEDFORWARD = {"stsmc": "feedforward", "fosmc_bl": "feedforward_bl",
               "kanayama": "feedforward_kanayama"}

MAX_ROBOTS = 10_000_000


def column_name(f: Field) -> str:
    """A field's column in ``runs.csv``: its name alone when that is unique, else qualified."""
    try:
        return f.name if field_named(f.name) == f else f.qualified
    except ConfigError:
        return f.qualified


@dataclass(frozen=True)
class Vary:
    """A varied field: uniform on ``[low, high)`` (``values`` empty) or a grid of ``values``."""

    name: str                    # qualified
    low: float = math.nan
    high: float = math.nan
    values: tuple = ()

    @property
    def is_grid(self) -> bool:
        return bool(self.values)

    @property
    def field(self) -> Field:
        return field_named(self.name)

    @property
    def column(self) -> str:
        return column_name(self.field)

    def text(self) -> str:
        """The ``--vary`` text of this field."""
        if self.is_grid:
            return f"{self.column}=" + ",".join(_text(v) for v in self.values)
        return f"{self.column}={self.low!r}:{self.high!r}"


def _text(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


@dataclass(frozen=True)
class Variant:
    """A controller kind with settings of its own, under a label (the ``controller``
    column of ``runs.csv``)."""

    label: str
    kind: str
    settings: tuple = ()         # ((qualified name, value), ...)

    @property
    def settings_dict(self) -> dict:
        return dict(self.settings)

    def text(self) -> str:
        """The canonical ``KIND[:NAME=VALUE...]`` text (without the label)."""
        return self.kind + "".join(f":{column_name(field_named(k))}={_text(v)}"
                                   for k, v in self.settings)


class Robot(NamedTuple):
    """One sampled robot: its index (``run``), its varied values by qualified name, and the
    odometry-noise seed (``uncertainty.seed``)."""

    run: int
    values: dict
    seed: int


@dataclass(frozen=True)
class StudySpec:
    """A study's configuration; what its figures depend on (not where or how fast it runs)."""

    trajectories: tuple = paper.TRAJECTORIES
    controllers: tuple = (Variant("stsmc", "stsmc"), Variant("fosmc_bl", "fosmc_bl"))
    runs: int = 100
    duration: float = 60.0
    seed: int = 0
    profile: str = "nominal"
    vary: tuple = ()                           # Vary, in the order given
    settings: tuple = ()                       # fixed fields: ((qualified, value), ...)
    engine: str = "batch"
    chunk: int = 0                             # runs per task; 0: chunk_for(total)
    metadata: tuple = field(default=(), compare=False)   # (key, value): notes, not config

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        """One line for what cannot be a study (each field is checked on parsing too)."""
        if not self.trajectories:
            raise ConfigError("a study needs at least one trajectory")
        if not self.controllers:
            raise ConfigError("a study needs at least one controller")
        labels = [c.label for c in self.controllers]
        if len(set(labels)) != len(labels):
            dup = sorted({x for x in labels if labels.count(x) > 1})
            raise ConfigError(f"controller {dup[0]!r} is given twice; label one of them "
                              "(LABEL=KIND:...)")
        if isinstance(self.runs, bool) or not isinstance(self.runs, int) or self.runs < 1:
            raise ConfigError(f"--runs must be an integer >= 1, got {self.runs!r}")
        if not (isinstance(self.duration, (int, float)) and math.isfinite(self.duration)
                and self.duration > 0):
            raise ConfigError(f"--duration must be finite and > 0, got {self.duration!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"--seed must be an integer >= 0, got {self.seed!r}")
        if self.profile not in PROFILES:
            raise ConfigError(f"unknown profile {self.profile!r}; known: {', '.join(PROFILES)}")
        if self.engine not in ENGINES:
            raise ConfigError(f"--engine must be one of {', '.join(ENGINES)}, got "
                              f"{self.engine!r}")
        if isinstance(self.chunk, bool) or not isinstance(self.chunk, int) or self.chunk < 0:
            raise ConfigError(f"--chunk must be an integer >= 1, got {self.chunk!r}")
        names = [v.name for v in self.vary]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ConfigError(f"--vary {dup[0]} is given twice")
        fixed = set(dict(self.settings))
        for v in self.vary:
            if v.name in fixed:
                raise ConfigError(f"{v.name} is both set (--set) and varied (--vary)")
        for c in self.controllers:
            for name in c.settings_dict:
                if name in names:
                    raise ConfigError(f"controller {c.label} sets {name}, which --vary varies")
        if self.robots > MAX_ROBOTS:
            raise ConfigError(f"{self.robots} robots per controller is more than "
                              f"{MAX_ROBOTS:,}; fewer --runs or smaller grids")

    # --- the sampled robots -------------------------------------------------------------
    @property
    def uniform(self) -> tuple:
        return tuple(v for v in self.vary if not v.is_grid)

    @property
    def grids(self) -> tuple:
        return tuple(v for v in self.vary if v.is_grid)

    @property
    def cells(self) -> int:
        return math.prod(len(v.values) for v in self.grids)

    @property
    def robots(self) -> int:
        """Robots per trajectory and controller: ``runs`` in each cell of the grids."""
        return self.runs * self.cells

    @property
    def total(self) -> int:
        return self.robots * len(self.trajectories) * len(self.controllers)

    def sample(self) -> list[Robot]:
        """Every robot (common to all controllers and trajectories): cell by cell of the
        grids (the first grid field slowest), the same ``runs`` sampled robots in each."""
        rng = np.random.Generator(np.random.PCG64(self.seed))
        uniform = self.uniform
        lows = np.array([v.low for v in uniform])
        highs = np.array([v.high for v in uniform])
        drawn = rng.uniform(lows, highs, size=(self.runs, len(uniform)))
        seeds = rng.integers(0, 2 ** 31 - 1, size=self.runs)
        grids = self.grids
        names = [v.name for v in uniform]
        out = []
        for cell, point in enumerate(itertools.product(*(v.values for v in grids))):
            fixed = {v.name: value for v, value in zip(grids, point)}
            for i in range(self.runs):
                values = {**{n: float(x) for n, x in zip(names, drawn[i])}, **fixed}
                out.append(Robot(cell * self.runs + i, values, int(seeds[i])))
        return out

    def experiment(self, trajectory: str, variant: Variant, robot: Robot) -> RunConfig:
        settings = {**dict(self.settings), **robot.values, **variant.settings_dict}
        if SEED_FIELD not in settings:
            settings[SEED_FIELD] = robot.seed
        return RunConfig.of(trajectory, variant.kind, self.profile, self.duration,
                             settings=settings)

    def rows(self) -> list[tuple[str, Variant, Robot, RunConfig]]:
        """``(trajectory, variant, robot, experiment)`` of every run, in the order of
        ``runs.csv``: by trajectory, controller, robot. Every experiment is built (and so
        checked) here, before anything runs; a bad combination names its run."""
        robots = self.sample()
        out, checked = [], set()
        for trajectory in self.trajectories:
            for variant in self.controllers:
                for robot in robots:
                    try:
                        exp = self.experiment(trajectory, variant, robot)
                        _check_runnable(exp, checked)
                    except DwmrError as err:
                        raise type(err)(f"{trajectory} {variant.label} run {robot.run}: "
                                        f"{err}") from None
                    out.append((trajectory, variant, robot, exp))
        return out

    # --- YAML ---------------------------------------------------------------------------
    def to_mapping(self) -> dict:
        """The study file's keys (:func:`spec_from_mapping` reads them back)."""
        out = {"trajectories": list(self.trajectories),
               "controllers": [c.text() if c.label == c.text() else _variant_mapping(c)
                               for c in self.controllers],
               "runs": self.runs, "duration": float(self.duration), "seed": self.seed,
               "profile": self.profile,
               "vary": {v.column: ({"grid": list(v.values)} if v.is_grid else
                                   {"uniform": [v.low, v.high]}) for v in self.vary},
               "set": {column_name(field_named(k)): v for k, v in self.settings},
               "engine": self.engine}
        if self.chunk:
            out["chunk"] = self.chunk
        return out


def _variant_mapping(c: Variant) -> dict:
    out = {"name": c.label, "kind": c.kind}
    if c.settings:
        out["set"] = {column_name(field_named(k)): v for k, v in c.settings}
    return out


def _check_runnable(exp: RunConfig, checked: set) -> None:
    """What the engines would refuse later: a trajectory that cannot be made (an unknown
    shape, a missing file; once per distinct one) and Theorem 2's k2 direction."""
    key = (exp.trajectory, exp.gains)
    if key in checked:
        return
    traj = exp.trajectory.build()
    if exp.controller != "kanayama":
        check_k2_direction(exp.gains.k2, traj.direction, exp.gains.k2_sign_rule)
    checked.add(key)


def chunk_for(total: int, max_chunk: int) -> int:
    """Runs per task when the study does not say: ``max_chunk`` (wide arrays pay for the
    engine's per-step overhead), or half the study when it is smaller than two chunks.
    It depends on the study only (never on the workers), so a resumed study on another
    machine finds its chunks."""
    return max(1, min(max_chunk, math.ceil(total / 2)))


__all__ = ["ENGINES", "FEEDFORWARD", "Robot", "StudySpec", "Variant", "Vary", "chunk_for",
           "column_name"]
