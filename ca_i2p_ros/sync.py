"""Approximate-time pairing of an image with camera info (and a scan cloud) by header stamp.

message_filters is not on PyPI; this is the part the node needs. Each topic keeps a short queue.
Whenever a message arrives, the newest image that has its closest partner within ``slop_ns`` on
every other topic (exact, or final because a later message is already queued) is emitted; images older than it can never be processed (the node works on the newest frame
only), so they are dropped and counted as ``unsynced``.
"""
from __future__ import annotations

import threading
from collections import deque


class ApproximateSync:
    def __init__(self, anchor: str, others: list[str], slop_ns: int, queue_size: int = 10):
        if slop_ns < 0 or queue_size < 1:
            raise ValueError(f"sync: slop must be >= 0 and queue size >= 1, got {slop_ns} ns and {queue_size}")
        self.anchor, self.others = anchor, list(others)
        self.slop_ns, self.queue_size = int(slop_ns), int(queue_size)
        self._queues = {t: deque() for t in [anchor, *self.others]}
        self.unsynced = 0           # anchor messages dropped without a partner
        self.received = {t: 0 for t in self._queues}
        self._lock = threading.Lock()

    def add(self, topic: str, stamp_ns: int, msg) -> dict | None:
        """Queue a message; return ``{topic: msg, ..., "stamp_ns": anchor stamp}`` when a set is complete."""
        with self._lock:
            queue = self._queues[topic]
            self.received[topic] += 1
            queue.append((int(stamp_ns), msg))
            if len(queue) > 1 and queue[-1][0] < queue[-2][0]:      # out of order (bag loops, clock jumps)
                items = sorted(queue, key=lambda item: item[0])
                queue.clear()
                queue.extend(items)
            while len(queue) > self.queue_size:
                queue.popleft()
                if topic == self.anchor:
                    self.unsynced += 1
            return self._match()

    def _nearest(self, topic: str, stamp_ns: int):
        """The partner closest in time, once no closer one can still arrive (exact, or a later one is here)."""
        queue = self._queues[topic]
        best = min(queue, key=lambda item: abs(item[0] - stamp_ns), default=None)
        if best is None or abs(best[0] - stamp_ns) > self.slop_ns:
            return None
        return best if best[0] == stamp_ns or queue[-1][0] >= stamp_ns else None

    def _match(self) -> dict | None:
        anchors = self._queues[self.anchor]
        for index in range(len(anchors) - 1, -1, -1):
            stamp, msg = anchors[index]
            partners = {t: self._nearest(t, stamp) for t in self.others}
            if all(p is not None for p in partners.values()):
                break
        else:
            return None
        self.unsynced += index                      # older images: superseded before they found partners
        for _ in range(index + 1):
            anchors.popleft()
        for t, (p_stamp, _) in partners.items():     # partners up to the used one are consumed
            queue = self._queues[t]
            while queue and queue[0][0] <= p_stamp:
                queue.popleft()
        out = {t: p[1] for t, p in partners.items()}
        out[self.anchor] = msg
        out["stamp_ns"] = stamp
        return out

    def pending(self, topic: str) -> int:
        with self._lock:
            return len(self._queues[topic])

    def clear(self) -> None:
        with self._lock:
            for queue in self._queues.values():
                queue.clear()
