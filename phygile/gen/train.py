"""Stage ``train_diffusion``: train the text-to-motion generator on the 262-D feature dataset.

AdamW with linear warm-up, gradient clipping, ASFO-weighted sampling with rarity mirroring
(:mod:`phygile.gen.data`), checkpoints every ``ckpt_every`` steps (model, optimizer, step, RNG state) from
which a killed run resumes with no lost step beyond the last checkpoint (only a checkpoint of the same params
and the same input bytes: features, motions, stats, ASFO, labels), dvclive curves, and a final
``generator.pt`` (state dict, loaded with ``weights_only=True``) + ``generator.json`` (configs, encoder,
feature stats) that :mod:`phygile.gen.inference` reads.

``device`` puts the model and its batches on a GPU; under ``torchrun`` (issue #13) every rank draws its own
batches (seed + rank), starts from rank 0's weights, averages the gradients over the ranks before each step
(so the ranks stay identical: ``batch_size`` is per rank), and rank 0 alone writes checkpoints, curves and
the generator (:mod:`phygile.core.distributed`).
"""

from __future__ import annotations

import copy
import json
import math
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from phygile.core.checkpoint import (
    config_signature,
    content_digest,
    load_checkpoint,
    restore_rng,
    rng_state,
    save_checkpoint,
)
from phygile.core.distributed import Ranks, average_gradients, broadcast_parameters, init_process_group
from phygile.core.io import atomic_path, truncate_curves, write_json
from phygile.core.params import bounded, from_params
from phygile.core.progress import progress as progress_bar
from phygile.core.text_encoder import cached_encoder
from phygile.features.dataset import load_clips
from phygile.features.stats import FeatureStats
from phygile.gen.config import GenConfig
from phygile.gen.data import MotionTextData
from phygile.gen.sampler import Generator


@dataclass
class TrainConfig:
    steps: int = bounded(3000, ge=0)
    batch_size: int = bounded(32, ge=1)
    lr: float = bounded(2e-4, gt=0)
    weight_decay: float = bounded(0.0, ge=0)
    warmup: int = bounded(100, ge=0)
    grad_clip: float = bounded(1.0, gt=0)
    max_frames: int = bounded(120, ge=2)  # 4 s at 30 fps
    min_frames: int = bounded(16, ge=2)
    mirror: bool = True  # ASFO rarity mirroring
    side_canonical: bool = True  # right-only captions trained as their left mirror (phygile.gen.sides)
    ckpt_every: int = bounded(500, ge=1)
    log_every: int = bounded(50, ge=1)
    val_every: int = bounded(500, ge=1)
    seed: int = 0
    threads: int = bounded(2, ge=1)
    encoder: str | None = None  # null = bundled MiniLM
    ema_decay: float | None = bounded(None, ge=0, lt=1)  # EMA of the weights that are shipped and validated (null: off)
    device: str = "cpu"  # "cuda": the model and its batches on the GPU (under torchrun: cuda:<local rank>)

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> TrainConfig:
        return from_params(cls, p, "train_diffusion")


RESUMABLE_FIELDS = ("steps", "ckpt_every", "log_every", "val_every", "device")


@dataclass
class Paths:
    features: Path
    motions: Path
    stats: Path
    asfo: Path | None
    difficulty: Path | None
    out: Path
    live: Path | None = None


class WeightEMA:
    """Exponential moving average of a model's weights (Polyak averaging, as diffusion models ship them).

    After update n (1-based) every floating-point parameter and buffer is θ̄ ← d_n θ̄ + (1 − d_n) θ with
    d_n = min(decay, (1 + n) / (10 + n)): the warm-up keeps the first updates from weighting the random
    initialization for thousands of steps. ``model`` is the averaged copy (eval mode).
    """

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.decay, self.updates = decay, 0
        dst = self.model.state_dict()
        self._floats = [k for k, v in dst.items() if v.is_floating_point()]
        self._others = [k for k, v in dst.items() if not v.is_floating_point()]

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        src, dst = model.state_dict(), self.model.state_dict()
        torch._foreach_lerp_([dst[k] for k in self._floats], [src[k] for k in self._floats], 1.0 - d)
        for k in self._others:
            dst[k].copy_(src[k])

    def state_dict(self) -> dict[str, Any]:
        return {"model": self.model.state_dict(), "updates": self.updates}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.updates = int(state["updates"])


def warmup_lr(step: int, lr: float, warmup: int) -> float:
    """Learning rate of optimizer step ``step``: linear warm-up over ``warmup`` steps to ``lr``, then constant."""
    return lr * min(1.0, (step + 1) / max(warmup, 1))


def validation_batch(features: Path, motions: Path, stats: FeatureStats, encoder: Any, difficulty: Path | None,
                     tcfg: TrainConfig) -> dict[str, torch.Tensor] | None:
    """A fixed batch of the val split (seeded draw; None without a usable val clip)."""
    try:
        val = MotionTextData(features, "val", motions, stats, encoder, None, difficulty, tcfg.min_frames,
                             mirror=False, side_canonical=tcfg.side_canonical)
    except ValueError:
        return None
    return val.sample_batch(np.random.default_rng(12345), min(64, 4 * len(val)), tcfg.max_frames)


def train_step(model: Generator, opt: torch.optim.Optimizer, params: list[torch.nn.Parameter],
               batch: dict[str, torch.Tensor], lr: float, grad_clip: float) -> dict[str, float]:
    """One optimizer step on the denoising loss of ``batch`` (gradients averaged over torchrun ranks, clipped)."""
    for group in opt.param_groups:
        group["lr"] = lr
    loss, logs = model.training_loss(batch["x0"], batch["frame_mask"], batch["token_emb"], batch["token_mask"])
    opt.zero_grad(set_to_none=True)
    loss.backward()
    average_gradients(params)  # under torchrun: the mean gradient of all ranks' batches (no-op otherwise)
    torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
    opt.step()
    return logs


@torch.no_grad()
def validation_loss(model: Generator, batch: dict[str, torch.Tensor], seed: int) -> float:
    """x0 MSE on a fixed validation batch, with timesteps/noise from a freshly seeded generator."""
    was_training = model.training
    model.eval()
    g = torch.Generator().manual_seed(seed)
    _, logs = model.training_loss(batch["x0"], batch["frame_mask"], batch["token_emb"], batch["token_mask"], g)
    model.train(was_training)
    return logs["x0_mse"]


def train_generator(tcfg: TrainConfig, gcfg: GenConfig, paths: Paths, progress: bool = True) -> dict[str, Any]:
    """Train (or resume) and write ``generator.pt`` / ``generator.json`` into ``paths.out``."""
    torch.set_num_threads(tcfg.threads)
    ranks = Ranks.from_env()
    device = ranks.device(tcfg.device)
    init_process_group(ranks, device)
    torch.manual_seed(tcfg.seed)
    rng = np.random.default_rng(tcfg.seed + ranks.rank)
    stats = FeatureStats.load(paths.stats)
    encoder = cached_encoder(tcfg.encoder)
    if encoder.dim != gcfg.enc_dim:
        raise ValueError(f"text encoder hidden size {encoder.dim} != train_diffusion.model.enc_dim {gcfg.enc_dim}")
    data = MotionTextData(paths.features, "train", paths.motions, stats, encoder, paths.asfo, paths.difficulty,
                          tcfg.min_frames, tcfg.mirror, tcfg.side_canonical)
    val_batch = validation_batch(paths.features, paths.motions, stats, encoder, paths.difficulty, tcfg)
    model = Generator(gcfg).to(device)
    if ranks.distributed:
        broadcast_parameters(model)  # identical starting weights on every rank (a resume then loads the same state)
    ema = WeightEMA(model, tcfg.ema_decay) if tcfg.ema_decay else None
    opt = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
    params = list(model.parameters())
    # what shapes the optimisation trajectory (params and the bytes of every input the data are read from);
    # the step budget and logging cadence may change on resume
    data_files = [*sorted(Path(paths.features).glob("*.parquet")), paths.motions, paths.stats, paths.asfo,
                  paths.difficulty]
    sig = config_signature({k: v for k, v in asdict(tcfg).items() if k not in RESUMABLE_FIELDS}, gcfg,
                           {"data": content_digest(*data_files)})
    paths.out.mkdir(parents=True, exist_ok=True)
    ckpt_path = paths.out / "ckpt.pt"
    start = 0
    logs: dict[str, float] = {}
    val_loss = math.nan
    state = load_checkpoint(ckpt_path, sig)
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        if ema is not None:
            ema.load_state_dict(state["ema"])
        start = int(state["step"])
        logs = {k: float(v) for k, v in state.get("logs", {}).items()}
        val_loss = float(state.get("val_x0_mse", math.nan))  # the curve repeats it until the next validation
        if ranks.is_main:  # an exact resume; the saved RNG is rank 0's, the other ranks draw anew
            restore_rng(rng, state["numpy_rng"])
            torch.set_rng_state(state["torch_rng"])
        else:
            rng = np.random.default_rng(tcfg.seed + ranks.rank + start)
    if ranks.distributed:
        torch.manual_seed(tcfg.seed + ranks.rank + start)  # each rank its own timesteps and noise
    if paths.live is not None and start > 0 and ranks.is_main:
        truncate_curves(paths.live, start)
    live = live_logger(paths.live, resume=start > 0) if ranks.is_main else None
    model.train()
    history: list[dict[str, float]] = []
    bar = progress_bar(range(start, tcfg.steps), desc=f"train_diffusion ({'TP-MoE' if gcfg.moe_enabled else 'no TP-MoE'})",
                       disable=not (progress and ranks.is_main), initial=start, total=tcfg.steps)
    if val_batch is not None and device != "cpu":
        val_batch = {k: v.to(device) for k, v in val_batch.items()}
    shipped = model if ema is None else ema.model  # what is validated and written as generator.pt
    for step in bar:
        batch = data.sample_batch(rng, tcfg.batch_size, tcfg.max_frames)
        if device != "cpu":
            batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
        logs = train_step(model, opt, params, batch, warmup_lr(step, tcfg.lr, tcfg.warmup), tcfg.grad_clip)
        if ema is not None:
            ema.update(model)
        done = step + 1
        if not ranks.is_main:
            continue
        if val_batch is not None and (done % tcfg.val_every == 0 or done == tcfg.steps):
            val_loss = validation_loss(shipped, val_batch, tcfg.seed)
        if done % tcfg.log_every == 0 or done == tcfg.steps:
            row = {**logs, "val_x0_mse": val_loss, "lr": warmup_lr(step, tcfg.lr, tcfg.warmup)}
            history.append({"step": done, **row})
            bar.set_postfix(loss=f"{logs['loss']:.4f}", val=f"{val_loss:.4f}", refresh=False)
            if live is not None:
                live.step = done
                for k, v in row.items():
                    if not math.isnan(v):
                        live.log_metric(f"train_diffusion/{k}", v)
        if done % tcfg.ckpt_every == 0 or done == tcfg.steps:
            save_checkpoint(ckpt_path, {"signature": sig, "step": done, "model": model.state_dict(),
                                        "optimizer": opt.state_dict(), "numpy_rng": rng_state(rng),
                                        "torch_rng": torch.get_rng_state(), "logs": dict(logs),
                                        "val_x0_mse": val_loss, **({"ema": ema.state_dict()} if ema else {})})
    if val_batch is not None and ranks.is_main:
        val_loss = validation_loss(shipped, val_batch, tcfg.seed)  # of the final model, also when nothing was left to run
    if live is not None:
        # nothing ran in this call: leave the final figures in the live folder unless it already has them
        if start >= tcfg.steps and live.summary.get("step") != tcfg.steps:
            live.step = tcfg.steps
            for k, v in {**logs, "val_x0_mse": val_loss}.items():
                if not math.isnan(v):
                    live.log_metric(f"train_diffusion/{k}", v)
        live.end()
    fps = float(load_clips(paths.features)["fps"].iloc[0])
    if ranks.is_main:
        save_generator(paths.out, shipped, gcfg, tcfg, paths.stats, fps)
    return {"steps": tcfg.steps, "resumed_from": start, "train_clips": len(data),
            "final_loss": logs.get("loss"), "final_x0_mse": logs.get("x0_mse"),
            "val_x0_mse": None if math.isnan(val_loss) else val_loss, "parameters": sum(p.numel() for p in model.parameters()),
            "moe_enabled": gcfg.moe_enabled}


def live_logger(path: Path | None, resume: bool) -> Any:
    if path is None:
        return None
    from dvclive import Live

    return Live(dir=str(path), resume=resume, save_dvc_exp=False, dvcyaml=None)


def save_generator(out: Path, model: Generator, gcfg: GenConfig, tcfg: TrainConfig, stats: Path, fps: float,
                   extra: dict[str, Any] | None = None) -> None:
    with atomic_path(out / "generator.pt") as tmp:
        state = model.state_dict()
        if any(v.device.type != "cpu" for v in state.values()):  # device-free: loads anywhere
            meta = getattr(state, "_metadata", None)
            state = type(state)((k, v.cpu()) for k, v in state.items())
            state._metadata = meta  # type: ignore[attr-defined]
        torch.save(state, tmp)
    with atomic_path(out / "feature_stats.json") as tmp:
        shutil.copyfile(stats, tmp)
    write_json(out / "generator.json",
               {"model": asdict(gcfg), "train": asdict(tcfg), "fps": fps, "format": "phygile-gen/1", **(extra or {})})


def load_generator(model_dir: str | Path) -> tuple[Generator, FeatureStats, dict[str, Any]]:
    """(model in eval mode, its feature stats, its json) from a ``train_diffusion`` output folder."""
    model_dir = Path(model_dir)
    meta = json.loads((model_dir / "generator.json").read_text())
    model = Generator(GenConfig(**meta["model"]))
    model.load_state_dict(torch.load(model_dir / "generator.pt", map_location="cpu", weights_only=True))
    model.eval()
    return model, FeatureStats.load(model_dir / "feature_stats.json"), meta
