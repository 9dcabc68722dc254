"""PPO training of the general motion tracker with rsl-rl 5.x (paper, GMT appendix PPO table).

:func:`train_gmt` builds a :class:`~phygile.gmt.env.TrackingEnv` on the clips of the chosen difficulty
levels, an rsl-rl ``OnPolicyRunner`` (actor resolved by ``class_name``, so a mixture-of-experts actor can
replace the MLP without touching this code), and trains to ``iterations`` **total** iterations:

* checkpoints and exact resume (:mod:`phygile.gmt.resume`): rsl-rl's own ``model_<it>.pt`` in
  ``out_dir/checkpoints`` with the run state and a signature of the settings and data; a run with the same
  signature continues at ``it + 1`` (raising ``iterations`` extends a finished run; lowering it resumes from the
  last checkpoint inside the new budget, so the result is the shorter run's); checkpoints of other settings or
  data are set aside (never deleted) and training starts afresh, except the Stage I checkpoints when only the
  Stage II settings changed;
* Stage II as a run of its own (DVC ``ablate_gmt@<variant>`` after ``ablate_gmt_stage_one@<variant>``):
  :func:`stage_one_config` is the run cut where Stage II begins, :func:`~phygile.gmt.resume.continue_from` seeds
  another folder with its last checkpoint, and the full run there resumes from it, exactly as one uninterrupted run;
* the final actor is written atomically to ``out_dir/policy.pt`` (:func:`save_policy`), the input of
  ``eval_tracking`` and ``export-onnx``;
* the freshly initialized policy (seeded) and the trained one are evaluated deterministically (action =
  mean) for ``eval_steps`` steps on an identically seeded evaluation env: mean episode length, MPJPE;
* with ``live_dir``, every iteration's reward terms, episode length and MPJPE go to dvclive (through an
  rsl-rl ``LogWriter`` plug-in; no ``dvc.yaml`` is written, no DVC experiment is created).

CPU note: torch's intra-op threads fight MuJoCo's batch threads on a small machine (a 64-env gather
went from 0.03 ms to 7 ms with 2 torch threads), so training runs with ``torch_threads`` (default 1).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import pandas as pd
import torch
from rsl_rl.modules.normalization import EmpiricalNormalization
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils.log_writer import LogWriter
from tensordict import TensorDict

from phygile.core.checkpoint import save_checkpoint
from phygile.core.distributed import Ranks, barrier, init_process_group
from phygile.core.io import truncate_curves
from phygile.core.params import bounded, from_params
from phygile.core.progress import progress
from phygile.data.mirror import mirror_clip
from phygile.data.motion import read_motions
from phygile.gmt.adaptive import AdaptiveSampler, AdaptiveSamplingConfig
from phygile.gmt.config import GMTConfig, route_width
from phygile.gmt.curriculum import CurriculumConfig, LevelCurriculum, PostTrainingConfig
from phygile.gmt.env import ACTION_ORIGINS, FEEDFORWARD, TrackingEnv
from phygile.gmt.expansion import RoutingMonitor, cold_start
from phygile.gmt.moe import MoEConfig, MoEModel, scale_expert_steps
from phygile.gmt.motion_lib import MotionLibrary, UniformSampler, standing_clip
from phygile.gmt.policy import load_policy, write_policy  # noqa: F401 (load_policy: re-exported)
from phygile.gmt.resume import chunks, clips_digest, restore_run_state, resume_point, run_signature, run_state
from phygile.robot.g1 import G1, NUM_DOF
from phygile.sim import BACKENDS
from phygile.sim.randomization import DomainRandConfig


@dataclass
class GMTTrainConfig:
    """PPO + run settings (``params.yaml: train_gmt``). PPO defaults: paper, GMT appendix PPO table.

    Paper network sizes: experts ``[2048, 1024, 512]``, critic ``[2048, 1024, 512]``; the defaults here
    are CPU-sized. ``iterations`` is the total target (resume continues up to it).
    """

    num_envs: int = bounded(64, ge=1)
    iterations: int = bounded(100, ge=0)
    save_interval: int = bounded(50, ge=1)
    seed: int = 0
    levels: tuple[int, ...] = (1, 2)
    exclude_levels: tuple[int, ...] = (11, 12)
    split: str | None = "train"  # clips of this feature split only (None: every split)
    include_unlabeled: bool = False  # also train on captionless clips (real mocap; paper, Stage II)
    mirror_clips: bool = False  # add every train clip's left-right mirror (phygile.data.mirror) to the library
    max_clips: int | None = bounded(None, ge=1)  # first N matching clips (None: all)
    # share of episodes that track a standing reference (q_default held for stand_s seconds) instead of a clip
    stand_share: float = bounded(0.0, ge=0, lt=1)
    stand_s: float = bounded(10.0, gt=0)
    # error-driven adaptive sampling and freeze-and-drop of the training clips (paper, GMT appendix; gmt/adaptive.py)
    adaptive_sampling: AdaptiveSamplingConfig = field(default_factory=AdaptiveSamplingConfig)
    # Stage I level-wise curriculum (paper, GMT appendix; gmt/curriculum.py)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    # Stage II global soft post-training from post_training.start_iteration on (paper, Methods; gmt/curriculum.py)
    post_training: PostTrainingConfig = field(default_factory=PostTrainingConfig)
    # PPO (paper, GMT appendix)
    num_steps_per_env: int = bounded(24, ge=1)
    num_learning_epochs: int = bounded(5, ge=1)
    num_mini_batches: int = bounded(4, ge=1)
    learning_rate: float = bounded(1e-3, gt=0)
    schedule: str = bounded("adaptive", choices=("adaptive", "fixed"))
    desired_kl: float = bounded(0.01, gt=0)
    gamma: float = bounded(0.99, gt=0, le=1)
    lam: float = bounded(0.95, ge=0, le=1)
    clip_param: float = bounded(0.2, gt=0)
    entropy_coef: float = bounded(0.005, ge=0)
    value_loss_coef: float = bounded(1.0, ge=0)
    max_grad_norm: float = bounded(1.0, gt=0)
    use_clipped_value_loss: bool = True
    init_noise_std: float = bounded(1.0, gt=0)
    # the actor's output layer × this at initialization, bias 0 (1: rsl-rl's init; small: the first policy is
    # close to the zero action, i.e. PD tracking of the reference with action_origin=reference)
    actor_output_init_scale: float = bounded(1.0, ge=0)
    empirical_normalization: bool = True
    # networks
    actor_class: str = "rsl_rl.models:MLPModel"
    actor_kwargs: dict[str, Any] = field(default_factory=dict)  # extra constructor args of actor_class
    moe: MoEConfig = field(default_factory=MoEConfig)  # the MoE actor's settings (when actor_class is MoEModel)
    actor_hidden_dims: tuple[int, ...] = (256, 128)
    critic_hidden_dims: tuple[int, ...] = (256, 128)
    activation: str = "elu"
    # env / evaluation
    action_scale: float | str = 0.25  # rad per unit action, or "effort": 0.25 · effort / kp per joint (mjlab)
    action_origin: str = bounded("default", choices=ACTION_ORIGINS)  # q_default + s·a, or q_ref + s·a
    # what the PD law adds from the reference: none (the paper), its velocity, or its velocity and its
    # inverse-dynamics torque (phygile.gmt.env, phygile.robot.dynamics)
    feedforward: str = bounded("none", choices=FEEDFORWARD)
    # looser failure terminations early in training (issue #9 lever): every termination threshold × a factor that
    # falls linearly from ``termination_scale_start`` at iteration 0 to 1 at ``termination_curriculum_iterations``
    termination_scale_start: float = bounded(1.0, ge=1.0)
    termination_curriculum_iterations: int = bounded(0, ge=0)
    eval_steps: int = bounded(250, ge=0)
    eval_envs: int | None = bounded(None, ge=1)  # None: num_envs
    nthread: int = bounded(0, ge=0)  # MuJoCo batch threads (0: all CPUs)
    torch_threads: int = bounded(1, ge=1)  # during the rollout (MuJoCo's batch threads need the cores)
    update_threads: int = bounded(0, ge=0)  # during the PPO update, when the simulator is idle (0: all CPUs)
    device: str = "cpu"  # torch device of the policy, the update and (mujoco_warp) the simulation
    # physics backend: mujoco.batch on the CPU, or MuJoCo Warp (GPU; Warp's CPU device where device is cpu)
    backend: str = bounded("mujoco_batch", choices=BACKENDS)
    quiet: bool = True  # swallow rsl-rl's per-iteration console report (the progress bar shows the figures)

    def __post_init__(self) -> None:
        for name in ("levels", "exclude_levels", "actor_hidden_dims", "critic_hidden_dims"):
            setattr(self, name, tuple(int(v) for v in getattr(self, name)))
        if not isinstance(self.adaptive_sampling, AdaptiveSamplingConfig):
            self.adaptive_sampling = AdaptiveSamplingConfig.from_params(self.adaptive_sampling)
        if not isinstance(self.curriculum, CurriculumConfig):
            self.curriculum = CurriculumConfig.from_params(self.curriculum)
        if not isinstance(self.post_training, PostTrainingConfig):
            self.post_training = PostTrainingConfig.from_params(self.post_training)
        if not isinstance(self.moe, MoEConfig):
            self.moe = MoEConfig.from_params(self.moe)
        if self.save_interval < 1:
            raise ValueError("train_gmt.save_interval must be >= 1")

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> GMTTrainConfig:
        return from_params(cls, p, "train_gmt")


def runner_config(cfg: GMTTrainConfig) -> dict[str, Any]:
    """The rsl-rl 5.x ``OnPolicyRunner`` config dict (actor/critic/algorithm resolved by ``class_name``)."""
    dist = {"class_name": "GaussianDistribution", "init_std": cfg.init_noise_std, "std_type": "scalar"}
    moe = cfg.moe.kwargs() if _is_moe(cfg.actor_class) else {}
    actor = {"class_name": cfg.actor_class, "hidden_dims": list(cfg.actor_hidden_dims), "activation": cfg.activation,
             "obs_normalization": cfg.empirical_normalization, "distribution_cfg": dist, **moe, **cfg.actor_kwargs}
    critic = {"class_name": "rsl_rl.models:MLPModel", "hidden_dims": list(cfg.critic_hidden_dims),
              "activation": cfg.activation, "obs_normalization": cfg.empirical_normalization}
    algorithm = {
        "class_name": "PPO", "num_learning_epochs": cfg.num_learning_epochs, "num_mini_batches": cfg.num_mini_batches,
        "clip_param": cfg.clip_param, "gamma": cfg.gamma, "lam": cfg.lam, "value_loss_coef": cfg.value_loss_coef,
        "entropy_coef": cfg.entropy_coef, "learning_rate": cfg.learning_rate, "max_grad_norm": cfg.max_grad_norm,
        "use_clipped_value_loss": cfg.use_clipped_value_loss, "schedule": cfg.schedule, "desired_kl": cfg.desired_kl,
    }
    return {
        "num_steps_per_env": cfg.num_steps_per_env,
        "save_interval": cfg.save_interval,
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "actor": actor,
        "critic": critic,
        "algorithm": algorithm,
        "logger": {"class_name": "phygile.gmt.train:MetricsWriter"},
        "check_for_nan": True,
        "run_name": "gmt",
    }


class MetricsWriter(LogWriter):
    """rsl-rl log writer: keeps per-iteration scalars in memory, logs them to dvclive (with ``live_dir``) and
    drives the progress bar (reward, episode length, MPJPE of each finished iteration).

    rsl-rl builds one writer per ``learn`` call (``cfg["logger"]``); :func:`train_gmt` calls ``learn`` once per
    checkpoint interval, so the run's state lives in class attributes set by :func:`train_gmt` (one training
    run at a time per process): :attr:`history` (iteration → scalars), :attr:`bar`, and :attr:`resume` (the
    dvclive folder is appended to after the first writer of a run).
    """

    live_dir: str | None = None
    resume: bool = False
    history: dict[int, dict[str, float]] = {}  # noqa: RUF012 (run state shared by the run's writers)
    bar: Any = None

    def __init__(self, log_dir: str) -> None:
        self.log_dir = log_dir
        self._live: Any = None
        self._step: int | None = None
        if MetricsWriter.live_dir is not None:
            from dvclive import Live

            self._live = Live(MetricsWriter.live_dir, resume=MetricsWriter.resume, save_dvc_exp=False, dvcyaml=None)
            MetricsWriter.resume = True

    def add_scalar(self, tag: str, scalar_value: float, global_step: int) -> None:
        if tag.endswith("/time") or tag.startswith("Perf/"):  # wall-clock figures: not reproducible, not logged
            return
        step = int(global_step)
        if self._step is not None and step != self._step:
            self._show(self._step)
        self._step = step
        value = float(scalar_value)
        MetricsWriter.history.setdefault(step, {})[tag] = value
        if self._live is not None and math.isfinite(value):
            self._live.step = step
            self._live.log_metric(tag, value)

    def _show(self, step: int) -> None:
        bar, row = MetricsWriter.bar, MetricsWriter.history.get(step, {})
        if bar is None:
            return
        figures = {"reward": row.get("Train/mean_reward"), "ep_s": row.get("Metrics/episode_length"),
                   "mpjpe": row.get("Metrics/mpjpe")}
        bar.set_postfix({k: f"{v:.3f}" for k, v in figures.items() if v is not None and math.isfinite(v)},
                        refresh=False)
        bar.update(step + 1 - bar.n)

    def stop(self) -> None:
        if self._step is not None:
            self._show(self._step)
        if self._live is not None:
            self._live.end()
            self._live = None


class ResumableRunner(OnPolicyRunner):
    """rsl-rl's runner with atomic checkpoints that also hold the run state an exact resume needs.

    Beside rsl-rl's model / optimizer state (and the learning rate of the adaptive schedule), each
    ``model_<it>.pt`` holds under ``infos["run"]`` the torch RNG, the env's reset/noise and domain-randomization
    generators and the logger's episode buffers. Together with the episode restart at every checkpoint
    interval (:func:`train_gmt`) this makes a killed-and-resumed run equal an uninterrupted one.
    """

    def __init__(self, env: TrackingEnv, train_cfg: dict, log_dir: str | None = None, device: str = "cpu",
                 update_threads: int = 0) -> None:
        super().__init__(env, train_cfg, log_dir=log_dir, device=device)
        update, threads = self.alg.update, update_threads or os.cpu_count() or 1

        def update_with_all_threads() -> dict[str, float]:
            """The PPO epochs run while the simulator is idle: give torch the cores MuJoCo used."""
            rollout = torch.get_num_threads()
            torch.set_num_threads(threads)
            try:
                return update()
            finally:
                torch.set_num_threads(rollout)

        self.alg.update = update_with_all_threads  # type: ignore[method-assign]

    def _configure_multi_gpu(self) -> None:
        """rsl-rl's data-parallel setup under ``torchrun`` (NCCL, one ``cuda:<local rank>`` per process); on the
        CPU the same PPO over gloo (how CI tests it: issue #13)."""
        ranks = Ranks.from_env()
        if not (ranks.distributed and torch.device(self.device).type == "cpu"):
            super()._configure_multi_gpu()
            return
        self.gpu_world_size, self.is_distributed = ranks.world_size, True
        self.gpu_local_rank, self.gpu_global_rank = ranks.local_rank, ranks.rank
        self.cfg["multi_gpu"] = {"global_rank": ranks.rank, "local_rank": ranks.local_rank,
                                 "world_size": ranks.world_size}
        init_process_group(ranks, self.device)

    def save(self, path: str, infos: dict | None = None) -> None:
        state = self.alg.save()
        state["iter"] = self.current_learning_iteration
        state["infos"] = {**(infos or {}), "run": run_state(self)}
        save_checkpoint(path, state)  # atomic: a kill never leaves a half-written model_<it>.pt


def restart_episodes(runner: OnPolicyRunner) -> None:
    """Reset every env (reference state initialization) and the logger's running episode sums.

    Done at the start of every checkpoint interval, in fresh and resumed runs alike: the simulator state of
    all envs (MuJoCo warm starts included) then never has to be saved for an exact resume.
    """
    runner.env.reset()
    runner.alg.get_policy().reset()  # a mixture-of-experts actor's per-env routing restarts with the episodes
    runner.logger.cur_reward_sum.zero_()
    runner.logger.cur_episode_length.zero_()


def scale_output_layer(actor: torch.nn.Module, scale: float) -> None:
    """Multiply the weights of the actor's output ``Linear`` layers (the action mean: one per expert of a
    mixture-of-experts actor) by ``scale`` and zero their biases."""
    if scale == 1.0:
        return
    heads = actor.experts if isinstance(actor, MoEModel) else [actor]  # never the MoE's gate
    last = [m for h in heads for m in h.modules() if isinstance(m, torch.nn.Linear) and m.out_features == NUM_DOF]
    if not last:
        raise ValueError("train_gmt.actor_output_init_scale: the actor has no Linear layer with 29 outputs")
    with torch.no_grad():
        for layer in last:
            layer.weight.mul_(scale)
            if layer.bias is not None:
                layer.bias.zero_()


def termination_scale(cfg: GMTTrainConfig, iteration: int) -> float:
    """Factor on every failure-termination threshold at ``iteration`` (the termination curriculum): linear from
    ``termination_scale_start`` to 1 over ``termination_curriculum_iterations``, then 1 (the paper's values)."""
    n = cfg.termination_curriculum_iterations
    if n <= 0 or iteration >= n:
        return 1.0
    return cfg.termination_scale_start + (1.0 - cfg.termination_scale_start) * iteration / n


def scaled_terminations(gmt_cfg: GMTConfig, factor: float) -> GMTConfig:
    """``gmt_cfg`` with the root-z, anchor-gravity and end-effector-z thresholds multiplied by ``factor``."""
    t = gmt_cfg.terminations
    return replace(gmt_cfg, terminations=replace(
        t, root_z_threshold=t.root_z_threshold * factor, ee_z_threshold=t.ee_z_threshold * factor,
        anchor_gravity_threshold=t.anchor_gravity_threshold * factor))


def select_clip_ids(difficulty_path: str | Path, levels: tuple[int, ...] | None, exclude_levels: tuple[int, ...],
                    features_dir: str | Path | None = None, split: str | None = None,
                    include_unlabeled: bool = False) -> list[str]:
    """Clip ids of the chosen difficulty levels (``difficulty.parquet``; ``levels=None``: all), minus excluded
    clips/levels, restricted to one feature ``split`` (``features_dir/clips.parquet``) when both are given.

    ``include_unlabeled`` adds the clips of ``features_dir`` that have no label at all (captionless mocap such
    as the real G1 clips: the paper's Stage II trains on unlabeled motion); it needs ``features_dir``."""
    d = pd.read_parquet(difficulty_path, columns=["clip_id", "level", "excluded"])
    keep = ~d["level"].isin(exclude_levels) & ~d["excluded"].astype(bool)
    if levels is not None:
        keep &= d["level"].isin(levels)
    ids = set(d.loc[keep, "clip_id"].astype(str))
    if features_dir is not None:
        clips = pd.read_parquet(Path(features_dir) / "clips.parquet", columns=["clip_id", "split"])
        if include_unlabeled:
            ids |= set(clips["clip_id"].astype(str)) - set(d["clip_id"].astype(str))
        if split is not None:
            ids &= set(clips.loc[clips["split"] == split, "clip_id"].astype(str))
    elif include_unlabeled:
        raise ValueError("select_clip_ids: include_unlabeled needs features_dir (the list of every clip)")
    return sorted(ids)


def clip_levels(difficulty_path: str | Path, clip_ids: list[str]) -> list[int]:
    """The difficulty level of each clip id (``difficulty.parquet``; 0 for a clip without a label)."""
    d = pd.read_parquet(difficulty_path, columns=["clip_id", "level"])
    level = dict(zip(d["clip_id"].astype(str), d["level"].astype(int), strict=True))
    return [int(level.get(c, 0)) for c in clip_ids]


class IterationEnd:
    """Env episode hook (called once per control step) that calls ``fn(next_iteration)`` at the last step of each
    PPO iteration's rollout: the curriculum and the expert addition decide there, between rollouts, without cutting
    episodes short (a ``learn`` call restarts every episode). :meth:`start` sets the iteration at a ``learn`` call.

    A decision taken there also precedes that iteration's PPO update; the update still replays its rollout's
    routing exactly: newly unlocked or added experts are in no stored candidate set, and the hard-routed expert is
    stored per sample."""

    def __init__(self, steps_per_iteration: int, fn: Callable[[int], None]) -> None:
        self.steps, self.fn = int(steps_per_iteration), fn
        self.iteration, self._step = 0, 0

    def start(self, iteration: int) -> None:
        self.iteration, self._step = int(iteration), 0

    def __call__(self, clip: torch.Tensor, error: torch.Tensor, success: torch.Tensor) -> None:
        self._step += 1
        if self._step % self.steps == 0:
            self.iteration += 1
            self.fn(self.iteration)


@torch.inference_mode()
def routing_utilization(env: TrackingEnv, actor: MoEModel, steps: int) -> dict[str, list[float]]:
    """{level: mean routing weight per expert} of a mixture-of-experts actor tracking ``env``'s clips
    deterministically for ``steps`` steps from a full reset (level "0": clips without a label)."""
    obs = env.reset()
    actor.reset()
    usage = torch.zeros(int(env.clip_levels.max()) + 1, actor.num_experts, dtype=torch.float64)
    for _ in range(steps):
        action = actor(obs)
        usage.index_add_(0, env.clip_levels[env.clip].long().cpu(), actor.last_routing["weights"].cpu().double())
        obs, _, dones, _ = env.step(action)
        actor.reset(dones)
    total = usage.sum(-1)
    return {str(lv): [round(float(v), 4) for v in usage[lv] / total[lv]] for lv in range(usage.shape[0])
            if float(total[lv]) > 0}


@torch.inference_mode()
def evaluate_policy(env: TrackingEnv, policy: Callable[[TensorDict], torch.Tensor], steps: int) -> dict[str, float]:
    """Run ``policy`` (deterministic: it must return the action mean) for ``steps`` steps from a full reset.

    Returns mean episode length (s; episodes still running at the end count with their length so far, so
    it is a lower bound when few end), MPJPE (m, per step and env, 14 tracked bodies, global), mean reward
    per step, the number of failures (terminations) and time-outs, the failures per env-second of
    simulated time (``falls_per_s``, the survival figure that does not depend on where clips end) and the
    number of diverged envs.
    """
    obs = env.reset()
    ended = getattr(policy, "reset", None)  # a MoE actor: episodes that end start their routing afresh
    lengths: list[torch.Tensor] = []
    err_sum, rew_sum, fails, time_outs, diverged = 0.0, 0.0, 0, 0, 0
    for _ in range(steps):
        obs, rew, dones, extras = env.step(policy(obs))
        if ended is not None:
            ended(dones)
        err_sum += float(extras["mpjpe"].mean())
        rew_sum += float(rew.mean())
        fails += int(extras["terminated"].sum())
        time_outs += int(extras["time_outs"].sum())
        diverged += int(extras["diverged"].sum())
        if bool(dones.any()):
            lengths.append(extras["episode_length"][dones].float())
    lengths.append(env.episode_length_buf.float())
    ep = torch.cat(lengths)
    ep = ep[ep > 0]
    n = max(steps, 1)
    return {
        "episode_length_s": float(ep.mean()) * env.dt if ep.numel() else 0.0,
        "mpjpe_m": err_sum / n,
        "reward_per_step": rew_sum / n,
        "failures": float(fails),
        "falls_per_s": fails / (n * env.num_envs * env.dt),
        "time_outs": float(time_outs),
        "diverged": float(diverged),
        "steps": float(steps),
        "num_envs": float(env.num_envs),
    }


class _Deterministic:
    """The actor's mean action on ``device``; ``reset(dones)`` is the actor's (a MoE's per-env routing state)."""

    def __init__(self, actor: torch.nn.Module, device: str | torch.device) -> None:
        self.actor, self.device = actor, device
        actor.reset()  # from a full reset: no routing state carried over

    def __call__(self, obs: TensorDict) -> torch.Tensor:
        return self.actor(obs.to(self.device))  # stochastic_output=False: the mean

    def reset(self, dones: torch.Tensor) -> None:
        self.actor.reset(dones)


def _policy_fn(actor: torch.nn.Module, device: str | torch.device = "cpu") -> Callable[[TensorDict], torch.Tensor]:
    return _Deterministic(actor, device)


#: Stage I's observation statistics come from this many rollouts' worth of steps over every training file
NORMALIZER_WARMUP_ROLLOUTS = 4


def normalizers(runner: OnPolicyRunner) -> list[EmpiricalNormalization]:
    """The empirical normalizers of the actor (policy observation, a MoE's look-ahead frames) and the critic."""
    found = []
    for model in (runner.alg.get_policy(), getattr(runner.alg, "_raw_critic", runner.alg.critic)):
        for name in ("obs_normalizer", "future_normalizer"):
            norm = getattr(model, name, None)
            if isinstance(norm, EmpiricalNormalization):
                found.append(norm)
    return found


def freeze_normalizers(runner: OnPolicyRunner, frozen: bool) -> None:
    """Stop (``frozen``) or resume the normalizers' running statistics (rsl-rl's ``until`` = the current count).

    A Stage I pool is narrow: after 3 iterations on level 1 (and the standing reference) 144 of the 616 policy
    inputs had zero variance, so the next level's clips entered at up to 100× their scale (``eps`` 0.01) and the
    trained policy jittered (MPJVE 4.4 rad/s on the val split vs 0.37 with the statistics of every file; docs/
    tracker.md "Observation statistics in Stage I"). So the curriculum keeps the statistics of
    :func:`warm_up_normalizers` until its last level is unlocked (or Stage II starts)."""
    for norm in normalizers(runner):
        norm.until = int(norm.count.item()) if frozen else None


@torch.no_grad()
def warm_up_normalizers(env: TrackingEnv, runner: OnPolicyRunner, steps: int, device: str | torch.device) -> None:
    """Feed ``steps`` steps of ``env`` (drawing from every training file) under the initial policy's mean action
    into the normalizers of the actor and the critic (before Stage I; the run then freezes them)."""
    actor, critic = runner.alg.get_policy(), getattr(runner.alg, "_raw_critic", runner.alg.critic)
    modes = actor.training, critic.training
    policy = _policy_fn(actor, device)
    obs = env.reset()
    for _ in range(steps):
        actor.train(), critic.train()  # the normalizers learn in train mode only
        actor.update_normalization(obs.to(device))
        critic.update_normalization(obs.to(device))
        actor.eval()
        obs, _, dones, _ = env.step(policy(obs))
        policy.reset(dones)
    actor.train(modes[0]), critic.train(modes[1])


def actor_route_width(cfg: GMTTrainConfig) -> int:
    """Columns of the ``route`` group a training env needs for ``cfg``'s actor: a mixture-of-experts actor's
    routing context (:func:`phygile.gmt.config.route_width`), 0 for any other."""
    if not _is_moe(cfg.actor_class):
        return 0
    kw = {**cfg.moe.kwargs(), **cfg.actor_kwargs}
    return route_width(int(kw["num_experts"]) + int(kw["spare_experts"]))


def _is_moe(class_name: str) -> bool:
    """Whether ``class_name`` names :class:`MoEModel` (or a subclass); an unresolvable name is not one."""
    from rsl_rl.utils import resolve_class

    try:
        cls, _ = resolve_class({"class_name": class_name})
    except (ImportError, AttributeError, ValueError):
        return False
    return isinstance(cls, type) and issubclass(cls, MoEModel)


def stage2_start(cfg: GMTTrainConfig) -> int:
    """First iteration of Stage II (post-training): ``post_training.start_iteration``; past the run without it."""
    s2 = cfg.post_training.start_iteration
    return cfg.iterations + 1 if s2 is None else int(s2)


def stage_chunks(cfg: GMTTrainConfig, start: int) -> list[tuple[int, int]]:
    """:func:`chunks` of the run from ``start``, also split where Stage II begins."""
    s2 = min(stage2_start(cfg), cfg.iterations)
    return chunks(start, s2, cfg.save_interval) + chunks(max(start, s2), cfg.iterations, cfg.save_interval)


def apply_post_training(post: PostTrainingConfig, sampler: UniformSampler, actor: torch.nn.Module,
                        monitor: RoutingMonitor | None = None, iteration: int = 0) -> None:
    """Stage II, at a ``learn`` call from ``iteration``: every clip drawn as the sampler was built (unlabeled ones
    included); a mixture-of-experts actor has its experts unlocked, no hard routing, the load-balancing and the
    low-weight CE losses and, with a ``monitor``, the cold-start schedule of the added experts (their caps change
    here only, so every PPO update replays the caps its rollout used)."""
    sampler.set_plain(sampler.initial_weights.clone())
    if not isinstance(actor, MoEModel):
        return
    actor.release()
    actor.balance_weight, actor.ce_weight = post.balance_weight, post.ce_weight
    if monitor is None:
        return
    if monitor.last_check < 0:  # the first Stage-II interval starts the record
        monitor.last_check = iteration
    cap, scale = cold_start(post.expert_addition, monitor.additions, iteration, actor.num_experts)
    actor.mass_cap.copy_(cap)
    actor.lr_scale.copy_(scale)
    actor.monitor = monitor.observe


def add_expert_if_due(post: PostTrainingConfig, monitor: RoutingMonitor, actor: MoEModel, iteration: int) -> None:
    """Stage II, at the end of the rollout before ``iteration``: the expert-addition check every
    ``check_interval`` iterations; a new expert starts with its capped mass and the cold-start step sizes."""
    add = post.expert_addition
    if monitor.last_check < 0 or iteration - monitor.last_check < add.check_interval:
        return
    if monitor.check(iteration) and int(actor.active) < actor.num_experts:
        source = monitor.source_expert(int(actor.active))
        monitor.record(iteration, actor.add_expert(source, add.cold_start_mass), source)
        actor.lr_scale.copy_(cold_start(add, monitor.additions, iteration, actor.num_experts)[1])


def apply_curriculum(curriculum: LevelCurriculum, iteration: int, sampler: UniformSampler, groups: list[int],
                     actor: torch.nn.Module, step: bool = True) -> None:
    """Before ``iteration``: the curriculum's promotion check (``step``; a ``learn`` call only re-applies the
    state), its pool weights on the clips of group 0 (which keep their share of the draws; the standing reference
    keeps its own) and, for a mixture-of-experts actor, the unlocked experts."""
    if step:
        curriculum.step(iteration)
    base, initial = sampler.base.cpu(), sampler.initial_weights.cpu()
    train = torch.tensor(groups) == 0
    plain = initial.clone()
    plain[train] = curriculum.weights(iteration, base)[train] * float((base * initial)[train].sum())
    sampler.set_plain(plain.to(sampler.weights.device))
    if isinstance(actor, MoEModel):
        actor.unlock(curriculum.level)


# -- policy file -------------------------------------------------------------------------------------------------
def action_meta(cfg: GMTTrainConfig) -> dict[str, str]:
    """How the policy's actions become PD targets, as its ``policy.pt`` records them (the env settings an
    evaluation or execution must rebuild: :func:`phygile.gmt.policy.env_action_kwargs`)."""
    return {"action_origin": cfg.action_origin, "feedforward": cfg.feedforward}


def resolve_action_scale(value: float | str, robot: G1) -> float | torch.Tensor:
    """A constant (rad per unit action) or, for ``"effort"``, mjlab's per-joint 0.25 · effort limit / stiffness
    (≈ 0.55 rad at the hips, 0.35 at the knees, 0.44 at the ankles and shoulders of the G1)."""
    if isinstance(value, str):
        if value != "effort":
            raise ValueError(f"train_gmt.action_scale: a number or 'effort', got {value!r}")
        kp, _ = robot.actuator_gains
        return torch.as_tensor(0.25 * robot.effort_limits / kp, dtype=torch.float32)
    return float(value)


def save_policy(path: str | Path, actor: torch.nn.Module, train_cfg: GMTTrainConfig, obs: TensorDict,
                iteration: int, action_scale: float | torch.Tensor, extra: dict[str, Any] | None = None) -> None:
    """Write the trained actor as ``policy.pt`` (:func:`phygile.gmt.policy.write_policy`)."""
    rc = runner_config(train_cfg)
    write_policy(path, actor, rc["actor"], rc["obs_groups"], obs, NUM_DOF, iteration, action_scale, extra)


def stage_one_config(cfg: GMTTrainConfig) -> GMTTrainConfig:
    """The run cut where Stage II begins (the whole run without Stage II): DVC stage ``ablate_gmt_stage_one``
    trains it; the same signature as ``cfg``'s, so the full run resumes from its last checkpoint."""
    return replace(cfg, iterations=min(cfg.iterations, stage2_start(cfg)))


def train_gmt(cfg: GMTTrainConfig, gmt_cfg: GMTConfig, dr_cfg: DomainRandConfig, robot: G1,
              motions_path: str | Path, difficulty_path: str | Path, out_dir: str | Path,
              live_dir: str | Path | None = None, features_dir: str | Path | None = None) -> dict[str, Any]:
    """Train (or resume training of) the GMT with PPO; returns metrics (see the module docstring).

    Clips: ``cfg.levels`` of ``difficulty.parquet`` (minus excluded), of ``cfg.split`` when ``features_dir``
    is given. Metrics: ``baseline`` (the seeded untrained policy) / ``trained`` (:func:`evaluate_policy`),
    ``start_iteration``, ``end_iteration`` (iterations completed in total), ``iterations_run``,
    ``iterations_per_s``, ``env_steps_per_s``, ``train_time_s``, ``num_clips`` and ``last`` (the last
    iteration's logged scalars).

    Training runs as one rsl-rl ``learn`` call per checkpoint interval (:func:`chunks`), each starting with
    :func:`restart_episodes`; a resumed run restores :func:`run_state` from its checkpoint and cuts the
    dvclive curves back to it, so it ends with the same ``policy.pt`` and curves as an uninterrupted run.
    """
    torch.set_num_threads(max(1, cfg.torch_threads))
    ranks = Ranks.from_env()  # under torchrun: this rank's envs and seed; rank 0 writes (phygile.core.distributed)
    signature_cfg = cfg  # the device as configured ("cuda"), the same on every rank
    cfg = replace(cfg, device=ranks.device(cfg.device))
    out = Path(out_dir)
    ckpt_dir = out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    ids = select_clip_ids(difficulty_path, cfg.levels, cfg.exclude_levels, features_dir, cfg.split,
                          cfg.include_unlabeled)
    if cfg.max_clips is not None:
        ids = ids[: cfg.max_clips]
    clips = read_motions(motions_path, ids)
    if not clips:
        raise ValueError(f"no clips for levels {cfg.levels} (split {cfg.split}) in {difficulty_path}")
    levels = clip_levels(difficulty_path, [c.clip_id for c in clips])
    if cfg.mirror_clips:  # mirror augmentation: the G1 is mirror-symmetric, so every mirrored clip is as feasible
        clips += [mirror_clip(robot, c, clip_id=f"{c.clip_id}~mirror") for c in clips]
        levels += levels
    groups = [0] * len(clips)
    if cfg.stand_share > 0:  # the standing reference: its own sampling share (group 1), no level
        clips.append(standing_clip(robot, cfg.stand_s, gmt_cfg.motion.fps, gmt_cfg.default_dof(robot)))
        groups.append(1)
        levels.append(0)
    lib = MotionLibrary(robot, clips, fps=gmt_cfg.motion.fps, device=cfg.device)
    action_scale = resolve_action_scale(cfg.action_scale, robot)
    route = actor_route_width(cfg)

    def make_env(num_envs: int, seed: int, stand_share: float, adaptive: bool = False,
                 training: bool = False) -> TrackingEnv:
        shares, by_duration = (1.0 - stand_share, stand_share), gmt_cfg.motion.weight_by_duration
        # adaptive in training only: the evaluation envs draw as the plain sampler
        sampler = (AdaptiveSampler(lib, cfg.adaptive_sampling, cfg.num_steps_per_env, by_duration, groups, shares,
                                   strata=levels if cfg.curriculum.enabled else None)
                   if adaptive else UniformSampler(lib, by_duration, groups=groups, shares=shares))
        return TrackingEnv(robot, lib, gmt_cfg, num_envs, dr_cfg, seed=seed, device=cfg.device, sampler=sampler,
                           action_scale=action_scale, nthread=cfg.nthread, action_origin=cfg.action_origin,
                           feedforward=cfg.feedforward, clip_levels=torch.tensor(levels, dtype=torch.float32),
                           route_width=route if training else 0, backend=cfg.backend)

    torch.manual_seed(cfg.seed + ranks.rank)
    env = make_env(cfg.num_envs, cfg.seed + ranks.rank, cfg.stand_share, cfg.adaptive_sampling.enabled, training=True)
    curriculum = None
    if cfg.curriculum.enabled:  # Stage I: levels unlock one by one; the pool covers group 0 (not the stand)
        curriculum = LevelCurriculum(torch.tensor([lv if g == 0 else 0 for lv, g in zip(levels, groups, strict=True)]),
                                     cfg.curriculum, seed=cfg.seed)
        env.episode_hooks.append(curriculum.observe)
    eval_envs = cfg.eval_envs or cfg.num_envs
    eval_seed = cfg.seed + 10_000
    train_cfg = runner_config(cfg)
    quiet = contextlib.redirect_stdout(io.StringIO()) if cfg.quiet else contextlib.nullcontext()
    with quiet:
        runner = ResumableRunner(env, train_cfg, log_dir=str(ckpt_dir), device=cfg.device,
                                 update_threads=cfg.update_threads)
    runner.logger.git_status_repos = []  # no git diff of the environment into out_dir
    runner.curriculum = curriculum  # type: ignore[attr-defined]  (saved with the checkpoints: run_state)
    actor = runner.alg.get_policy()
    scale_output_layer(actor, cfg.actor_output_init_scale)  # a resumed run loads its own weights below
    if curriculum is not None and isinstance(actor, MoEModel):
        actor.start_curriculum(curriculum.level)
    monitor = None
    if (isinstance(actor, MoEModel) and cfg.post_training.start_iteration is not None
            and cfg.post_training.expert_addition.enabled):
        monitor = RoutingMonitor(len(clips), actor.num_experts, actor.top_k, cfg.post_training.expert_addition)
        scale_expert_steps(runner.alg.optimizer, actor)  # per-expert step sizes (the new expert's cold start)
    runner.expansion = monitor  # type: ignore[attr-defined]  (saved with the checkpoints: run_state)

    def stage_one_statistics(iteration: int) -> bool:  # iteration's rollout drew from a Stage I pool
        return curriculum is not None and not curriculum.done and iteration < stage2_start(cfg)

    def iteration_end(iteration: int) -> None:  # between two rollouts (IterationEnd)
        # rsl-rl's normalizers learn in the PPO update that follows, from the rollout that just ended
        # (iteration - 1): frozen when that rollout drew from a Stage I pool (freeze_normalizers)
        frozen = stage_one_statistics(iteration - 1)
        policy = runner.alg.get_policy()
        if iteration >= stage2_start(cfg):
            if monitor is not None and isinstance(policy, MoEModel):
                add_expert_if_due(cfg.post_training, monitor, policy, iteration)
        elif curriculum is not None:
            apply_curriculum(curriculum, iteration, env.sampler, groups, policy)
        if curriculum is not None:
            freeze_normalizers(runner, frozen)

    hook = IterationEnd(cfg.num_steps_per_env, iteration_end)
    if curriculum is not None or monitor is not None:
        env.episode_hooks.append(hook)
    baseline = evaluate_policy(make_env(eval_envs, eval_seed, 0.0), _policy_fn(actor, cfg.device), cfg.eval_steps)

    # everything above validated the settings: only now are other runs' checkpoints set aside
    data = [*ids, clips_digest(clips)]
    signature = run_signature(signature_cfg, gmt_cfg, dr_cfg, data)
    stage_one = run_signature(signature_cfg, gmt_cfg, dr_cfg, data, stage_one=True)
    s2 = cfg.post_training.start_iteration
    resume = (resume_point(ckpt_dir, signature, stage_one=stage_one, stage_two_from=s2, iterations=cfg.iterations)
              if ranks.is_main else None)
    barrier()  # the other ranks read what rank 0 left
    if not ranks.is_main:
        resume = resume_point(ckpt_dir, signature, tidy=False, iterations=cfg.iterations)
    start = 0
    if resume is not None:
        state, it = resume
        runner.alg.load(state, None, strict=True)
        start = it + 1
        if ranks.is_main:  # the saved run state is rank 0's; the other ranks draw anew from their own seed
            restore_run_state(runner, state["infos"]["run"], stage_two=start > stage2_start(cfg))
        else:
            torch.manual_seed(cfg.seed + ranks.rank + start)
        if live_dir is not None and ranks.is_main:
            truncate_curves(live_dir, it)
    if curriculum is not None:  # Stage I normalizes by every training file's statistics (freeze_normalizers)
        if start == 0:
            warm_up_normalizers(make_env(cfg.num_envs, cfg.seed + 20_000 + ranks.rank, cfg.stand_share, False),
                                runner, NORMALIZER_WARMUP_ROLLOUTS * cfg.num_steps_per_env, cfg.device)
        freeze_normalizers(runner, stage_one_statistics(start))  # rollout `start` draws from the current pool
        if start < stage2_start(cfg):  # the pool as the run left it, also when nothing is left to train (the report)
            apply_curriculum(curriculum, start, env.sampler, groups, runner.alg.get_policy(), step=False)
    MetricsWriter.live_dir = None if live_dir is None else str(live_dir)
    MetricsWriter.resume = resume is not None
    MetricsWriter.history = {}
    todo = max(0, cfg.iterations - start)
    bar = progress(desc="train_gmt", total=cfg.iterations, initial=min(start, cfg.iterations), unit="it")
    MetricsWriter.bar = bar
    t0 = time.perf_counter()
    try:
        for first, count in stage_chunks(cfg, start):
            env.cfg = scaled_terminations(gmt_cfg, termination_scale(cfg, first))  # fixed per checkpoint interval
            if first >= stage2_start(cfg):
                apply_post_training(cfg.post_training, env.sampler, runner.alg.get_policy(), monitor, first)
            elif curriculum is not None:  # the state as decided at the end of the last rollout (or restored)
                apply_curriculum(curriculum, first, env.sampler, groups, runner.alg.get_policy(), step=False)
            hook.start(first)
            restart_episodes(runner)
            runner.current_learning_iteration = first
            with quiet:
                runner.learn(count, init_at_random_ep_len=False)
    finally:
        bar.close()
        MetricsWriter.bar = None
    train_time = time.perf_counter() - t0
    env.cfg = gmt_cfg
    actor = runner.alg.get_policy()
    trained = evaluate_policy(make_env(eval_envs, eval_seed, 0.0), _policy_fn(actor, cfg.device), cfg.eval_steps)
    if ranks.is_main:
        save_policy(out / "policy.pt", actor, cfg, env.get_observations(), start + todo - 1, action_scale,
                    extra={"clip_ids": ids, "gmt": asdict(gmt_cfg), **action_meta(cfg)})
    history = MetricsWriter.history
    steps_run = todo * cfg.num_envs * cfg.num_steps_per_env
    metrics: dict[str, Any] = {
        "baseline": baseline,
        "trained": trained,
        "start_iteration": start,
        "end_iteration": start + todo,
        "iterations_run": todo,
        "iterations_per_s": todo / train_time if todo and train_time > 0 else 0.0,
        "env_steps_per_s": steps_run / train_time if todo and train_time > 0 else 0.0,
        "train_time_s": train_time,
        "num_clips": groups.count(0),  # the training clips (mirrors included), not the standing reference
        "stand_share": cfg.stand_share,
        "num_envs": cfg.num_envs,
        "last": {k: v for k, v in history[max(history)].items() if math.isfinite(v)} if history else {},
    }
    if curriculum is not None:
        metrics["curriculum"] = {"level": curriculum.level, "schedule": curriculum.schedule,
                                 "promotions": curriculum.promotions}
    if cfg.post_training.start_iteration is not None:
        metrics["post_training_from"] = stage2_start(cfg)
    if monitor is not None:  # the Stage-II expert count over time
        metrics["expert_addition"] = {"additions": monitor.additions, "difficult_share": monitor.difficult_share()}
    if isinstance(actor, MoEModel):  # which expert tracks which level (the evaluation env's clips)
        metrics["routing"] = {"active_experts": int(actor.active), "max_level": int(actor.max_level),
                              "utilization": routing_utilization(make_env(eval_envs, eval_seed, 0.0), actor,
                                                                 cfg.eval_steps)}
    if isinstance(env.sampler, AdaptiveSampler):  # frozen / dropped files and the hardest ones
        rep = env.sampler.report([c.clip_id for c in clips])
        metrics["sampling"] = {**{k: rep[k] for k in ("iteration", "dropped", "frozen")}, "hardest": rep["clips"][:10]}
    return metrics
