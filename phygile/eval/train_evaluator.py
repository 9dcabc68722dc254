"""Train the contrastive text–motion evaluator (:mod:`phygile.eval.evaluator`) on the train split only.

Data: ``motions.parquet`` gives the motions and captions, the feature dataset's ``clips.parquet`` the split
of every clip (:func:`phygile.features.dataset.assign_split`, so the evaluator never sees a val/test
parent). Every clip goes to the 36-D representation via :func:`representation_from_clip`; clips without
captions are skipped. Input normalization stats = mean / std over all train frames, the std floored at
``min_std`` (0.05: rad for joints, m for the root, a unit-quaternion component). Without the floor (1e-3 until
2026-12-23) the dimensions the procedural library never moves (wrist joints, waist roll, std ≈ 0.002) made the
evaluator blind to anything not drawn from that library: the test clips with a 0.05 rad random offset per joint
scored R@3 0.06 instead of 0.81, and the same clips as the tracker executed them 0.06 (docs/evaluation.md).

One step: ``batch_size`` distinct train clips; for each, a random window (length uniform in
[min_frames, min(T, max_frames)], the whole clip if T <= min_frames), re-canonicalized at its first
frame, paired with one of its captions drawn at random. Symmetric InfoNCE (temperature in the model
config), with pairs of identical caption text or the same parent clip ("<parent>#<k>" sub-clips) removed
from the negatives. AdamW, linear warm-up then cosine decay to 0, gradient clipping.

Checkpoint every ``ckpt_every`` steps (and when stopped by ``max_steps``) to ``out_dir/ckpt.pt``: model,
optimizer, step, torch and numpy RNG states, plus a signature of config + seed + data. A run finds it and
continues from that step, bit-identical on the same machine to an uninterrupted run (a kill loses at most
the steps since the last checkpoint; an unreadable checkpoint is moved aside to ``ckpt.pt.corrupt`` with a
warning and training restarts from step 0). The final frozen model goes to ``out_dir/evaluator.pt`` +
``evaluator.json``; the checkpoint is then removed (``keep_checkpoint`` keeps it).

Reported: R-precision (top 1/2/3, batches of ``r_batch`` = 32 pairs, or the whole split when smaller —
the batch used is reported), MM-Dist and ground-truth diversity on train / val / test, averaged over
``eval_repeats`` random caption draws; the full ground-truth clip of every pair is embedded
(windowed when longer than ``max_frames``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from phygile.core.checkpoint import read_checkpoint
from phygile.core.io import atomic_path
from phygile.core.params import bounded, validate
from phygile.core.progress import progress as progress_bar
from phygile.data.motion import read_motions
from phygile.eval.evaluator import Evaluator, EvaluatorConfig, info_nce, pad_batch, sentence_features
from phygile.eval.metrics import diversity, mm_dist, r_precision
from phygile.eval.representation import canonicalize_representation, representation_from_clip
from phygile.features.dataset import load_clips, parent_id
from phygile.robot.g1 import G1

CKPT = "ckpt.pt"
MODEL = "evaluator.pt"


@dataclass
class TrainEvaluatorConfig:
    """``params.yaml: evaluator`` (the architecture under ``model``). Defaults train in < 2 min on 2 CPU cores."""

    model: EvaluatorConfig = field(default_factory=EvaluatorConfig)
    steps: int = bounded(300, ge=0)
    batch_size: int = bounded(64, ge=2)
    lr: float = bounded(5e-4, gt=0)
    weight_decay: float = bounded(0.01, ge=0)
    warmup_steps: int = bounded(50, ge=0)
    grad_clip: float = bounded(1.0, ge=0)
    min_frames: int = 45  # shortest training window (frames)
    ckpt_every: int = bounded(100, ge=1)
    log_every: int = bounded(50, ge=1)
    eval_repeats: int = bounded(10, ge=1)  # caption draws averaged in the reported R-precision
    r_batch: int = 32  # HumanML3D R-precision batch
    num_threads: int = bounded(2, ge=1)
    # floor of the per-dimension input std (m, quaternion component, rad): a dimension the train split barely
    # moves (wrists, waist roll: std ≈ 0.002) must not turn a few degrees of execution error into tens of σ
    min_std: float = bounded(0.05, gt=0)
    dvclive: bool = False  # log to dvclive/train_evaluator (when dvclive imports)
    keep_checkpoint: bool = False

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> TrainEvaluatorConfig:
        p = dict(p or {})
        model = EvaluatorConfig.from_params(p.pop("model", None))
        validate(cls, p, "evaluator")
        cfg = cls(model=model, **p)
        cfg.validate()
        return cfg

    def validate(self) -> None:
        if not (1 <= self.min_frames <= self.model.max_frames):
            raise ValueError(f"evaluator: min_frames {self.min_frames} must be in [1, max_frames={self.model.max_frames}]")
        if self.steps < 0 or self.batch_size < 2 or self.ckpt_every < 1 or self.log_every < 1:
            raise ValueError("evaluator: need steps >= 0, batch_size >= 2, ckpt_every >= 1, log_every >= 1")


@dataclass
class ClipPool:
    """The clips of one split: full canonical representations and caption indices into ``texts``."""

    ids: list[str]
    reps: list[np.ndarray]
    captions: list[np.ndarray]
    parents: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


@dataclass
class EvalData:
    texts: list[str]
    pools: dict[str, ClipPool]
    skipped_no_caption: int
    skipped_no_split: int
    fps: float


def load_eval_data(motions_path: str | os.PathLike[str], features_dir: str | os.PathLike[str]) -> EvalData:
    """Clips with captions, grouped by the split recorded in ``features_dir/clips.parquet``."""
    index = load_clips(features_dir)
    split_of = dict(zip(index["clip_id"], index["split"], strict=True))
    texts: dict[str, int] = {}
    raw: dict[str, dict[str, list[Any]]] = {}
    no_cap = no_split = 0
    fps: set[float] = set()
    for clip in read_motions(motions_path):
        if clip.clip_id not in split_of:
            no_split += 1
            continue
        caps = list(dict.fromkeys(c.text.strip() for c in clip.captions if c.text.strip()))
        if not caps:
            no_cap += 1
            continue
        fps.add(float(clip.fps))
        d = raw.setdefault(split_of[clip.clip_id], {"ids": [], "reps": [], "caps": [], "parents": []})
        d["ids"].append(clip.clip_id)
        d["reps"].append(representation_from_clip(clip))
        d["caps"].append(np.array([texts.setdefault(t, len(texts)) for t in caps], dtype=np.int64))
        d["parents"].append(parent_id(clip.clip_id))
    if len(fps) > 1:
        raise ValueError(f"{motions_path}: clips at several frame rates {sorted(fps)} (ingest resamples them)")
    parent_code: dict[str, int] = {}
    pools = {
        s: ClipPool(d["ids"], d["reps"], d["caps"],
                    np.array([parent_code.setdefault(p, len(parent_code)) for p in d["parents"]], dtype=np.int64))
        for s, d in raw.items()
    }
    return EvalData(list(texts), pools, no_cap, no_split, fps.pop() if fps else float("nan"))


def representation_stats(reps: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    x = np.concatenate(reps).astype(np.float64)
    return x.mean(0), x.std(0)


def sample_batch(pool: ClipPool, cfg: TrainEvaluatorConfig, rng: np.random.Generator
                 ) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """(windows, caption ids, pool indices) of one training batch (distinct clips)."""
    idx = rng.choice(len(pool), size=min(cfg.batch_size, len(pool)), replace=False)
    windows, caps = [], []
    hi_cap = cfg.model.max_frames
    for i in idx:
        rep = pool.reps[i]
        t = rep.shape[0]
        length = t if t <= cfg.min_frames else int(rng.integers(cfg.min_frames, min(t, hi_cap) + 1))
        s = int(rng.integers(0, t - length + 1))
        windows.append(canonicalize_representation(rep[s : s + length]))
        caps.append(pool.captions[i][int(rng.integers(len(pool.captions[i])))])
    return windows, np.asarray(caps, dtype=np.int64), idx


def lr_at(step: int, cfg: TrainEvaluatorConfig) -> float:
    """Linear warm-up over ``warmup_steps`` then cosine decay to 0 at ``steps`` (step counted from 0)."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    span = max(cfg.steps - cfg.warmup_steps, 1)
    return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(step - cfg.warmup_steps, span) / span))


def evaluate_pool(model: Evaluator, pool: ClipPool, sent: np.ndarray, cfg: TrainEvaluatorConfig,
                  rng: np.random.Generator) -> dict[str, float]:
    """R-precision / MM-Dist (mean over ``eval_repeats`` caption draws) and GT diversity of one split."""
    n = len(pool)
    if n < 2:
        return {"clips": n}
    m_emb = model.embed_motion(pool.reps)
    used = np.unique(np.concatenate(pool.captions))
    t_all = np.zeros((sent.shape[0], model.cfg.d_emb), np.float32)
    t_all[used] = model.embed_text([], sentence_feats=sent[used])
    batch = min(cfg.r_batch, n)
    acc: dict[str, list[float]] = {}
    for _ in range(max(cfg.eval_repeats, 1)):
        cap = np.array([c[int(rng.integers(len(c)))] for c in pool.captions])
        res = r_precision(t_all[cap], m_emb, batch=batch, top_k=(1, 2, 3), rng=rng)
        res["mm_dist"] = mm_dist(t_all[cap], m_emb)
        for k, v in res.items():
            acc.setdefault(k, []).append(v)
    out = {k: float(np.mean(v)) for k, v in acc.items()}
    out.update(diversity=diversity(m_emb, n_pairs=min(300, n), rng=rng), batch=batch, clips=n)
    return out


def _signature(cfg: TrainEvaluatorConfig, seed: int, data: EvalData) -> str:
    train = data.pools["train"]
    blob = json.dumps({"cfg": asdict(cfg), "seed": seed, "ids": train.ids, "texts": data.texts,
                       "frames": [int(r.shape[0]) for r in train.reps]}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _save_ckpt(path: Path, step: int, model: Evaluator, opt: torch.optim.Optimizer, rng: np.random.Generator,
               signature: str, loss_sum: float, loss_n: int) -> None:
    state = {"step": step, "model": model.state_dict(), "optim": opt.state_dict(), "torch_rng": torch.get_rng_state(),
             "np_rng": json.dumps(rng.bit_generator.state), "signature": signature,
             "loss_sum": float(loss_sum), "loss_n": int(loss_n)}
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def train_evaluator(cfg: TrainEvaluatorConfig, robot: G1 | None, motions_path: str | os.PathLike[str],
                    features_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str], seed: int = 0, *,
                    max_steps: int | None = None, progress: bool = True,
                    live_dir: str | os.PathLike[str] = "dvclive/train_evaluator") -> dict[str, Any]:
    """Train (or resume) the evaluator; returns a metrics dict (see module docstring).

    ``robot`` is unused by the clip path (kept for the stage interface: the representation needs no FK).
    ``max_steps`` stops after that global step with only the checkpoint written (simulates a kill;
    ``{"stopped_at": step}`` is returned). Deterministic for a seed on one machine and thread count.
    """
    del robot
    cfg.validate()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = out_dir / CKPT
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.num_threads)
    live = None
    try:
        data = load_eval_data(motions_path, features_dir)
        train = data.pools.get("train")
        if train is None or len(train) < 2:
            raise ValueError(f"evaluator: need >= 2 captioned train clips, got {0 if train is None else len(train)}")
        sig = _signature(cfg, seed, data)
        sent = sentence_features(data.texts, cfg.model.text_encoder)
        torch.manual_seed(seed)
        model = Evaluator(cfg.model)  # initialized from the seed (after the encoder load, which may use RNG)
        model.set_stats(*representation_stats(train.reps), min_std=cfg.min_std)
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        rng = np.random.default_rng(seed)
        step, loss_sum, loss_n = 0, 0.0, 0
        ck = read_checkpoint(ckpt_path)
        if ck is not None and ck.get("signature") != sig:
            print(f"evaluator: ignoring {ckpt_path} (made with another config / seed / dataset); training afresh")
            ck = None
        if ck is not None:
            model.load_state_dict(ck["model"])
            opt.load_state_dict(ck["optim"])
            torch.set_rng_state(ck["torch_rng"])
            rng.bit_generator.state = json.loads(ck["np_rng"])
            step, loss_sum, loss_n = int(ck["step"]), float(ck["loss_sum"]), int(ck["loss_n"])
        start = step
        stop = cfg.steps if max_steps is None else min(cfg.steps, max_steps)
        sent_t = torch.from_numpy(sent)
        parents_t = torch.from_numpy(train.parents)
        if cfg.dvclive:
            try:
                from dvclive import Live

                live = Live(str(live_dir), resume=start > 0, save_dvc_exp=False, dvcyaml=None)
            except Exception:  # optional: never fail training over logging
                live = None
        history: list[tuple[int, float]] = []
        bar = progress_bar(total=cfg.steps, initial=start, desc="train_evaluator", disable=not progress)
        t0 = time.perf_counter()
        model.train()
        while step < stop:
            windows, caps, idx = sample_batch(train, cfg, rng)
            x, mask = pad_batch(windows, cfg.model.max_frames)
            caps_t = torch.from_numpy(caps)
            par = parents_t[torch.from_numpy(idx)]
            same = (caps_t[:, None] == caps_t[None]) | (par[:, None] == par[None])
            for g in opt.param_groups:
                g["lr"] = lr_at(step, cfg)
            loss = info_nce(model.motion(x, mask), model.text(sent_t[caps_t]), cfg.model.temperature, same)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            step += 1
            loss_sum += float(loss.detach())
            loss_n += 1
            bar.update(1)
            if step % cfg.log_every == 0 or step == cfg.steps:
                mean_loss = loss_sum / loss_n
                history.append((step, mean_loss))
                bar.set_postfix(loss=f"{mean_loss:.3f}", refresh=False)
                if live is not None:
                    live.step = step
                    live.log_metric("train/loss", mean_loss)
                    live.log_metric("train/lr", lr_at(step - 1, cfg))
                    live.next_step()  # writes the summary / plots now (its own step counter is overridden)
                loss_sum, loss_n = 0.0, 0
            if step % cfg.ckpt_every == 0 or step == stop:
                _save_ckpt(ckpt_path, step, model, opt, rng, sig, loss_sum, loss_n)
        bar.close()
        seconds = time.perf_counter() - t0
        if step < cfg.steps:
            return {"stopped_at": step, "resumed_from": start, "train_seconds": seconds}

        model.freeze()
        eval_rng = np.random.default_rng([seed, 1])
        metrics: dict[str, Any] = {
            "steps": cfg.steps, "resumed_from": start, "train_seconds": round(seconds, 2),
            "steps_per_second": round((step - start) / seconds, 2) if step > start and seconds > 0 else None,
            "final_loss": history[-1][1] if history else None,
            "train_clips": len(train), "texts": len(data.texts), "fps": data.fps,
            "skipped_no_caption": data.skipped_no_caption, "skipped_no_split": data.skipped_no_split,
            "parameters": sum(p.numel() for p in model.parameters()),
        }
        for split in ("train", "val", "test"):
            if split in data.pools:
                metrics[split] = evaluate_pool(model, data.pools[split], sent, cfg, eval_rng)
        if live is not None:
            live.step = cfg.steps
            for split in ("val", "test"):
                for k in ("top1", "top3", "mm_dist"):
                    if k in metrics.get(split, {}):
                        live.log_metric(f"{split}/{k}", metrics[split][k], plot=False)
        meta = {"seed": seed, "train": asdict(cfg) | {"model": None}, "signature": sig,
                "val": metrics.get("val"), "test": metrics.get("test"), "train_clips": len(train)}
        model.save(out_dir / MODEL, meta=meta)
        if not cfg.keep_checkpoint:
            ckpt_path.unlink(missing_ok=True)
        return metrics
    finally:
        torch.set_num_threads(threads)
        if live is not None:
            try:
                live.end()
            except Exception:
                pass
