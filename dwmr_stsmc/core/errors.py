"""Error types of the core.

Each subclasses the matching builtin too, so callers may catch either
(the habit of python-control's ``control/exception.py``).
"""


class DwmrError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(DwmrError, ValueError):
    """A gain, limit, option or profile is out of its range."""


class NonFiniteInputError(DwmrError, ValueError):
    """A NaN or an infinity reached a function that needs finite numbers."""


class TrajectoryError(DwmrError, ValueError):
    """A trajectory cannot be built (unknown shape, bad CSV row, ...)."""
