"""Initial poses without ROS: /initialpose, ~/set_pose and the initial_pose.* parameters as the camera prior,
per TF mode, and what waits for the camera frame or is refused."""

from __future__ import annotations

import numpy as np
import pytest

from ca_i2p_core import geometry as geo
from ca_i2p_core.localization.frame import FrameError
from ca_i2p_core.localization.initial_pose import (
    PARAMETERS,
    T_BODY_OPTICAL,
    GivenPose,
    camera_initial_pose,
    describe,
    parameter_pose,
    planar_pose,
)
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.localization.tf_buffer import TransformError

T_BASE_CAM = geo.make_pose(T_BODY_OPTICAL[:3, :3], [0.2, 0.0, 0.4])
COV = np.diag([0.04, 0.04, 1e-4, 1e-4, 1e-4, 0.01])


def _given(frame_id="map", source="/initialpose") -> GivenPose:
    return GivenPose(planar_pose(1.0, 2.0, 0.0, 0.5), COV, frame_id, source)


def _missing():
    raise TransformError("frame 'base_link' does not exist in the TF tree")


def test_a_base_pose_becomes_the_camera_pose_through_base_to_camera():
    T, cov, frame = camera_initial_pose(_given(), ("", "map"), "map_base", lambda: T_BASE_CAM)
    np.testing.assert_allclose(T, _given().T @ T_BASE_CAM, atol=1e-12)
    assert frame == "map" and cov[1, 1] > COV[1, 1]  # the yaw spread swings the camera 0.2 m ahead sideways


@pytest.mark.parametrize("mode", ["map_camera", "map_root"])
def test_in_the_camera_modes_a_topic_pose_is_the_cameras_own(mode):
    T, cov, frame = camera_initial_pose(_given("/map"), ("", "map"), mode, None)
    np.testing.assert_array_equal(T, _given().T)
    assert frame == "map" and np.array_equal(cov, COV)  # "/map" (RViz, ROS 1) is "map"


def test_a_base_pose_waits_for_the_camera_frame():
    assert camera_initial_pose(_given(), ("", "map"), "auto", None) is None


def test_the_parameters_pose_of_a_bare_camera_is_its_body_frame():
    given = _given(source=PARAMETERS)
    T, _, _ = camera_initial_pose(given, ("", ""), "map_camera", _missing)
    np.testing.assert_allclose(T, given.T @ T_BODY_OPTICAL, atol=1e-12)
    with pytest.raises(TransformError):  # a topic's pose needs the real base -> camera
        camera_initial_pose(_given(), ("", "map"), "map_base", _missing)
    with pytest.raises(TransformError):  # with a base mode, so do the parameters
        camera_initial_pose(given, ("", "map"), "map_odom", _missing)


def test_a_pose_in_another_frame_than_the_maps_is_refused():
    with pytest.raises(FrameError, match="its frame 'odom' is not the map frame 'site'"):
        camera_initial_pose(_given("odom"), ("site", "map"), "map_camera", None)
    _, _, frame = camera_initial_pose(_given(""), ("site", "site"), "map_camera", None)
    assert frame == "site"  # an empty frame_id is the map's


def test_the_parameters_pose_and_its_log_line():
    p = LocalizerParams(**{"initial_pose_x": 0.5, "initial_pose_y": -0.25, "initial_pose_z": 1.25})
    T, cov = parameter_pose(p)
    np.testing.assert_allclose(T[:3, 3], [0.5, -0.25, 1.25])
    assert cov[0, 0] == pytest.approx(p.initial_pose_position_sigma_m**2)
    assert describe(T, cov, "") == (
        f"initial pose set: camera at [0.5, -0.25, 1.25] in '' (position sigma {p.initial_pose_position_sigma_m:.3f} m)"
    )
    assert describe(T, np.zeros((6, 6)), "map") == "initial pose set: camera at [0.5, -0.25, 1.25] in 'map'"
