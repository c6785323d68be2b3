"""Reading a study's configuration: ``--vary`` and ``--controller`` texts and study files.

A study's configuration is the command line of ``dwmr study`` or a YAML file of the same
keys (:func:`spec_from_mapping`; :meth:`~dwmr_stsmc.analysis.study.spec.StudySpec.to_mapping`
writes one, and ``dwmr study DIR/study.yaml`` reproduces a study). The run configuration's
own checks (:func:`dwmr_stsmc.core.run_config.field_named`, each field's
:class:`~dwmr_stsmc.core.params.Param`) check every name and value, so a bad input is one
:class:`~dwmr_stsmc.core.errors.ConfigError` line before anything runs. What the texts
mean is in :mod:`dwmr_stsmc.analysis.study.spec`.
"""

from __future__ import annotations

import difflib
from typing import Mapping

from dwmr_stsmc.analysis.study.spec import FEEDFORWARD, StudySpec, Variant, Vary
from dwmr_stsmc.core.controllers import controller_kind
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.params import coerce, parse
from dwmr_stsmc.core.run_config import Field, field_named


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


STUDY_KEYS = ("trajectories", "controllers", "runs", "duration", "seed", "profile", "vary",
              "set", "engine", "chunk", "plant", "world", "out", "params_file")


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
                      ("profile", str), ("engine", str), ("plant", str)):
        if key in doc:
            value = doc[key]
            ok = (isinstance(value, (int, float)) and not isinstance(value, bool)
                  if kind is float else isinstance(value, kind) and not isinstance(value, bool))
            if not ok:
                what = "a number" if kind is float else kind.__name__
                raise ConfigError(f"{source}: {key} must be {what}, got {value!r}")
            kwargs[key] = float(value) if kind is float else value
    if "vary" in doc:
        if not isinstance(doc["vary"], Mapping):
            raise ConfigError(f"{source}: vary is a mapping of NAME: RANGE")
        kwargs["vary"] = tuple(vary_from_yaml(k, v) for k, v in doc["vary"].items())
    if "set" in doc:
        if not isinstance(doc["set"], Mapping):
            raise ConfigError(f"{source}: set is a mapping of NAME: VALUE")
        kwargs["settings"] = settings_pairs(doc["set"])
    if "world" in doc:
        kwargs["world"] = world_pairs(doc["world"], source)
    return StudySpec(**kwargs)


def world_pairs(values, source: str = "study") -> tuple:
    """A world's fields (a mapping, a study file's ``world:``) checked, as
    ``((field, value), ...)`` in the order of :class:`~dwmr_stsmc.plants.mujoco.World`."""
    from dataclasses import asdict

    from dwmr_stsmc.plants.mujoco import World

    if not isinstance(values, Mapping):
        raise ConfigError(f"{source}: world is a mapping of World fields")
    given = World.from_mapping(dict(values))
    return tuple((k, v) for k, v in asdict(given).items() if k in values)


__all__ = ["STUDY_KEYS", "parse_variant", "parse_vary", "settings_pairs", "spec_from_mapping",
           "variant_from_yaml", "vary_from_yaml", "world_pairs"]
