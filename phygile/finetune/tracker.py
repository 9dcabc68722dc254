"""Stage ``finetune_gmt``: PPO fine-tuning of the trained GMT on prefix-conditioned closed-loop rollouts.

Paper, Methods "Closed-Loop Refinement and Diffusion Fine-tuning": "we perform progressive fine-tuning after
our pretrained GMT by iteratively applying PPO updates to the GMT policy on prefix-conditioned closed-loop
rollouts, while keeping the diffusion generator frozen". Here, ``rounds`` times:

1. **rollouts**: ``prompts`` training captions (a fresh seeded draw each round) go through the receding-horizon
   generate–simulate–select loop (:func:`phygile.finetune.horizon.perform`) with the *current* tracker and
   the frozen generator; each prompt contributes its reference — the standing start, the accepted
   continuations and the best candidate of the segment it failed on (:meth:`Performance.training_reference`);
2. **PPO**: ``iterations`` iterations (rsl-rl, the ``train_gmt`` PPO and network settings) on a library of
   these references, the standing reference and the original training clips, sampled with the shares
   ``generated_share`` / ``stand_share`` / the rest (clip ∝ duration within each group).

The first round starts from the trained tracker's last checkpoint (actor, critic, optimizer, observation
normalizers). Each round ends with a checkpoint ``round_<r>.pt`` (atomic, run state included, signature of
every setting and input); a killed run resumes after its last finished round. Output ``policy.pt`` (same
format as ``train_gmt``'s), dvclive curves, metrics per round (rollout success, tries, MPJPE; PPO's last
reward / episode length).
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from phygile.core.checkpoint import config_signature, content_digest, save_checkpoint
from phygile.core.io import write_json
from phygile.core.params import bounded, from_params
from phygile.core.progress import progress
from phygile.data.motion import MotionClip, read_captions_only, read_motions
from phygile.features.dataset import load_split
from phygile.finetune.execute import Tracker
from phygile.finetune.horizon import PerformConfig, perform
from phygile.gen.inference import TextToMotion
from phygile.gmt.config import GMTConfig
from phygile.gmt.env import TrackingEnv
from phygile.gmt.motion_lib import MotionLibrary, UniformSampler, standing_clip
from phygile.gmt.resume import latest_checkpoint, restore_run_state, run_state, set_aside
from phygile.gmt.train import (
    GMTTrainConfig,
    MetricsWriter,
    ResumableRunner,
    action_meta,
    actor_route_width,
    resolve_action_scale,
    restart_episodes,
    runner_config,
    save_policy,
    select_clip_ids,
)
from phygile.robot.g1 import G1
from phygile.sim.randomization import DomainRandConfig

log = logging.getLogger(__name__)
#: part of the run signature: 2 = runs seeded with ``finetune_gmt.seed`` (round checkpoints of format 1 are set aside)
RESUME_FORMAT = 3  # 3: exact group shares (UniformSampler.set_group_shares)


@dataclass
class FinetuneGMTConfig:
    """``params.yaml: finetune_gmt``."""

    rounds: int = bounded(3, ge=0)  # rollout → PPO rounds
    iterations: int = bounded(120, ge=0)  # PPO iterations per round
    prompts: int = bounded(24, ge=1)  # training captions rolled out per round
    seconds: float = bounded(3.0, gt=0)  # length requested of each rollout (after the standing start)
    generated_share: float = bounded(0.5, ge=0, le=1)  # sampling share of the rollout references
    stand_share: float = bounded(0.25, ge=0, le=1)  # sampling share of the standing reference
    stand_s: float = bounded(10.0, gt=0)  # length of the standing reference
    learning_rate: float | None = bounded(None, gt=0)  # None: the trained run's (adaptive) rate goes on
    seed: int = 0

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> FinetuneGMTConfig:
        cfg = from_params(cls, p, "finetune_gmt")
        if cfg.generated_share + cfg.stand_share > 1.0 + 1e-9:
            from phygile.core.params import ParamsError

            raise ParamsError("params finetune_gmt.generated_share: finetune_gmt.generated_share + finetune_gmt.stand_share must be <= 1")
        return cfg


def train_captions(motions: str | Path, features_dir: str | Path, exclude: set[str] | frozenset[str] = frozenset()
                   ) -> list[str]:
    """Whole-clip captions of the train split's clips (sorted, unique), the clips in ``exclude`` left out."""
    _, index = load_split(features_dir, "train")
    ids = set(index["clip_id"]) - set(exclude)
    return sorted({c.text for cid, caps in read_captions_only(motions) if cid in ids for c in caps
                   if c.whole_clip and c.text.strip()})


def finetune_gmt(cfg: FinetuneGMTConfig, train_cfg: GMTTrainConfig, gmt_cfg: GMTConfig, dr_cfg: DomainRandConfig,
                 perform_cfg: PerformConfig, robot: G1, gmt_dir: str | Path, generator_dir: str | Path,
                 motions: str | Path, difficulty: str | Path, features_dir: str | Path, out_dir: str | Path,
                 live_dir: str | Path | None = None) -> dict[str, Any]:
    """Fine-tune the tracker in ``gmt_dir`` (see the module docstring); returns the metrics."""
    torch.set_num_threads(max(1, train_cfg.torch_threads))
    out, gmt_dir = Path(out_dir), Path(gmt_dir)
    ckpt_dir = out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    found = latest_checkpoint(gmt_dir / "checkpoints")
    if found is None:
        raise FileNotFoundError(f"{gmt_dir}/checkpoints: no trained tracker checkpoint; run `dvc repro train_gmt`")
    init_path, _ = found
    init = torch.load(init_path, map_location="cpu", weights_only=True)
    gen = TextToMotion(generator_dir)
    captions = train_captions(motions, features_dir)
    if not captions:
        raise ValueError(f"{motions}: no captioned train clips to roll out")
    ids = select_clip_ids(difficulty, train_cfg.levels, train_cfg.exclude_levels, features_dir, train_cfg.split,
                          train_cfg.include_unlabeled)
    train_clips = read_motions(motions, ids)
    stand = standing_clip(robot, cfg.stand_s, gmt_cfg.motion.fps, gmt_cfg.default_dof(robot))
    action_scale = resolve_action_scale(train_cfg.action_scale, robot)

    shares = (1.0 - cfg.generated_share - cfg.stand_share, cfg.generated_share, cfg.stand_share)

    def library(generated: list[MotionClip]) -> tuple[MotionLibrary, list[int]]:
        clips = [*train_clips, *generated, stand]
        groups = [0] * len(train_clips) + [1] * len(generated) + [2]
        return MotionLibrary(robot, clips, fps=gmt_cfg.motion.fps, device=train_cfg.device), groups

    def make_env(lib: MotionLibrary, groups: list[int], seed: int) -> TrackingEnv:
        sampler = UniformSampler(lib, gmt_cfg.motion.weight_by_duration, groups=groups, shares=shares)
        return TrackingEnv(robot, lib, gmt_cfg, train_cfg.num_envs, dr_cfg, seed=seed, sampler=sampler,
                           action_scale=action_scale, nthread=train_cfg.nthread, action_origin=train_cfg.action_origin,
                           feedforward=train_cfg.feedforward, device=train_cfg.device, backend=train_cfg.backend,
                           route_width=actor_route_width(train_cfg))  # a MoE actor's routing replay (no levels)

    torch.manual_seed(cfg.seed)  # PPO's action sampling and minibatch order (a resumed run restores the state)
    lib0, groups0 = library([])
    env = make_env(lib0, groups0, cfg.seed)
    quiet = contextlib.redirect_stdout(io.StringIO()) if train_cfg.quiet else contextlib.nullcontext()
    # rsl-rl logs (dvclive curves through MetricsWriter) only with a log folder, and saves its own model files
    # there: a scratch folder, removed at the end (the round checkpoints are the real ones)
    scratch = tempfile.TemporaryDirectory(prefix=".ppo-", dir=out)
    rc = {**runner_config(train_cfg), "save_interval": 10**9}
    with quiet:
        runner = ResumableRunner(env, rc, log_dir=scratch.name, device=train_cfg.device,
                                 update_threads=train_cfg.update_threads)
    runner.logger.git_status_repos = []
    runner.alg.load(init, None, strict=True)
    if cfg.learning_rate is not None:  # after the load, which restores the trained run's optimizer state
        for g in runner.alg.optimizer.param_groups:
            g["lr"] = cfg.learning_rate
        runner.alg.learning_rate = cfg.learning_rate

    skip = {"iterations", "quiet", "eval_steps", "eval_envs", "nthread", "update_threads"}
    signature = config_signature(asdict(cfg), {k: v for k, v in asdict(train_cfg).items() if k not in skip},
                                 asdict(gmt_cfg), asdict(dr_cfg), asdict(perform_cfg),
                                 {"init": content_digest(init_path.read_bytes()),
                                  "generator": content_digest(*(f.read_bytes() for f in
                                                                sorted(Path(generator_dir).glob("*")) if f.is_file())),
                                  "train": ids, "captions": captions, "resume_format": RESUME_FORMAT})
    start, history = _resume(ckpt_dir, signature, runner)
    MetricsWriter.live_dir = None if live_dir is None else str(live_dir)
    MetricsWriter.resume = start > 0
    MetricsWriter.history = {}
    bar = progress(desc="finetune_gmt", total=cfg.rounds * cfg.iterations, initial=start * cfg.iterations, unit="it")
    MetricsWriter.bar = bar  # PPO iterations, with reward / episode length / MPJPE
    t0 = time.perf_counter()
    rng_draws = np.random.default_rng(cfg.seed)
    draws = [rng_draws.permutation(len(captions))[: cfg.prompts] for _ in range(cfg.rounds)]
    try:
        for r in range(start, cfg.rounds):
            tracker = Tracker(robot, _policy_file(Path(scratch.name), runner, action_scale, train_cfg), gmt_cfg,
                              nthread=perform_cfg.nthread)
            texts = [captions[i] for i in draws[r]]
            res = perform(gen, tracker, texts, cfg.seconds, replace(perform_cfg, seed=cfg.seed * 1000 + r))
            generated = [p.training_reference() for p in res]
            generated = [MotionClip(f"ft{r}_{k}", c.fps, c.root_pos, c.root_quat, c.dof_pos, c.source)
                         for k, c in enumerate(generated) if c.num_frames >= 2]
            lib, groups = library(generated)
            env = make_env(lib, groups, cfg.seed + 1 + r)
            runner.env = env
            restart_episodes(runner)
            runner.current_learning_iteration = r * cfg.iterations
            with quiet:
                runner.learn(cfg.iterations, init_at_random_ep_len=False)
            last = MetricsWriter.history[max(MetricsWriter.history)] if MetricsWriter.history else {}
            history.append({"round": r, "rollout_success": float(np.mean([p.success for p in res])),
                            "rollout_executed_s": float(np.mean([p.record()["executed_s"] for p in res])),
                            "rollout_tries": float(np.mean([p.tries for p in res])),
                            "rollout_mpjpe_m": float(np.mean([p.mpjpe for p in res])),
                            "generated_clips": len(generated),
                            "ppo_episode_length_s": float(last.get("Metrics/episode_length", 0.0)),
                            "ppo_reward": float(last.get("Train/mean_reward", 0.0))})
            state = runner.alg.save()
            state["iter"] = runner.current_learning_iteration
            state["infos"] = {"run": run_state(runner), "history": json.dumps(history)}
            save_checkpoint(ckpt_dir / f"round_{r}.pt", state)
            bar.set_postfix(round=r, rollouts_executed=f"{history[-1]['rollout_success']:.2f}", refresh=False)
    finally:
        bar.close()
        MetricsWriter.bar = None
        scratch.cleanup()
    policy = out / "policy.pt"
    save_policy(policy, runner.alg.get_policy(), train_cfg, runner.env.get_observations(),
                cfg.rounds * cfg.iterations, action_scale,
                extra={"clip_ids": ids, "gmt": asdict(gmt_cfg), **action_meta(train_cfg),
                       "finetuned_from": str(init_path)})
    return {"rounds": history, "init_checkpoint": init_path.name, "captions": len(captions),
            "prompts_per_round": cfg.prompts, "iterations_per_round": cfg.iterations,
            "run_time_s": time.perf_counter() - t0}


def _policy_file(folder: Path, runner: ResumableRunner, action_scale: Any, train_cfg: GMTTrainConfig) -> Path:
    """The runner's current actor as a policy file the rollout :class:`Tracker` loads (scratch, not an output)."""
    path = folder / "rollout_policy.pt"
    save_policy(path, runner.alg.get_policy(), train_cfg, runner.env.get_observations(), 0, action_scale,
                extra=action_meta(train_cfg))
    return path


def _resume(ckpt_dir: Path, signature: str, runner: ResumableRunner) -> tuple[int, list[dict[str, Any]]]:
    """(first round to run, metrics history) after the newest readable round checkpoint of this signature."""
    sig_file = ckpt_dir / "signature.json"
    old = json.loads(sig_file.read_text()).get("signature") if sig_file.is_file() else None
    rounds = sorted(((int(f.stem.split("_")[1]), f) for f in ckpt_dir.glob("round_*.pt")), reverse=True)
    if old != signature:
        moved = set_aside(ckpt_dir, [f for _, f in rounds], f"superseded-{str(old)[:12]}")
        if moved is not None:
            log.warning("finetune_gmt: checkpoints of other settings moved to %s (kept; delete them yourself)", moved)
        write_json(sig_file, {"signature": signature})
        return 0, []
    for r, f in rounds:
        try:
            state = torch.load(f, map_location="cpu", weights_only=True)
            runner.alg.load(state, None, strict=True)
            restore_run_state(runner, state["infos"]["run"])
            return r + 1, json.loads(state["infos"]["history"])
        except Exception as e:  # a damaged checkpoint: set aside, try the previous round
            dest = set_aside(ckpt_dir, [f], "unreadable")
            log.warning("finetune_gmt: %s is unreadable (%s: %s); moved to %s", f, type(e).__name__, e, dest)
    return 0, []
