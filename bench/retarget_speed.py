"""Benchmark: retargeting solver speed (frames/s on one core) against the 200 frames/s goal.

Input: the embedded default BVH files (``data/raw/bvh/``, 2 × 6 s at 30 fps) and, for real-motion variety,
a G1 Moves clip exported onto a human-proportioned skeleton (:func:`phygile.retarget.export.g1_to_bvh`).
Rows: the full solver (frame tasks + posture, joint / velocity limits, self-collision avoidance; orientation
targets from the files' joint rotations where the maps ask for them — the rest-pose calibration runs once
per skeleton before the timed frames and is not counted), the solver
without self-collision avoidance, and the baseline — bare MuJoCo forward kinematics of the same frames, the
floor of any per-frame IK (one FK per QP iteration). The process is pinned to one CPU core and torch / BLAS to
one thread.

Run: ``.venv/bin/python bench/retarget_speed.py [--repeats 3]``. Prints frames/s, ms/frame, QP iterations per
frame, the ratio to the 200 frames/s goal and solver time / FK time.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import mujoco
import numpy as np

from phygile.data.formats import read_motion
from phygile.data.ingest import resample
from phygile.retarget.bvh import format_bvh, parse_bvh
from phygile.retarget.export import g1_to_bvh
from phygile.retarget.human import HumanMotion, bvh_to_human, read_human
from phygile.retarget.joint_map import load_joint_map
from phygile.retarget.solver import Retargeter, SolverConfig
from phygile.robot import G1

GOAL_FPS = 200.0


def inputs(robot: G1) -> list[tuple[str, HumanMotion]]:
    out = [("generic", read_human("data/raw/bvh/demo_walk_wave.bvh", "bvh", None, 0.01, "y")),
           ("lafan1", read_human("data/raw/bvh/demo_squat_turn.bvh", "bvh", None, 0.01, "y"))]
    clip = resample(read_motion("data/raw/g1-moves/motions/J_Dance5_Hype.csv", "mjlab_csv", 60.0), 30.0)
    bvh = parse_bvh(format_bvh(g1_to_bvh(robot, clip.qpos[:600], 30.0, proportions={"legs": 1.25, "arms": 1.35,
                                                                                    "torso": 1.2})), "dance.bvh")
    out.append(("generic", bvh_to_human(bvh, "dance", unit_scale=0.01, up_axis="y")))
    return out


def fk_seconds(robot: G1, qpos: np.ndarray) -> float:
    m, d = robot.model, mujoco.MjData(robot.model)
    t0 = time.perf_counter()
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    robot = G1()
    clips = inputs(robot)
    frames = sum(h.num_frames for _, h in clips)
    print(f"retarget speed: {len(clips)} clips, {frames} frames, one core "
          f"(affinity {sorted(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else 'n/a'})")
    print(f"{'solver':<34} {'frames/s':>9} {'ms/frame':>9} {'iters/frame':>12} {'÷ goal':>7} {'÷ FK':>7}")
    for label, cfg in (("full (self-collision avoidance)", SolverConfig()),
                       ("no self-collision avoidance", SolverConfig(self_collision=False))):
        solvers = {name: Retargeter(robot, load_joint_map(name), cfg) for name in {n for n, _ in clips}}
        best, iters, fk = np.inf, 0, np.inf
        for _ in range(a.repeats):
            t, it, f = 0.0, 0, 0.0
            for name, h in clips:
                s = solvers[name].solve(h)
                t += s.solve_seconds
                it += s.iterations
                f += fk_seconds(robot, s.qpos)
            best, iters, fk = min(best, t), it, min(fk, f)
        fps = frames / best
        print(f"{label:<34} {fps:9.0f} {1000 * best / frames:9.2f} {iters / frames:12.2f} {fps / GOAL_FPS:7.2f} "
              f"{best / fk:7.0f}")
    print(f"{'baseline: bare FK per frame':<34} {frames / fk:9.0f} {1000 * fk / frames:9.3f}")


if __name__ == "__main__":
    main()
