"""Log times on sim time: the sim time at a moment on the machine's clock, from the moments
``/clock`` was published (the recorder logs each message at the sim time it was published
at, however late DDS delivers it and the recorder takes it). Pure: times are ints in ns."""

from __future__ import annotations

import bisect

CLOCK_HISTORY = 100_000  # /clock arrivals remembered for the log times of queued messages


class SimClockMap:
    """The sim time at a moment: the value of the last ``/clock`` published at or before it
    (what a node's clock read then), from the ``/clock`` updates in order, each with the
    moment it was published (its DDS source timestamp). Pure: times are ints in ns.

    A moment before the first update it knows has no time here (``None``: the caller
    decides; :attr:`first` is the earliest value). Moments that step back are held at the
    latest, so the updates stay sorted. Only the last ``keep`` updates are remembered (a
    message queued longer than that gets the oldest one kept).
    """

    def __init__(self, keep: int = CLOCK_HISTORY) -> None:
        self._keep = keep
        self._moments: list[int] = []
        self._sim: list[int] = []
        self._trimmed = False

    def add(self, at_ns: int, sim_ns: int) -> None:
        if self._moments and at_ns < self._moments[-1]:
            at_ns = self._moments[-1]
        self._moments.append(at_ns)
        self._sim.append(sim_ns)
        if len(self._moments) > 2 * self._keep:
            del self._moments[:self._keep], self._sim[:self._keep]
            self._trimmed = True

    @property
    def first(self) -> int | None:
        return self._sim[0] if self._sim else None

    @property
    def newest_ns(self) -> int | None:
        """The moment of the newest update (None before the first)."""
        return self._moments[-1] if self._moments else None

    def at(self, at_ns: int) -> int | None:
        i = bisect.bisect_right(self._moments, at_ns) - 1
        if i < 0:
            return self._sim[0] if self._trimmed else None
        return self._sim[i]


__all__ = ["CLOCK_HISTORY", "SimClockMap"]
