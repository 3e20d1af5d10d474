"""Per-stage wall-clock times, accumulated into a dict (the registrar reports them per call)."""

from __future__ import annotations

import time


class StageTimer:
    def __init__(self, timings: dict):
        self.timings, self.last = timings, time.perf_counter()

    def lap(self, name: str) -> None:
        """Add the time since the previous lap (or the start) to ``timings[name]``."""
        now = time.perf_counter()
        self.timings[name] = self.timings.get(name, 0.0) + now - self.last
        self.last = now
