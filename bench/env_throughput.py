"""Benchmark: GMT environment throughput in env-steps/s (one env step = 4 physics substeps, 50 Hz control).

Columns (each a function ``(robot, num_envs, nthread, steps) -> env_steps_per_s`` in :data:`COLUMNS`):

* ``raw``: bare ``mujoco.batch.Batch.step(nstep=4)`` with random controls — the physics floor;
* ``sim``: :meth:`MujocoBatchSim.step` + its :class:`SimState` (clamping, divergence checks, torch state);
* ``env``: the full :class:`~phygile.gmt.env.TrackingEnv` step (domain-randomized physics with pushes,
  reference lookup, rewards, terminations, resets by reference state initialization, the 616/748-D
  observations) with random actions on procedural level-1/2 clips. Goal: ``env/raw`` ≥ 0.7.

Run: ``.venv/bin/python bench/env_throughput.py [--envs 64 256] [--steps 200] [--nthread 0]``.
Prints each column's rate and its ratio to ``raw`` (the backend's overhead over bare physics).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import mujoco
import numpy as np
import torch
from mujoco.batch import Batch

from phygile.robot import G1
from phygile.sim.mujoco_backend import MujocoBatchSim

RateFn = Callable[[G1, int, int, int], float]
WARMUP = 5


def _random_targets(robot: G1, num_envs: int, steps: int, seed: int = 0) -> np.ndarray:
    """(steps, E, 29) joint targets: default pose + N(0, 0.1) rad, clipped to the joint limits."""
    rng = np.random.default_rng(seed)
    t = robot.default_dof + rng.normal(0.0, 0.1, (steps, num_envs, robot.default_dof.size))
    return np.clip(t, robot.joint_limits[:, 0], robot.joint_limits[:, 1])


def raw_step_rate(robot: G1, num_envs: int, nthread: int = 0, steps: int = 200) -> float:
    """Env-steps/s of bare ``Batch.step(nstep=decimation)`` (persistent batch, as the backend uses)."""
    batch = Batch(robot.model, num_envs, nthread=nthread, persistent=True)
    batch.reset(keyframe=robot.model.key("stand").id)
    ctrl = batch.bind("ctrl")
    targets = _random_targets(robot, num_envs, steps + WARMUP)
    nstep = robot.cfg.decimation
    for k in range(WARMUP):
        ctrl[:] = targets[k]
        batch.step(nstep=nstep)
    t0 = time.perf_counter()
    for k in range(WARMUP, WARMUP + steps):
        ctrl[:] = targets[k]
        batch.step(nstep=nstep)
    return num_envs * steps / (time.perf_counter() - t0)


def _timed_rate(step: Callable[[torch.Tensor], object], inputs: torch.Tensor, num_envs: int, steps: int) -> float:
    """Env-steps/s of ``step(inputs[k])`` over ``steps`` calls after ``WARMUP`` untimed ones."""
    for k in range(WARMUP):
        step(inputs[k])
    t0 = time.perf_counter()
    for k in range(WARMUP, WARMUP + steps):
        step(inputs[k])
    return num_envs * steps / (time.perf_counter() - t0)


def sim_step_rate(robot: G1, num_envs: int, nthread: int = 0, steps: int = 200) -> float:
    """Env-steps/s of ``MujocoBatchSim.step`` (which also builds the torch ``SimState``)."""
    sim = MujocoBatchSim(robot, num_envs, nthread=nthread)
    targets = torch.from_numpy(_random_targets(robot, num_envs, steps + WARMUP)).float()
    return _timed_rate(sim.step, targets, num_envs, steps)


def _bench_clips(robot: G1) -> list:
    from phygile.data.synth.library import generate_clip

    rng = np.random.default_rng(0)
    return [generate_clip(fam, rng, robot, 30.0, 4.0, cid=f"{fam}_{i}")[0]
            for i, fam in enumerate(("stand", "wave", "walk", "squat"))]


def env_step_rate(robot: G1, num_envs: int, nthread: int = 0, steps: int = 200) -> float:
    """Env-steps/s of the full ``TrackingEnv.step`` (random actions, N(0, 0.5))."""
    from phygile.gmt import GMTConfig, MotionLibrary
    from phygile.gmt.env import TrackingEnv
    from phygile.sim.randomization import DomainRandConfig

    torch.set_num_threads(1)  # as training (phygile.gmt.train): torch threads would fight the batch threads
    lib = MotionLibrary(robot, _bench_clips(robot))
    env = TrackingEnv(robot, lib, GMTConfig(), num_envs, DomainRandConfig(), seed=0, nthread=nthread)
    gen = torch.Generator().manual_seed(0)
    actions = 0.5 * torch.randn(steps + WARMUP, num_envs, 29, generator=gen)
    with torch.inference_mode():
        return _timed_rate(env.step, actions, num_envs, steps)


#: name → rate function (``raw`` first: the baseline of the ratios).
COLUMNS: dict[str, RateFn] = {"raw": raw_step_rate, "sim": sim_step_rate, "env": env_step_rate}


def run(robot: G1, envs: list[int], nthread: int, steps: int) -> list[dict[str, float]]:
    """One row per env count: ``{"num_envs": E, <column>: rate, ...}``."""
    rows = []
    for e in envs:
        row: dict[str, float] = {"num_envs": e}
        for name, fn in COLUMNS.items():
            row[name] = fn(robot, e, nthread, steps)
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--nthread", type=int, default=0, help="Batch threads (0: all CPUs)")
    args = ap.parse_args(argv)
    robot = G1()
    print(f"mujoco {mujoco.__version__}, torch threads {torch.get_num_threads()}, batch nthread {args.nthread}")
    names = list(COLUMNS)
    header = f"{'envs':>6} " + " ".join(f"{n + ' steps/s':>14}" for n in names)
    header += " " + " ".join(f"{n + '/raw':>10}" for n in names[1:])
    print(header)
    for row in run(robot, args.envs, args.nthread, args.steps):
        line = f"{row['num_envs']:>6} " + " ".join(f"{row[n]:>14.0f}" for n in names)
        line += " " + " ".join(f"{row[n] / row['raw']:>10.3f}" for n in names[1:])
        print(line)


if __name__ == "__main__":
    main()
