"""Checkpoints: weights + the Config that built them + training metadata, with clear errors.

A checkpoint is a ``torch.save`` dict readable with ``weights_only=True`` (plain types and tensors only):

    {"format": "ca-i2p-checkpoint", "version": 1, "config": Config.to_dict(), "state_dict": {...},
     "metadata": {"training": ..., "data": ..., "metrics": ..., "storage_dtype": ...},
     "training_state": {...} | absent}

``training_state`` (optimizer, scheduler, step, RNG states) is only in the trainer's ``last.pt``; a shipped
checkpoint stores weights only, optionally as float16 (``half=True``) to halve its size. Loading always
gives float32 weights back. Writes are atomic (temp file + rename), so an interrupt never leaves a
truncated checkpoint behind.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path

import torch

from ca_i2p_core.config import Config

FORMAT = "ca-i2p-checkpoint"
VERSION = 1
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "ca_i2p_compact_m8.pt"


class CheckpointError(ValueError):
    """A checkpoint file is missing, damaged, not ours, or does not fit the model it is loaded into."""


def save_checkpoint(
    path,
    state_dict: dict | torch.nn.Module,
    cfg: Config,
    metadata: dict | None = None,
    *,
    half: bool = False,
    training_state: dict | None = None,
) -> Path:
    """Write ``state_dict`` (a model's, or a module to take it from) with its config and metadata."""
    if isinstance(state_dict, torch.nn.Module):
        state_dict = state_dict.state_dict()
    weights = {k: _store_tensor(v, half) for k, v in state_dict.items()}
    metadata = dict(metadata or {})
    metadata["storage_dtype"] = "float16" if half else "float32"
    metadata.setdefault("torch_version", str(torch.__version__))
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "config": cfg.to_dict(),
        "state_dict": weights,
        "metadata": metadata,
    }
    if training_state is not None:
        payload["training_state"] = training_state
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _store_tensor(t: torch.Tensor, half: bool) -> torch.Tensor:
    t = t.detach().cpu()
    return t.half() if half and t.is_floating_point() else t.clone()


def read_checkpoint(path=None, map_location="cpu") -> dict:
    """The raw checkpoint dict (validated), float32 weights. ``path=None`` = the shipped checkpoint."""
    path = Path(path) if path is not None else DEFAULT_CHECKPOINT
    if not path.is_file():
        hint = (
            " (the shipped checkpoint: train it with `make train-compact` or pass --checkpoint)"
            if path == DEFAULT_CHECKPOINT
            else ""
        )
        raise CheckpointError(f"checkpoint {path} does not exist{hint}")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        if "Weights only load failed" not in str(err):
            raise CheckpointError(f"checkpoint {path} is truncated or corrupt: {err}") from err
        raise CheckpointError(
            f"{path} is not a CA-I2P checkpoint: it holds Python objects that a safe (weights_only) load refuses"
        ) from err
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile, ValueError) as err:
        raise CheckpointError(
            f"checkpoint {path} ({path.stat().st_size} bytes) is truncated or corrupt: "
            f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
        ) from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a CA-I2P checkpoint (expected a dict with format={FORMAT!r})")
    if payload.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {payload.get('version')}; this code reads version {VERSION}"
        )
    for key in ("config", "state_dict", "metadata"):
        if key not in payload:
            raise CheckpointError(f"checkpoint {path} has no {key!r} entry")
    try:
        payload["config"] = Config.from_dict(payload["config"])
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"checkpoint {path} holds a config this code cannot read: {err}") from err
    payload["state_dict"] = {k: v.float() if v.is_floating_point() else v for k, v in payload["state_dict"].items()}
    return payload


def load_checkpoint(path=None, map_location="cpu") -> tuple[dict, Config, dict]:
    """(state_dict with float32 weights, Config, metadata). ``path=None`` = the shipped checkpoint."""
    payload = read_checkpoint(path, map_location)
    return payload["state_dict"], payload["config"], payload["metadata"]


def export_checkpoint(src, dst, metrics: dict | None = None, half: bool = True, cfg: Config | None = None) -> Path:
    """A shipping copy of ``src``: weights only (no optimizer state), float16 by default, its metadata kept
    and ``metrics`` (e.g. an evaluation report) added under metadata["metrics"]["eval"]. ``cfg`` replaces the
    stored config (inference settings the report was measured with; its architecture must be the same)."""
    payload = read_checkpoint(src)
    if cfg is not None:
        diffs = [d for d in config_differences(payload["config"], cfg) if d.split(".")[0] in ARCHITECTURE_SECTIONS]
        if diffs:
            raise CheckpointError(f"export of {src}: the new config changes the architecture: {'; '.join(diffs[:4])}")
        payload["config"] = cfg
    metadata = dict(payload["metadata"])
    metadata.pop("storage_dtype", None)
    metadata["exported_from"] = str(src)
    if metrics is not None:
        metadata["metrics"] = {**metadata.get("metrics", {}), "eval": metrics}
    return save_checkpoint(dst, payload["state_dict"], payload["config"], metadata, half=half)


def config_differences(a: Config, b: Config) -> list[str]:
    """'section.key: a != b' for every field that differs (the run name is ignored)."""
    da, db = a.to_dict(), b.to_dict()
    out = []
    for section in da:
        if section == "name":
            continue
        for key in da[section]:
            if da[section][key] != db[section].get(key):
                out.append(f"{section}.{key}: {da[section][key]!r} != {db[section].get(key)!r}")
    return out


APPEARANCE_PREFIX = "point_backbone.appearance."  # point.appearance_input's branch

# Sections that decide the network's shape (matching / pose / metric values may differ freely)
ARCHITECTURE_SECTIONS = ("image", "point", "transformer", "caa")


# caa switch -> the CAI2P submodules it builds (network.py)
MODULE_PREFIXES = {"ice": ("ice.", "ice_fusion."), "pce": ("pce.", "pce_fusion."), "cmcf": ("cmcf.",)}


def dropped_modules(ckpt_cfg: Config, model_cfg: Config) -> list[str]:
    """The CAA modules (ice, pce, cmcf) the checkpoint has and the model does not."""
    return [m for m in MODULE_PREFIXES if getattr(ckpt_cfg.caa, m) and not getattr(model_cfg.caa, m)]


def load_into_model(
    model: torch.nn.Module,
    state_dict: dict,
    ckpt_cfg: Config,
    model_cfg: Config | None = None,
    source: str = "checkpoint",
    drop_modules: bool = False,
) -> None:
    """Load weights strictly; a config or shape mismatch raises CheckpointError naming the differences.

    ``drop_modules``: a model without some of the checkpoint's CAA modules (an ablation row below it, e.g.
    M1 from M8) takes every other weight; the dropped modules' weights are left out. A model with
    ``point.appearance_input`` takes a checkpoint without it, its appearance branch as initialised."""
    if model_cfg is not None and drop_modules:
        dropped = dropped_modules(ckpt_cfg, model_cfg)
        prefixes = tuple(p for m in dropped for p in MODULE_PREFIXES[m])
        state_dict = {k: v for k, v in state_dict.items() if not k.startswith(prefixes)} if prefixes else state_dict
        ckpt_cfg = Config.from_dict(
            {**ckpt_cfg.to_dict(), "caa": {**ckpt_cfg.to_dict()["caa"], **{m: False for m in dropped}}}
        )
    gains_appearance = bool(model_cfg and model_cfg.point.appearance_input and not ckpt_cfg.point.appearance_input)
    if model_cfg is not None:
        diffs = [d for d in config_differences(ckpt_cfg, model_cfg) if d.split(".")[0] in ARCHITECTURE_SECTIONS]
        diffs = [d for d in diffs if not (gains_appearance and d.startswith("point.appearance_input:"))]
        if diffs:
            raise CheckpointError(
                f"{source} was trained with another architecture than this model "
                f"(checkpoint != model): {'; '.join(diffs[:8])}"
                + (f"; ... {len(diffs) - 8} more" if len(diffs) > 8 else "")
            )
    own = model.state_dict()
    if gains_appearance:  # the new branch keeps its initial (zero) output
        state_dict = {**{k: v for k, v in own.items() if k.startswith(APPEARANCE_PREFIX)}, **state_dict}
    missing = sorted(set(own) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(own))
    shapes = [
        f"{k}: {tuple(state_dict[k].shape)} != {tuple(own[k].shape)}"
        for k in own
        if k in state_dict and state_dict[k].shape != own[k].shape
    ]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {missing[:3]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected (e.g. {unexpected[:3]})")
        if shapes:
            parts.append(f"{len(shapes)} with another shape (e.g. {shapes[:3]})")
        raise CheckpointError(f"{source} does not fit the model (config {ckpt_cfg.name!r}): {', '.join(parts)}")
    model.load_state_dict(state_dict, strict=True)
