"""How often the node repeats a warning: at most once per key every WARN_THROTTLE_S (or once ever).

A key names a kind of problem, usually with the numbers taken out of its text (``problem_key``): a stream
of one bad input does not flood the log, while a different problem always shows.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable

WARN_THROTTLE_S = 5.0
_NUMBER = re.compile(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?")


def problem_key(text: str) -> str:
    """``text`` with every number replaced by ``#``: one key for the same problem with other values."""
    return _NUMBER.sub("#", text)


class WarnThrottle:
    """Which warnings to log now; shared by the node's threads."""

    def __init__(self, period_s: float = WARN_THROTTLE_S, clock: Callable[[], float] = time.monotonic):
        self.period_s = period_s
        self._clock = clock
        self._last: dict[str, float] = {}
        self._lock = threading.Lock()

    def allow(self, key: str, once: bool = False) -> bool:
        """Whether a warning of ``key`` may be logged now (then it counts as logged)."""
        now = self._clock()
        with self._lock:
            last = self._last.get(key)
            if last is not None and (once or now - last < self.period_s):
                return False
            self._last[key] = now
            return True
