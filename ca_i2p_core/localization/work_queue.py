"""The node's worker plumbing, without ROS: a queue that keeps only the newest item of each kind, the thread
that works through one, and an event rate over a sliding window.

A worker never lets work pile up behind a slow registration: a new frame replaces the one still waiting
(the caller counts it as dropped), and each kind of work has at most one item pending.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

RATE_WINDOW_S = 5.0  # input and processing rates are averaged over this window


class Rate:
    """Events per second over the last ``window_s``."""

    def __init__(self, window_s: float = RATE_WINDOW_S, clock: Callable[[], float] = time.monotonic):
        self.window_s = window_s
        self._clock = clock
        self._times: deque[float] = deque()

    def tick(self) -> None:
        self._times.append(self._clock())

    def hz(self) -> float:
        now = self._clock()
        while self._times and self._times[0] < now - self.window_s:
            self._times.popleft()
        return len(self._times) / self.window_s


class WorkQueue:
    """What a worker does next: the pending item of the first of its ``kinds`` that has one. Putting an
    item over an untaken one of its kind replaces it (``put`` says so)."""

    def __init__(self, kinds: tuple[str, ...]):
        self.kinds = kinds
        self._cond = threading.Condition()
        self._items: dict[str, Any] = {}
        self._closed = False

    def put(self, kind: str, item: Any) -> bool:
        with self._cond:
            replaced = kind in self._items
            self._items[kind] = item
            self._cond.notify()
            return replaced

    def take(self, timeout: float = 0.5) -> tuple[str, Any] | None:
        """The next item as (kind, item); None when nothing came within ``timeout`` or the queue is closed."""
        with self._cond:
            if not self._items and not self._closed:
                self._cond.wait(timeout)
            for kind in self.kinds:
                if kind in self._items:
                    return kind, self._items.pop(kind)
            return None

    def clear(self, kind: str | None = None) -> set[str]:
        """Forget the pending item of ``kind`` (None: all); the kinds that had one."""
        with self._cond:
            forgotten = set(self._items) if kind is None else set(self._items) & {kind}
            for k in forgotten:
                del self._items[k]
            return forgotten

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed


class Worker(threading.Thread):
    """A daemon thread that hands each item of ``queue`` to ``handlers[kind]`` until the queue is closed. An
    exception from one item goes to ``on_error`` and the worker takes the next: one bad message must not
    stop all processing."""

    def __init__(
        self,
        name: str,
        queue: WorkQueue,
        handlers: dict[str, Callable[[Any], None]],
        on_error: Callable[[str, Exception], None],
    ):
        super().__init__(name=name, daemon=True)
        self.queue = queue
        self._handlers = handlers
        self._on_error = on_error

    def run(self) -> None:
        while not self.queue.closed:
            item = self.queue.take()
            if item is None:
                continue
            kind, payload = item
            try:
                self._handlers[kind](payload)
            except Exception as err:
                self._on_error(kind, err)


def stop_workers(workers: list[Worker], timeout_s: float = 30.0) -> None:
    """Close every worker's queue first, so they wind down together, then wait for each."""
    for worker in workers:
        worker.queue.close()
    for worker in workers:
        worker.join(timeout=timeout_s)
