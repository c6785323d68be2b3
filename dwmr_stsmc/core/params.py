"""Tunables with a default, a range and a description: one record, one check.

Every configurable number of the package -- gains, limits, the Powerbot's physical
parameters, the uncertainties, trajectory options, node options -- is described by a
:class:`Param`. :func:`coerce` is the one check of a value against it, used by the core's
records, the ROS nodes' parameter callbacks and the command line (:func:`parse`, which
reads ``--set NAME=VALUE`` text first). Pure: standard library only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dwmr_stsmc.core.errors import ConfigError


@dataclass(frozen=True)
class Param:
    """A tunable: default, inclusive range, and the description nodes show.

    The default's type is the parameter's type (``bool``, ``int``, ``float``, ``str``, or a
    tuple of strings); ``choices`` restrict a string.
    """

    default: float | str | bool | tuple
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()

    @property
    def range_text(self) -> str:
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if isinstance(self.default, bool):
            return "true or false"
        if self.low is None:
            return type(self.default).__name__
        if math.isinf(self.high):       # unbounded above: no finite value reaches it
            return f"[{self.low:g}, inf)"
        return f"[{self.low:g}, {self.high:g}]"


def coerce(name: str, spec: Param, value):
    """``value`` checked against ``spec`` (type, range, choices), or :class:`ConfigError`
    naming ``name`` and what it allows. An integer for a float is taken as that float."""
    if spec.choices:
        if value not in spec.choices:
            raise ConfigError(f"{name} must be one of {', '.join(spec.choices)}, got {value!r}")
        return value
    if isinstance(spec.default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {value!r}")
        return value
    if isinstance(spec.default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {value!r}")
        return value
    if isinstance(spec.default, (list, tuple)):
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{name} must be a list of strings, got {value!r}")
        return list(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    if isinstance(spec.default, int):
        if not math.isfinite(value) or int(value) != value:
            raise ConfigError(f"{name} must be an integer, got {value!r}")
        value = int(value)
    else:
        value = float(value)
    if not math.isfinite(value) or (spec.low is not None and not spec.low <= value <= spec.high):
        raise ConfigError(f"{name} = {value!r} is outside {spec.range_text}")
    return value


def parse(name: str, spec: Param, text: str):
    """The value of command-line ``text`` for ``spec``'s type, checked by :func:`coerce`."""
    default = spec.default
    raw = text.strip()
    if isinstance(default, bool):
        lowered = raw.lower()
        if lowered not in ("true", "false", "1", "0", "yes", "no", "on", "off"):
            raise ConfigError(f"{name} needs true or false, got {text!r}")
        return lowered in ("true", "1", "yes", "on")
    if isinstance(default, str):
        return coerce(name, spec, raw)
    if isinstance(default, (list, tuple)):
        return coerce(name, spec, [part.strip() for part in raw.split(",") if part.strip()])
    try:
        number = float(raw)
    except ValueError:
        raise ConfigError(f"{name} needs a number in {spec.range_text}, got {text!r}") from None
    if isinstance(default, int) and number.is_integer():
        number = int(number)
    return coerce(name, spec, number)
