"""MCAP rollouts of generate–simulate–select runs: the executed robot beside the reference it was given.

One file per call; prompts one after another on the time axis (a 1 s gap), every executed step as
``foxglove.FrameTransforms`` / ``SceneUpdate`` / ``/joint_states`` (:class:`~phygile.gmt.mcap_log.RolloutWriter`)
and each prompt's record (success, MPJPE, tries, executed seconds) on ``/episode_metrics``.
"""

from __future__ import annotations

from pathlib import Path

from phygile.finetune.horizon import Performance
from phygile.gmt.mcap_log import RolloutWriter
from phygile.robot.g1 import G1


def write_performances(path: str | Path, robot: G1, runs: list[Performance]) -> None:
    """Write the executions of ``runs`` to one MCAP file (see the module docstring); nothing for no runs."""
    if not runs:
        return
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with RolloutWriter(path, robot.body_names, parents=robot.model.body_parentid) as w:
        t0 = 0.0
        for k, p in enumerate(runs):
            n = 0
            for j, e in enumerate(p.executions):
                dt = 1.0 / e.fps
                for s in range(0 if j == 0 else 1, e.steps + 1):  # segments share their junction row
                    w.write_step(t0 + n * dt, e.body_pos[s], e.body_quat[s], e.ref_body_pos[s], e.ref_body_quat[s],
                                 e.qpos[s, 7:], e.qvel[s, 6:], {"mpjpe": float(e.mpjpe_steps[s - 1]) if s else 0.0},
                                 env_id=k)
                    n += 1
            t0 += n / (p.executions[0].fps if p.executions else 50.0)
            rec = p.record()
            w.write_episode(t0, {"success": float(rec["success"]), "mpjpe_m": rec["mpjpe_m"],
                                 "tries": float(rec["tries"]), "executed_s": rec["generated_executed_s"],
                                 "prompt_index": float(k)}, env_id=k)
            t0 += 1.0

