"""The CA-I2P trainer: Adam with the config's lr / weight decay / per-epoch decay, resumable, DDP, AMP.

Run directory layout (``--out``):
    last.pt           weights + optimizer / scheduler / scaler / step / RNG state, every ``save_every`` steps,
                      at each epoch end and on an interrupt (SIGINT / SIGTERM): ``--resume`` restarts from it,
                      mid-epoch included (the epoch's sample order is a function of seed and epoch, so the
                      pairs already seen are skipped)
    epoch_NNN.pt      weights at the end of each epoch
    best.pt           weights with the best validation RR so far (ties: higher IR) on the cross-scene set
                      when one is given (a scene the run never trains on), else on the in-scene set
    train_log.csv     one row per optimizer step (loss terms, lr, seconds, the scene(s) it drew)
    val_log.csv       one row per validation set and validation (RR, IR, FMR, PIR, RRE, RTE, latency)
    curves.png        loss and validation RR against step, redrawn after each validation

Training pairs of several scenes are drawn scene-balanced (each scene equally often, pairs with
replacement inside a scene), so the scene with the most pairs does not drown the others.
"""

from __future__ import annotations

import math
import os
import platform
import random
import signal
import sys
import time
from contextlib import nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler
from tqdm import tqdm

from ca_i2p_core.checkpoint import dropped_modules, load_into_model, read_checkpoint, save_checkpoint
from ca_i2p_core.config import ABLATIONS, Config
from ca_i2p_core.data import read_metadata
from ca_i2p_core.data.attribution import attributions
from ca_i2p_core.data.dataset import PairDataset
from ca_i2p_core.figures import training_curves
from ca_i2p_core.model import CAI2P
from ca_i2p_core.model.inputs import inputs_to
from ca_i2p_core.model.pretrained_encoders import load_pretrained, pretrained_entry
from ca_i2p_core.registrar import Registrar
from ca_i2p_core.training import distributed
from ca_i2p_core.training.evaluation import evaluate_records, spread_subset
from ca_i2p_core.training.items import training_item
from ca_i2p_core.training.log import CsvLog

LOSS_KEYS = ("total", "coarse", "fine", "cmcf")
VAL_KEYS = ("RR", "IR", "FMR", "PIR", "RRE", "RTE")


@dataclass
class TrainOptions:
    data_root: str
    metadata: str | list  # one .pkl or several (e.g. one a scene), concatenated
    out: str
    val_metadata: str | None = None
    val_data_root: str | None = None  # defaults to data_root
    cross_val_metadata: str | None = None  # pairs of a scene not in training: picks best.pt when given
    cross_val_data_root: str | None = None  # defaults to data_root
    scene_balance: bool = True  # draw every training scene equally often
    epochs: int | None = None  # default cfg.train.epochs
    max_steps: int | None = None  # stop after this many optimizer steps in total
    resume: bool = False
    init: str | None = None  # start from these weights (fresh optimizer, step 0); not with resume
    init_drop_modules: bool = False  # --init from a checkpoint with more CAA modules (M8 -> M1)
    device: str = "cpu"
    amp: bool | None = None  # default: on for CUDA
    num_workers: int = 1
    val_every: int = 0  # steps between validations; 0 = at epoch ends only
    val_pairs: int = 30  # cap on validation pairs (evenly spread)
    save_every: int = 50  # steps between last.pt writes
    seed: int | None = None  # default cfg.train.seed
    threads: int | None = None  # torch intra-op threads of the main process (default_threads)
    progress: bool = True


class EpochSampler(Sampler):
    """A seeded order of n items per epoch, split across ranks, that can start after ``skip`` of this rank's items.

    With ``groups`` (a scene label per item) of more than one value, the epoch draws n items so that
    every group is equally likely (with replacement inside a group); otherwise it is a permutation."""

    def __init__(
        self,
        n: int,
        seed: int,
        epoch: int,
        rank: int = 0,
        world_size: int = 1,
        skip: int = 0,
        groups: list | None = None,
    ):
        g = torch.Generator().manual_seed(seed * 100_003 + epoch)
        if groups is not None and len(set(groups)) > 1:
            _, inverse, counts = np.unique(np.asarray(groups), return_inverse=True, return_counts=True)
            weights = torch.from_numpy(1.0 / counts[inverse])
            order = torch.multinomial(weights, n, replacement=True, generator=g).tolist()
        else:
            order = torch.randperm(n, generator=g).tolist()
        per_rank = math.ceil(n / world_size)
        order += order[: per_rank * world_size - n]  # pad so every rank takes the same number of steps
        self.indices = order[rank::world_size][skip:]

    def __iter__(self):
        return iter(self.indices)

    def __len__(self):
        return len(self.indices)


def steps_per_epoch(n_pairs: int, batch_size: int, world_size: int) -> int:
    return math.ceil(n_pairs / world_size) // batch_size


def default_threads(num_workers: int, world_size: int = 1) -> int:
    """Intra-op threads of a CPU training process: the cores its share leaves after its DataLoader workers.
    More threads than free cores make OpenMP spin-wait: on the 2-core machine 2 threads beside one busy
    core took 10 s a step where 1 thread took 0.9 s."""
    return max(1, (os.cpu_count() or 1) // world_size - num_workers)


def freeze_encoder(model: CAI2P, cfg: Config) -> None:
    """No gradient for the image encoder (``train.freeze_image_encoder``); only a pretrained one makes sense."""
    if not cfg.image.pretrained:
        raise ValueError(
            "train.freeze_image_encoder=true needs a pretrained image encoder (--pretrained xfeat or "
            f"efficientnet_lite0, or --init from such a run); this {cfg.image.encoder} encoder starts random"
        )
    for p in model.image_backbone.encoder.parameters():
        p.requires_grad_(False)


def _seed_worker(worker_id: int) -> None:
    # numpy / random in workers would otherwise share the parent's state (identical augmentation)
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)


class TrainingItems(Dataset):
    """PairDataset samples turned into network inputs + loss ground truth inside the DataLoader workers,
    so the point pyramid (neighbour search, subsampling) is built beside the training step."""

    def __init__(self, samples, cfg: Config):
        self.samples, self.cfg = samples, cfg

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> dict:
        return training_item(self.samples[index], self.cfg)


def _rng_state() -> dict:
    np_state = np.random.get_state()  # legacy=True: the (name, keys, pos, has_gauss, cached_gaussian) tuple
    assert isinstance(np_state, tuple)
    state = {
        "torch": torch.get_rng_state(),
        "python": list(random.getstate()[1]),
        "python_version": random.getstate()[0],
        "python_gauss": random.getstate()[2],
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), *np_state[2:]],
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    random.setstate((state["python_version"], tuple(state["python"]), state["python_gauss"]))
    name, keys, *rest = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), *rest))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def describe_data(records: list[dict], metadata_path: str | None, data_root: str) -> dict:
    """What a checkpoint was trained on, from the records themselves."""
    frames = [r["image_frame"] for r in records if "image_frame" in r]
    overlaps = [float(r["overlap"]) for r in records]
    return {
        "metadata": str(metadata_path),
        "data_root": str(data_root),
        "pairs": len(records),
        "scenes": sorted({str(r["scene_name"]) for r in records}),
        "datasets": sorted({str(r.get("dataset", "?")) for r in records}),
        "image_frames": [int(min(frames)), int(max(frames))] if frames else None,
        "overlap": [min(overlaps), max(overlaps)] if overlaps else None,
        "calibration": sorted({str(r.get("calibration", "?")) for r in records}),
        "attribution": "; ".join(attributions(records)),
    }


class Trainer:
    def __init__(self, cfg: Config, opts: TrainOptions):
        self.cfg, self.opts = cfg, opts
        self.dist, self.device = distributed.setup(opts.device)
        self.out = Path(opts.out)
        self.seed = cfg.train.seed if opts.seed is None else opts.seed
        self.cfg.train.seed = self.seed
        self.epochs = cfg.train.epochs if opts.epochs is None else opts.epochs
        if self.device.type == "cpu" or opts.threads:
            torch.set_num_threads(opts.threads or default_threads(opts.num_workers, self.dist.world_size))
        self._seed_everything(self.seed + self.dist.rank)
        self.amp = self.device.type == "cuda" if opts.amp is None else opts.amp and self.device.type == "cuda"
        self.amp_dtype = torch.bfloat16 if self.amp and torch.cuda.is_bf16_supported() else torch.float16

        self.train_metadata = ", ".join(_paths(opts.metadata))
        self.train_records = [r for path in _paths(opts.metadata) for r in read_metadata(path)]
        if not self.train_records:
            raise ValueError(f"{self.train_metadata}: no training pairs")
        in_scene = read_metadata(opts.val_metadata) if opts.val_metadata else []
        cross = read_metadata(opts.cross_val_metadata) if opts.cross_val_metadata else []
        overlap = self._shared_scenes(cross)
        if overlap:
            raise ValueError(
                f"{opts.cross_val_metadata}: cross-scene validation holds scenes {overlap} that are also "
                f"in the training pairs; expected scenes the run never trains on"
            )
        # (name, records, data root, metadata path); the last one picks best.pt: cross-scene when there is one
        self.val_sets = [
            (name, recs, root or opts.data_root, path)
            for name, recs, root, path in (
                ("in_scene", in_scene, opts.val_data_root, opts.val_metadata),
                ("cross_scene", cross, opts.cross_val_data_root, opts.cross_val_metadata),
            )
            if recs
        ]
        self.dataset = TrainingItems(PairDataset(opts.data_root, self.train_records, cfg, train=True), cfg)
        self.steps_per_epoch = steps_per_epoch(len(self.dataset), cfg.train.batch_size, self.dist.world_size)
        if self.steps_per_epoch == 0:
            raise ValueError(
                f"{len(self.dataset)} pairs over {self.dist.world_size} processes make no batch of "
                f"{cfg.train.batch_size}"
            )

        self.model = CAI2P(cfg)
        self.pretrained = pretrained_entry(cfg.image)  # the published weights the image encoder starts from
        if self.pretrained and not (opts.resume or opts.init):
            load_pretrained(self.model.image_backbone, cfg.image)
        if cfg.train.freeze_image_encoder:
            freeze_encoder(self.model, cfg)
        self.model = self.model.to(self.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.ExponentialLR(self.optimizer, gamma=cfg.train.lr_decay)
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp and self.amp_dtype == torch.float16)
        self.step, self.epoch, self.step_in_epoch = 0, 0, 0
        self.best = (-1.0, -1.0)  # (RR, IR) of best.pt
        self.skipped = 0  # steps dropped for a non-finite loss or gradient
        self.elapsed = 0.0
        self.last_val: dict[str, dict] | None = None  # {set: metrics} of the latest validation
        self.last_val_step: int | None = None
        self.init_info: dict | None = None  # --init: where the starting weights came from
        if opts.resume:
            self._resume()
        elif opts.init:
            self._init_from(opts.init)
        self.net: torch.nn.Module = self.model
        if self.dist.enabled:
            self.net = torch.nn.parallel.DistributedDataParallel(
                self.model,
                device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=True,
            )
        resume_step = self.step if opts.resume else None
        self.train_log: CsvLog | None = None
        self.val_log: CsvLog | None = None
        if self.dist.is_main:
            self.train_log = CsvLog(
                self.out / "train_log.csv",
                ["step", "epoch", "lr", *[f"loss_{k}" for k in LOSS_KEYS], "seconds", "skipped", "scene"],
                resume_step,
            )
            self.val_log = CsvLog(
                self.out / "val_log.csv", ["step", "epoch", "set", "pairs", *VAL_KEYS, "latency_median_s"], resume_step
            )

    # ----------------------------------------------------------------------------------------- set-up
    def _shared_scenes(self, records: list[dict]) -> list[str]:
        train = {str(r["scene_name"]) for r in self.train_records}
        return sorted({str(r["scene_name"]) for r in records} & train)

    def _seed_everything(self, seed: int) -> None:
        random.seed(seed)
        np.random.seed(seed % 2**32)
        torch.manual_seed(seed)

    def _resume(self) -> None:
        path = self.out / "last.pt"
        payload = self._load_weights(path)
        state = payload.get("training_state")
        if state is None:
            raise ValueError(f"{path} has no training state (optimizer, step); it cannot be resumed")
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.scaler.load_state_dict(state["scaler"])
        self.step, self.epoch, self.step_in_epoch = state["step"], state["epoch"], state["step_in_epoch"]
        self.best, self.skipped, self.elapsed = tuple(state["best"]), state["skipped"], state["elapsed_s"]
        self.last_val, self.last_val_step = state["last_val"], state["last_val_step"]
        self.init_info = payload.get("metadata", {}).get("training", {}).get("init")
        if state["world_size"] == self.dist.world_size:
            _set_rng_state(state["rng"][self.dist.rank] if self.dist.rank < len(state["rng"]) else state["rng"][0])
        if self.dist.is_main:
            print(
                f"resumed {path}: epoch {self.epoch}, step {self.step} ({self.step_in_epoch} into the epoch)",
                file=sys.stderr,
            )

    def _load_weights(self, path, drop_modules: bool = False) -> dict:
        """Load a checkpoint's weights into the model (its architecture must match, or hold the model's
        and more CAA modules with ``drop_modules``); the raw checkpoint."""
        payload = read_checkpoint(path, map_location=self.device)
        load_into_model(
            self.model, payload["state_dict"], payload["config"], self.cfg, source=str(path), drop_modules=drop_modules
        )
        return payload

    def _init_from(self, path: str) -> None:
        """Fine-tuning: the weights of another run, nothing of its training state."""
        payload = self._load_weights(path, self.opts.init_drop_modules)
        meta = payload.get("metadata", {})
        # the provenance of the starting weights goes into every checkpoint of this run
        self.init_info = {
            "path": str(path),
            "training": meta.get("training"),
            "data": meta.get("data"),
            "dropped_modules": dropped_modules(payload["config"], self.cfg),
        }
        if self.dist.is_main:
            print(f"initialised from {path} (step {(meta.get('training') or {}).get('step')})", file=sys.stderr)

    def _loader(self) -> DataLoader:
        skip = self.step_in_epoch * self.cfg.train.batch_size
        groups = [str(r["scene_name"]) for r in self.train_records] if self.opts.scene_balance else None
        sampler = EpochSampler(
            len(self.dataset), self.seed, self.epoch, self.dist.rank, self.dist.world_size, skip, groups
        )
        # its own generator: creating the loader must not draw from the global RNG, or a resumed run's
        # random stream (augmentation, loss sampling) would be shifted against an uninterrupted one
        generator = torch.Generator().manual_seed(self.seed * 7919 + self.epoch * 31 + self.dist.rank)
        return DataLoader(
            self.dataset,
            batch_size=None,
            sampler=sampler,
            num_workers=self.opts.num_workers,
            worker_init_fn=_seed_worker,
            generator=generator,
            pin_memory=self.device.type == "cuda",
        )

    # ----------------------------------------------------------------------------------------- loop
    def train(self) -> dict:
        """Train until ``epochs`` or ``max_steps``; returns a summary. Interrupts save last.pt first."""
        # SIGINT too: a process started in the background (`cmd &`, nohup) inherits SIGINT ignored, and
        # Python then installs no KeyboardInterrupt for it: `kill -INT` would not stop training
        previous = {s: signal.signal(s, _raise_interrupt) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            while self.epoch < self.epochs and not self._done():
                self._train_epoch()
                if self.step_in_epoch >= self.steps_per_epoch:  # a full epoch, not a max-steps stop
                    self._end_epoch()
            self._validate_all_ranks()
            if self.dist.is_main:
                self._draw_curves()
            self._save_last()
        except KeyboardInterrupt:
            self._save_last(collective=False)  # other ranks may be gone: no collective call
            if self.dist.is_main:
                print(
                    f"interrupted: saved {self.out / 'last.pt'} at step {self.step}; continue with --resume",
                    file=sys.stderr,
                )
            raise
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            distributed.teardown(self.dist)
        return {
            "step": self.step,
            "epoch": self.epoch,
            "best_rr": self.best[0],
            "skipped": self.skipped,
            "elapsed_s": self.elapsed,
            "out": str(self.out),
        }

    def _done(self) -> bool:
        return self.opts.max_steps is not None and self.step >= self.opts.max_steps

    def _train_epoch(self) -> None:
        self.model.train()
        loader = self._loader()
        bs = self.cfg.train.batch_size
        bar = tqdm(
            total=self.steps_per_epoch,
            initial=self.step_in_epoch,
            desc=f"epoch {self.epoch + 1}/{self.epochs}",
            disable=not (self.opts.progress and self.dist.is_main),
            dynamic_ncols=True,
        )
        micro, started = [], time.perf_counter()
        for item in loader:
            micro.append(item)
            if len(micro) < bs:
                continue
            losses = self._optimizer_step(micro)
            scenes = "+".join(sorted({item["scene"] for item in micro}))
            micro = []
            seconds = time.perf_counter() - started
            self.elapsed += seconds
            self.step += 1
            self.step_in_epoch += 1
            self._log_step(losses, seconds, scenes)
            bar.update(1)
            bar.set_postfix(loss=f"{losses['total']:.3f}", lr=f"{self._lr():.2e}")
            if self.opts.val_every and self.step % self.opts.val_every == 0:
                self._validate_all_ranks()
            if self.opts.save_every and self.step % self.opts.save_every == 0:
                self._save_last()
            if self._done() or self.step_in_epoch >= self.steps_per_epoch:
                break
            started = time.perf_counter()
        bar.close()

    def _optimizer_step(self, micro: list) -> dict:
        self.optimizer.zero_grad(set_to_none=True)
        totals = {k: 0.0 for k in LOSS_KEYS}
        finite = True
        for i, item in enumerate(micro):
            # DDP (self.dist.enabled) all-reduces the gradients on the last micro-batch only
            ddp = torch.nn.parallel.DistributedDataParallel
            sync = self.net.no_sync() if isinstance(self.net, ddp) and i < len(micro) - 1 else nullcontext()
            with sync:
                losses = self._losses(item)
                total = losses["total"] / len(micro)
                finite &= bool(torch.isfinite(total))
                self.scaler.scale(total).backward()
            for k in LOSS_KEYS:
                if k in losses:
                    totals[k] += float(losses[k].detach()) / len(micro)
        self.scaler.unscale_(self.optimizer)
        finite &= all(torch.isfinite(p.grad).all() for p in self.model.parameters() if p.grad is not None)
        if self.dist.enabled:  # every rank must agree, or their weights drift apart
            flag = torch.tensor([float(finite)], device=self.device)
            torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MIN)
            finite = bool(flag.item())
        if finite:
            self.scaler.step(self.optimizer)
        else:
            self.skipped += 1
        self.scaler.update()
        return totals

    def _losses(self, item) -> dict:
        inputs, gt = inputs_to(item["inputs"], self.device), item["gt"]  # gt stays numpy (CAI2P.loss)
        with torch.autocast(self.device.type, dtype=self.amp_dtype, enabled=self.amp):
            out = self.net(inputs)
            return self.model.loss(out, gt)

    def _lr(self) -> float:
        return self.optimizer.param_groups[0]["lr"]

    def _log_step(self, losses: dict, seconds: float, scenes: str) -> None:
        if self.train_log:
            self.train_log.write(
                {
                    "step": self.step,
                    "epoch": self.epoch + 1,
                    "lr": self._lr(),
                    "seconds": seconds,
                    "skipped": self.skipped,
                    "scene": scenes,
                    **{f"loss_{k}": v for k, v in losses.items()},
                }
            )

    def _end_epoch(self) -> None:
        self._validate_all_ranks()
        self.epoch += 1
        self.step_in_epoch = 0
        self.scheduler.step()
        if self.dist.is_main:
            save_checkpoint(self.out / f"epoch_{self.epoch:03d}.pt", self.model, self.cfg, self._metadata())
        self._save_last()

    # ----------------------------------------------------------------------------------------- validation
    def _validate_all_ranks(self) -> None:
        """Rank 0 validates (once a step at most) while the others wait."""
        if not self.val_sets or self.last_val_step == self.step:
            return
        if self.dist.is_main:
            self._validate()
        self.last_val_step = self.step
        distributed.barrier(self.dist)

    def _validate(self) -> None:
        registrar = Registrar(self.model, self.cfg, device=self.device)
        self.last_val = {}
        for name, all_records, root, _ in self.val_sets:
            records = spread_subset(all_records, self.opts.val_pairs)
            report, _ = evaluate_records(
                registrar, root, records, self.cfg.metric, progress=self.opts.progress, desc=f"validation {name}"
            )
            self.last_val[name] = {k: report["mean"].get(k) for k in VAL_KEYS}
            assert self.val_log is not None  # validation runs on the main process, which keeps the logs
            self.val_log.write(
                {
                    "step": self.step,
                    "epoch": self.epoch + 1,
                    "set": name,
                    "pairs": len(records),
                    **self.last_val[name],
                    "latency_median_s": report["latency_s"]["median"],
                }
            )
        self.model.train()
        self.last_val_step = self.step
        chosen = self.last_val[self._selection_set()]
        score = (float(chosen.get("RR") or 0.0), float(chosen.get("IR") or 0.0))
        if score > self.best:
            self.best = score
            save_checkpoint(self.out / "best.pt", self.model, self.cfg, self._metadata())
        self._draw_curves()

    def _selection_set(self) -> str:
        return self.val_sets[-1][0]

    def _draw_curves(self) -> None:
        training_curves(self.out / "curves.png", self.out / "train_log.csv", self.out / "val_log.csv")

    # ----------------------------------------------------------------------------------------- checkpoints
    def _metadata(self) -> dict:
        return {
            "training": {
                "ablation": ablation_of(self.cfg),
                "step": self.step,
                "epoch": self.epoch,
                "epochs": self.epochs,
                "seed": self.seed,
                "device": str(self.device),
                "device_name": _device_name(self.device),
                "world_size": self.dist.world_size,
                "amp": self.amp,
                "lr": self._lr(),
                "skipped_steps": self.skipped,
                "elapsed_s": round(self.elapsed, 1),
                "options": asdict(self.opts),
                "command": " ".join(sys.argv),
                "init": self.init_info,
                "pretrained": self.pretrained,
            },
            "data": {
                "train": describe_data(self.train_records, self.train_metadata, self.opts.data_root),
                **{name: describe_data(records, path, root) for name, records, root, path in self.val_sets},
            },
            "metrics": {
                "val": self.last_val,
                "val_step": self.last_val_step,
                "val_pairs": {
                    name: min(len(records), self.opts.val_pairs or len(records))
                    for name, records, _, _ in self.val_sets
                },
                "selected_by": self._selection_set() if self.val_sets else None,
                "best_val_rr": self.best[0] if self.best[0] >= 0 else None,
            },
        }

    def _save_last(self, collective: bool = True) -> None:
        rng: list[dict | None] = [_rng_state()]
        if self.dist.enabled and collective:
            gathered: list[dict | None] = [None] * self.dist.world_size
            torch.distributed.all_gather_object(gathered, rng[0])
            rng = gathered
        if not self.dist.is_main:
            return
        state = {
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict(),
            "step": self.step,
            "epoch": self.epoch,
            "step_in_epoch": self.step_in_epoch,
            "best": list(self.best),
            "skipped": self.skipped,
            "elapsed_s": self.elapsed,
            "world_size": self.dist.world_size,
            "rng": rng,
            "last_val": self.last_val,
            "last_val_step": self.last_val_step,
        }
        save_checkpoint(self.out / "last.pt", self.model, self.cfg, self._metadata(), training_state=state)


def _paths(metadata) -> list[str]:
    return [str(metadata)] if isinstance(metadata, (str, Path)) else [str(m) for m in metadata]


def ablation_of(cfg: Config) -> str | None:
    """The ablation row (M1..M8) whose module switches this config has."""
    switches = (cfg.caa.ice, cfg.caa.pce, cfg.caa.cmcf, cfg.gos.enabled)
    return next((row for row, sw in ABLATIONS.items() if sw == switches), None)


def _device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")
