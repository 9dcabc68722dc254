"""Stage ``finetune_gen``: fine-tuning the generator on the motions the tracker executed (issue #11, item 3b).

How the paper is read here. Its Methods section fine-tunes the *tracker* on prefix-conditioned closed-loop
rollouts "while keeping the diffusion generator frozen" (stage ``finetune_gmt``), and its generation table's
*Ours [Fine-tuned]* row is the output of that loop. The paper does not train the generator on what was
executed; this stage is that extension, off the paper's main path (rejection-sampling fine-tuning, as in
RAFT / expert iteration): the generate–simulate–select loop is the filter, the simulator's executed motion is
the target. ``rounds`` times:

1. **collect**: ``prompts`` training captions (a fresh seeded draw each round; captions of clips the ``label``
   stage excluded are left out, as ``train_diffusion`` leaves those clips out) go through
   :func:`phygile.finetune.horizon.perform` with the *current* generator and the fine-tuned tracker (frozen);
   kept: the prompts executed to the end (``keep: executed``), or also what was executed before a failure when
   it holds ≥ ``min_generated_s`` of generated motion (``keep: partial``). A kept motion is what the simulated
   robot did — the standing start and every accepted continuation — resampled to the generator's rate and
   turned into 262-D features (:func:`phygile.features.extract.extract_features`), captioned with its prompt.
2. **train**: ``steps`` AdamW steps on the generator's own denoising loss (:func:`phygile.gen.train.train_step`)
   over batches that draw a window from the kept motions of every round so far with probability
   ``executed_share`` and from the original train split (ASFO-weighted, mirrored, as in ``train_diffusion``)
   otherwise — the replay that keeps the text alignment of the captions never executed. The optimizer's moments
   carry over from round to round; the linear warm-up restarts with each round's new data.

Checkpoints (``ckpt.pt``, atomic, overwritten): after each round's collection and every ``ckpt_every`` steps;
model, optimizer, random states and the kept motions; a killed run resumes where it stopped when its
signature (every setting and the bytes of every input) is unchanged. While no round has kept a motion
nothing is trained (the round's record says ``trained_steps: 0``, and a warning is logged); a round that keeps
nothing after earlier ones did trains on theirs. Outputs: the generator in ``train_diffusion``'s format (``generator.json``
records ``finetuned_from``), ``executed.parquet`` (the kept motions, 50 Hz, world frame, captioned; the
motion-record format), dvclive curves and per-round metrics (executed share, kept clips, losses, the val
split's x0 MSE before and after: the forgetting check).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, replace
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
from phygile.core.io import truncate_curves
from phygile.core.params import bounded, from_params
from phygile.core.progress import progress
from phygile.data.ingest import resample
from phygile.data.motion import Caption, MotionClip, write_motions
from phygile.features.extract import FeatureConfig, extract_features
from phygile.finetune.execute import Tracker
from phygile.finetune.horizon import Performance, PerformConfig, perform
from phygile.finetune.tracker import train_captions
from phygile.gen.data import MotionTextData, excluded_clips
from phygile.gen.inference import TextToMotion
from phygile.gen.train import (
    TrainConfig,
    live_logger,
    save_generator,
    train_step,
    validation_batch,
    validation_loss,
    warmup_lr,
)
from phygile.gmt.config import GMTConfig
from phygile.robot.g1 import G1

log = logging.getLogger(__name__)
KEEP = ("executed", "partial")


@dataclass
class FinetuneGenConfig:
    """``params.yaml: finetune_gen``."""

    rounds: int = bounded(1, ge=0)  # collect → train rounds
    prompts: int = bounded(48, ge=1)  # training captions rolled out per round
    seconds: float = bounded(3.0, gt=0)  # length requested of each rollout (after the standing start)
    keep: str = bounded("executed", choices=KEEP)  # executed: prompts executed to the end; partial: also part-executed
    min_generated_s: float = bounded(1.0, ge=0)  # keep: partial — generated seconds executed before the failure
    steps: int = bounded(100, ge=0)  # optimizer steps per round
    batch_size: int = bounded(32, ge=1)
    lr: float = bounded(1e-4, gt=0)
    warmup: int = bounded(20, ge=0)
    executed_share: float = bounded(0.2, gt=0, lt=1)  # draw probability of the kept motions (the rest: replay)
    ckpt_every: int = bounded(50, ge=1)
    log_every: int = bounded(10, ge=1)
    seed: int = 0
    threads: int = bounded(2, ge=1)

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> FinetuneGenConfig:
        return from_params(cls, p, "finetune_gen")


@dataclass
class Kept:
    """The kept executed motions of the rounds so far (what the checkpoint carries)."""

    features: list[np.ndarray]  # (T_i, 262) raw, at the generator's rate
    qpos: list[np.ndarray]  # (S_i, 36) executed, 50 Hz, world
    texts: list[str]
    rounds: list[int]

    def state(self) -> dict[str, Any]:
        return {"features": [torch.from_numpy(f) for f in self.features],
                "qpos": [torch.from_numpy(q) for q in self.qpos], "texts": list(self.texts), "rounds": list(self.rounds)}

    @classmethod
    def from_state(cls, s: dict[str, Any] | None) -> Kept:
        s = s or {}
        return cls([f.numpy() for f in s.get("features", [])], [q.numpy() for q in s.get("qpos", [])],
                    list(s.get("texts", [])), [int(r) for r in s.get("rounds", [])])


def kept_motion(p: Performance, cfg: FinetuneGenConfig) -> MotionClip | None:
    """The executed motion of a prompt if it is kept (see the module docstring), else None."""
    if p.success or (cfg.keep == "partial" and p.generated_executed_s >= cfg.min_generated_s - 1e-9):
        return p.executed
    return None


def _finite(v: float | None) -> float | None:
    """A loss for the metrics JSON (strict: no NaN / inf), None when there is none."""
    return None if v is None or not math.isfinite(v) else float(v)


def finetune_generator(cfg: FinetuneGenConfig, perform_cfg: PerformConfig, feature_cfg: FeatureConfig,
                       gmt_cfg: GMTConfig, robot: G1, generator_dir: str | Path, policy: str | Path,
                       motions: str | Path, difficulty: str | Path, asfo: str | Path | None, features_dir: str | Path,
                       out_dir: str | Path, live_dir: str | Path | None = None, progress_bar: bool = True) -> dict[str, Any]:
    """Fine-tune the generator in ``generator_dir`` (see the module docstring); returns the metrics."""
    torch.set_num_threads(cfg.threads)
    out, generator_dir = Path(out_dir), Path(generator_dir)
    gen = TextToMotion(generator_dir)
    model, stats = gen.model, gen.stats
    tcfg = TrainConfig(**gen.meta["train"])
    if abs(feature_cfg.fps - gen.fps) > 1e-9:
        raise ValueError(f"params features.fps {feature_cfg.fps} != the generator's {gen.fps} ({generator_dir})")
    tracker = Tracker(robot, policy, gmt_cfg, nthread=perform_cfg.nthread)
    captions = train_captions(motions, features_dir, excluded_clips(Path(difficulty)))
    if not captions:
        raise ValueError(f"{motions}: no captioned train clips to roll out")
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=tcfg.weight_decay)
    params = list(model.parameters())
    data_files = [*sorted(Path(features_dir).glob("*.parquet")), motions, difficulty, asfo]
    skip_cfg = {k: v for k, v in asdict(cfg).items() if k not in ("ckpt_every", "log_every")}
    sig = config_signature(skip_cfg, {k: v for k, v in asdict(perform_cfg).items() if k != "nthread"},
                           asdict(feature_cfg), asdict(gmt_cfg),
                           {"generator": content_digest(*(f for f in sorted(generator_dir.glob("*"))
                                                          if f.is_file() and f.name != "ckpt.pt")),
                            "policy": content_digest(policy), "data": content_digest(*data_files)})
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "ckpt.pt"
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    kept, history, collected, step = Kept([], [], [], []), [], 0, cfg.steps
    val_batch = validation_batch(Path(features_dir), Path(motions), stats, gen.encoder, Path(difficulty), tcfg)
    val_before = validation_loss(model, val_batch, tcfg.seed) if val_batch is not None else math.nan
    state = load_checkpoint(ckpt_path, sig)
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        restore_rng(rng, state["numpy_rng"])
        torch.set_rng_state(state["torch_rng"])
        kept, history = Kept.from_state(state["kept"]), list(state["history"])
        collected, step = int(state["collected"]), int(state["step"])
    resumed = collected > 0

    def save(collected: int, step: int) -> None:
        save_checkpoint(ckpt_path, {"signature": sig, "collected": collected, "step": step,
                                    "model": model.state_dict(), "optimizer": opt.state_dict(),
                                    "numpy_rng": rng_state(rng), "torch_rng": torch.get_rng_state(),
                                    "kept": kept.state(), "history": history})

    draws = [np.random.default_rng([cfg.seed, r]).permutation(len(captions))[: cfg.prompts] for r in range(cfg.rounds)]
    if live_dir is not None and resumed:
        truncate_curves(live_dir, (collected - 1) * cfg.steps + step)
    live = live_logger(None if live_dir is None else Path(live_dir), resume=resumed)
    bar = progress(desc="finetune_gen", total=cfg.rounds * (cfg.steps + 1), unit="step", disable=not progress_bar,
                   initial=collected + max(0, collected - 1) * cfg.steps + (step if collected else 0))
    t0 = time.perf_counter()
    logs: dict[str, float] = {}
    try:
        while collected < cfg.rounds or step < cfg.steps:
            if step >= cfg.steps:  # the previous round is done: collect the next one's executed motions
                r = collected
                model.eval()
                texts = [captions[i] for i in draws[r]]
                res = perform(gen, tracker, texts, cfg.seconds, replace(perform_cfg, seed=cfg.seed * 1000 + r))
                n_before = len(kept.texts)
                for p in res:
                    clip = kept_motion(p, cfg)
                    if clip is None:
                        continue
                    x = extract_features(robot, resample(clip, gen.fps), feature_cfg).astype(np.float32)
                    if len(x) < tcfg.min_frames:
                        continue
                    kept.features.append(x)
                    kept.qpos.append(clip.qpos)
                    kept.texts.append(p.text)
                    kept.rounds.append(r)
                n_new = len(kept.texts) - n_before
                history.append({"round": r, "prompts": len(res), "executed": float(np.mean([p.success for p in res])),
                                "kept_clips": n_new, "kept_s": float(sum(len(f) for f in kept.features[n_before:])
                                                                     / gen.fps),
                                "trained_steps": cfg.steps if kept.texts else 0})
                if not n_new:
                    log.warning("finetune_gen: round %d kept no executed motion of %d prompts%s", r, len(res),
                                "" if kept.texts else "; nothing to train on yet")
                collected, step = r + 1, 0 if kept.texts else cfg.steps
                save(collected, step)
                bar.update(1 if kept.texts else cfg.steps + 1)
                continue
            data = MotionTextData(Path(features_dir), "train", Path(motions), stats, gen.encoder,
                                  None if asfo is None else Path(asfo), Path(difficulty),
                                  tcfg.min_frames, tcfg.mirror, tcfg.side_canonical,
                                  extra=list(zip(kept.features, kept.texts, strict=True)),
                                  extra_share=cfg.executed_share)
            model.train()
            while step < cfg.steps:
                batch = data.sample_batch(rng, cfg.batch_size, tcfg.max_frames)
                logs = train_step(model, opt, params, batch, warmup_lr(step, cfg.lr, cfg.warmup), tcfg.grad_clip)
                step += 1
                done = (collected - 1) * cfg.steps + step
                if live is not None and (step % cfg.log_every == 0 or step == cfg.steps):
                    live.step = done
                    for k, v in logs.items():
                        live.log_metric(f"finetune_gen/{k}", v)
                if step % cfg.ckpt_every == 0 or step == cfg.steps:
                    if step == cfg.steps:
                        history[-1]["final_loss"] = _finite(logs.get("loss"))
                    save(collected, step)
                bar.update(1)
                bar.set_postfix(loss=f"{logs.get('loss', math.nan):.4f}", kept=len(kept.texts), refresh=False)
            model.eval()
    finally:
        bar.close()
    model.eval()
    val_after = validation_loss(model, val_batch, tcfg.seed) if val_batch is not None else math.nan
    if live is not None:
        live.end()
    extra = {"finetuned_from": str(generator_dir), "finetune_gen": asdict(cfg), "executed_clips": len(kept.texts)}
    save_generator(out, model, model.cfg, tcfg, generator_dir / "feature_stats.json", gen.fps, extra=extra)
    write_motions(out / "executed.parquet",
                  [MotionClip(f"r{r}_{k}", tracker.gmt_cfg.motion.fps, q[:, :3], q[:, 3:7], q[:, 7:],
                              "phygile finetune_gen", [Caption(t)])
                   for k, (q, t, r) in enumerate(zip(kept.qpos, kept.texts, kept.rounds, strict=True))])
    return {"rounds": history, "executed_clips": len(kept.texts), "captions": len(captions),
            "val_x0_mse_before": _finite(val_before), "val_x0_mse_after": _finite(val_after),
            "resumed": resumed, "run_time_s": time.perf_counter() - t0}

