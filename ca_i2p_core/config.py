"""Every number of CA-I2P in one place.

Values come from the CA-I2P paper and, where it is silent, from 2D3D-MATR (see
``../shared/reference/design-notes.md``). Code reads numbers from these dataclasses; it never
hard-codes them. ``Config.to_dict`` / ``Config.from_dict`` round-trip through checkpoints and YAML.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field


@dataclass
class DataConfig:
    gray: bool = True  # 2D3D-MATR feeds grayscale minus its own mean; False = RGB
    max_points: int = 30000  # training cloud cap (random subsampling)
    max_image_size: tuple = (640, 480)  # (width, height): larger images are downscaled for the model, K with them
    aug_rotation_deg: float = 10.0
    aug_translation_sigma: float = 0.06
    aug_jitter: float = 0.0025
    # ground-truth pixel-point correspondence: 3D distance AND 2D distance
    gt_dist_3d: float = 0.0375
    gt_dist_2d: float = 8.0
    pixel_stride: int = 2  # pixels of a 2D patch are taken at this stride
    max_depth: float = 6.0  # metres; farther depth values are dropped
    # 7-Scenes (raw release): depth camera K, and the 'community' colour calibration
    sevenscenes_depth_scale: float = 1000.0
    sevenscenes_intrinsics: tuple = (585.0, 585.0, 320.0, 240.0)  # fx fy cx cy
    sevenscenes_community_intrinsics: tuple = (525.0, 525.0, 320.0, 240.0)
    sevenscenes_community_shift: tuple = (-0.025, 0.0, 0.0)  # depth point -> colour camera, metres
    # RGB-D Scenes V2 (UW release): depth in 0.1 mm, intrinsics not shipped (see shared/data/README.md)
    rgbdv2_depth_scale: float = 10000.0
    rgbdv2_intrinsics: tuple = (525.0, 525.0, 320.0, 240.0)
    # plain "frames" layout (shared/data/README.md): registered depth, per-scene camera-intrinsics.txt
    frames_depth_scale: float = 1000.0  # depth PNG units a metre (millimetres)
    # pair building (ca-i2p build-pairs): fragments of N frames, one image every S frames
    fragment_frames: int = 25
    image_stride: int = 25
    fragment_voxel: float = 0.02  # metres, grid of the fused fragment cloud (model input grid is coarser)
    fragment_pixel_stride: int = 3  # depth pixels fused into a fragment, every k-th row/column
    overlap_pixel_stride: int = 8  # image pixels tested when scoring a pair's overlap (4800 at 640x480)
    min_overlap_7scenes: float = 0.5
    min_overlap_rgbdv2: float = 0.3
    min_overlap_frames: float = 0.3  # wide-baseline keyframes (apt0) as RGB-D V2


@dataclass
class AugmentConfig:
    """Training augmentation beyond the rigid cloud move (ca_i2p_core/data/augment.py; training only).
    Each op is drawn on its own with its probability (*_prob); ranges are (low, high)."""

    enabled: bool = True
    # photometric, image only
    brightness_prob: float = 0.5
    brightness: float = 0.3  # intensity x (1 +- this)
    contrast_prob: float = 0.5
    contrast: float = 0.3  # deviation from the mean x (1 +- this)
    saturation_prob: float = 0.3
    saturation: float = 0.3  # chroma x (1 +- this)
    hue_prob: float = 0.2
    hue_deg: float = 10.0  # hue rotation (YIQ chroma plane), degrees +- this
    gamma_prob: float = 0.3
    gamma: tuple = (0.7, 1.5)  # exponent, log-uniform in this range
    blur_prob: float = 0.2
    blur_sigma: tuple = (0.5, 1.5)  # Gaussian blur sigma, pixels
    motion_blur_prob: float = 0.1
    motion_blur_length: tuple = (3, 9)  # line kernel length, pixels (random direction)
    noise_prob: float = 0.3
    noise_sigma: tuple = (1.0, 6.0)  # Gaussian noise sigma, grey levels of 255
    jpeg_prob: float = 0.3
    jpeg_quality: tuple = (30, 90)  # JPEG re-encoding quality
    # novel view (data/novel_view.py): the frame's depth points re-rendered from a virtual camera; off until
    # it is shown to help cross-scene RR (docs/results.md)
    novel_view_prob: float = 0.0
    novel_view_deg: float = 20.0  # orbit angle about the pivot at the median depth, degrees +- this
    novel_view_shift_m: float = 0.1  # camera shift sigma per axis, metres
    novel_view_min_valid: float = 0.3  # share of pixels that must get a point, else the frame is kept
    # view: image + depth + K + pose change together
    zoom_prob: float = 0.5
    zoom_range: tuple = (1.0, 1.3)  # scale, then a random crop back to the input size
    rotation_prob: float = 0.5
    rotation_deg: float = 5.0  # camera roll about its optical axis, degrees +- this
    # cloud (after the max_points cap, before ground truth)
    density_prob: float = 0.5
    density_keep: tuple = (0.5, 1.0)  # share of the points kept
    dropout_prob: float = 0.3
    dropout_balls: tuple = (1, 2)  # number of balls removed
    dropout_radius: tuple = (0.1, 0.3)  # ball radius, metres (centred on a random point)
    dropout_max_share: float = 0.3  # a ball that would take the removed share above this is skipped
    depth_noise_prob: float = 0.5
    depth_noise: float = 0.003  # sigma along the camera ray, as a share of the range (3 mm at 1 m)


@dataclass
class ImageBackboneConfig:
    in_channels: int = 1
    base_width: int = 128  # resnet widths base, 2*base, 4*base; decoder widths 2*base (1/4), base (1/2)
    num_blocks: tuple = (2, 2, 2)
    fine_dim: int = 128
    coarse_dim: int = 512
    norm_groups: int = 32
    min_group_channels: int = 8
    leaky_slope: float = 0.2
    decoder_convs: int = 2  # 3x3 convs a decoder level (2D3D-MATR); 0 = one 1x1 conv
    input_scale: float = 1.0  # compact presets may downscale the image internally
    # "resnet" (from scratch), or a pretrained layout: "xfeat", "efficientnet_lite0" (model/pretrained_encoders.py)
    encoder: str = "resnet"
    pretrained: str = ""  # weights that initialise the encoder of a fresh training run ("": none)


@dataclass
class PointBackboneConfig:
    voxel_sizes: tuple = (0.05, 0.10, 0.20)  # grid subsampling of levels 1..3
    kernel_points: int = 15
    kernel_radius: float = 0.0625  # stage 1, doubles each stage
    kernel_sigma: float = 0.05
    widths: tuple = (64, 128, 256, 512, 1024)
    fine_dim: int = 128
    neighbor_limits: tuple = (32, 32, 32, 32)  # calibrated on training data
    kernel_shell: float = 0.66  # kernel points: centre + a sphere of this x radius
    norm_groups: int = 32
    min_group_channels: int = 8
    leaky_slope: float = 0.1
    # lifted XFeat descriptors (appearance/point_descriptors.py) into the point branch beside the geometry;
    # off until it measures better (docs/training.md). A checkpoint without it loads, the branch at zero
    appearance_input: bool = False
    appearance_dim: int = 64  # XFeat's descriptor size


@dataclass
class TransformerConfig:
    d_model: int = 256
    num_heads: int = 4
    ffn_dim: int = 512
    blocks: tuple = ("self", "cross", "self", "cross", "self", "cross")
    fourier_frequencies: int = 10  # 2^0 .. 2^9, raw input kept
    token_grid: tuple = (24, 32)  # coarse image tokens (h, w)
    pyramid_levels: int = 3  # 24x32 -> 12x16 -> 6x8 image patches


@dataclass
class CAAConfig:
    ice: bool = True
    pce: bool = True
    cmcf: bool = True
    ice_kernel: int = 7
    pce_mode: str = "channel"  # "channel": C x C attention (paper text); "point": N x N
    cmcf_iterations: int = 1
    cmcf_groups: int = 3
    cmcf_kmeans_iterations: int = 10
    cmcf_eps: float = 1e-5  # the paper's "small perturbation" in the variance
    fusion_init: tuple = (1.0, 1.0)  # (alpha, beta) / (lambda, mu) of F <- a F + b F'
    cmcf_fusion_init: tuple = (1.0, 1.0)  # original and filtered features


@dataclass
class GOSConfig:
    enabled: bool = True
    sinkhorn_iterations: int = 10
    sinkhorn_epsilon: float = 0.05
    # how matches are read from the plan (docs/gos_readout.md): "mutual_topk" (mutual top matching.coarse_topk
    # of the plan), "mutual_argmax" (the first readout: matches patches outside the overlap, IR 38.5 vs 52.6),
    # "dustbin" (SuperGlue's unmatched bin: few pairs, RR 81 vs 91 on redkitchen val)
    readout: str = "mutual_topk"
    readout_threshold: float = 0.7  # row-normalised plan mass (share of a patch's mass) to keep a pair
    readout_fallback: int = 96  # fewer pass the threshold: the best this many by plan mass
    # (= matching.coarse_fallback, so GOS keeps as many pairs as top-k)
    dustbin_score: float = 0.3  # readout "dustbin": similarity of the unmatched row / column


@dataclass
class MatchingConfig:
    patch_pixel_stride: int = 2  # full-res pixel lattice of 2D patches (multiple of data.pixel_stride)
    patch_max_points: int = 128
    patch_min_points: int = 5
    coarse_topk: int = 3
    coarse_threshold: float = 0.75
    coarse_fallback: int = 96
    fine_topk: int = 1
    fine_threshold: float = 0.75


@dataclass
class PnPConfig:
    """PnP-RANSAC (ca_i2p_core/pose/pnp.py); measurements behind these numbers: docs/latency.md."""

    solver: str = "usac"  # usac | usac_magsac | usac_prosac | usac_accurate (OpenCV presets)
    reprojection_error: float = 8.0  # pixels, inlier threshold of every solver
    confidence: float = 0.99  # RANSAC stops once it is this sure that no better pose is left
    min_correspondences: int = 4
    refine_iterations: int = 100  # OpenCV's default (20) stops short of the optimum
    refine_eps: float = 1e-10
    refine_rounds: int = 5  # LM -> re-select inliers under the refined pose -> LM ...
    # usac: matches sorted by score, PROSAC sampling, MSAC score, local optimisation (inner + iterative)
    usac_sampler: str = "prosac"  # prosac (best-scored matches tried first) | uniform
    usac_score: str = "msac"  # msac | magsac (RR 88 vs 97 % on 80 redkitchen val pairs)
    usac_local_optim: str = "inner_iter"  # none | inner | inner_iter | gc | sigma; inner: RR 93 %, inner_iter 97-98 %
    usac_lo_iterations: int = 2  # OpenCV's 5 costs 2x the time (p90 90 vs 45 ms), RR 97.0 vs 97.8 %
    usac_max_iterations: int = 5000  # budget: ~25 ms on matches without a pose; P3P samples for a 10 %
    # inlier ratio at 99 %: log(0.01) / log(1 - 0.1^3) = 4603
    usac_refine: bool = False  # LM after USAC does not pay: RR 97.0 vs 97.8 % without (5 seeds)
    max_correspondences: int = 2000  # best-scored matches RANSAC sees (the compact model gives 50-900); the
    # top 300 / 400 alone lose RR (80-92 %): sorting, not cutting, is the win
    seed: int = 0  # USAC's random state: a registration is reproducible
    # "no reliable pose" (usac solvers): a failure with a reason instead of a wrong pose
    min_inliers: int = 40  # chance consensus on unrelated frames here: 4-22 inliers; good pairs 82+
    min_inlier_ratio: float = 0.1  # of all matches; chance: 0.03-0.15 (0.06 at 366 matches), good 0.16+
    verdict_score: float = 0.9  # early verdict before RANSAC: fewer than verdict_min_confident
    verdict_min_confident: int = 10  # matches scoring >= verdict_score (good pairs: 137+, failing: 0-19)
    max_position_sigma_m: float = 0.0  # a pose whose covariance gives the camera position a larger sigma
    # (sqrt of the trace of its position block) is no reliable pose; 0 = no check (appearance: its own value)


@dataclass
class PriorConfig:
    """A prior pose in matching (``Registrar.register(prior=...)``, ca_i2p_core/pose/prior.py); measurements
    behind these numbers: docs/prior_matching.md."""

    base_px: float = 8.0  # gate radius floor, pixels, added to the node's projected extent: the 8 px of a
    # ground-truth correspondence (data.gt_dist_2d); an exact prior keeps 99.97 % of the overlapping pairs (98.2 at 0)
    sigmas: float = 3.0  # gate radius: this many standard deviations of the node's projection
    min_depth: float = 0.1  # metres; nodes nearer than this (or behind) under the prior match nothing
    min_gated_pairs: int = 100  # fewer (image patch, valid node) pairs inside the gate: a failure before the
    # network runs (a right prior gates 23k-77k on the bench pairs; one that looks away from the cloud, none)
    fine_gate: bool = True  # also drop fine matches whose pixel lies outside their node's gate
    max_mahalanobis_quantile: float = 0.999  # chi-square (6 dof) quantile: a PnP pose farther from the
    # prior (under prior + PnP covariance) is a failure
    covariance_tolerance: float = 1e-9  # prior_covariance: asymmetry and negative eigenvalues allowed,
    # relative to its largest entry


@dataclass
class AppearanceConfig:
    """Pretrained appearance correspondences against a site map's keyframes (ca_i2p_core/appearance;
    docs/site_maps.md). XFeat's numbers are its paper's / its release's defaults."""

    max_image_side: int = 640  # longer side XFeat sees (dims rounded down to multiples of 32, as it was trained)
    top_k: int = 2048  # keypoints a query image keeps (keyframes: build time, SiteConfig.keyframe_top_k)
    detection_threshold: float = 0.05  # XFeat's keypoint heatmap threshold
    nms_kernel: int = 5  # XFeat's non-maximum suppression window, pixels
    min_cosine: float = 0.82  # XFeat's mutual-nearest-neighbour acceptance
    reprojection_error_px: float = 3.0  # the PnP's inlier threshold when appearance matches take part (XFeat's
    # keypoints are precise to a pixel or two; at pnp.reprojection_error's 8 px, 8 of 30 HoloLens queries got a
    # pose 0.1-4 m off, at 3 px 2; docs/site_maps.md)
    min_inliers: int = 50  # pnp.min_inliers and pnp.min_inlier_ratio when appearance matches take part: chance
    min_inlier_ratio: float = 0.15  # consensus at 3 px reached 41-45 inliers (ratio 0.12-0.14) on apt0 / HoloLens
    # query views, 0.7 m off; right poses had 56+ (ratio 0.18+)
    max_position_sigma_m: float = 0.015  # pnp.max_position_sigma_m when appearance matches take part: right
    # poses on the site-eval queries 0.1-0.8 cm (one 1.6 cm, 0.099 m off), 8 of their 13 wrong ones 1.5-5.5 cm
    # (inliers bunched in a corner of the image do not pin the pose; docs/results.md)
    keyframes: int = 3  # best keyframes a query is matched against
    retrieval_candidates: int = 6  # global descriptor: this many ranked by it, then by mutual matches
    prior_candidates: int = 2  # with a prior: its nearest keyframes, tried beside the retrieved ones
    prior_gate: bool = False  # drop appearance matches outside the prior's pixel gate (pose.prior.point_gate); off:
    # a tracking prior that lags a fast camera dropped the right matches (HoloLens, docs/site_maps.md). The pose
    # must agree with the prior either way (prior.max_mahalanobis_quantile)
    prior_max_distance_m: float = 2.0  # with a prior: keyframes within this of the prior camera ...
    prior_max_angle_deg: float = 60.0  # ... whose optical axis is within this angle of the prior's
    prior_metres_per_degree: float = 0.02  # prior ranking: distance + this x angle (15 deg ~ 0.3 m)
    crop_keyframes: int = 1  # CA-I2P's crop: the frusta of this many of the matched keyframes (best first) ...
    crop_margin: float = 0.1  # ... widened by this share of the image
    crop_max_range_m: float = 6.0  # ... up to this depth (the data's max_depth)
    vlad_clusters: int = 64  # site vocabulary of the VLAD global descriptor (k-means over keyframe descriptors)
    vlad_seed: int = 0
    # point descriptors (appearance/point_descriptors.py): a point takes the mean XFeat descriptor of the pixels
    # it projects to in the views that see it; seen = its depth there within this of the view's depth image
    lift_depth_tolerance_m: float = 0.05  # 2.5 x the fused cloud's 2 cm grid; a point behind a surface is 10+ cm off
    lift_max_views: int = 5  # views a fragment's points are lifted from (evenly spread over its frames)


@dataclass
class LossConfig:
    l1_cmcf: float = 1.0
    l2_coarse: float = 1.0
    l3_fine: float = 1.0
    positive_margin: float = 0.1
    negative_margin: float = 1.4
    coarse_scale: float = 40.0
    fine_scale: float = 24.0
    coarse_positive_overlap: float = 0.3
    coarse_negative_overlap: float = 0.2
    fine_samples: int = 256
    fine_neg_dist_3d: float = 0.10
    fine_neg_dist_2d: float = 12.0


@dataclass
class TrainConfig:
    lr: float = 1e-4
    weight_decay: float = 1e-6
    lr_decay: float = 0.95  # per epoch
    epochs: int = 20
    batch_size: int = 1
    seed: int = 0
    # no gradient for a pretrained image encoder: features learnt on many scenes are not rewritten by the
    # one or two rooms a run trains on (its decoder, the point side and the matching heads still learn)
    freeze_image_encoder: bool = False


@dataclass
class MetricConfig:
    ir_threshold: float = 0.05  # metres
    fmr_threshold: float = 0.1  # IR share
    rr_rmse: float = 0.1  # metres
    min_correspondences: int = 4  # fewer is a registration failure
    wrong_pose_m: float = 0.1  # a published camera position farther than this from the truth ... (replay scoring)
    wrong_pose_deg: float = 5.0  # ... or turned more than this is a wrong pose


@dataclass
class BagConfig:
    """Dataset -> rosbag2 conversion (``ca-i2p bag convert``) and bag reading (msg_tools); not model config."""

    frame_rate: float = 30.0  # Hz, both datasets' sequences
    epoch_sec: int = 1_700_000_000  # stamp of frame 0 (2023-11-14T22:13:20Z): deterministic bags
    map_voxel: float = 0.025  # metres, grid of the fused --mode map cloud
    map_pixel_stride: int = 2  # depth pixels fused into the map, every k-th row/column
    sensor_qos_depth: int = 10  # offered keep-last depth of image / info / cloud / pose topics
    map_qos_depth: int = 1  # /map/points: reliable + transient-local, latest map only
    jpeg_quality: int = 95  # CompressedImage jpeg


@dataclass
class SiteConfig:
    """Site maps (``ca-i2p map build``, ca_i2p_core/site): keyframes by motion, the fused cloud."""

    keyframe_translation_m: float = 0.25  # a new keyframe once the camera moved this far from the last one ...
    keyframe_rotation_deg: float = 15.0  # ... or turned this much
    keyframe_top_k: int = 2048  # XFeat keypoints per keyframe before those without depth are dropped (4096: the same
    # RR on the HoloLens split, twice the matching time)
    depth_edge_m: float = 0.05  # a keypoint whose 3x3 depth neighbourhood spans more is on an edge: dropped
    cloud_voxel: float = 0.02  # metres, grid of cloud.ply
    cloud_pixel_stride: int = 4  # depth pixels fused into the cloud, every k-th row/column
    jpeg_quality: int = 95
    max_depth_m: float = 6.0


@dataclass
class Config:
    name: str = "paper"
    data: DataConfig = field(default_factory=DataConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    image: ImageBackboneConfig = field(default_factory=ImageBackboneConfig)
    point: PointBackboneConfig = field(default_factory=PointBackboneConfig)
    transformer: TransformerConfig = field(default_factory=TransformerConfig)
    caa: CAAConfig = field(default_factory=CAAConfig)
    gos: GOSConfig = field(default_factory=GOSConfig)
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    pnp: PnPConfig = field(default_factory=PnPConfig)
    prior: PriorConfig = field(default_factory=PriorConfig)
    appearance: AppearanceConfig = field(default_factory=AppearanceConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    metric: MetricConfig = field(default_factory=MetricConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Config:
        """Inverse of ``to_dict``; unknown keys are an error so a stale checkpoint is caught."""
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = set(d) - set(names)
        if unknown:
            raise ValueError(f"unknown config sections {sorted(unknown)}; expected {sorted(names)}")
        kwargs = {}
        for key, value in d.items():
            factory = names[key].default_factory
            is_section = factory is not dataclasses.MISSING and dataclasses.is_dataclass(factory)
            kwargs[key] = _section_from_dict(factory, value) if is_section else value
        if "augment" not in d:  # written before augmentation existed: it was trained without it
            kwargs["augment"] = AugmentConfig(enabled=False)
        return cls(**kwargs)


# keys a config no longer has that checkpoints written before still carry: read and dropped. pnp: the
# classic-RANSAC solver's settings (its RANSAC ran towards 50,000 iterations on frames without a pose)
RETIRED = {"PnPConfig": {"method", "iterations", "refine"}}


def _section_from_dict(section_cls, d: dict):
    names = {f.name: f for f in dataclasses.fields(section_cls)}
    d = {k: v for k, v in d.items() if k not in RETIRED.get(section_cls.__name__, ())}
    unknown = set(d) - set(names)
    if unknown:
        raise ValueError(f"unknown keys {sorted(unknown)} in config section {section_cls.__name__}")
    defaults = section_cls()
    # YAML/JSON turn tuples into lists: restore the declared container type
    return section_cls(**{k: tuple(v) if isinstance(getattr(defaults, k), tuple) else v for k, v in d.items()})


# The paper's ablation rows (Table "Ablation study results"): (ice, pce, cmcf, gos)
ABLATIONS = {
    "M1": (False, False, False, False),
    "M2": (True, False, False, False),
    "M3": (False, True, False, False),
    "M4": (True, True, False, False),
    "M5": (False, False, True, False),
    "M6": (True, True, True, False),
    "M7": (False, False, False, True),
    "M8": (True, True, True, True),
}


def apply_ablation(cfg: Config, row: str) -> Config:
    if row not in ABLATIONS:
        raise ValueError(f"unknown ablation {row!r}; expected one of {sorted(ABLATIONS)}")
    cfg = copy.deepcopy(cfg)
    cfg.caa.ice, cfg.caa.pce, cfg.caa.cmcf, cfg.gos.enabled = ABLATIONS[row]
    return cfg


def paper() -> Config:
    """The design-notes widths (2D3D-MATR backbone sizes)."""
    return Config(name="paper")


def compact() -> Config:
    """Narrow model for a 2-core CPU: <= 0.5 s a registration at 640x480 with 30k points."""
    cfg = Config(name="compact")
    cfg.image.base_width = 32
    cfg.image.coarse_dim = 128
    cfg.image.fine_dim = 64
    cfg.image.input_scale = 0.5
    cfg.image.decoder_convs = 0
    cfg.point.widths = (32, 64, 128, 256, 256)
    cfg.point.fine_dim = 64
    cfg.point.neighbor_limits = (20, 28, 32, 32)  # ~85th percentile at 8000 points a fragment
    cfg.matching.patch_pixel_stride = 4  # the fine map is at 1/4 of full resolution here
    cfg.transformer.d_model = 128
    cfg.transformer.ffn_dim = 256
    cfg.data.max_points = 8000
    return cfg


PRESETS = {"paper": paper, "compact": compact}


def get_config(name: str = "compact", ablation: str | None = None) -> Config:
    if name not in PRESETS:
        raise ValueError(f"unknown config preset {name!r}; expected one of {sorted(PRESETS)}")
    cfg = PRESETS[name]()
    return apply_ablation(cfg, ablation) if ablation else cfg


INFERENCE_SECTIONS = ("matching", "gos", "pnp", "metric", "appearance")
TRAINING_SECTIONS = ("data", "augment", "loss", "train")


def apply_overrides(cfg: Config, overrides: list[str], sections: tuple = INFERENCE_SECTIONS) -> None:
    """``section.key=value`` items (``--set``) onto ``cfg``, each value parsed as the type of the value it
    replaces; only keys of ``sections`` may change (a checkpoint's architecture never does)."""
    for item in overrides:
        name, sep, text = item.partition("=")
        section, _, key = name.strip().partition(".")
        target = getattr(cfg, section, None)
        if not sep or section not in sections or not hasattr(target, key):
            raise ValueError(
                f"--set {item!r}: expected SECTION.KEY=VALUE with a key of {', '.join(sections)}, "
                f"e.g. {sections[0]}.{dataclasses.fields(getattr(cfg, sections[0]))[0].name}=..."
            )
        setattr(target, key, _parse_like(getattr(target, key), text, item, name))


def _parse_like(current, text: str, item: str, name: str):
    if isinstance(current, bool):
        if text.lower() not in ("true", "false"):
            raise ValueError(f"--set {item!r}: {name} is a bool, expected true or false")
        return text.lower() == "true"
    if isinstance(current, tuple):
        try:
            return tuple(type(v)(t) for v, t in zip(current, text.split(","), strict=True))
        except ValueError as err:
            raise ValueError(
                f"--set {item!r}: {name} is a tuple of {len(current)}, e.g. {','.join(map(str, current))}: {err}"
            ) from err
    try:
        return type(current)(text)
    except ValueError as err:
        raise ValueError(f"--set {item!r}: {name} is a {type(current).__name__}: {err}") from err
