"""Benchmark: the whole PPO training loop in env-steps/s, split into its parts, against bare physics.

One PPO iteration (rsl-rl ``OnPolicyRunner.learn``, the ``train_gmt`` settings of ``params.yaml`` except the
env count) is timed in parts by wrapping the calls the loop makes:

* ``physics``: ``MujocoBatchSim.step`` (clamped PD targets, ``decimation`` MuJoCo substeps, divergence checks);
* ``mdp``: the rest of ``TrackingEnv.step`` — pushes, reference lookup, rewards, terminations, resets by
  reference state initialization, observations;
* ``inference``: the policy and value forward passes of the rollout (``alg.act``) and the transition storage
  (``alg.process_env_step``, which also updates the observation normalizers);
* ``update``: returns/advantages and the PPO epochs (``alg.compute_returns`` + ``alg.update``);
* ``other``: what is left of the iteration (rsl-rl's logger, NaN checks, device moves).

Prints env-steps/s of the whole loop and its ratio to bare ``Batch.step`` (:func:`env_throughput.raw_step_rate`)
measured in the same run, for each env count. Goal (issue #9): ratio ≥ 0.8 at 256 envs. ``--actor moe`` (or
``both``) times the mixture-of-experts actor (``train_gmt.moe``, :mod:`phygile.gmt.moe`) instead of / beside the
MLP; its rows also give the loop's ratio to the MLP loop of the same run.

Run: ``.venv/bin/python bench/train_throughput.py [--envs 128 256 512] [--iterations 3] [--nthread 0]
[--actor mlp|moe|both]``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import mujoco
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from env_throughput import _bench_clips, raw_step_rate

from phygile.core.params import load_params, section
from phygile.gmt import GMTConfig, MotionLibrary
from phygile.gmt.env import TrackingEnv
from phygile.gmt.moe import CLASS_NAME as MOE_CLASS
from phygile.gmt.train import GMTTrainConfig, ResumableRunner, actor_route_width, resolve_action_scale, runner_config
from phygile.robot import G1
from phygile.sim.randomization import DomainRandConfig

PARTS = ("physics", "mdp", "inference", "update", "other")


class Timers:
    """Accumulated wall time per part; :meth:`wrap` times every call of an object's method."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)

    def wrap(self, obj: Any, method: str, part: str) -> None:
        fn: Callable[..., Any] = getattr(obj, method)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.total[part] += time.perf_counter() - t0

        setattr(obj, method, timed)


def _sync(device: str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


def loop_rate(robot: G1, cfg: GMTTrainConfig, iterations: int) -> dict[str, float]:
    """Env-steps/s of ``iterations`` PPO iterations (after one warm-up iteration) and each part's share.

    ``cfg.backend`` / ``cfg.device`` pick the simulator and the torch device (``bench/device_check.py`` times
    the MuJoCo Warp backend on a GPU with it; the parts are then wall times of asynchronous GPU work, so only
    the whole loop's rate is exact there)."""
    torch.set_num_threads(max(1, cfg.torch_threads))
    torch.manual_seed(cfg.seed)
    lib = MotionLibrary(robot, _bench_clips(robot), device=cfg.device)
    route = actor_route_width(cfg)  # the MoE's routing context (0 for the MLP)
    env = TrackingEnv(robot, lib, GMTConfig(), cfg.num_envs, DomainRandConfig(), seed=0, nthread=cfg.nthread,
                      action_scale=resolve_action_scale(cfg.action_scale, robot), route_width=route,
                      clip_levels=torch.ones(lib.num_clips), device=cfg.device, backend=cfg.backend)
    with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl's model summary
        runner = ResumableRunner(env, runner_config(cfg), log_dir=None, device=cfg.device,
                                 update_threads=cfg.update_threads)
        runner.learn(1)  # warm-up (allocations, first MuJoCo contacts)
    timers = Timers()
    timers.wrap(env.sim, "step", "physics")
    timers.wrap(env, "step", "env")
    timers.wrap(runner.alg, "act", "inference")
    timers.wrap(runner.alg, "process_env_step", "inference")
    timers.wrap(runner.alg, "compute_returns", "update")
    timers.wrap(runner.alg, "update", "update")
    _sync(cfg.device)
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        runner.learn(iterations)
    _sync(cfg.device)
    wall = time.perf_counter() - t0
    t = dict(timers.total)
    t["mdp"] = t.pop("env") - t["physics"]
    t["other"] = wall - sum(t.values())
    steps = iterations * cfg.num_envs * cfg.num_steps_per_env
    return {"env_steps_per_s": steps / wall, **{f"{k}_share": t[k] / wall for k in PARTS}}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, nargs="+", default=[128, 256, 512])
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--nthread", type=int, default=0, help="MuJoCo batch threads (0: all CPUs)")
    ap.add_argument("--params", default="params.yaml", help="train_gmt settings (PPO, networks, action scale)")
    ap.add_argument("--update-threads", type=int, default=None, help="override train_gmt.update_threads")
    ap.add_argument("--actor", choices=("mlp", "moe", "both"), default="mlp",
                    help="the MLP of train_gmt, the MoE actor (train_gmt.moe), or both")
    args = ap.parse_args(argv)
    robot = G1()
    base = GMTTrainConfig.from_params(section(load_params(args.params), "train_gmt"))
    if args.update_threads is not None:
        base = replace(base, update_threads=args.update_threads)
    print(f"mujoco {mujoco.__version__}, torch threads {base.torch_threads} (update {base.update_threads or 'all'}), "
          f"batch nthread {args.nthread}, "
          f"{base.num_steps_per_env} steps/env, {base.num_learning_epochs} epochs x {base.num_mini_batches} mini-batches")
    actors = {"mlp": ["mlp"], "moe": ["moe"], "both": ["mlp", "moe"]}[args.actor]
    if "moe" in actors:
        m = base.moe
        print(f"moe: K={m.num_experts} top-{m.top_k}, experts {list(base.actor_hidden_dims)}, z_t {m.latent_dim}")
    head = f"{'envs':>5} {'actor':>5} {'raw':>9} {'loop':>9} {'loop/raw':>8} " + " ".join(f"{p:>9}" for p in PARTS)
    print(head + ("  moe/mlp" if args.actor == "both" else ""))
    for e in args.envs:
        raw = raw_step_rate(robot, e, args.nthread, steps=100)
        mlp_rate = None
        for actor in actors:
            cfg = replace(base, num_envs=e, nthread=args.nthread)
            cfg = replace(cfg, actor_class=MOE_CLASS if actor == "moe" else "rsl_rl.models:MLPModel",
                          actor_kwargs={})
            row = loop_rate(robot, cfg, args.iterations)
            rate = row["env_steps_per_s"]
            mlp_rate = rate if actor == "mlp" else mlp_rate
            shares = " ".join(f"{100 * row[f'{p}_share']:8.1f}%" for p in PARTS)
            vs = f"  {rate / mlp_rate:7.2f}" if actor == "moe" and mlp_rate else ""
            print(f"{e:>5} {actor:>5} {raw:9.0f} {rate:9.0f} {rate / raw:8.2f} {shares}{vs}")


if __name__ == "__main__":
    main()
