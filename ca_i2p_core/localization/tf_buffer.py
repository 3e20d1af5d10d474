"""A small TF buffer (tf2_ros is not on PyPI): a tree of timed transforms, interpolated lookups.

ROS-free: the node feeds it what arrives on ``/tf`` and ``/tf_static`` as
``(parent, child, stamp_ns, T_parent_child)``; ``lookup(target, source, stamp_ns)`` returns
``T_target_source`` through the tree at that time, interpolating each dynamic edge (linear in
translation, slerp in rotation) and refusing to extrapolate, like tf2.
"""

from __future__ import annotations

import bisect
import builtins
import threading
from dataclasses import dataclass, field

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.units import NS_PER_S


class TransformError(LookupError):
    """A lookup that tf2 would refuse: unknown frame, no path, or a time outside the buffered data."""


@dataclass
class _Edge:
    parent: str
    static: bool = False
    stamps: list = field(default_factory=list)  # sorted ns
    poses: list = field(default_factory=list)  # 4x4 T_parent_child, same order


def _slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    d = float(np.dot(q0, q1))
    if d < 0:  # shortest arc
        q1, d = -q1, -d
    if d > 0.9995:  # nearly equal: normalised lerp is exact enough
        q = q0 + a * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(d)
    return (np.sin((1 - a) * theta) * q0 + np.sin(a * theta) * q1) / np.sin(theta)


def interpolate(T0: np.ndarray, T1: np.ndarray, a: float) -> np.ndarray:
    q = _slerp(geo.matrix_to_quat(T0[:3, :3]), geo.matrix_to_quat(T1[:3, :3]), a)
    return geo.make_pose(geo.quat_to_matrix(q), (1 - a) * T0[:3, 3] + a * T1[:3, 3])


class TransformBuffer:
    def __init__(self, cache_s: float = 10.0):
        self.cache_ns = int(cache_s * NS_PER_S)
        self._edges: dict[str, _Edge] = {}  # child frame -> its edge to the parent
        self._lock = threading.Lock()

    def set(self, parent: str, child: str, stamp_ns: int, T_parent_child: np.ndarray, static: bool = False) -> None:
        if not parent or not child or parent == child:
            raise TransformError(f"transform {parent!r} -> {child!r}: expected two different, non-empty frame ids")
        T = geo.validate_pose(T_parent_child, atol=1e-3, what=f"transform {parent!r} -> {child!r}")
        with self._lock:
            edge = self._edges.get(child)
            if edge is None or edge.parent != parent or edge.static != static:
                edge = self._edges[child] = _Edge(parent=parent, static=static)  # re-parenting resets history
            if static:
                edge.stamps, edge.poses = [0], [T]
                return
            i = bisect.bisect_left(edge.stamps, stamp_ns)
            if i < len(edge.stamps) and edge.stamps[i] == stamp_ns:
                edge.poses[i] = T
            else:
                edge.stamps.insert(i, stamp_ns)
                edge.poses.insert(i, T)
            cut = bisect.bisect_left(edge.stamps, edge.stamps[-1] - self.cache_ns)
            del edge.stamps[:cut], edge.poses[:cut]

    def frames(self) -> builtins.set[str]:  # builtins: ``set`` here is the method above
        with self._lock:
            return set(self._edges) | {e.parent for e in self._edges.values()}

    def clear(self) -> None:
        with self._lock:
            self._edges.clear()

    def _edge_at(self, child: str, edge: _Edge, stamp_ns: int) -> np.ndarray:
        if edge.static:
            return edge.poses[0]
        stamps = edge.stamps
        if stamp_ns == 0:  # 0 = the latest, as in tf2
            return edge.poses[-1]
        if stamp_ns < stamps[0] or stamp_ns > stamps[-1]:
            span = f"[{stamps[0] / NS_PER_S:.3f}, {stamps[-1] / NS_PER_S:.3f}] s"
            side = "future" if stamp_ns > stamps[-1] else "past"
            raise TransformError(
                f"lookup of {edge.parent!r} -> {child!r} at {stamp_ns / NS_PER_S:.3f} s would "
                f"extrapolate into the {side}; data spans {span}"
            )
        i = bisect.bisect_left(stamps, stamp_ns)
        if stamps[i] == stamp_ns:
            return edge.poses[i]
        a = (stamp_ns - stamps[i - 1]) / (stamps[i] - stamps[i - 1])
        return interpolate(edge.poses[i - 1], edge.poses[i], a)

    def _chain(self, frame: str) -> list[str]:
        chain = [frame]
        while chain[-1] in self._edges:
            chain.append(self._edges[chain[-1]].parent)
            if len(chain) > len(self._edges) + 1:
                raise TransformError(f"the TF tree has a loop through {frame!r}")
        return chain

    def root(self, frame: str) -> str:
        """The topmost ancestor of ``frame`` (``frame`` itself when nothing names it as a child): the one frame
        a map -> ... transform may be published to without giving any frame a second parent."""
        with self._lock:
            return self._chain(frame)[-1]

    def lookup(self, target: str, source: str, stamp_ns: int = 0) -> np.ndarray:
        """``T_target_source`` at ``stamp_ns`` (0 = latest of each edge)."""
        if target == source:
            return np.eye(4)
        with self._lock:
            known = set(self._edges) | {e.parent for e in self._edges.values()}
            for frame in (target, source):
                if frame not in known:
                    raise TransformError(
                        f"frame {frame!r} does not exist in the TF tree; known frames: "
                        f"{sorted(known) or 'none (nothing received on /tf or /tf_static)'}"
                    )
            up_source, up_target = self._chain(source), self._chain(target)
            common = next((f for f in up_source if f in set(up_target)), None)
            if common is None:
                raise TransformError(
                    f"frames {target!r} and {source!r} are not connected in the TF tree "
                    f"(roots {up_target[-1]!r} and {up_source[-1]!r})"
                )
            T_common_source = np.eye(4)
            for child in up_source[: up_source.index(common)]:
                T_common_source = self._edge_at(child, self._edges[child], stamp_ns) @ T_common_source
            T_common_target = np.eye(4)
            for child in up_target[: up_target.index(common)]:
                T_common_target = self._edge_at(child, self._edges[child], stamp_ns) @ T_common_target
        return geo.invert(T_common_target) @ T_common_source
