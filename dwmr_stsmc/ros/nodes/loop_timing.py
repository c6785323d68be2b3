"""The control loop's own timing, as the controller node reports it on /diagnostics."""

from __future__ import annotations

import numpy as np

STATS_WINDOW = 16384      # ticks kept for the timing percentiles (4 min at 15 ms)


class LoopTiming:
    """Period deviation and tick-to-publish times of the last :data:`STATS_WINDOW` ticks
    spent tracking (the ticks that move the robot), in ms on /diagnostics."""

    def __init__(self) -> None:
        self.dev = np.full(STATS_WINDOW, np.nan)
        self.lat = np.full(STATS_WINDOW, np.nan)
        self.count = 0
        self.summary: dict = {}

    def add(self, period_dev_s: float, tick_to_publish_s: float) -> None:
        i = self.count % STATS_WINDOW
        self.dev[i] = abs(period_dev_s)
        self.lat[i] = tick_to_publish_s
        self.count += 1

    def summarize(self) -> dict:
        out = {"timing_ticks": min(self.count, STATS_WINDOW)}
        for key, arr in (("period_dev", self.dev), ("tick_to_publish", self.lat)):
            a = arr[np.isfinite(arr)]
            if a.size:
                p50, p99 = np.percentile(a, (50, 99))
                out.update({f"{key}_p50_ms": p50 * 1e3, f"{key}_p99_ms": p99 * 1e3,
                            f"{key}_max_ms": float(a.max()) * 1e3})
        self.summary = out
        return out
