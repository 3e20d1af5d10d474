"""Checks of image stamps, without ROS: whether a stamp can be the capture time a pose is stamped with, and
stamps going back in time (a bag played again, a clock reset), after which buffered state belongs to
another time."""

from __future__ import annotations

from ca_i2p_core.units import NS_PER_S


def stamp_problem(stamp_ns: int, now_ns: int, max_future_s: float) -> tuple[str, str] | None:
    """(kind, text) when an image stamp cannot be its capture time, else None. ``now_ns`` is the node's clock
    (sim time with use_sim_time, 0 until /clock arrives: then nothing is too far ahead)."""
    if stamp_ns <= 0:
        return "nonpositive", (
            f"image with stamp {stamp_ns / NS_PER_S:.3f} s ignored: poses carry the image's capture time, "
            "so the image header must have a positive one"
        )
    ahead = (stamp_ns - now_ns) / NS_PER_S
    if now_ns > 0 and ahead > max_future_s:
        return "future", (
            f"image stamped {ahead:.1f} s ahead of this node's clock ignored (max_future_stamp_s "
            f"{max_future_s:g}): is the camera's clock or use_sim_time wrong?"
        )
    return None


class TimeJumps:
    """The last image stamp, to notice stamps going back by more than a tolerance."""

    def __init__(self) -> None:
        self.last_ns: int | None = None

    def back_s(self, stamp_ns: int, tolerance_s: float) -> float | None:
        """How far (s) ``stamp_ns`` went back from the previous stamp, when beyond ``tolerance_s``; else None."""
        last, self.last_ns = self.last_ns, stamp_ns
        if last is None or stamp_ns >= last - int(tolerance_s * NS_PER_S):
            return None
        return (last - stamp_ns) / NS_PER_S
