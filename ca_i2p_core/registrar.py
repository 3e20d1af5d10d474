"""One call for inference: image + intrinsics + cloud -> cloud-to-camera pose. No depth.

    reg = Registrar.from_checkpoint(path=None, device="cpu")
    res = reg.register(image, K, points)                                   # global: no prior needed
    res = reg.register(image, K, points, prior=T_cam_cloud, prior_covariance=cov)  # prior-guided

Wrong argument types (an image that is not HxW / HxWx3 uint8, a K that is not an invertible 3x3
intrinsics matrix, points that are not Nx3) raise ``RegistrationInputError`` (a ValueError) naming
the argument. Conditions of the data itself (an empty cloud, a cloud that is all NaN, too few
matches, matches too weak for a reliable pose: the reason then starts with ``pose.pnp.NO_RELIABLE_POSE``)
give ``success=False`` with a ``reason``. Non-finite points are dropped and counted; clouds
above the point budget (``point_budget``: ``data.max_points``, or a caller's lower cap) are subsampled
deterministically, here and nowhere else.

With a prior pose (``prior`` T_cam_cloud, ``prior_covariance`` 6x6 in ``pose.prior``'s convention, the one
``covariance`` reports) a node may only match image patches near its projection (``pose.prior``'s gate,
numbers in ``prior``), and a PnP pose that disagrees with the prior is a failure whose reason starts with
``PRIOR_REASON``, never a confident wrong pose. Without a prior the result is the global one.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch

from ca_i2p_core.appearance import SITE_SOURCES
from ca_i2p_core.appearance.keyframes import AppearanceMatches, KeyframeSet
from ca_i2p_core.appearance.source import appearance_matches, appearance_pnp, keyframe_crop
from ca_i2p_core.appearance.xfeat import XFeat
from ca_i2p_core.config import Config, get_config
from ca_i2p_core.geometry import GeometryError, project, random_subset, transform, validate_intrinsics, validate_pose
from ca_i2p_core.matching.coarse import coarse_match
from ca_i2p_core.matching.fine import Matches, fine_match
from ca_i2p_core.model import CAI2P
from ca_i2p_core.model.inputs import inputs_to, prepare_inputs
from ca_i2p_core.ops.timing import StageTimer
from ca_i2p_core.pose.pnp import PnPResult, solve_pnp
from ca_i2p_core.pose.prior import Gate, covariance_problem, mahalanobis, max_mahalanobis, prior_gate

SUBSAMPLE_SEED = 0
# RegistrationResult.timings keys of a registration that reached PnP, in pipeline order (seconds)
STAGES = (
    "prepare",
    "image_backbone",
    "point_backbone",
    "transformer",
    "caa",
    "coarse_matching",
    "fine_matching",
    "pnp",
    "total",
)
PRIOR_STAGE = "prior_gate"  # one more timings key of a registration with a prior (before the network)
PRIOR_REASON = "prior"  # reason prefix of a failure the prior caused (too few pairs in its gate, disagreement)
PRIOR_DISAGREES = f"{PRIOR_REASON}: the PnP pose disagrees with the prior"  # reason prefix of a pose it refused


class RegistrationInputError(ValueError):
    """An argument of ``Registrar.register`` is not what it must be."""


def _empty(*shape, dtype=np.float64):
    return field(default_factory=lambda: np.zeros(shape, dtype=dtype))


@dataclass(kw_only=True)
class RegistrationResult:
    """What one registration gives; built by keyword, a failure's arrays are empty."""

    success: bool
    reason: str  # "" on success, else why it failed
    transform: np.ndarray = field(default_factory=lambda: np.eye(4))  # (4, 4) T_cam_cloud; identity if failed
    num_correspondences: int = 0
    num_inliers: int = 0
    pixels: np.ndarray = _empty(0, 2)  # (M, 2) full-resolution (u, v)
    points: np.ndarray = _empty(0, 3)  # (M, 3) cloud frame
    inliers: np.ndarray = _empty(0, dtype=bool)  # (M,) bool, PnP inliers
    scores: np.ndarray = _empty(0)  # (M,) fine matching scores
    patch_pairs: np.ndarray = _empty(0, 2, dtype=np.int64)  # (K, 2) coarse [image patch, node] pairs (for PIR)
    # (6, 6) x y z rx ry rz (m, rad), left perturbation; NaN if unknown
    covariance: np.ndarray = field(default_factory=lambda: np.full((6, 6), np.nan))
    timings: dict = field(default_factory=dict)  # stage -> seconds
    dropped_points: int = 0  # non-finite input points removed
    used_points: int = 0  # points that went into the network
    warnings: list = field(default_factory=list)
    reprojection_error_px: float = float("nan")  # median over the PnP inliers (given image's pixels); NaN if failed
    mode: str = "global"  # "prior" (register got a prior) or "global"
    inliers_by_source: dict = field(default_factory=dict)  # with keyframes: {"ca_i2p": n, "appearance": m}
    keyframes: list = field(default_factory=list)  # with keyframes: the names of those matched, best first


def _failed(
    reason: str, timings: dict, dropped: int = 0, used: int = 0, notes=(), mode: str = "global"
) -> RegistrationResult:
    return RegistrationResult(
        success=False,
        reason=reason,
        timings=timings,
        dropped_points=dropped,
        used_points=used,
        warnings=list(notes),
        mode=mode,
    )


def check_image(image, cfg: Config) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise RegistrationInputError(f"image: expected a numpy array (HxW or HxWx3 uint8), got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise RegistrationInputError(f"image: expected dtype uint8, got {image.dtype}")
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise RegistrationInputError(f"image: expected shape HxW or HxWx3, got {image.shape}")
    gh, gw = cfg.transformer.token_grid
    stride = cfg.matching.patch_pixel_stride
    min_h, min_w = gh * stride, gw * stride
    if image.shape[0] < min_h or image.shape[1] < min_w:
        raise RegistrationInputError(
            f"image: {image.shape[1]}x{image.shape[0]} is smaller than the {min_w}x{min_h} this model needs"
        )
    return image


def check_points(points) -> np.ndarray:
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise RegistrationInputError(f"points: expected an Nx3 float array: {err}") from err
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise RegistrationInputError(f"points: expected shape Nx3, got {arr.shape}")
    return arr


def _float_array(value, name: str, shape: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise RegistrationInputError(f"{name}: expected a {shape} float array: {err}") from err


def check_prior(prior, prior_covariance, cfg_prior) -> tuple[np.ndarray, np.ndarray] | None:
    """(prior, prior_covariance) as float64 arrays, or None without a prior; one without the other,
    a prior that is not a finite rigid 4x4 transform or a covariance that is not a finite symmetric
    positive semi-definite 6x6 matrix raise RegistrationInputError naming the argument."""
    if prior is None and prior_covariance is None:
        return None
    if prior is None or prior_covariance is None:
        given, missing = ("prior", "prior_covariance") if prior_covariance is None else ("prior_covariance", "prior")
        raise RegistrationInputError(f"{missing}: required with {given} (a prior pose and its 6x6 covariance)")
    T, cov = _float_array(prior, "prior", "4x4"), _float_array(prior_covariance, "prior_covariance", "6x6")
    try:
        validate_pose(T, what="prior")
    except GeometryError as err:
        raise RegistrationInputError(str(err)) from err
    problem = covariance_problem(cov, cfg_prior.covariance_tolerance)
    if problem:
        raise RegistrationInputError(f"prior_covariance: {problem}")
    return T, cov


def torch_device(device) -> torch.device:
    """``device`` as a torch.device this torch can use; a ValueError naming it otherwise (a CPU-only torch
    asked for cuda, a typo), instead of an assertion deep inside torch at the first tensor."""
    try:
        dev = torch.device(device)
    except RuntimeError as err:
        raise ValueError(f"device {device!r}: {err}; expected cpu, cuda or cuda:N") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: this torch ({torch.__version__}) has no usable CUDA; expected cpu")
    return dev


@torch.no_grad()
def match_features(out: dict, inputs: dict, cfg: Config, timings: dict, gate: Gate | None = None) -> Matches:
    """Coarse pairs (GOS or mutual top-k, ``gos.enabled``), then fine matches inside them, from the
    network's features ``out`` of ``inputs``; stage times go to ``timings`` (coarse_matching, fine_matching).
    A prior's ``gate`` restricts the coarse pairs to those it allows and, with ``prior.fine_gate``, the
    fine matches to pixels inside their node's gate."""
    timer = StageTimer(timings)
    allowed = None if gate is None else torch.from_numpy(gate.allowed).to(out["patch_feats"].device)
    with torch.autocast(out["patch_feats"].device.type, enabled=False):  # Sinkhorn and scores in float32
        pairs, scores = coarse_match(out["patch_feats"], out["node_feats"], inputs["node_valid"], cfg, allowed)
        timer.lap("coarse_matching")
        matches = fine_match(out["image_fine"], out["point_fine"], inputs, pairs, scores, cfg.matching)
        if gate is not None and cfg.prior.fine_gate:
            nodes = inputs["point_node"].cpu().numpy()[matches.point_indices]
            matches = matches.subset(gate.keeps(matches.pixels, nodes))
    timer.lap("fine_matching")
    return matches


class Registrar:
    def __init__(self, model: CAI2P, cfg: Config, device="cpu", warning: str = ""):
        self.cfg, self.device = cfg, torch_device(device)
        self.model = model.to(self.device).eval()
        self.warning = warning
        self._xfeat: XFeat | None = None  # the appearance source's network, built at the first keyframes

    @classmethod
    def from_checkpoint(cls, path=None, device="cpu") -> Registrar:
        """Load a checkpoint (None = the shipped one). With no path and no shipped checkpoint yet, an
        untrained compact model is built (seeded) and every result carries that warning."""
        from ca_i2p_core.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint, load_into_model

        torch_device(device)  # before loading anything

        if path is None and not DEFAULT_CHECKPOINT.exists():
            cfg = get_config("compact")
            torch.manual_seed(cfg.train.seed)
            note = (
                f"no shipped checkpoint at {DEFAULT_CHECKPOINT}: using an UNTRAINED compact model "
                f"(random weights); poses will be wrong"
            )
            warnings.warn(note, stacklevel=2)
            return cls(CAI2P(cfg), cfg, device, warning=note)
        state, cfg, _ = load_checkpoint(path, map_location="cpu")
        model = CAI2P(cfg)
        load_into_model(model, state, cfg, cfg, source=str(path or DEFAULT_CHECKPOINT))
        return cls(model, cfg, device)

    def forget_frame(self) -> None:
        """Drop the last image's cached XFeat features and so its keyframe matches (a tracker's second look
        at a frame reuses them): the next registration of it costs what a new frame's does (``ca-i2p bench``)."""
        if self._xfeat is not None:
            self._xfeat.forget()

    # ------------------------------------------------------------------------------------------ inputs
    def point_budget(self, max_points: int | None = None) -> int:
        """Points the network gets: the model's ``data.max_points``, lowered by a caller's positive cap."""
        cap = self.cfg.data.max_points
        return min(cap, max_points) if max_points and max_points > 0 else cap

    def _clean_points(
        self, points: np.ndarray, max_points: int | None, appearance=None
    ) -> tuple[np.ndarray, int, tuple | None]:
        """The finite points under the point budget, their count dropped, and their lifted descriptors."""
        finite = np.isfinite(points).all(1)
        rows = np.flatnonzero(finite)
        cap = self.point_budget(max_points)
        if len(rows) > cap:
            rows = rows[random_subset(len(rows), cap, SUBSAMPLE_SEED)]
        if appearance is not None:
            appearance = (np.asarray(appearance[0])[rows], np.asarray(appearance[1])[rows])
        return points[rows].astype(np.float32), int((~finite).sum()), appearance

    def prepare(self, image, K, points, timings, max_points=None, fit: bool = False, appearance=None):
        """Checked arguments and the network's inputs, as ``register`` builds them (evaluation reads them
        too); ``fit``: a large image (and K) downscaled first, its (x, y) scale returned (None when the
        image is used as it is); ``appearance``: the points' lifted descriptors, for a model that takes them."""
        check_image(image, self.cfg)
        try:
            K = validate_intrinsics(K)
        except GeometryError as err:
            raise RegistrationInputError(f"K: {err}") from err
        scale = None
        if fit:
            image, K, scale = self._fit_image(image, K)
        points = check_points(points)
        if appearance is not None and not (len(appearance[0]) == len(appearance[1]) == len(points)):
            raise RegistrationInputError(
                f"point_appearance: {len(appearance[0])} descriptors for {len(points)} points; expected one a point"
            )
        points, dropped, appearance = self._clean_points(points, max_points, appearance)
        notes = [self.warning] if self.warning else []
        if dropped:
            notes.append(f"dropped {dropped} non-finite points")
        start = time.perf_counter()
        inputs = None
        if len(points) >= self.cfg.pnp.min_correspondences:
            inputs = inputs_to(prepare_inputs(image, K, points, self.cfg, appearance), self.device)
        timings["prepare"] = timings.get("prepare", 0.0) + time.perf_counter() - start
        return K, points, dropped, notes, inputs, scale

    def _fit_image(self, image: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple | None]:
        """An image larger than ``data.max_image_size`` is downscaled (area filter) with K, so the model sees
        the scale it was trained at and a 12 MP frame costs what a VGA one does. Returns (image, K, the
        (x, y) scale or None when the image is used as it is)."""
        max_w, max_h = self.cfg.data.max_image_size
        h, w = image.shape[:2]
        scale = min(1.0, max_w / w, max_h / h)
        if scale == 1.0:
            return image, K, None
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        sx, sy = size[0] / w, size[1] / h
        small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        K = np.array(K, dtype=np.float64)
        # pixel centres: u' + 0.5 = (u + 0.5) * s
        K[0, 0], K[0, 2] = K[0, 0] * sx, (K[0, 2] + 0.5) * sx - 0.5
        K[1, 1], K[1, 2] = K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5
        return small, K, (sx, sy)

    # ------------------------------------------------------------------------------------------ calls
    def register(
        self,
        image: np.ndarray,
        K: np.ndarray,
        points: np.ndarray,
        max_points: int | None = None,
        prior: np.ndarray | None = None,
        prior_covariance: np.ndarray | None = None,
        keyframes: KeyframeSet | None = None,
        sources: str = "fallback",
        point_appearance: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> RegistrationResult:
        """Register one image (HxW / HxWx3 uint8) against one cloud (Nx3) with intrinsics K (3x3).

        Without ``prior`` the matcher is global (``mode`` "global"). With ``prior`` (4x4 T_cam_cloud, the
        convention of ``transform``) and ``prior_covariance`` (6x6, the convention of ``covariance``: a left
        perturbation in the camera frame, x y z rx ry rz, m / rad; see ``pose.prior``) the matches are
        gated around the prior and the pose must agree with it (``mode`` "prior"). ``max_points`` lowers
        the point budget. Images larger than ``data.max_image_size`` are registered downscaled; ``pixels``
        are in the given image's pixels.

        ``keyframes`` (a site map's, in the cloud's frame): pretrained appearance matches against the best
        of them (near the prior, else by retrieval) go into the PnP, and CA-I2P matches only the part of the
        cloud those keyframes see. ``sources`` (one of ``SITE_SOURCES``): "both" solves CA-I2P's and the
        appearance matches together; "fallback" solves the appearance matches alone first and runs CA-I2P
        (then both together) only when they give no pose; "appearance" never runs CA-I2P. Without
        keyframes nothing of this runs.

        ``point_appearance`` ((N, 64) lifted descriptors, (N,) bool seen; ``appearance.point_descriptors``):
        the cloud's appearance for a model with ``point.appearance_input``; a plain cloud only.
        """
        if sources not in SITE_SOURCES:
            raise RegistrationInputError(f"sources: {sources!r}, expected one of {', '.join(SITE_SOURCES)}")
        start = time.perf_counter()
        timings: dict = {}
        checked = check_prior(prior, prior_covariance, self.cfg.prior)
        lifted = point_appearance if self.cfg.point.appearance_input else None
        if keyframes is None:
            return self._solve(image, K, points, max_points, None, checked, timings, start, appearance=lifted)
        if lifted is not None:
            raise RegistrationInputError("point_appearance: given with keyframes; it describes a plain cloud")
        looks = self._appearance(image, K, keyframes, checked, timings)
        if sources != "both":
            alone = self._solve(image, K, np.zeros((0, 3)), max_points, looks, checked, timings, start, False)
            if alone.success or sources == "appearance":
                return alone
        points = self._crop(points, keyframes, looks, timings)
        return self._solve(image, K, points, max_points, looks, checked, timings, start)

    def _solve(
        self,
        image,
        K,
        points,
        max_points,
        looks: AppearanceMatches | None,
        checked,
        timings,
        start,
        network=True,
        appearance=None,
    ) -> RegistrationResult:
        """CA-I2P's matches of ``points`` (``network``) and ``looks`` (appearance matches, or None) in one
        PnP, checked against the prior; stage times added to ``timings``."""
        mode = "global" if checked is None else "prior"
        K, points, dropped, notes, inputs, scale = self.prepare(
            image, K, points, timings, max_points, fit=True, appearance=appearance
        )

        def failed(reason: str) -> RegistrationResult:
            timings["total"] = time.perf_counter() - start
            return _failed(reason, timings, dropped, len(points), notes, mode)

        matches, reason = self._network(inputs, points, checked, timings) if network else (None, "")
        if matches is None and looks is None:
            if inputs is None:  # the message names what was dropped
                reason = f"{reason} after dropping {dropped} non-finite points"
            return failed(reason)
        if reason:
            notes.append(f"CA-I2P: {reason}")
        t0 = time.perf_counter()
        c = _Correspondences.of(matches, looks, scale, self.cfg.pnp.verdict_score)
        cfg_pnp = self.cfg.pnp
        if looks is not None:
            cfg_pnp = appearance_pnp(cfg_pnp, self.cfg.appearance)
        groups = None if looks is None else c.source
        pnp = solve_pnp(c.pixels, c.points, K, cfg_pnp, scores=c.scores, confident=c.confident, groups=groups)
        if checked is not None:
            pnp = self._against_prior(pnp, *checked)
        timings["pnp"] = timings.get("pnp", 0.0) + time.perf_counter() - t0
        timings["total"] = time.perf_counter() - start
        return RegistrationResult(
            transform=pnp.transform,
            success=pnp.success,
            reason=pnp.reason,
            num_correspondences=len(c.pixels),
            num_inliers=pnp.num_inliers,
            pixels=c.pixels if scale is None else (c.pixels + 0.5) / np.array(scale) - 0.5,
            points=c.points,
            inliers=pnp.inliers,
            scores=c.scores,
            patch_pairs=c.patch_pairs,
            covariance=pnp.covariance,
            timings=timings,
            dropped_points=dropped,
            used_points=len(points),
            warnings=notes,
            reprojection_error_px=_median_error(c.pixels, c.points, K, pnp, scale),
            mode=mode,
            inliers_by_source=c.inliers_by_source(pnp.inliers) if looks is not None else {},
            keyframes=[] if looks is None else list(looks.names),
        )

    def _appearance(self, image, K, keyframes: KeyframeSet, checked, timings: dict) -> AppearanceMatches:
        """The image's appearance matches against the keyframes; stage times ``appearance_features``,
        ``retrieval``, ``appearance_matching``."""
        check_image(image, self.cfg)
        try:
            K = validate_intrinsics(K)
        except GeometryError as err:
            raise RegistrationInputError(f"K: {err}") from err
        if self._xfeat is None:
            self._xfeat = XFeat(self.cfg.appearance, self.device)
        return appearance_matches(self._xfeat, image, K, keyframes, checked, self.cfg.prior, timings)

    def _crop(self, points, keyframes: KeyframeSet, looks: AppearanceMatches, timings: dict) -> np.ndarray:
        """The cloud cropped to what the matched keyframes see (stage ``keyframe_crop``), for CA-I2P."""
        t0 = time.perf_counter()
        cropped = keyframe_crop(check_points(points), keyframes, looks.keyframes, self.cfg.appearance)
        timings["keyframe_crop"] = time.perf_counter() - t0
        return cropped

    @torch.no_grad()
    def _network(self, inputs, points, checked: tuple | None, timings: dict) -> tuple[Matches | None, str]:
        """CA-I2P's matches of the prepared inputs (gated by the prior when there is one), or (None, why
        the network could not match this cloud)."""
        if inputs is None:
            return None, f"point cloud is {'empty' if len(points) == 0 else f'only {len(points)} finite points'}"
        if not bool(inputs["node_valid"].any()):
            return None, (
                f"no point patch has more than {self.cfg.matching.patch_min_points} points: the "
                f"{len(points)}-point cloud is too sparse"
            )
        gate = None
        if checked is not None:
            t0 = time.perf_counter()
            gate = prior_gate(inputs, checked[0], checked[1], self.cfg.prior)
            timings[PRIOR_STAGE] = time.perf_counter() - t0
            gated = int(gate.allowed[:, inputs["node_valid"].cpu().numpy()].sum())
            if gated < self.cfg.prior.min_gated_pairs:
                return None, (
                    f"{PRIOR_REASON}: only {gated} coarse pairs inside the gate, fewer than "
                    f"{self.cfg.prior.min_gated_pairs} (prior.min_gated_pairs): the prior does not see this cloud"
                )
        with torch.inference_mode():
            out = self.model(inputs)
            timings.update(out["timings"])
            return match_features(out, inputs, self.cfg, timings, gate), ""

    def _against_prior(self, pnp: PnPResult, prior: np.ndarray, prior_covariance: np.ndarray) -> PnPResult:
        """``pnp`` as it is; a failure where its pose lies beyond ``prior.max_mahalanobis_quantile`` of the
        prior (under the prior's and the pose's covariance); a failed one says the prior gated its matches
        (a wrong prior, too, ends so)."""
        if not pnp.success:
            pnp.reason = f"{pnp.reason} (matches inside the {PRIOR_REASON}'s gate: is the prior right?)"
            return pnp
        distance = mahalanobis(pnp.transform, prior, prior_covariance, pnp.covariance)
        limit = max_mahalanobis(self.cfg.prior)
        if distance <= limit:
            return pnp
        return PnPResult(
            False,
            np.eye(4),
            np.zeros_like(pnp.inliers),
            np.full((6, 6), np.nan),
            f"{PRIOR_DISAGREES} (Mahalanobis distance {distance:.1f} > "
            f"{limit:.1f}, the chi-square {self.cfg.prior.max_mahalanobis_quantile:g} quantile of 6 dof)",
        )


SOURCES = ("ca_i2p", "appearance")  # RegistrationResult.inliers_by_source keys


@dataclass
class _Correspondences:
    """CA-I2P's matches and the appearance matches, one list for the PnP, in the model image's pixels."""

    pixels: np.ndarray
    points: np.ndarray
    scores: np.ndarray
    confident: np.ndarray | None  # the verdict's confident matches; None: CA-I2P's scores alone decide
    source: np.ndarray  # (M,) index into SOURCES
    patch_pairs: np.ndarray

    @classmethod
    def of(
        cls, matches: Matches | None, looks: AppearanceMatches | None, scale, verdict_score: float
    ) -> _Correspondences:
        if looks is None:  # CA-I2P alone: its arrays as they are (bit-identical to a registrar without keyframes)
            assert matches is not None
            n = len(matches)
            return cls(matches.pixels, matches.points, matches.scores, None, np.zeros(n, int), matches.patch_pairs)
        pixels = looks.pixels if scale is None else (looks.pixels + 0.5) * np.array(scale) - 0.5
        net = (
            (np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0))
            if matches is None
            else (matches.pixels, matches.points, matches.scores)
        )
        # appearance matches passed XFeat's mutual test: each counts as confident in the verdict
        # (their cosine is not on the scale of CA-I2P's scores)
        confident = np.r_[net[2] >= verdict_score, np.ones(len(looks), bool)]
        return cls(
            np.concatenate([net[0], pixels]),
            np.concatenate([net[1], looks.points]),
            np.concatenate([net[2], looks.scores]),
            confident,
            np.r_[np.zeros(len(net[0]), int), np.ones(len(looks), int)],
            np.zeros((0, 2), dtype=np.int64) if matches is None else matches.patch_pairs,
        )

    def inliers_by_source(self, inliers: np.ndarray) -> dict:
        return {name: int(np.count_nonzero(inliers & (self.source == i))) for i, name in enumerate(SOURCES)}


def _median_error(pixels: np.ndarray, points: np.ndarray, K: np.ndarray, pnp: PnPResult, scale) -> float:
    """Median reprojection error of the PnP inliers in the given image's pixels (``K`` and ``pixels`` are
    the model image's, ``scale`` its (x, y) scale); NaN without a pose."""
    if not pnp.success or pnp.num_inliers == 0:
        return float("nan")
    uv = project(transform(pnp.transform, points[pnp.inliers]), K)[0]
    residual = uv - pixels[pnp.inliers]
    return float(np.median(np.linalg.norm(residual if scale is None else residual / np.array(scale), axis=1)))
