"""Approximate-time pairing of an image with its partners (camera info, scan cloud, ground truth, ...) by
header stamp: the one pairing rule of the node and of bag reading (message_filters is not on PyPI).

An image pairs with, on every other topic, the message whose stamp is nearest its own, once that is
final (an exact stamp, or a later message is already queued) and within ``slop_ns``. Each topic keeps
a short queue.

- ``newest_only=True`` (the live node): the newest image with a complete set is emitted; older images
  can never be processed (the node works on the newest frame only), so they are dropped and counted
  as ``unsynced``.
- ``newest_only=False`` (bag reading): images are emitted in order, each as soon as its set is final;
  an image that cannot find a partner (the partner topic has moved past it) is dropped and counted in
  ``missing[topic]``; ``flush()`` resolves what is left at the end of a bag.
"""

from __future__ import annotations

import threading
from collections import deque


class ApproximateSync:
    def __init__(self, anchor: str, others: list[str], slop_ns: int, queue_size: int = 10, newest_only: bool = True):
        if slop_ns < 0 or queue_size < 1:
            raise ValueError(f"sync: slop must be >= 0 and queue size >= 1, got {slop_ns} ns and {queue_size}")
        self.anchor, self.others = anchor, list(others)
        self.slop_ns, self.queue_size, self.newest_only = int(slop_ns), int(queue_size), newest_only
        self._queues: dict[str, deque] = {t: deque() for t in [anchor, *self.others]}
        self.unsynced = 0  # anchor messages dropped without a complete set
        self.missing = {t: 0 for t in self.others}  # of those, by the partner topic that had none
        self.received = {t: 0 for t in self._queues}
        self._lock = threading.Lock()

    def add(self, topic: str, stamp_ns: int, msg) -> list[dict]:
        """Queue a message; return the sets it completed, each ``{topic: msg, ..., "stamp_ns": anchor stamp}``."""
        with self._lock:
            queue = self._queues[topic]
            self.received[topic] += 1
            queue.append((int(stamp_ns), msg))
            if len(queue) > 1 and queue[-1][0] < queue[-2][0]:  # out of order (bag loops, clock jumps)
                items = sorted(queue, key=lambda item: item[0])
                queue.clear()
                queue.extend(items)
            while len(queue) > self.queue_size:
                queue.popleft()
                if topic == self.anchor:
                    self.unsynced += 1
            return self._match_newest() if self.newest_only else self._match_in_order(final=False)

    def flush(self) -> list[dict]:
        """End of the stream: every queued image takes its nearest partners within the slop, or is dropped."""
        with self._lock:
            return self._match_in_order(final=True)

    def _nearest(self, topic: str, stamp_ns: int, final: bool = False):
        """The partner closest in time once no closer one can still arrive; None if there is none (yet)."""
        queue = self._queues[topic]
        best = min(queue, key=lambda item: abs(item[0] - stamp_ns), default=None)
        if best is None or abs(best[0] - stamp_ns) > self.slop_ns:
            return None
        return best if final or best[0] == stamp_ns or queue[-1][0] >= stamp_ns else None

    def _passed(self, topic: str, stamp_ns: int) -> bool:
        """The topic has moved beyond the slop of this stamp: no partner can still arrive for it."""
        queue = self._queues[topic]
        return bool(queue) and queue[-1][0] > stamp_ns + self.slop_ns

    def _emit(self, stamp: int, msg, partners: dict) -> dict:
        for t, (p_stamp, _) in partners.items():  # partners up to the used one are consumed
            queue = self._queues[t]
            while queue and queue[0][0] <= p_stamp:
                queue.popleft()
        out = {t: p[1] for t, p in partners.items()}
        out[self.anchor] = msg
        out["stamp_ns"] = stamp
        return out

    def _match_newest(self) -> list[dict]:
        anchors = self._queues[self.anchor]
        for index in range(len(anchors) - 1, -1, -1):
            stamp, msg = anchors[index]
            partners = {t: self._nearest(t, stamp) for t in self.others}
            if all(p is not None for p in partners.values()):
                break
        else:
            return []
        self.unsynced += index  # older images: superseded before they found partners
        for _ in range(index + 1):
            anchors.popleft()
        return [self._emit(stamp, msg, partners)]

    def _match_in_order(self, final: bool) -> list[dict]:
        anchors, done = self._queues[self.anchor], []
        while anchors:
            stamp, msg = anchors[0]
            partners = {t: self._nearest(t, stamp, final) for t in self.others}
            lacking = [t for t, p in partners.items() if p is None]
            if not lacking:
                anchors.popleft()
                done.append(self._emit(stamp, msg, partners))
                continue
            gone = [t for t in lacking if final or self._passed(t, stamp)]
            if not gone:
                break  # its partners may still arrive
            anchors.popleft()
            self.unsynced += 1
            self.missing[gone[0]] += 1
        return done

    def gaps_ns(self) -> dict:
        """Per partner topic: how far (ns) its nearest queued message is from the newest queued image, None
        where it has none; {} without a queued image (diagnostics: inputs that never pair)."""
        with self._lock:
            anchors = self._queues[self.anchor]
            if not anchors:
                return {}
            stamp = anchors[-1][0]
            return {t: min((abs(s - stamp) for s, _ in self._queues[t]), default=None) for t in self.others}

    def pending(self, topic: str) -> int:
        with self._lock:
            return len(self._queues[topic])

    def clear(self) -> None:
        with self._lock:
            for queue in self._queues.values():
                queue.clear()
