"""Image stamp checks and the warning throttle, without ROS."""

from __future__ import annotations

from ca_i2p_core.localization.stamp_checks import TimeJumps, stamp_problem
from ca_i2p_core.localization.warn_throttle import WarnThrottle, problem_key

S = 1_000_000_000


def test_a_stamp_must_be_positive_and_not_far_ahead_of_the_clock():
    kind, text = stamp_problem(0, 100 * S, 1.0)
    assert kind == "nonpositive" and text.startswith("image with stamp 0.000 s ignored")
    kind, text = stamp_problem(160 * S, 100 * S, 1.0)
    assert kind == "future" and "image stamped 60.0 s ahead of this node's clock ignored (max_future_stamp_s 1)" in text
    assert stamp_problem(100 * S + S // 2, 100 * S, 1.0) is None
    assert stamp_problem(160 * S, 0, 1.0) is None  # sim time before /clock: nothing to compare with


def test_only_a_jump_back_beyond_the_tolerance_counts():
    jumps = TimeJumps()
    assert jumps.back_s(10 * S, 1.0) is None  # the first stamp
    assert jumps.back_s(10 * S - S // 2, 1.0) is None  # jitter within the tolerance
    assert jumps.back_s(5 * S, 1.0) == 4.5
    assert jumps.back_s(6 * S, 1.0) is None  # measured from the stamp before, not the highest


def test_problem_keys_ignore_the_numbers():
    assert problem_key("point cloud has 5000000 points, more than 1e+06") == "point cloud has # points, more than #"
    assert problem_key("coefficients [nan, 0.5]") != problem_key("distortion model 'foo'")


def test_a_warning_repeats_after_the_period_or_never_when_once():
    now = [0.0]
    throttle = WarnThrottle(period_s=5.0, clock=lambda: now[0])
    assert throttle.allow("a") and not throttle.allow("a") and throttle.allow("b")
    assert throttle.allow("c", once=True)
    now[0] = 5.0
    assert throttle.allow("a") and not throttle.allow("c", once=True)
