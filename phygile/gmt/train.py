"""PPO training of the general motion tracker with rsl-rl 5.x (paper, GMT appendix PPO table).

:func:`train_gmt` builds a :class:`~phygile.gmt.env.TrackingEnv` on the clips of the chosen difficulty
levels, an rsl-rl ``OnPolicyRunner`` (actor resolved by ``class_name``, so a mixture-of-experts actor can
replace the MLP without touching this code), and trains to ``iterations`` **total** iterations:

* checkpoints are rsl-rl's own ``model_<it>.pt`` in ``out_dir/checkpoints`` (``it`` = index of the last
  completed iteration, every ``save_interval`` and at the end), next to ``signature.json`` (the hash of
  every setting that shapes the run except ``iterations``);
* if the checkpoints were made with the same signature, the latest readable one is loaded
  (``torch.load(weights_only=True)``; the rsl-rl checkpoint holds only state dicts and ints) and training
  continues at ``it + 1`` (raising ``iterations`` extends a finished run; a call whose target is already
  reached trains nothing); checkpoints of other settings are deleted and training starts afresh;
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
from rsl_rl.utils import resolve_class
from rsl_rl.utils.log_writer import LogWriter
from tensordict import TensorDict

from phygile.core.checkpoint import config_signature, save_checkpoint
from phygile.core.io import write_json
from phygile.core.params import from_params
from phygile.data.motion import read_motions
from phygile.gmt.config import GMTConfig
from phygile.gmt.env import TrackingEnv
from phygile.gmt.motion_lib import MotionLibrary
from phygile.robot.g1 import G1, NUM_DOF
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
    split: str | None = "train"  # clips of this feature split only (None: every split)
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
    action_scale: float | str = 0.25  # rad per unit action, or "effort": 0.25 · effort / kp per joint (mjlab)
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
        if tag.endswith("/time") or tag.startswith("Perf/"):  # wall-clock figures: not reproducible, not logged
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


def checkpoints(out_dir: str | Path) -> list[tuple[int, Path]]:
    """(iteration, path) of every rsl-rl ``model_<it>.pt`` in ``out_dir``, newest first."""
    d = Path(out_dir)
    found = [(int(m.group(1)), p) for p in d.glob("model_*.pt") if (m := _CKPT.match(p.name))] if d.is_dir() else []
    return sorted(found, reverse=True)


def latest_checkpoint(out_dir: str | Path) -> tuple[Path, int] | None:
    """(path, iteration) of the highest ``model_<it>.pt`` in ``out_dir``, or None."""
    found = checkpoints(out_dir)
    return (found[0][1], found[0][0]) if found else None


def select_clip_ids(difficulty_path: str | Path, levels: tuple[int, ...] | None, exclude_levels: tuple[int, ...],
                    features_dir: str | Path | None = None, split: str | None = None) -> list[str]:
    """Clip ids of the chosen difficulty levels (``difficulty.parquet``; ``levels=None``: all), minus excluded
    clips/levels, restricted to one feature ``split`` (``features_dir/clips.parquet``) when both are given."""
    d = pd.read_parquet(difficulty_path, columns=["clip_id", "level", "excluded"])
    keep = ~d["level"].isin(exclude_levels) & ~d["excluded"].astype(bool)
    if levels is not None:
        keep &= d["level"].isin(levels)
    ids = set(d.loc[keep, "clip_id"].astype(str))
    if features_dir is not None and split is not None:
        clips = pd.read_parquet(Path(features_dir) / "clips.parquet", columns=["clip_id", "split"])
        ids &= set(clips.loc[clips["split"] == split, "clip_id"].astype(str))
    return sorted(ids)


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
        "falls_per_s": fails / (n * env.num_envs * env.dt),
        "time_outs": float(time_outs),
        "diverged": float(diverged),
        "steps": float(steps),
        "num_envs": float(env.num_envs),
    }


def _policy_fn(actor: torch.nn.Module, device: str | torch.device = "cpu") -> Callable[[TensorDict], torch.Tensor]:
    def act(obs: TensorDict) -> torch.Tensor:
        return actor(obs.to(device))  # stochastic_output=False: the mean

    return act


# -- policy file -------------------------------------------------------------------------------------------------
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
    """Write the actor (state dict + how to rebuild it) atomically; loadable with ``weights_only=True``."""
    rc = runner_config(train_cfg)
    state = {
        "format": "phygile.gmt.policy/1",
        "actor_cfg": rc["actor"],
        "obs_groups": rc["obs_groups"],
        "obs_shapes": {k: list(obs[k].shape[1:]) for k in obs.keys()},
        "num_actions": int(NUM_DOF),
        "action_scale": action_scale.tolist() if isinstance(action_scale, torch.Tensor) else float(action_scale),
        "iteration": int(iteration),
        "actor_state_dict": {k: v.detach().cpu() for k, v in actor.state_dict().items()},
        **(extra or {}),
    }
    save_checkpoint(path, state)


def load_policy(path: str | Path, device: str | torch.device = "cpu") -> tuple[torch.nn.Module, dict[str, Any]]:
    """(actor in eval mode, the file's metadata) from :func:`save_policy`'s file (``weights_only=True``)."""
    state = torch.load(path, map_location=device, weights_only=True)
    if state.get("format") != "phygile.gmt.policy/1":
        raise ValueError(f"{path}: not a phygile GMT policy file (format {state.get('format')!r})")
    cls, kw = resolve_class(state["actor_cfg"])
    dummy = TensorDict({k: torch.zeros(1, *s) for k, s in state["obs_shapes"].items()}, batch_size=[1])
    actor = cls(dummy, state["obs_groups"], "actor", state["num_actions"], **kw).to(device)
    actor.load_state_dict(state.pop("actor_state_dict"))
    actor.eval()
    return actor, state


# -- resume ------------------------------------------------------------------------------------------------------
def run_signature(cfg: GMTTrainConfig, gmt_cfg: GMTConfig, dr_cfg: DomainRandConfig, clip_ids: list[str]) -> str:
    """Hash of everything that shapes a training run except its length (``iterations``) and logging."""
    skip = {"iterations", "save_interval", "quiet", "eval_steps", "eval_envs", "nthread"}
    train = {k: v for k, v in asdict(cfg).items() if k not in skip}
    return config_signature(train, asdict(gmt_cfg), asdict(dr_cfg), clip_ids)


def _resume_point(ckpt_dir: Path, signature: str) -> tuple[dict[str, Any], int] | None:
    """(state, iteration) of the newest readable checkpoint of this signature; clears other runs' files."""
    sig_file = ckpt_dir / "signature.json"
    same = sig_file.is_file() and json.loads(sig_file.read_text()).get("signature") == signature
    if not same:
        for _, f in checkpoints(ckpt_dir):
            f.unlink()
        write_json(sig_file, {"signature": signature})
        return None
    for it, f in checkpoints(ckpt_dir):
        try:
            return torch.load(f, map_location="cpu", weights_only=True), it
        except Exception:  # a file cut short by a kill during rsl-rl's (non-atomic) save
            f.unlink()
    return None


def train_gmt(cfg: GMTTrainConfig, gmt_cfg: GMTConfig, dr_cfg: DomainRandConfig, robot: G1,
              motions_path: str | Path, difficulty_path: str | Path, out_dir: str | Path,
              live_dir: str | Path | None = None, features_dir: str | Path | None = None) -> dict[str, Any]:
    """Train (or resume training of) the GMT with PPO; returns metrics (see the module docstring).

    Clips: ``cfg.levels`` of ``difficulty.parquet`` (minus excluded), of ``cfg.split`` when ``features_dir``
    is given. Metrics: ``baseline`` (the seeded untrained policy) / ``trained`` (:func:`evaluate_policy`),
    ``start_iteration``, ``end_iteration`` (iterations completed in total), ``iterations_run``,
    ``iterations_per_s``, ``env_steps_per_s``, ``train_time_s``, ``num_clips`` and ``last`` (the last
    iteration's logged scalars).
    """
    torch.set_num_threads(max(1, cfg.torch_threads))
    out = Path(out_dir)
    ckpt_dir = out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    ids = select_clip_ids(difficulty_path, cfg.levels, cfg.exclude_levels, features_dir, cfg.split)
    if cfg.max_clips is not None:
        ids = ids[: cfg.max_clips]
    clips = read_motions(motions_path, ids)
    if not clips:
        raise ValueError(f"no clips for levels {cfg.levels} (split {cfg.split}) in {difficulty_path}")
    lib = MotionLibrary(robot, clips, fps=gmt_cfg.motion.fps, device=cfg.device)
    action_scale = resolve_action_scale(cfg.action_scale, robot)

    def make_env(num_envs: int, seed: int) -> TrackingEnv:
        return TrackingEnv(robot, lib, gmt_cfg, num_envs, dr_cfg, seed=seed, device=cfg.device,
                           action_scale=action_scale, nthread=cfg.nthread)

    torch.manual_seed(cfg.seed)
    env = make_env(cfg.num_envs, cfg.seed)
    eval_envs = cfg.eval_envs or cfg.num_envs
    eval_seed = cfg.seed + 10_000
    resume = _resume_point(ckpt_dir, run_signature(cfg, gmt_cfg, dr_cfg, ids))
    MetricsWriter.live_dir = None if live_dir is None else str(live_dir)
    MetricsWriter.resume = resume is not None
    MetricsWriter.current = None
    train_cfg = runner_config(cfg)
    quiet = contextlib.redirect_stdout(io.StringIO()) if cfg.quiet else contextlib.nullcontext()
    with quiet:
        runner = OnPolicyRunner(env, train_cfg, log_dir=str(ckpt_dir), device=cfg.device)
    runner.logger.git_status_repos = []  # no git diff of the environment into out_dir
    actor = runner.alg.get_policy()
    baseline = evaluate_policy(make_env(eval_envs, eval_seed), _policy_fn(actor, cfg.device), cfg.eval_steps)

    start = 0
    if resume is not None:
        state, it = resume
        runner.alg.load(state, None, strict=True)
        start = it + 1
        runner.current_learning_iteration = start
    todo = max(0, cfg.iterations - start)
    t0 = time.perf_counter()
    if todo:
        with quiet:
            runner.learn(todo, init_at_random_ep_len=False)
    train_time = time.perf_counter() - t0
    actor = runner.alg.get_policy()
    trained = evaluate_policy(make_env(eval_envs, eval_seed), _policy_fn(actor, cfg.device), cfg.eval_steps)
    save_policy(out / "policy.pt", actor, cfg, env.get_observations(), start + todo - 1, action_scale,
                extra={"clip_ids": ids, "gmt": asdict(gmt_cfg)})
    writer = MetricsWriter.current
    history = writer.history if writer is not None else {}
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
        "num_clips": len(clips),
        "num_envs": cfg.num_envs,
        "last": {k: v for k, v in history[max(history)].items() if math.isfinite(v)} if history else {},
    }
    return metrics
