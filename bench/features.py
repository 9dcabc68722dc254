"""Benchmark: 262-D feature extraction vs. a bare ``mj_kinematics`` loop over the same frames.

Run: ``.venv/bin/python bench/features.py [--frames 20000] [--clips 5]``. Prints frames/s of both and
their ratio (goal ≥ 0.5: extraction costs at most one extra FK's worth of time per frame).
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from phygile.core.rotations import quat_from_axis_angle, quat_mul
from phygile.data.motion import MotionClip
from phygile.features.extract import FeatureConfig, canonicalize, extract_features, stance_offsets
from phygile.robot import G1


def synth_clips(robot: G1, frames: int, clips: int, fps: float, seed: int = 0) -> list[MotionClip]:
    """Smooth sinusoidal joint trajectories within limits + a turning walk with pitch/roll sway."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    out = []
    for k in range(clips):
        t = np.arange(frames // clips) / fps
        amp = (hi - lo) / 2 * rng.uniform(0.1, 0.4, 29)
        dof = (lo + hi) / 2 + amp * np.sin(2 * np.pi * rng.uniform(0.2, 1.5, 29) * t[:, None] + rng.uniform(0, 6.3, 29))
        psi = rng.uniform(-np.pi, np.pi) + 0.4 * t
        xy = np.cumsum(np.stack([np.cos(psi), np.sin(psi)], -1) / fps, axis=0)
        z = 0.76 + 0.02 * np.sin(2 * np.pi * 1.8 * t)
        tilt = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), 0.15 * np.sin(np.pi * t))
        quat = quat_mul(quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), psi), tilt)
        out.append(MotionClip(f"bench_{k}", fps, np.concatenate([xy, z[:, None]], 1), quat, dof))
    return out


def bare_fk(robot: G1, qpos: np.ndarray) -> None:
    m = robot.model
    d = mujoco.MjData(m)
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)


def best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--clips", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    robot = G1()
    cfg = FeatureConfig()
    clips = synth_clips(robot, args.frames, args.clips, cfg.fps)
    n = sum(c.num_frames for c in clips)
    qpos = np.concatenate([np.concatenate([*canonicalize(c.root_pos, c.root_quat), c.dof_pos], 1) for c in clips])
    stance_offsets(robot)  # one-time model query, cached on the robot
    t_fk = best_of(lambda: bare_fk(robot, qpos), args.repeats)
    t_feat = best_of(lambda: [extract_features(robot, c, cfg) for c in clips], args.repeats)
    fk_fps, feat_fps = n / t_fk, n / t_feat
    print(f"frames: {n} in {len(clips)} clips at {cfg.fps:g} fps (best of {args.repeats})")
    print(f"bare mj_kinematics loop: {fk_fps:12.0f} frames/s")
    print(f"extract_features:        {feat_fps:12.0f} frames/s")
    print(f"ratio extract/bare:      {feat_fps / fk_fps:12.3f}  (goal >= 0.5)")


if __name__ == "__main__":
    main()
