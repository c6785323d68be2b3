"""What a Monte Carlo study runs: :class:`StudySpec`, its parsing, and its sampled robots.

A study runs every trajectory with every controller variant on the same sampled robots
(common random numbers). Its configuration is the command line of ``dwmr study`` or a YAML
file of the same keys (:func:`spec_from_mapping`, :meth:`StudySpec.to_mapping`; ``dwmr
study DIR/study.yaml`` reproduces a study). Every name and value is checked by the run
configuration's own checks (:func:`dwmr_stsmc.core.experiment.field_named`, the fields'
:class:`~dwmr_stsmc.core.params.Param` ranges), so a bad input is one
:class:`~dwmr_stsmc.core.errors.ConfigError` line before anything runs.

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
from typing import Mapping, NamedTuple

import numpy as np

from dwmr_stsmc.core import paper
from dwmr_stsmc.core.controllers import check_k2_direction, controller_kind
from dwmr_stsmc.core.errors import ConfigError, DwmrError
from dwmr_stsmc.core.experiment import Experiment, Field, field_named
from dwmr_stsmc.core.params import coerce, parse
from dwmr_stsmc.core.plant import PROFILES

ENGINES = ("batch", "scalar")
SEED_FIELD = "uncertainty.seed"
# The kind's own name for the reference feed-forward (core.controllers.PARAMETERS).
FEEDFORWARD = {"stsmc": "feedforward", "fosmc_bl": "feedforward_bl",
               "kanayama": "feedforward_kanayama"}
MAX_ROBOTS = 10_000_000


def _value(f: Field, value, context: str):
    """``value`` (text from the command line, or a YAML scalar) checked for field ``f``."""
    try:
        if isinstance(value, str):
            return parse(f.qualified, f.spec, value)
        return coerce(f.qualified, f.spec, value)
    except ConfigError as err:
        raise ConfigError(f"{context}: {err}") from None


def _field(name: str, context: str) -> Field:
    try:
        return field_named(str(name).strip())
    except ConfigError as err:
        raise ConfigError(f"{context}: {err}") from None


def column_name(f: Field) -> str:
    """A field's column in ``runs.csv``: its name alone when that is unique, else qualified."""
    try:
        return f.name if field_named(f.name) == f else f.qualified
    except ConfigError:
        return f.qualified


# --- varied fields -------------------------------------------------------------------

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


def _uniform(f: Field, low, high, context: str) -> Vary:
    spec = f.spec
    if isinstance(spec.default, bool) or not isinstance(spec.default, float):
        raise ConfigError(f"{context}: {f.qualified} is not a real number; give a grid "
                          f"(NAME=a,b,c) of {spec.range_text}")
    lo, hi = _value(f, low, context), _value(f, high, context)
    if lo == hi:
        raise ConfigError(f"{context}: the range is empty ({lo:g} to {hi:g}); fix the value "
                          "with --set instead")
    if lo > hi:
        raise ConfigError(f"{context}: the range is inverted ({lo:g} > {hi:g}); give LO:HI")
    return Vary(f.qualified, lo, hi)


def _grid(f: Field, values, context: str) -> Vary:
    values = [v for v in values if not (isinstance(v, str) and not v.strip())]
    if not values:
        raise ConfigError(f"{context}: no values; give NAME=LO:HI or NAME=a,b,c")
    return Vary(f.qualified, values=tuple(_value(f, v, context) for v in values))


def parse_vary(text: str) -> Vary:
    """``--vary NAME=LO:HI`` (uniform) or ``NAME=a,b,c`` (a grid), checked."""
    name, sep, raw = str(text).partition("=")
    context = f"--vary {text}"
    if not sep or not name.strip():
        raise ConfigError(f"--vary needs NAME=LO:HI or NAME=a,b,c, got {text!r}")
    f = _field(name, context)
    raw = raw.strip()
    if not raw:
        raise ConfigError(f"{context}: the range is empty; give NAME=LO:HI or NAME=a,b,c")
    if ":" in raw:
        low, sep2, high = raw.partition(":")
        if not low.strip() or not high.strip() or ":" in high:
            raise ConfigError(f"{context}: a range is LO:HI, got {raw!r}")
        return _uniform(f, low, high, context)
    return _grid(f, raw.split(","), context)


def vary_from_yaml(name: str, value) -> Vary:
    """A ``vary:`` entry of a study file: ``"LO:HI"``, ``"a,b,c"``, ``[a, b, c]``,
    ``{uniform: [LO, HI]}`` or ``{grid: [a, b, c]}``."""
    context = f"vary {name}"
    f = _field(name, context)
    if isinstance(value, str):
        return parse_vary(f"{name}={value}")
    if isinstance(value, list):
        return _grid(f, value, context)
    if isinstance(value, dict) and set(value) == {"uniform"}:
        bounds = value["uniform"]
        if not (isinstance(bounds, list) and len(bounds) == 2):
            raise ConfigError(f"{context}: uniform needs [LO, HI], got {bounds!r}")
        return _uniform(f, bounds[0], bounds[1], context)
    if isinstance(value, dict) and set(value) == {"grid"} and isinstance(value["grid"], list):
        return _grid(f, value["grid"], context)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        raise ConfigError(f"{context}: quote a range in YAML (\"0:0.05\"): unquoted, YAML "
                          f"reads 0:0.05 as the number {value!r}")
    raise ConfigError(f"{context}: give \"LO:HI\", [a, b, c], {{uniform: [LO, HI]}} or "
                      f"{{grid: [a, b, c]}}, got {value!r}")


# --- controller variants -------------------------------------------------------------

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


def _variant_setting(kind: str, name: str, value, context: str) -> tuple[str, object]:
    name = name.strip()
    if name == "ff":
        name = f"controller.{FEEDFORWARD[kind]}"
    f = _field(name, context)
    return f.qualified, _value(f, value, context)


def parse_variant(text: str) -> Variant:
    """``[LABEL=]KIND[:NAME=VALUE...]`` (``ff`` names the kind's feed-forward option)."""
    text = str(text).strip()
    context = f"--controller {text}"
    head, _, rest = text.partition(":")
    label = None
    if "=" in head:
        label, _, head = head.partition("=")
        label = label.strip()
        if not label:
            raise ConfigError(f"{context}: an empty label")
    kind = controller_kind(head)
    settings = []
    for part in (p for p in rest.split(":") if p.strip()) if rest else ():
        name, sep, raw = part.partition("=")
        if not sep or not name.strip():
            raise ConfigError(f"{context}: a setting is NAME=VALUE, got {part!r}")
        settings.append(_variant_setting(kind, name, raw, context))
    if rest and not settings:
        raise ConfigError(f"{context}: nothing after ':'")
    return Variant(label or kind + (":" + rest.strip() if settings else ""), kind,
                   tuple(settings))


def variant_from_yaml(item) -> Variant:
    """A ``controllers:`` entry: the ``--controller`` text, or ``{kind, name, set}``."""
    if isinstance(item, str):
        return parse_variant(item)
    if isinstance(item, dict) and "kind" in item and set(item) <= {"kind", "name", "set"}:
        kind = controller_kind(str(item["kind"]))
        context = f"controller {item.get('name', kind)}"
        settings = item.get("set") or {}
        if not isinstance(settings, dict):
            raise ConfigError(f"{context}: set must be a mapping of NAME: VALUE")
        pairs = tuple(_variant_setting(kind, str(k), v, context) for k, v in settings.items())
        return Variant(str(item.get("name") or kind), kind, pairs)
    raise ConfigError(f"controllers: an entry is KIND[:NAME=VALUE...] or {{kind, name, set}}, "
                      f"got {item!r}")


# --- the study -----------------------------------------------------------------------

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

    def experiment(self, trajectory: str, variant: Variant, robot: Robot) -> Experiment:
        settings = {**dict(self.settings), **robot.values, **variant.settings_dict}
        if SEED_FIELD not in settings:
            settings[SEED_FIELD] = robot.seed
        return Experiment.of(trajectory, variant.kind, self.profile, self.duration,
                             settings=settings)

    def rows(self) -> list[tuple[str, Variant, Robot, Experiment]]:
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


def _check_runnable(exp: Experiment, checked: set) -> None:
    """What the engines would refuse later: a trajectory that cannot be made (an unknown
    shape, a missing file; once per distinct one) and Theorem 2's k2 direction."""
    key = (exp.trajectory, exp.gains)
    if key in checked:
        return
    traj = exp.trajectory.build()
    if exp.controller != "kanayama":
        check_k2_direction(exp.gains.k2, traj.direction, exp.gains.k2_sign_rule)
    checked.add(key)


STUDY_KEYS = ("trajectories", "controllers", "runs", "duration", "seed", "profile", "vary",
              "set", "engine", "chunk", "out", "params_file")


def settings_pairs(settings: Mapping[str, object], context: str = "set") -> tuple:
    """``{name: value}`` (names short or qualified, values text or YAML scalars) checked, as
    ``((qualified, value), ...)``."""
    out = {}
    for name, value in settings.items():
        f = _field(name, f"{context} {name}")
        out[f.qualified] = _value(f, value, f"{context} {name}")
    return tuple(out.items())


def spec_from_mapping(doc: Mapping, *, source: str = "study file") -> StudySpec:
    """A :class:`StudySpec` from a study file's mapping (unknown keys are an error)."""
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{source}: a study file is a mapping of "
                          f"{', '.join(STUDY_KEYS)}")
    unknown = sorted(set(map(str, doc)) - set(STUDY_KEYS))
    if unknown:
        import difflib

        close = difflib.get_close_matches(unknown[0], STUDY_KEYS, n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise ConfigError(f"{source}: unknown key {unknown[0]!r}{hint}; the keys are "
                          f"{', '.join(STUDY_KEYS)}")
    kwargs: dict = {}
    if "trajectories" in doc:
        items = doc["trajectories"]
        items = [items] if isinstance(items, str) else items
        if not isinstance(items, list) or not all(isinstance(t, str) for t in items):
            raise ConfigError(f"{source}: trajectories is a list of names")
        kwargs["trajectories"] = tuple(items)
    if "controllers" in doc:
        items = doc["controllers"]
        items = [items] if isinstance(items, (str, dict)) else items
        if not isinstance(items, list):
            raise ConfigError(f"{source}: controllers is a list")
        kwargs["controllers"] = tuple(variant_from_yaml(c) for c in items)
    for key, kind in (("runs", int), ("seed", int), ("chunk", int), ("duration", float),
                      ("profile", str), ("engine", str)):
        if key in doc:
            value = doc[key]
            ok = (isinstance(value, (int, float)) and not isinstance(value, bool)
                  if kind is float else isinstance(value, kind) and not isinstance(value, bool))
            if not ok:
                raise ConfigError(f"{source}: {key} must be {'a number' if kind is float else kind.__name__}, "
                                  f"got {value!r}")
            kwargs[key] = float(value) if kind is float else value
    if "vary" in doc:
        if not isinstance(doc["vary"], Mapping):
            raise ConfigError(f"{source}: vary is a mapping of NAME: RANGE")
        kwargs["vary"] = tuple(vary_from_yaml(k, v) for k, v in doc["vary"].items())
    if "set" in doc:
        if not isinstance(doc["set"], Mapping):
            raise ConfigError(f"{source}: set is a mapping of NAME: VALUE")
        kwargs["settings"] = settings_pairs(doc["set"])
    return StudySpec(**kwargs)


def chunk_for(total: int, max_chunk: int) -> int:
    """Runs per task when the study does not say: ``max_chunk`` (wide arrays pay for the
    engine's per-step overhead), or half the study when it is smaller than two chunks.
    It depends on the study only (never on the workers), so a resumed study on another
    machine finds its chunks."""
    return max(1, min(max_chunk, math.ceil(total / 2)))


__all__ = ["ENGINES", "FEEDFORWARD", "Robot", "StudySpec", "Variant", "Vary", "chunk_for",
           "column_name", "parse_variant", "parse_vary", "settings_pairs", "spec_from_mapping"]
