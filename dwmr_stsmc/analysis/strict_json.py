"""Strict JSON, for every ``--json`` and every ``.json`` file the package writes.

JSON has no NaN and no infinity (Python's ``json`` writes ``NaN``, which other readers
refuse): a figure that is not a finite number is written as ``null``. numpy scalars and
arrays become numbers and lists, tuples lists, paths strings.
"""

from __future__ import annotations

import json
import math
from pathlib import PurePath

import numpy as np


def plain(value):
    """``value`` as JSON's types: NaN and infinities ``None``; numpy's as Python's."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, PurePath):
        return str(value)
    return value


def dumps(value, **kwargs) -> str:
    """``json.dumps`` of :func:`plain` ``(value)``; refuses (ValueError) anything JSON lacks."""
    return json.dumps(plain(value), allow_nan=False, **kwargs)
