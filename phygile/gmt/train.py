"""PPO training of the general motion tracker with rsl-rl 5.x (paper, GMT appendix PPO table).

:func:`train_gmt` builds a :class:`~phygile.gmt.env.TrackingEnv` on the clips of the chosen difficulty
levels, an rsl-rl ``OnPolicyRunner`` (actor resolved by ``class_name``, so a mixture-of-experts actor can
replace the MLP without touching this code), and trains to ``iterations`` **total** iterations:

* checkpoints are rsl-rl's own ``model_<it>.pt`` in ``out_dir`` (``it`` = index of the last completed
  iteration, every ``save_interval`` and at the end);
* if ``out_dir`` already holds checkpoints, the latest is loaded (``torch.load(weights_only=True)``; the
  rsl-rl checkpoint holds only state dicts and ints) and training continues at ``it + 1``; a call
  whose target is already reached trains nothing;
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
import json
import math
import re
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import torch
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils.log_writer import LogWriter
from tensordict import TensorDict

from phygile.core.params import from_params
from phygile.data.motion import read_motions
from phygile.gmt.config import GMTConfig
from phygile.gmt.env import TrackingEnv
from phygile.gmt.motion_lib import MotionLibrary
from phygile.robot.g1 import G1
from phygile.sim.randomization import DomainRandConfig

_CKPT = re.compile(r"^model_(\d+)\.pt$")


@dataclass
class GMTTrainConfig:
    """PPO + run settings (``params.yaml: train_gmt``). PPO defaults: paper, GMT appendix PPO table.

    Paper network sizes: experts ``[2048, 1024, 512]``, critic ``[2048, 1024, 512]``; the defaults here
    are CPU-sized. ``iterations`` is the total target (resume continues up to it).
    """

    num_envs: int = 64
    iterations: int = 100
    save_interval: int = 50
    seed: int = 0
    levels: tuple[int, ...] = (1, 2)
    exclude_levels: tuple[int, ...] = (11, 12)
    max_clips: int | None = None  # first N matching clips (None: all)
    # PPO (paper, GMT appendix)
    num_steps_per_env: int = 24
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    learning_rate: float = 1e-3
    schedule: str = "adaptive"
    desired_kl: float = 0.01
    gamma: float = 0.99
    lam: float = 0.95
    clip_param: float = 0.2
    entropy_coef: float = 0.005
    value_loss_coef: float = 1.0
    max_grad_norm: float = 1.0
    use_clipped_value_loss: bool = True
    init_noise_std: float = 1.0
    empirical_normalization: bool = True
    # networks
    actor_class: str = "rsl_rl.models:MLPModel"
    actor_kwargs: dict[str, Any] = field(default_factory=dict)  # extra constructor args of actor_class
    actor_hidden_dims: tuple[int, ...] = (256, 128)
    critic_hidden_dims: tuple[int, ...] = (256, 128)
    activation: str = "elu"
    # env / evaluation
    action_scale: float = 0.25  # rad per unit action (constant; see phygile.gmt.env)
    eval_steps: int = 250
    eval_envs: int | None = None  # None: num_envs
    nthread: int = 0  # MuJoCo batch threads (0: all CPUs)
    torch_threads: int = 1
    device: str = "cpu"
    quiet: bool = True  # swallow rsl-rl's per-iteration console report

    def __post_init__(self) -> None:
        for name in ("levels", "exclude_levels", "actor_hidden_dims", "critic_hidden_dims"):
            setattr(self, name, tuple(int(v) for v in getattr(self, name)))
        if self.save_interval < 1:
            raise ValueError("train_gmt.save_interval must be >= 1")

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> GMTTrainConfig:
        return from_params(cls, p, "train_gmt")


def runner_config(cfg: GMTTrainConfig) -> dict[str, Any]:
    """The rsl-rl 5.x ``OnPolicyRunner`` config dict (actor/critic/algorithm resolved by ``class_name``)."""
    dist = {"class_name": "GaussianDistribution", "init_std": cfg.init_noise_std, "std_type": "scalar"}
    actor = {"class_name": cfg.actor_class, "hidden_dims": list(cfg.actor_hidden_dims), "activation": cfg.activation,
             "obs_normalization": cfg.empirical_normalization, "distribution_cfg": dist, **cfg.actor_kwargs}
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
    """rsl-rl log writer: keeps per-iteration scalars in memory and, with ``live_dir``, logs them to dvclive.

    The writer is built by rsl-rl (``cfg["logger"]``); :func:`train_gmt` sets :attr:`live_dir` and reads
    :attr:`history` through the class attribute :attr:`current` (one training run at a time per process).
    """

    live_dir: str | None = None
    resume: bool = False
    current: MetricsWriter | None = None

    def __init__(self, log_dir: str) -> None:
        self.log_dir = log_dir
        self.history: dict[int, dict[str, float]] = {}
        self._live: Any = None
        if MetricsWriter.live_dir is not None:
            from dvclive import Live

            self._live = Live(MetricsWriter.live_dir, resume=MetricsWriter.resume, save_dvc_exp=False, dvcyaml=None)
        MetricsWriter.current = self

    def add_scalar(self, tag: str, scalar_value: float, global_step: int) -> None:
        if tag.endswith("/time"):  # rsl-rl's wall-clock-indexed duplicates
            return
        value = float(scalar_value)
        self.history.setdefault(int(global_step), {})[tag] = value
        if self._live is not None and math.isfinite(value):
            self._live.step = int(global_step)
            self._live.log_metric(tag, value)

    def stop(self) -> None:
        if self._live is not None:
            self._live.end()
            self._live = None


def latest_checkpoint(out_dir: str | Path) -> tuple[Path, int] | None:
    """(path, iteration) of the highest ``model_<it>.pt`` in ``out_dir``, or None."""
    d = Path(out_dir)
    found = [(int(m.group(1)), p) for p in d.glob("model_*.pt") if (m := _CKPT.match(p.name))] if d.is_dir() else []
    if not found:
        return None
    it, path = max(found)
    return path, it


def select_clip_ids(difficulty_path: str | Path, levels: tuple[int, ...], exclude_levels: tuple[int, ...]) -> list[str]:
    """Clip ids of the chosen difficulty levels (``difficulty.parquet``), minus excluded clips/levels."""
    d = pd.read_parquet(difficulty_path, columns=["clip_id", "level", "excluded"])
    keep = d["level"].isin(levels) & ~d["level"].isin(exclude_levels) & ~d["excluded"].astype(bool)
    return sorted(d.loc[keep, "clip_id"].astype(str))


@torch.inference_mode()
def evaluate_policy(env: TrackingEnv, policy: Callable[[TensorDict], torch.Tensor], steps: int) -> dict[str, float]:
    """Run ``policy`` (deterministic: it must return the action mean) for ``steps`` steps from a full reset.

    Returns mean episode length (s; episodes still running at the end count with their length so far, so
    it is a lower bound when few end), MPJPE (m, per step and env, 14 tracked bodies, global), mean reward
    per step, the number of failures (terminations) and time-outs, and the number of diverged envs.
    """
    obs = env.reset()
    lengths: list[torch.Tensor] = []
    err_sum, rew_sum, fails, time_outs, diverged = 0.0, 0.0, 0, 0, 0
    for _ in range(steps):
        obs, rew, dones, extras = env.step(policy(obs))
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
        "time_outs": float(time_outs),
        "diverged": float(diverged),
        "steps": float(steps),
        "num_envs": float(env.num_envs),
    }


def _policy_fn(runner: OnPolicyRunner) -> Callable[[TensorDict], torch.Tensor]:
    model = runner.alg.get_policy()

    def act(obs: TensorDict) -> torch.Tensor:
        return model(obs.to(runner.device))  # stochastic_output=False: the mean

    return act


def train_gmt(cfg: GMTTrainConfig, gmt_cfg: GMTConfig, dr_cfg: DomainRandConfig, robot: G1,
              motions_path: str | Path, difficulty_path: str | Path, out_dir: str | Path,
              live_dir: str | Path | None = None) -> dict[str, Any]:
    """Train (or resume training of) the GMT with PPO; returns metrics (see the module docstring).

    Metrics: ``baseline``/``trained`` (:func:`evaluate_policy`), ``start_iteration``, ``end_iteration``
    (iterations completed in total), ``iterations_run``, ``iterations_per_s``, ``train_time_s``,
    ``checkpoint``, ``num_clips`` and ``last`` (the last iteration's logged scalars). Also written to
    ``out_dir/metrics.json``.
    """
    torch.set_num_threads(max(1, cfg.torch_threads))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ids = select_clip_ids(difficulty_path, cfg.levels, cfg.exclude_levels)
    if cfg.max_clips is not None:
        ids = ids[: cfg.max_clips]
    clips = read_motions(motions_path, ids)
    if not clips:
        raise ValueError(f"no clips for levels {cfg.levels} in {difficulty_path}")
    lib = MotionLibrary(robot, clips, fps=gmt_cfg.motion.fps, device=cfg.device)

    def make_env(num_envs: int, seed: int) -> TrackingEnv:
        return TrackingEnv(robot, lib, gmt_cfg, num_envs, dr_cfg, seed=seed, device=cfg.device,
                           action_scale=cfg.action_scale, nthread=cfg.nthread)

    torch.manual_seed(cfg.seed)
    env = make_env(cfg.num_envs, cfg.seed)
    eval_envs = cfg.eval_envs or cfg.num_envs
    eval_seed = cfg.seed + 10_000
    resume = latest_checkpoint(out)
    MetricsWriter.live_dir = None if live_dir is None else str(live_dir)
    MetricsWriter.resume = resume is not None
    MetricsWriter.current = None
    train_cfg = runner_config(cfg)
    quiet = contextlib.redirect_stdout(io.StringIO()) if cfg.quiet else contextlib.nullcontext()
    with quiet:
        runner = OnPolicyRunner(env, train_cfg, log_dir=str(out), device=cfg.device)
    runner.logger.git_status_repos = []  # no git diff of the environment into out_dir
    baseline = evaluate_policy(make_env(eval_envs, eval_seed), _policy_fn(runner), cfg.eval_steps)

    start = 0
    if resume is not None:
        path, it = resume
        state = torch.load(path, map_location=cfg.device, weights_only=True)
        runner.alg.load(state, None, strict=True)
        start = it + 1
        runner.current_learning_iteration = start
    todo = max(0, cfg.iterations - start)
    t0 = time.perf_counter()
    if todo:
        with quiet:
            runner.learn(todo, init_at_random_ep_len=False)
    train_time = time.perf_counter() - t0
    trained = evaluate_policy(make_env(eval_envs, eval_seed), _policy_fn(runner), cfg.eval_steps)
    writer = MetricsWriter.current
    history = writer.history if writer is not None else {}
    final = latest_checkpoint(out)
    metrics: dict[str, Any] = {
        "baseline": baseline,
        "trained": trained,
        "start_iteration": start,
        "end_iteration": start + todo,
        "iterations_run": todo,
        "iterations_per_s": todo / train_time if todo and train_time > 0 else 0.0,
        "train_time_s": train_time,
        "checkpoint": str(final[0]) if final else None,
        "num_clips": len(clips),
        "num_envs": cfg.num_envs,
        "last": history[max(history)] if history else {},
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return metrics
