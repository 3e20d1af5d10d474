"""Every parameter of the localizer node, with its default, type and meaning.

``config/localizer.yaml`` lists the same parameters with the same defaults (a test keeps them equal).
The node declares each with its description, so ``ros2 param describe`` explains it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from ca_i2p_core.appearance import SITE_SOURCES

CLOUD_MODES = ("scan", "map")
# read every frame, so a change takes effect at the next one; everything else is read once at configure
RUNTIME_PARAMETERS = (
    "min_inliers",
    "max_reprojection_error_px",
    "prior_growth_m_s",
    "prior_growth_deg_s",
    "odom_alpha1",
    "odom_alpha2",
    "odom_alpha3",
    "odom_alpha4",
    "odometry_fusion",
    "keyframe_fix_sigma_m",
    "keyframe_fix_sigma_deg",
    "ca_i2p_fix_sigma_m",
    "ca_i2p_fix_sigma_deg",
    "max_speed_m_s",
    "max_turn_rate_deg_s",
    "jump_margin_m",
    "jump_margin_deg",
    "map_global_after_failures",
    "covariance_floor_position_m2",
    "covariance_floor_rotation_rad2",
    "input_timeout_s",
)
# every number's range (field name -> (lowest, highest), inclusive), in validate and in the node's parameter
# descriptors (ros2 param describe, rqt_reconfigure); the bounds are far beyond any sensible setting and keep
# out what would overflow or never localize (inf growth, a 1e200 sigma, an initial pose 1000 km away)
RANGES = {
    "sync_slop_s": (0.0, 10.0),
    "sync_queue_size": (1, 10_000),
    "min_inliers": (0, 1_000_000),
    "max_points": (0, 100_000_000),
    "max_cloud_points": (1, 1_000_000_000),
    "map_max_range_m": (0.0, 10_000.0),
    "map_frustum_margin": (0.0, 10.0),
    "map_global_after_failures": (0, 1_000_000),
    "prior_growth_m_s": (0.0, 1000.0),
    "prior_growth_deg_s": (0.0, 36_000.0),
    "odom_alpha1": (0.0, 100.0),
    "odom_alpha2": (0.0, 100.0),
    "odom_alpha3": (0.0, 100.0),
    "odom_alpha4": (0.0, 100.0),
    "keyframe_fix_sigma_m": (0.0, 1000.0),
    "keyframe_fix_sigma_deg": (0.0, 180.0),
    "ca_i2p_fix_sigma_m": (0.0, 1000.0),
    "ca_i2p_fix_sigma_deg": (0.0, 180.0),
    "max_reprojection_error_px": (0.0, 10_000.0),
    "map_voxel_m": (0.0, 1000.0),
    "map_global_voxel_m": (0.0, 1000.0),
    "max_speed_m_s": (0.0, 10_000.0),
    "max_turn_rate_deg_s": (0.0, 360_000.0),
    "jump_margin_m": (0.0, 10_000.0),
    "jump_margin_deg": (0.0, 360.0),
    "covariance_floor_position_m2": (0.0, 1.0e6),
    "covariance_floor_rotation_rad2": (0.0, 100.0),
    "tf_publish_rate": (0.0, 10_000.0),
    "transform_tolerance_s": (0.0, 3600.0),
    "initial_pose_x": (-1.0e6, 1.0e6),
    "initial_pose_y": (-1.0e6, 1.0e6),
    "initial_pose_z": (-1.0e6, 1.0e6),
    "initial_pose_yaw": (-100.0, 100.0),
    "initial_pose_position_sigma_m": (0.0, 1.0e4),
    "initial_pose_yaw_sigma_rad": (0.0, 100.0),
    "tf_timeout_s": (0.0, 3600.0),
    "tf_cache_s": (0.0, 86_400.0),
    "path_max_poses": (1, 10_000_000),
    "diagnostics_period_s": (0.0, 3600.0),
    "max_future_stamp_s": (0.0, 86_400.0),
    "time_jump_back_s": (0.0, 86_400.0),
    "input_timeout_s": (0.0, 86_400.0),
}
# of them, the ones that must be above their lowest value (a rate, a period, a cell size)
POSITIVE = (
    "tf_publish_rate",
    "max_future_stamp_s",
    "map_max_range_m",
    "map_voxel_m",
    "map_global_voxel_m",
    "tf_cache_s",
    "diagnostics_period_s",
    "covariance_floor_position_m2",
    "covariance_floor_rotation_rad2",
)
IMAGE_TRANSPORTS = ("raw", "compressed")
TF_MODES = ("auto", "map_camera", "map_base", "map_odom", "none")


def _p(default, doc: str, choices: tuple = (), name: str = ""):
    """A parameter field; ``name`` is its ROS name where that is not the field's (``initial_pose.x``)."""
    return field(default=default, metadata={"doc": doc, "choices": choices, "name": name})


@dataclass
class LocalizerParams:
    checkpoint: str = _p("", "model checkpoint file; empty = the checkpoint shipped with the package")
    device: str = _p("cpu", "torch device for the model (cpu, cuda, cuda:1, ...)")
    cloud_mode: str = _p(
        "scan",
        "scan: one cloud per image, paired by stamp; map: one prior map, kept until a new one arrives",
        CLOUD_MODES,
    )
    image_transport: str = _p(
        "raw",
        "raw: sensor_msgs/Image on 'image'; compressed: sensor_msgs/CompressedImage on 'image/compressed'",
        IMAGE_TRANSPORTS,
    )
    input_qos: str = _p(
        "sensor", "QoS of image, camera_info and scan clouds: sensor (best effort) or reliable", ("sensor", "reliable")
    )
    sync_slop_s: float = _p(0.02, "largest stamp difference between an image and its camera_info / scan cloud")
    sync_queue_size: int = _p(10, "messages kept per input topic while waiting for partners")
    min_inliers: int = _p(
        0,
        "fewest PnP inliers for a pose to be published, above the registration's own floor (the checkpoint's "
        "pnp.min_inliers, 40 in the shipped one); fewer -> no pose, state lost; 0 = that floor only",
    )
    max_points: int = _p(0, "points handed to the model; 0 = the model's own point budget")
    max_cloud_points: int = _p(1000000, "scan clouds with more points are rejected with a warning")
    map_max_range_m: float = _p(6.0, "map mode: farthest map point kept in the frustum crop around the prior")
    map_frustum_margin: float = _p(
        0.25,
        "map mode: the crop's frustum is widened by this fraction of the "
        "image size on every side, for the prior's error",
    )
    map_global_after_failures: int = _p(
        3,
        "after this many failures in a row the prior is dropped: matching runs without it and, in map mode, "
        "the whole map (its global downsample) is searched; an odometry prior still gates the pose found",
    )
    prior_matching: bool = _p(
        True,
        "use the prior pose (last pose, /initialpose) in matching: correspondences are gated around it and a "
        "pose that disagrees with it is refused; false = every frame is registered globally (the prior only "
        "crops the map)",
    )
    prior_growth_m_s: float = _p(
        0.5,
        "without odometry: a last pose's position spread grows by this much per second until the next frame (m/s)",
    )
    prior_growth_deg_s: float = _p(30.0, "the same for its rotation (deg/s)")
    odometry_prior: bool = _p(
        True,
        "when odom_frame -> the camera is on /tf: the prior for an image is the last pose moved by the odometry "
        "since it, its spread grown by odom_alpha1..4 (amcl's model); a pose that disagrees with it is refused",
    )
    odom_alpha1: float = _p(0.2, "odometry noise (amcl's alpha1): rotation variance per rad^2 of rotation")
    odom_alpha2: float = _p(0.2, "odometry noise (amcl's alpha2): rotation variance (rad^2) per m^2 of translation")
    odom_alpha3: float = _p(0.2, "odometry noise (amcl's alpha3): translation variance per m^2 of translation")
    odom_alpha4: float = _p(0.2, "odometry noise (amcl's alpha4): translation variance (m^2) per rad^2 of rotation")
    odometry_fusion: bool = _p(
        True,
        "with an odometry prior: publish the fix fused with the odometry's prediction (a Kalman update, each "
        "weighted by its covariance) instead of the raw fix; the next prior starts from the fused pose",
    )
    keyframe_fix_sigma_m: float = _p(
        0.03,
        "with an odometry prior: the least position error (one sigma per axis, m) a fix with a site's keyframe "
        "matches is taken to have in the odometry gate and the fusion (PnP's own covariance says 1-15 mm; such "
        "fixes are a median 4.7 cm off)",
    )
    keyframe_fix_sigma_deg: float = _p(1.0, "the same for its rotation (deg; such fixes: a median 1.1 deg off)")
    ca_i2p_fix_sigma_m: float = _p(
        0.08, "the same for a fix from CA-I2P's matches alone (a plain cloud map: fixes a median 12 cm off)"
    )
    ca_i2p_fix_sigma_deg: float = _p(1.5, "the same for its rotation (deg; a median 2.0 deg off)")
    max_reprojection_error_px: float = _p(
        6.0,
        "a pose whose PnP inliers have a median reprojection error above this (pixels) is not published "
        "(the inlier threshold is 8 px; right poses on the sample bags: 4.6-5.3 px); 0 = no check",
    )
    map_path: str = _p(
        "",
        "map mode: a map file (.pcd ascii / binary, .ply, .npy) or a site folder (ca-i2p map build: cloud and "
        "keyframes) loaded at configure, in frame map_frame (empty: the site's frame, else 'map'); a map on "
        "'points' replaces it; empty = wait for the map on 'points'",
    )
    site_sources: str = _p(
        "fallback",
        "site maps: fallback = the keyframe appearance matches alone, and only when they give no pose CA-I2P on "
        "the keyframes' crop with them in one PnP; both = always the two together (about 2.5x the time); "
        "appearance = the keyframe matches alone (CA-I2P never runs)",
        SITE_SOURCES,
    )
    map_voxel_m: float = _p(
        0.5, "map mode: cell size of the map's spatial index (a frame's crop tests only the cells it can see)"
    )
    map_global_voxel_m: float = _p(
        0.025,
        "map mode: finest grid of the map's downsample searched without a prior; coarsened in sqrt(2) steps "
        "while it keeps at least the point budget",
    )
    max_speed_m_s: float = _p(
        3.0,
        "tracking: a pose farther from the last one than this speed allows (+ jump_margin_m) is not "
        "published, state lost; 0 = no check",
    )
    max_turn_rate_deg_s: float = _p(180.0, "tracking: the same for the rotation (+ jump_margin_deg); 0 = no check")
    jump_margin_m: float = _p(0.15, "distance a pose may move beyond max_speed_m_s (registration noise)")
    jump_margin_deg: float = _p(10.0, "rotation beyond max_turn_rate_deg_s allowed for registration noise")
    covariance_floor_position_m2: float = _p(1.0e-4, "smallest published variance of x, y, z (m^2)")
    covariance_floor_rotation_rad2: float = _p(1.0e-4, "smallest published variance of roll, pitch, yaw (rad^2)")
    tf_mode: str = _p(
        "auto",
        "what goes on /tf: auto (map -> the root of the camera's TF tree, so no frame gets a second parent: "
        "map_odom when that is odom_frame, map_base when base_frame, map -> e.g. camera_link above a driver's "
        "optical frame, map_camera for a camera without TF), map_camera (map -> camera, for a bare camera), "
        "map_base (map -> base; needs base -> camera), map_odom (REP-105 map -> odom, republished at "
        "tf_publish_rate; needs odom -> base at the image stamp), none",
        TF_MODES,
    )
    tf_publish_rate: float = _p(10.0, "map_odom: map -> odom is republished at this rate (Hz), as amcl does")
    transform_tolerance_s: float = _p(
        1.0, "map_odom: the republished map -> odom is stamped this far in the future (amcl's transform_tolerance)"
    )
    map_frame: str = _p(
        "",
        "frame of published poses and TF; empty = the point cloud's frame_id; in scan mode another frame than the "
        "scan's is reached through TF (map_frame -> the scan's frame at the image stamp)",
    )
    camera_frame: str = _p("", "camera optical frame; empty = the image's frame_id")
    base_frame: str = _p("base_link", "robot base frame (tf_mode map_base, map_odom and auto)")
    odom_frame: str = _p("odom", "odometry frame (tf_mode map_odom and auto, odometry_prior)")
    rectified: bool = _p(
        False,
        "the image is already rectified (image_rect): use camera_info's P as the intrinsics, no undistortion",
    )
    # amcl's names and default spread: the robot's pose in the map, applied when the node activates
    set_initial_pose: bool = _p(False, "at activation, take initial_pose.* as the pose of base_frame in the map")
    initial_pose_x: float = _p(0.0, "initial pose: x of base_frame in the map frame (m)", name="initial_pose.x")
    initial_pose_y: float = _p(0.0, "initial pose: y (m)", name="initial_pose.y")
    initial_pose_z: float = _p(0.0, "initial pose: z (m)", name="initial_pose.z")
    initial_pose_yaw: float = _p(0.0, "initial pose: yaw about the map's z axis (rad)", name="initial_pose.yaw")
    initial_pose_position_sigma_m: float = _p(
        0.5, "initial pose: standard deviation of x and y (m), amcl's initial_cov_xx 0.25", name="initial_pose.sigma_xy"
    )
    initial_pose_yaw_sigma_rad: float = _p(
        0.2618, "initial pose: standard deviation of yaw (rad), amcl's pi/12", name="initial_pose.sigma_yaw"
    )
    tf_timeout_s: float = _p(0.2, "how long to wait for a TF lookup at the image stamp")
    tf_cache_s: float = _p(10.0, "how much TF history is kept")
    publish_debug_matches: bool = _p(False, "publish ~/debug/matches, the image with its correspondences drawn")
    publish_odometry: bool = _p(False, "publish ~/odometry (nav_msgs/Odometry of the camera, twist unknown)")
    publish_path: bool = _p(False, "publish ~/path (nav_msgs/Path of the localized camera poses, for RViz)")
    path_max_poses: int = _p(1000, "~/path keeps the newest this many poses")
    diagnostics_period_s: float = _p(1.0, "period of /diagnostics")
    max_future_stamp_s: float = _p(
        1.0, "images stamped further ahead of the node's clock (sim time with use_sim_time) are refused"
    )
    time_jump_back_s: float = _p(
        1.0,
        "an image stamped this much before the previous one (a bag looped, a clock reset) clears the TF "
        "buffer and the tracking state, as tf2 does on a time jump",
    )
    input_timeout_s: float = _p(
        2.0,
        "no image for this long (wall clock) while tracking: state lost, /diagnostics STALE; 0 = never",
    )

    def validate(self) -> LocalizerParams:
        fields = {f.name: f for f in dataclasses.fields(self)}
        for f in fields.values():
            value, choices = getattr(self, f.name), f.metadata["choices"]
            if choices and value not in choices:
                raise ValueError(f"parameter {_ros_name(f)}: {value!r} is not one of {list(choices)}")
        for name, (low, high) in RANGES.items():
            value = getattr(self, name)
            inside = low < value <= high if name in POSITIVE else low <= value <= high  # False for NaN
            if not inside:
                raise ValueError(f"parameter {_ros_name(fields[name])}: must be {_constraint(name)}, got {value}")
        return self

    @classmethod
    def from_ros(cls, values: dict) -> LocalizerParams:
        """Validated parameters from ROS names (``initial_pose.x``) -> typed values."""
        fields = {_ros_name(f): f for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - set(fields))
        if unknown:
            raise ValueError(f"unknown parameters {unknown}; expected names of {list(fields)}")
        return cls(
            **{fields[name].name: _typed(name, fields[name], value) for name, value in values.items()}
        ).validate()

    def replace_ros(self, values: dict) -> LocalizerParams:
        """A validated copy with some parameters (ROS names) changed."""
        return LocalizerParams.from_ros({**self.as_ros(), **values})

    def as_ros(self) -> dict:
        return {_ros_name(f): getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_strings(cls, values: dict) -> LocalizerParams:
        """Validated parameters from NAME -> value pairs given as text (``--param``, ``-p name:=value``)."""
        defaults = cls.defaults()
        unknown = sorted(set(values) - set(defaults))
        if unknown:
            raise ValueError(f"unknown parameters {unknown}; expected names of {list(defaults)}")
        typed: dict[str, Any] = {}  # each value converted to its field's type
        for name, text in values.items():
            kind = type(defaults[name])
            try:
                if kind is bool and str(text).lower() not in ("true", "false"):
                    raise ValueError(text)
                typed[name] = str(text).lower() == "true" if kind is bool else kind(text)
            except ValueError as err:
                raise ValueError(f"parameter {name}: {text!r} is not a {kind.__name__}") from err
        return cls.from_ros(typed)

    @classmethod
    def runtime(cls) -> tuple:
        """Parameters ``ros2 param set`` may change on a running node; the others are read-only."""
        return RUNTIME_PARAMETERS

    @classmethod
    def defaults(cls) -> dict:
        """ROS name -> default."""
        return {_ros_name(f): f.default for f in dataclasses.fields(cls)}

    @classmethod
    def docs(cls) -> dict:
        return {_ros_name(f): f.metadata["doc"] for f in dataclasses.fields(cls)}

    @classmethod
    def constraints(cls) -> dict:
        """ROS name -> what ``validate`` requires of it, in words (for the parameter descriptors)."""
        out = {}
        for f in dataclasses.fields(cls):
            if f.metadata["choices"]:
                out[_ros_name(f)] = f"one of {list(f.metadata['choices'])}"
            elif f.name in RANGES:
                out[_ros_name(f)] = _constraint(f.name)
        return out

    @classmethod
    def ranges(cls) -> dict:
        """ROS name -> (lowest, highest) of every number (the descriptors' floating_point / integer range)."""
        return {_ros_name(f): RANGES[f.name] for f in dataclasses.fields(cls) if f.name in RANGES}


def _ros_name(f: dataclasses.Field) -> str:
    return f.metadata["name"] or f.name


def _constraint(name: str) -> str:
    low, high = RANGES[name]
    return f"{'>' if name in POSITIVE else '>='} {low:g} and <= {high:g}"


def _typed(name: str, f: dataclasses.Field, value):
    """``value`` as the field's type: an int where a double is expected is that double (a launch file's
    ``x: 1``); anything else of the wrong type is refused naming the parameter."""
    kind = type(f.default)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if type(value) is not kind:
        raise ValueError(f"parameter {name}: expected a {kind.__name__}, got {value!r} ({type(value).__name__})")
    return value
