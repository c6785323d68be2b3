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

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from dwmr_stsmc.core import paper
from dwmr_stsmc.core.controllers import check_k2_direction
from dwmr_stsmc.core.errors import ConfigError, DwmrError
from dwmr_stsmc.core.plant import PROFILES
from dwmr_stsmc.core.run_config import Field, RunConfig, field_named
from dwmr_stsmc.plants import check_plant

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


class Robots:
    """The sampled robots of a study, held as what their rows of ``runs.csv`` hold: the
    uniform draws (``runs x fields``) and the noise seeds (``runs``), shared by every cell
    of the grids (a cell's grid values follow from its index). A :class:`Robot` is made on
    demand, so a study of millions of robots holds a few numbers per robot.

    The draws are :meth:`StudySpec.sample`'s: one ``Generator(PCG64(seed))``,
    ``uniform(lows, highs, size=(runs, fields))`` then ``integers(0, 2**31 - 1, runs)``."""

    def __init__(self, spec: "StudySpec") -> None:
        rng = np.random.Generator(np.random.PCG64(spec.seed))
        uniform = spec.uniform
        lows = np.array([v.low for v in uniform])
        highs = np.array([v.high for v in uniform])
        self.drawn = rng.uniform(lows, highs, size=(spec.runs, len(uniform)))
        self.seeds = rng.integers(0, 2 ** 31 - 1, size=spec.runs)
        self.names = tuple(v.name for v in uniform)
        self.grids = spec.grids
        self.runs = spec.runs
        self.cells = spec.cells

    def __len__(self) -> int:
        return self.runs * self.cells

    def _digits(self, cell: int) -> list[int]:
        """The index of each grid's value in ``cell`` (the first grid slowest, as
        ``itertools.product``)."""
        digits = []
        for v in reversed(self.grids):
            cell, k = divmod(cell, len(v.values))
            digits.append(k)
        return digits[::-1]

    def point(self, cell: int) -> dict:
        """The grid values of ``cell``, by qualified name."""
        return {v.name: v.values[k] for v, k in zip(self.grids, self._digits(cell), strict=True)}

    def cell_with(self, grid: int, value: int) -> int:
        """The first cell in which grid ``grid`` takes its ``value``-th value."""
        stride = math.prod(len(v.values) for v in self.grids[grid + 1:])
        return value * stride

    def uniform_values(self, j: int) -> dict:
        """Sampled robot ``j``'s uniform fields, by qualified name."""
        return {n: float(x) for n, x in zip(self.names, self.drawn[j], strict=True)}

    def robot(self, i: int) -> Robot:
        cell, j = divmod(i, self.runs)
        return Robot(i, {**self.uniform_values(j), **self.point(cell)}, int(self.seeds[j]))

    def column(self, name: str) -> np.ndarray:
        """Every robot's value of the varied field ``name`` (qualified), in robot order."""
        if name in self.names:
            return np.tile(self.drawn[:, self.names.index(name)], self.cells)
        g = next(i for i, v in enumerate(self.grids) if v.name == name)
        per_cell = np.empty(self.cells, dtype=object)
        per_cell[:] = [self.grids[g].values[self._digits(c)[g]] for c in range(self.cells)]
        return np.repeat(per_cell, self.runs)

    def grid_index(self, name: str) -> np.ndarray:
        """Per robot, the index of its value in the grid of ``name``."""
        g = next(i for i, v in enumerate(self.grids) if v.name == name)
        stride = math.prod(len(v.values) for v in self.grids[g + 1:])
        cells = (np.arange(self.cells) // stride) % len(self.grids[g].values)
        return np.repeat(cells, self.runs)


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
    plant: str = "emulated"                    # dwmr_stsmc.plants.PLANTS
    world: tuple = ()                          # the MuJoCo plant's floor: ((field, value), ...)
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
        check_plant(self.plant)
        if self.plant == "emulated" and self.world:
            raise ConfigError("a world needs plant: mujoco")
        if self.plant != "emulated":
            if self.engine != "batch":
                raise ConfigError(f"--engine {self.engine} is the emulated plant's; the "
                                  f"{self.plant} plant runs one run at a time")
            from dwmr_stsmc.core.plant import PowerbotParams
            from dwmr_stsmc.plants.mujoco import World, check_world

            check_world(World.from_mapping(dict(self.world)), PowerbotParams())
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

    def robots_sampled(self) -> "Robots":
        """The sampled robots, held compactly (:class:`Robots`)."""
        return Robots(self)

    def sample(self) -> list[Robot]:
        """Every robot (common to all controllers and trajectories): cell by cell of the
        grids (the first grid field slowest), the same ``runs`` sampled robots in each."""
        robots = self.robots_sampled()
        return [robots.robot(i) for i in range(len(robots))]

    def experiment(self, trajectory: str, variant: Variant, robot: Robot) -> RunConfig:
        settings = {**dict(self.settings), **robot.values, **variant.settings_dict}
        if SEED_FIELD not in settings:
            settings[SEED_FIELD] = robot.seed
        return RunConfig.of(trajectory, variant.kind, self.profile, self.duration,
                             settings=settings)

    def row(self, index: int) -> tuple[str, Variant, int]:
        """Row ``index`` of ``runs.csv`` as ``(trajectory, variant, robot index)``: rows go
        by trajectory, controller, robot."""
        group, robot = divmod(index, self.robots)
        t, c = divmod(group, len(self.controllers))
        return self.trajectories[t], self.controllers[c], robot

    def experiments(self, robots: "Robots", start: int, stop: int) -> tuple[RunConfig, ...]:
        """The experiments of rows ``start`` to ``stop`` (one chunk), built now: a study
        builds its runs chunk by chunk, never all at once. The fields shared by a cell's
        robots are set once per cell; a run that cannot be built names its run."""
        out, checked = [], set()
        base_of: tuple = (None, None)
        for index in range(start, stop):
            trajectory, variant, i = self.row(index)
            cell, j = divmod(i, self.runs)
            try:
                if base_of[0] != (trajectory, variant.label, cell):
                    base_of = ((trajectory, variant.label, cell),
                               self._cell_experiment(trajectory, variant, robots.point(cell)))
                base, seeded = base_of[1]
                own = robots.uniform_values(j)
                if not seeded:
                    own[SEED_FIELD] = int(robots.seeds[j])
                exp = base.with_settings(own) if own else base
                _check_runnable(exp, checked)
            except DwmrError as err:
                raise type(err)(f"{trajectory} {variant.label} run {i}: {err}") from None
            out.append(exp)
        return tuple(out)

    def _cell_experiment(self, trajectory: str, variant: Variant, point: dict):
        """The experiment of a cell before its robots' own values, and whether the noise
        seed is fixed (``--set``, a grid or the variant) rather than the robot's."""
        settings = {**dict(self.settings), **point, **variant.settings_dict}
        uniform = {v.name for v in self.uniform}
        return (RunConfig.of(trajectory, variant.kind, self.profile, self.duration,
                              settings=settings),
                SEED_FIELD in settings or SEED_FIELD in uniform)

    def check_runs(self, robots: "Robots") -> None:
        """What every run shares, checked before anything runs (one line naming the run):
        each trajectory and controller with the first robot of each grid value, and with
        each uniform field at both ends of its range. A run that fails for another
        combination of values fails when its chunk is built."""
        cells = {0}
        for g, v in enumerate(self.grids):
            cells.update(robots.cell_with(g, k) for k in range(len(v.values)))
        corners = [{v.name: getattr(v, end) for v in self.uniform} for end in ("low", "high")]
        checked: set = set()
        for trajectory in self.trajectories:
            for variant in self.controllers:
                for cell in sorted(cells):
                    i = cell * self.runs
                    try:
                        base, seeded = self._cell_experiment(trajectory, variant,
                                                             robots.point(cell))
                        for own in ([robots.uniform_values(0)] + (corners if self.uniform
                                                                  else [])):
                            if not seeded:
                                own = {**own, SEED_FIELD: int(robots.seeds[0])}
                            _check_runnable(base.with_settings(own), checked)
                    except DwmrError as err:
                        raise type(err)(f"{trajectory} {variant.label} run {i}: "
                                        f"{err}") from None

    def rows(self) -> list[tuple[str, Variant, Robot, RunConfig]]:
        """``(trajectory, variant, robot, experiment)`` of every run, in the order of
        ``runs.csv``: by trajectory, controller, robot; every experiment built here (for a
        small study; :meth:`experiments` builds a large one chunk by chunk)."""
        robots = self.robots_sampled()
        self.check_runs(robots)
        exps = self.experiments(robots, 0, self.total)
        out = []
        for index, exp in enumerate(exps):
            trajectory, variant, i = self.row(index)
            out.append((trajectory, variant, robots.robot(i), exp))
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
        if self.plant != "emulated":
            out["plant"] = self.plant
        if self.world:
            out["world"] = dict(self.world)
        return out

    @property
    def task_engine(self) -> str:
        """What runs a chunk (:data:`dwmr_stsmc.analysis.batch_pool.ENGINES`): the engine
        on the emulated plant, else the plant's name (one run at a time)."""
        return self.engine if self.plant == "emulated" else self.plant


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


__all__ = ["ENGINES", "FEEDFORWARD", "Robot", "Robots", "StudySpec", "Variant", "Vary", "chunk_for",
           "column_name"]
