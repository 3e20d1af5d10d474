"""The localizer's processing, without ROS: one synchronized frame in, one outcome out.

The node converts messages into a ``Frame`` (with msg_tools) and publishes the ``Outcome``;
``ca-i2p replay --direct`` calls the same ``LocalizerCore.process`` on frames read from a bag. The
core keeps the tracking state, the prior pose and, in map mode, the map:

    not_initialized --pose--> tracking --no pose--> lost --pose--> tracking
    reset: any state -> not_initialized (prior forgotten); /initialpose: the prior is replaced.

Reset and a new initial pose bump a generation counter: a frame that was being registered while
either happened returns no pose (its result belongs to the old state). In map mode the prior crops
the map to the camera's frustum; after ``map_global_after_failures`` failures in a row (or with no
prior) the whole map is searched. With odometry, the prior's prediction still gates what a global search
finds: a robot's odometry knows where it went while the matches fail. Without it, a site's keyframe pose that
the prior (a guess of the camera's motion) refuses is looked for again without the prior (``_register``).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field, replace
from functools import partial

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.appearance.keyframes import KeyframeSet
from ca_i2p_core.config import PriorConfig
from ca_i2p_core.localization.covariance import camera_pose_covariance, cloud_covariance, registration_covariance
from ca_i2p_core.localization.frame import Frame, FrameError, validate_frame
from ca_i2p_core.localization.map_index import MapIndex, MapStats, read_map
from ca_i2p_core.localization.odometry import OdometryNoise, fuse, propagate
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.pose.prior import covariance_problem, mahalanobis, max_mahalanobis
from ca_i2p_core.registrar import PRIOR_DISAGREES
from ca_i2p_core.site.format import is_site
from ca_i2p_core.site.load import load_site

NOT_INITIALIZED, TRACKING, LOST = "not_initialized", "tracking", "lost"
MAP_FILE_FRAME = "map"  # frame of a map read from a file when map_frame is empty (a file names none)


def prior_refused(result) -> bool:
    """Whether the registrar found a pose and refused it for disagreeing with the prior."""
    return not result.success and str(result.reason).startswith(PRIOR_DISAGREES)


@dataclass
class Outcome:
    stamp_ns: int
    success: bool
    reason: str = ""
    state: str = NOT_INITIALIZED
    T_cloud_cam: np.ndarray | None = None  # the camera's pose in the cloud (map) frame
    covariance: np.ndarray | None = None  # 6x6 of that pose, in the cloud frame (ROS order)
    cloud_frame: str = ""
    num_inliers: int = 0
    num_correspondences: int = 0
    prior: str = "none"  # none | last_pose | odometry (the last pose moved by odometry) | initialpose
    mode: str = "global"  # how the registration matched: "prior" (gated by the prior) or "global"
    points_used: int = 0
    bad_input: bool = False
    kind: str = ""  # what failed, for throttling: the error's class, "registration", "gate", "odometry", "discarded"
    discarded: bool = False  # registered across a reset / new initial pose: the result belongs to the old state
    inliers_by_source: dict = field(default_factory=dict)  # site maps: {"ca_i2p": n, "appearance": m}
    keyframes: list = field(default_factory=list)  # site maps: the keyframes matched, best first
    pixels: np.ndarray | None = None  # correspondences, for the debug image
    inlier_mask: np.ndarray | None = None
    timings: dict = field(default_factory=dict)


class LocalizerCore:
    def __init__(self, registrar, params: LocalizerParams):
        self.registrar = registrar
        self.params = params.validate()
        self.point_budget = registrar.point_budget(params.max_points)
        self._lock = threading.Lock()
        self._generation = 0  # bumped by reset / initial pose: results of older frames are stale
        self.state = NOT_INITIALIZED
        self.prior: np.ndarray | None = None  # T_cam_cloud of the last good pose or /initialpose
        self.prior_source = "none"
        self.prior_frame = ""
        self.prior_stamp_ns = 0  # stamp of the frame the last_pose prior came from
        self.prior_covariance: np.ndarray | None = None  # 6x6 of the prior camera pose in its frame
        self.prior_odometry: np.ndarray | None = None  # T_odom_cam at the last pose's stamp (None: unknown)
        self.failures = 0
        self.map_index: MapIndex | None = None
        self.map_frame = ""
        self.keyframes: KeyframeSet | None = None  # a site map's (map_path:=SITE): appearance matches too

    @property
    def map_points(self) -> np.ndarray | None:
        """The map's points (in the index's order), None before a map arrived."""
        index = self.map_index
        return None if index is None else index.points

    # --- inputs that change the state (executor thread) -------------------------------------------
    def set_map(self, points: np.ndarray, frame_id: str, keyframes: KeyframeSet | None = None) -> MapStats:
        """Index a new map and swap it in, with the keyframes of its site (None: a cloud without images;
        a map from the topic replaces a site's keyframes too, they belong to its cloud). Indexing takes
        seconds for 10M points and runs outside the lock, so call this off the frame thread: frames keep
        the map they started with, the next frame gets the new one. Raises FrameError and keeps the old
        map when the points are not a map."""
        p = self.params
        try:
            index = MapIndex(points, p.map_voxel_m, p.map_global_voxel_m, self.point_budget)
        except ValueError as err:
            raise FrameError(f"{err}; the map was not replaced") from None
        with self._lock:
            self.map_index, self.keyframes = index, keyframes
            if self.prior_frame not in ("", frame_id):  # a prior in another frame means nothing here
                self.prior, self.prior_source, self.prior_covariance = None, "none", None
            self.map_frame = frame_id
        return index.stats()

    def load_map_file(self, path, log=None) -> MapStats:
        """Read a map file (.pcd ascii / binary, .ply, .npy; non-finite points dropped) or a site folder
        (``ca-i2p map build``: its cloud and keyframes; ``log`` hears about a feature cache being made) and
        set it as the map in frame ``map_frame`` (else the site's frame, else MAP_FILE_FRAME). Raises a
        ValueError naming the file and what was expected; on error the old map is kept."""
        start = time.perf_counter()
        keyframes, frame = None, self.params.map_frame or MAP_FILE_FRAME
        if is_site(path):
            site = load_site(path, self.registrar.cfg.appearance, log=log)
            points, dropped, keyframes = site.points, 0, site.keyframes
            frame = self.params.map_frame or site.frame_id
        else:
            points, dropped = read_map(path)
        load_s = time.perf_counter() - start
        stats = self.set_map(points, frame, keyframes)
        count = 0 if keyframes is None else len(keyframes)
        return replace(stats, source=str(path), dropped=dropped, load_s=load_s, keyframes=count)

    def set_initial_pose(self, T_cloud_cam: np.ndarray, frame_id: str, covariance: np.ndarray | None = None) -> None:
        """A new prior from an operator: the camera pose in ``frame_id`` and its 6x6 covariance there (x y z
        rx ry rz, as PoseWithCovariance; None = unknown)."""
        T = geo.validate_pose(T_cloud_cam, atol=1e-3, what="initial pose")
        if covariance is not None:
            covariance = np.asarray(covariance, dtype=np.float64)
            problem = covariance_problem(covariance, PriorConfig().covariance_tolerance)
            if problem:
                raise FrameError(f"initial pose covariance: {problem}")
        self._check_inside_map(T)
        with self._lock:
            self._generation += 1
            self.prior, self.prior_source, self.prior_frame = geo.invert(T), "initialpose", frame_id
            self.prior_covariance, self.prior_odometry = covariance, None
            self.failures = 0

    def _check_inside_map(self, T_cloud_cam: np.ndarray) -> None:
        """Map mode: refuse an initial pose whose camera is farther than ``map_max_range_m`` outside the map's
        bounds (it would crop nothing, and every frame would fail until a reset)."""
        index = self.map_index
        if self.params.cloud_mode != "map" or index is None:
            return
        low, high = index.points.min(axis=0), index.points.max(axis=0)
        centre = T_cloud_cam[:3, 3]
        outside = float(np.linalg.norm(np.maximum(0.0, np.maximum(low - centre, centre - high))))
        if outside > self.params.map_max_range_m:
            raise FrameError(
                f"initial pose: the camera at {np.round(centre, 2).tolist()} is {outside:.1f} m outside the map "
                f"(bounds {np.round(low, 1).tolist()} to {np.round(high, 1).tolist()}); expected a pose within "
                f"map_max_range_m {self.params.map_max_range_m:g} of it, in the map frame"
            )

    def _jump(self, T_cam_cloud: np.ndarray, stamp_ns: int, cloud_frame: str) -> str:
        """Why the pose is implausible after the last one while tracking (called under the lock), or ""."""
        p = self.params
        last = self.prior
        if (
            self.state != TRACKING
            or self.prior_source != "last_pose"
            or last is None
            or self.prior_frame != cloud_frame
        ):
            return ""
        dt = abs(stamp_ns - self.prior_stamp_ns) / 1e9
        moved = float(np.linalg.norm(geo.invert(T_cam_cloud)[:3, 3] - geo.invert(last)[:3, 3]))
        turned = geo.rotation_angle_deg(T_cam_cloud[:3, :3] @ last[:3, :3].T)
        if p.max_speed_m_s > 0 and moved > p.max_speed_m_s * dt + p.jump_margin_m:
            return (
                f"pose jumped {moved:.2f} m in {dt:.3f} s from the last one, more than max_speed_m_s "
                f"{p.max_speed_m_s:g} allows (+ jump_margin_m {p.jump_margin_m:g})"
            )
        if p.max_turn_rate_deg_s > 0 and turned > p.max_turn_rate_deg_s * dt + p.jump_margin_deg:
            return (
                f"pose turned {turned:.1f} deg in {dt:.3f} s from the last one, more than max_turn_rate_deg_s "
                f"{p.max_turn_rate_deg_s:g} allows (+ jump_margin_deg {p.jump_margin_deg:g})"
            )
        return ""

    def input_stopped(self) -> bool:
        """No input for too long: tracking becomes lost (the prior is kept for when frames come back).
        Returns whether the state changed."""
        with self._lock:
            if self.state != TRACKING:
                return False
            self.state = LOST
            return True

    def reset(self) -> None:
        with self._lock:
            self._generation += 1
            self.state, self.prior, self.prior_source, self.prior_frame = NOT_INITIALIZED, None, "none", ""
            self.prior_covariance = self.prior_odometry = None
            self.failures = 0

    # --- one frame (worker thread) ------------------------------------------------------------------
    def _prior(self, frame: Frame, cloud_frame: str) -> tuple[np.ndarray | None, np.ndarray | None, str]:
        """(T_cam_cloud prior, its covariance in the registrar's convention, source) for this frame, or
        (None, None, "none"): no prior, or one in another frame.
        A last pose is moved by the odometry since it when both stamps have one (``odometry``: its spread grows
        by the odometry noise model), else its spread grows with the time since it (prior_growth_*)."""
        p = self.params
        with self._lock:
            prior, source, prior_frame = self.prior, self.prior_source, self.prior_frame
            cov, stamp, odometry = self.prior_covariance, self.prior_stamp_ns, self.prior_odometry
        if prior is None or prior_frame not in ("", cloud_frame):
            return None, None, "none"
        if cov is None or not np.any(cov):  # unknown (many tools send zeros): the initial pose's default spread
            sigma_rad = p.initial_pose_yaw_sigma_rad
            cov = np.diag([p.initial_pose_position_sigma_m**2] * 3 + [sigma_rad**2] * 3)
        floors = [p.covariance_floor_position_m2] * 3 + [p.covariance_floor_rotation_rad2] * 3
        cov = cov + np.diag(floors)  # never an exact prior
        if source == "last_pose" and p.odometry_prior and odometry is not None and frame.odometry is not None:
            noise = OdometryNoise(p.odom_alpha1, p.odom_alpha2, p.odom_alpha3, p.odom_alpha4)
            T_cloud_cam, cov = propagate(geo.invert(prior), cov, odometry, frame.odometry, noise)
            return geo.invert(T_cloud_cam), registration_covariance(T_cloud_cam, cov), "odometry"
        if source == "last_pose":
            dt = abs(frame.stamp_ns - stamp) / 1e9
            growth = [(p.prior_growth_m_s * dt) ** 2] * 3 + [np.deg2rad(p.prior_growth_deg_s * dt) ** 2] * 3
            cov = cov + np.diag(growth)
        return prior, registration_covariance(geo.invert(prior), cov), source

    def _fix_covariance(self, T_cam_cloud: np.ndarray, result) -> np.ndarray:
        """A fix's covariance in the cloud frame for the odometry gate and the fusion: PnP's, each variance at
        least the square of what such fixes measure (PnP's own is overconfident: 1-15 mm for fixes cm off):
        keyframe_fix_sigma_* when a site's keyframe matches took part, else ca_i2p_fix_sigma_*."""
        p = self.params
        keyframes = (getattr(result, "inliers_by_source", None) or {}).get("appearance", 0) > 0
        sigma_m, sigma_deg = (
            (p.keyframe_fix_sigma_m, p.keyframe_fix_sigma_deg)
            if keyframes
            else (p.ca_i2p_fix_sigma_m, p.ca_i2p_fix_sigma_deg)
        )
        pnp = getattr(result, "covariance", None)
        return camera_pose_covariance(T_cam_cloud, pnp, sigma_m**2, np.radians(sigma_deg) ** 2)

    def _agrees_with_odometry(self, out: Outcome, result, predicted: tuple, good: bool, fix_cov) -> bool:
        """Whether a fix may be published given the odometry's prediction (``predicted``: T_cam_cloud and its
        registrar covariance); a pose beyond the prior's Mahalanobis gate (under the prediction's covariance
        plus ``fix_cov``, the fix's from ``_fix_covariance``), or one the registrar refused for that, is an
        odometry refusal (``out.kind`` "odometry"), counted apart from the other failures."""
        refused = prior_refused(result)
        if good and fix_cov is not None:
            T_fix = np.asarray(result.transform, dtype=np.float64)
            fix_registration = registration_covariance(geo.invert(T_fix), fix_cov)
            distance = mahalanobis(T_fix, predicted[0], predicted[1], fix_registration)
            limit = max_mahalanobis(self.registrar.cfg.prior)
            if distance > limit:
                refused = True
                out.reason = (
                    f"the pose disagrees with the odometry since the last fix (Mahalanobis distance "
                    f"{distance:.1f} > {limit:.1f}); not published"
                )
        if refused:
            out.kind = "odometry"
            out.reason = out.reason if out.reason.startswith("the pose disagrees") else f"odometry: {out.reason}"
        return good and not refused

    def _published(self, T_cam_cloud: np.ndarray, result, estimate: tuple | None, fix_cov):
        """(T_cam_cloud, covariance in the cloud frame, each variance at least its covariance_floor_*) to
        publish for a good fix. Without odometry: the fix with PnP's covariance. With odometry (``fix_cov``,
        given when this frame's odom pose is known) the covariance is the fix's from ``_fix_covariance``, so the
        filter that the next priors make never starts overconfident, and with ``estimate`` (the odometry's
        prediction or the initial pose: T_cam_cloud and its registrar covariance) and odometry_fusion the two
        are fused."""
        p = self.params
        floors = np.array([p.covariance_floor_position_m2] * 3 + [p.covariance_floor_rotation_rad2] * 3)
        if fix_cov is None or not p.odometry_prior:
            pnp = getattr(result, "covariance", None)
            return T_cam_cloud, camera_pose_covariance(T_cam_cloud, pnp, *floors[[0, 3]])
        T, cov = geo.invert(T_cam_cloud), fix_cov.copy()
        if estimate is not None and p.odometry_fusion:
            T_pred = geo.invert(estimate[0])
            T, cov = fuse(T_pred, cloud_covariance(T_pred, estimate[1]), T, cov)
        cov[np.arange(6), np.arange(6)] = np.maximum(np.diag(cov), floors)
        return geo.invert(T), cov

    def _inputs(self, frame: Frame, prior: np.ndarray | None, source: str) -> tuple[np.ndarray | None, str]:
        """The cloud to register against and its frame (scan mode: the frame's own points, None for a
        frame without any, which the registrar rejects; map mode: the crop around the prior)."""
        p = self.params
        with self._lock:
            index, map_frame, keyframes = self.map_index, self.map_frame, self.keyframes
        if p.cloud_mode == "scan":
            return frame.points, frame.cloud_frame
        if index is None:
            raise FrameError("map mode: no map received yet on 'points' (reliable, transient-local); waiting")
        if prior is None:  # a site: the registrar crops the map to the keyframes it retrieves
            return (index.global_points if keyframes is None else index.points), map_frame
        points = index.crop(prior, frame.K, frame.width, frame.height, p.map_max_range_m, p.map_frustum_margin)
        if len(points) == 0:
            raise FrameError(
                f"map mode: no map point lies in the camera frustum within {p.map_max_range_m} m "
                f"of the prior ({source}); is the prior in the map frame {map_frame!r}?"
            )
        return points, map_frame

    def _register(self, frame: Frame, points: np.ndarray | None, prior, prior_cov, source: str):
        """The registrar's result for the frame. With a site's keyframes and a motion-model prior (the last pose
        grown with time, /initialpose: a guess of where the camera went), a keyframe pose that disagrees with
        the prior is looked for again without it, from the keyframe matches alone: those hold their own inlier
        floors (appearance.min_inliers, min_inlier_ratio) globally, and a prior that lags a fast camera must not
        refuse what relocalization finds. So that guess is tried on the keyframe matches first, and CA-I2P
        (site_sources fallback) only runs where they give no pose. An odometry prior keeps its refusals: it
        knows where the robot went."""
        p = self.params
        keyframes = self.keyframes if p.cloud_mode == "map" else None
        register = partial(self.registrar.register, frame.image, frame.K, points, max_points=p.max_points)
        if keyframes is None:
            return register(prior=prior, prior_covariance=prior_cov)
        site = partial(register, keyframes=keyframes)
        if prior is None or source == "odometry":
            return site(prior=prior, prior_covariance=prior_cov, sources=p.site_sources)
        first = "both" if p.site_sources == "both" else "appearance"
        result = site(prior=prior, prior_covariance=prior_cov, sources=first)
        if prior_refused(result):
            return site(sources="appearance")  # the frame's XFeat features are reused
        if result.success or first == p.site_sources:
            return result
        return site(prior=prior, prior_covariance=prior_cov, sources=p.site_sources)

    def process(self, frame: Frame) -> Outcome:
        start, p = time.perf_counter(), self.params
        with self._lock:
            generation, failures = self._generation, self.failures
        try:
            validate_frame(frame, self.params)
            cloud_frame = self.map_frame if p.cloud_mode == "map" else frame.cloud_frame
            prior, prior_cov, source = self._prior(frame, cloud_frame)
            predicted = (prior, prior_cov) if source == "odometry" else None
            # with odometry the node is a filter, started from an operator's initial pose when there is one
            initial = source == "initialpose" and frame.odometry is not None
            estimate = (prior, prior_cov) if initial else predicted
            if failures >= p.map_global_after_failures:  # search the whole map; odometry still gates the pose
                prior, prior_cov, source = None, None, "none"
            points, cloud_frame = self._inputs(frame, prior, source)
            if not p.prior_matching:  # the prior only crops the map; matching is global
                prior = prior_cov = None
            result = self._register(frame, points, prior, prior_cov, source)
        except ValueError as err:  # FrameError, the registrar's own input errors, msg_tools errors
            with self._lock:  # a failure under a prior counts, whatever caused it: the prior is a hint, never a lock
                if self.prior is not None and generation == self._generation:
                    self.failures += 1
            return Outcome(
                frame.stamp_ns,
                False,
                str(err),
                self.state,
                bad_input=True,
                kind=type(err).__name__,
                timings={"total": time.perf_counter() - start},
            )
        out = Outcome(
            frame.stamp_ns,
            False,
            state=self.state,
            cloud_frame=cloud_frame,
            prior=source,
            mode=str(getattr(result, "mode", "global")),
            points_used=int(result.used_points),
            num_inliers=int(result.num_inliers),
            num_correspondences=int(result.num_correspondences),
            inliers_by_source=dict(getattr(result, "inliers_by_source", {}) or {}),
            keyframes=list(getattr(result, "keyframes", []) or []),
            pixels=getattr(result, "pixels", None),
            inlier_mask=getattr(result, "inliers", None),
            timings=dict(getattr(result, "timings", {}) or {}),
        )
        good = bool(result.success) and out.num_inliers >= p.min_inliers
        reprojection = float(getattr(result, "reprojection_error_px", 0.0))
        if not result.success:
            out.reason, out.kind = str(result.reason or "registration failed"), "registration"
        elif not good:
            out.reason, out.kind = f"{out.num_inliers} PnP inliers, fewer than min_inliers = {p.min_inliers}", "gate"
        elif p.max_reprojection_error_px > 0 and reprojection > p.max_reprojection_error_px:
            good, out.kind = False, "gate"
            out.reason = (
                f"median inlier reprojection error {reprojection:.1f} px, more than max_reprojection_error_px "
                f"{p.max_reprojection_error_px:g}: the inliers barely fit this pose"
            )
        if good:
            try:
                T_cam_cloud = geo.validate_pose(result.transform, atol=1e-3, what="registered pose")
            except geo.GeometryError as err:
                good, out.reason, out.kind = False, str(err), "gate"
        fix_cov = self._fix_covariance(T_cam_cloud, result) if good and frame.odometry is not None else None
        if predicted is not None:
            good = self._agrees_with_odometry(out, result, predicted, good, fix_cov)
        with self._lock:
            jump = self._jump(T_cam_cloud, frame.stamp_ns, cloud_frame) if good else ""
            if generation != self._generation:
                out.reason = "reset or new initial pose while this frame was being registered; result discarded"
                out.success, out.state, out.kind, out.discarded = False, self.state, "discarded", True
            elif jump:  # a pose no camera could have reached from the last one: not published
                out.reason, out.kind = jump, "gate"
                self.state, self.failures, out.state = LOST, self.failures + 1, LOST
            elif good:
                T_cam_cloud, out.covariance = self._published(T_cam_cloud, result, estimate, fix_cov)
                self.state, self.failures = TRACKING, 0
                self.prior, self.prior_source, self.prior_frame = T_cam_cloud, "last_pose", cloud_frame
                self.prior_stamp_ns, self.prior_odometry = frame.stamp_ns, frame.odometry
                out.success, out.state = True, TRACKING
                out.T_cloud_cam = geo.invert(T_cam_cloud)
                self.prior_covariance = out.covariance
            else:
                self.state, self.failures = LOST, self.failures + 1
                out.state = LOST
        out.timings["total"] = time.perf_counter() - start
        return out
