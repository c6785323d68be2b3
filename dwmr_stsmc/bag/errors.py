"""The bag layer's error type: what its callers catch, whatever mcap, rosbags or the OS raised.

Lower-level errors are translated where the bag layer calls them (``raise BagError(msg)
from err``, as rosbags' layers do), so a tool sees one type and one line.
"""

from __future__ import annotations

from dwmr_stsmc.core.errors import DwmrError


class BagError(DwmrError):
    """A bag cannot be written, opened or read (missing, empty, corrupt, no such topic).

    The message is always one line (lower layers' multi-line messages are folded).
    """

    def __init__(self, msg: str) -> None:
        super().__init__(" ".join(str(msg).split()))


def one_line(err) -> str:
    """An error's text on one line (YAML errors span several), for warnings: the CLI
    prints each on one line, as it does errors (:class:`BagError` folds its own)."""
    return " ".join(str(err).split())


class CdrError(BagError, ValueError):
    """Bytes that do not have the little-endian CDR layout a reader expects (too short, big
    endian, records of different layouts where one is needed). The decoders take it as
    "not the common case" and fall back to a deserializer."""
