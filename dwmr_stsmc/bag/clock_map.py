"""Log times on sim time: the sim time at a moment of DDS reception, from ``/clock``'s
arrivals (the recorder logs each message at the sim time it arrived, however late it takes
it from its queue). Pure: times are ints in ns."""

from __future__ import annotations

import bisect

CLOCK_HISTORY = 100_000  # /clock arrivals remembered for the log times of queued messages


class SimClockMap:
    """The sim time at a moment of DDS reception: the value of the last ``/clock`` that
    arrived at or before it (what the node's clock read then), from the arrivals of
    ``/clock`` in order. Pure: times are ints in ns.

    Before the first arrival it knows no time (``None``); a moment before the first arrival
    gets the first value (so a message that came before any ``/clock`` is logged at the
    first sim time). A reception clock that steps back is held
    at its latest value, so the arrivals stay sorted. Only the last ``keep`` arrivals are
    remembered (a message queued longer than that gets the oldest one kept).
    """

    def __init__(self, keep: int = CLOCK_HISTORY) -> None:
        self._keep = keep
        self._received: list[int] = []
        self._sim: list[int] = []

    def add(self, received_ns: int, sim_ns: int) -> None:
        if self._received and received_ns < self._received[-1]:
            received_ns = self._received[-1]
        self._received.append(received_ns)
        self._sim.append(sim_ns)
        if len(self._received) > 2 * self._keep:
            del self._received[:self._keep], self._sim[:self._keep]

    def at(self, received_ns: int) -> int | None:
        if not self._received:
            return None
        return self._sim[max(bisect.bisect_right(self._received, received_ns) - 1, 0)]


__all__ = ["CLOCK_HISTORY", "SimClockMap"]
