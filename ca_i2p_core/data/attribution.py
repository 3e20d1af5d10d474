"""Where each dataset's frames come from and under which terms (shared/data/README.md): written into
every checkpoint trained on them and every bag converted from them."""

from __future__ import annotations

BY_DATASET = {
    "7scenes": "Microsoft 7-Scenes (Shotton et al., CVPR 2013), Microsoft Research non-commercial research licence",
    "rgbdv2": "University of Washington RGB-D Scenes Dataset v2 (Lai, Bo, Fox, ICRA 2014), research use",
}
# the frames layout holds scenes of several sources: by scene folder
BY_SCENE = {
    "hololens": "DeepVideoMVS sample data, HoloLens 2 (Duzceker et al., CVPR 2021), MIT licence",
    "bundlefusion-apt0": "BundleFusion apt0 (Dai et al., ACM TOG 2017), research use",
}


def attribution(dataset: str, scene: str = "") -> str:
    """The source and terms of one dataset (or frames-layout scene)."""
    text = BY_SCENE.get(scene) or BY_DATASET.get(dataset)
    return text or f"{dataset}/{scene}: source not recorded; see the dataset's own licence"


def attributions(records: list[dict]) -> list[str]:
    """Every distinct source of a list of pair records."""
    keys = sorted({(str(r.get("dataset", "")), str(r["scene_name"])) for r in records})
    return sorted({attribution(d, s) for d, s in keys})
