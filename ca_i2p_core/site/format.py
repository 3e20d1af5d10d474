"""The site map folder: what ``ca-i2p map build`` writes and ``load_site`` reads.

    SITE/site.yaml                 manifest: format, version, frame id, units, provenance, counts, keyframe
                                   rule, the digest, and per keyframe its name, source, size, K, T_map_cam
    SITE/cloud.ply                 the fused cloud (binary PLY, float x y z + uchar rgb; what map_path reads)
    SITE/keyframes/NAME.color.jpg  the keyframe's colour image
    SITE/keyframes/NAME.depth.png  its depth registered to the colour image (same pixels, same K), uint16 mm
    SITE/features.npz              cache: XFeat features lifted into the map, VLAD vocabulary and descriptors;
                                   made at build, remade at load when missing or not of this site and extractor

The digest (sha256) covers cloud.ply, every keyframe file and the keyframe list's numbers, so the cache
and a copy of a site can be checked against what was built.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import yaml

from ca_i2p_core import geometry as geo
from ca_i2p_core.appearance.keyframes import Keyframe

FORMAT = "ca-i2p-site"
VERSION = 1
MANIFEST = "site.yaml"
CLOUD = "cloud.ply"
KEYFRAMES = "keyframes"
FEATURES = "features.npz"


class SiteError(ValueError):
    """A site folder that cannot be built or read; the message names the file or input and what was expected."""


def is_site(path) -> bool:
    return Path(path).is_dir() and (Path(path) / MANIFEST).is_file()


def keyframe_files(site: Path, name: str) -> tuple[Path, Path]:
    return site / KEYFRAMES / f"{name}.color.jpg", site / KEYFRAMES / f"{name}.depth.png"


def keyframe_entry(kf: Keyframe) -> dict:
    return {
        "name": kf.name,
        "source": kf.source,
        "width": kf.width,
        "height": kf.height,
        "K": np.asarray(kf.K, dtype=float).round(9).tolist(),
        "T_map_cam": np.asarray(kf.T_map_cam, dtype=float).round(9).tolist(),
    }


def digest(site: Path, keyframes: list) -> str:
    """sha256 over cloud.ply, each keyframe's files and its list entry, in keyframe order."""
    h = hashlib.sha256()
    files = [site / CLOUD] + [f for kf in keyframes for f in keyframe_files(site, kf.name)]
    for f in files:
        if not f.is_file():
            raise SiteError(f"{f}: missing from the site (expected by {site / MANIFEST})")
        with open(f, "rb") as stream:
            for block in iter(lambda: stream.read(1 << 20), b""):
                h.update(block)
    h.update(yaml.safe_dump([keyframe_entry(kf) for kf in keyframes]).encode())
    return h.hexdigest()


def write_manifest(site: Path, manifest: dict, keyframes: list) -> None:
    body = dict(manifest, keyframes=[keyframe_entry(kf) for kf in keyframes])
    (site / MANIFEST).write_text(yaml.safe_dump(body, sort_keys=False, width=120))


def _keyframe(entry, where: str) -> Keyframe:
    try:
        K = geo.validate_intrinsics(np.asarray(entry["K"], dtype=np.float64))
        T = geo.validate_pose(np.asarray(entry["T_map_cam"], dtype=np.float64), atol=1e-6, what=f"{where}: T_map_cam")
        return Keyframe(
            str(entry["name"]), K, T, int(entry["width"]), int(entry["height"]), str(entry.get("source", ""))
        )
    except (KeyError, TypeError, ValueError) as err:
        raise SiteError(f"{where}: {err}; expected name, width, height, K (3x3) and T_map_cam (4x4)") from None


def read_manifest(site) -> tuple[dict, list]:
    """(manifest without its keyframe list, [Keyframe]); SiteError naming the folder or file otherwise."""
    site = Path(site)
    if not site.is_dir():
        raise SiteError(f"{site}: not a folder; expected a site folder written by `ca-i2p map build`")
    path = site / MANIFEST
    if not path.is_file():
        raise SiteError(f"{site}: no {MANIFEST}; not a site folder (written by `ca-i2p map build`)")
    try:
        body = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise SiteError(f"{path}: not YAML ({err})") from None
    if not isinstance(body, dict) or body.get("format") != FORMAT:
        raise SiteError(f"{path}: format {body.get('format') if isinstance(body, dict) else body!r}; expected {FORMAT}")
    if body.get("version") != VERSION:
        raise SiteError(f"{path}: version {body.get('version')!r}; this ca-i2p reads version {VERSION}")
    entries = body.pop("keyframes", None)
    if not isinstance(entries, list) or not entries:
        raise SiteError(f"{path}: no keyframes; expected a list of keyframes")
    keyframes = [_keyframe(e, f"{path}: keyframe {i}") for i, e in enumerate(entries)]
    if not (site / CLOUD).is_file():
        raise SiteError(f"{site / CLOUD}: missing; a site holds its fused cloud")
    return body, keyframes
