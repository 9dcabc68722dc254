"""Stage ``eval_tracking``: tracking metrics of GMT policies on held-out clips (paper, GMT evaluation table).

Protocol. Every clip of the split (default ``test``; levels and exclusions as params; captionless clips
such as the real G1 mocap form the ``unlabeled`` row) is tracked once from its first frame (reference state
initialization, :class:`~phygile.gmt.motion_lib.SequentialSampler`), one env per clip, with the policy's
deterministic action (the mean), until the first of: a failure termination (pelvis z, anchor gravity,
end-effector z; paper, GMT appendix), a diverged simulation, or the **end of the clip** — the 10 s episode
limit of training does not apply, so every clip runs to its end or its first failure. Domain randomization and observation noise are off by default
(``domain_rand`` / ``obs_noise`` turn them on: the sim-to-sim stress test).

Per clip: MPJPE (m, global, and root-relative ``mpjpe_local``), MPJAE (rad), MPJVE (rad/s) averaged over
the steps it ran (:mod:`phygile.gmt.mdp.metrics`), ``success`` (the clip was **completed**: tracked to its
last frame without a failure), the tracked duration (``tracked_s``, the survival) and its fraction of the
clip (``tracked_fraction`` = tracked steps / clip steps), and for a clip a failure ended its ``failure``: the
body that failed (the end effector furthest from its reference height for ``ee_z``, the pelvis for ``root_z``,
the anchor for ``anchor_ori``), its signed height error and the pelvis's at that step (m; < 0: below the
reference). Aggregates (overall and per difficulty level): means over clips of the errors, success rate, the
failure reasons, which body failed on which side (``failure_bodies``) and the median pelvis height error at a
failure: whether the clips end in a fall or with a limb off its path. Every policy gets the same clips and
seeds; the zero-action policy (PD on the default pose) is the baseline.

Rollouts: the first ``mcap_clips`` clips of every policy are written to ``<rollout_dir>/<policy>.mcap``
(one file per policy), one after another on the time axis (a 1 s gap between clips), robot and reference
bodies as ``foxglove.FrameTransforms``, the skeletons as ``foxglove.SceneUpdate``, joints on
``/joint_states``, per-step reward terms and per-clip metrics as JSON (:mod:`phygile.gmt.mcap_log`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from tensordict import TensorDict

from phygile.core.params import bounded, from_params
from phygile.core.progress import progress
from phygile.core.stats import percent_interval, wilson_interval
from phygile.data.motion import MotionClip, read_motions
from phygile.gmt.config import GMTConfig
from phygile.gmt.env import TrackingEnv
from phygile.gmt.mcap_log import RolloutWriter
from phygile.gmt.mdp import TRACKING_ERRORS
from phygile.gmt.motion_lib import MotionLibrary, SequentialSampler
from phygile.gmt.policy import env_action_kwargs
from phygile.gmt.train import select_clip_ids
from phygile.robot.g1 import G1, NUM_DOF
from phygile.sim.randomization import DomainRandConfig

Policy = Callable[[TensorDict], torch.Tensor]
UNLABELED = "unlabeled"  # the level row of clips without a difficulty label (captionless mocap)
FAILURES: tuple[str, ...] = ("root_z", "anchor_ori", "ee_z", "diverged")


@dataclass
class TrackingEvalConfig:
    """``params.yaml: eval_tracking``."""

    split: str = "test"
    levels: tuple[int, ...] | None = None  # None: every level
    exclude_levels: tuple[int, ...] = ()
    unlabeled: bool = True  # also evaluate the split's clips without a label (the "unlabeled" row)
    domain_rand: bool = False
    obs_noise: bool = False
    max_envs: int = bounded(64, ge=1)  # clips evaluated per batch of envs
    mcap_clips: int = bounded(4, ge=0)  # clips written to each policy's MCAP file
    seed: int = 0
    nthread: int = bounded(0, ge=0)
    torch_threads: int = bounded(1, ge=1)

    def __post_init__(self) -> None:
        if self.levels is not None:
            self.levels = tuple(int(v) for v in self.levels)
        self.exclude_levels = tuple(int(v) for v in self.exclude_levels)

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> TrackingEvalConfig:
        return from_params(cls, p, "eval_tracking")


def zero_action_policy(obs: TensorDict) -> torch.Tensor:
    """The baseline: zero actions, i.e. PD targets on the (randomized) default pose."""
    return torch.zeros(obs.batch_size[0], NUM_DOF, device=obs.device)


@dataclass
class _Recording:
    """Per-step data of one clip for the MCAP file (world frame, wxyz)."""

    body_pos: list[np.ndarray]
    body_quat: list[np.ndarray]
    ref_pos: list[np.ndarray]
    ref_quat: list[np.ndarray]
    joint_pos: list[np.ndarray]
    joint_vel: list[np.ndarray]
    terms: list[dict[str, float]]


def _run_batch(env: TrackingEnv, policy: Policy, record: int) -> tuple[list[dict[str, Any]], list[_Recording]]:
    """Track every env's clip once from frame 0; per-env results and recordings of the first ``record`` envs."""
    e = env.num_envs
    obs = env.reset()
    if hasattr(policy, "reset"):  # a mixture-of-experts actor: no routing state carried over from another batch
        policy.reset()
    active = torch.ones(e, dtype=torch.bool)
    sums = {k: torch.zeros(e, dtype=torch.float64) for k in TRACKING_ERRORS}
    steps = torch.zeros(e, dtype=torch.long)
    reason = [""] * e
    failure: list[dict[str, Any] | None] = [None] * e
    names = {"root_z": "pelvis", "anchor_ori": env.cfg.obs.anchor_body}
    recs = [_Recording([], [], [], [], [], [], []) for _ in range(record)]
    clip = env.clip.clone()
    horizon = int(torch.minimum(env.motion_lib.lengths[clip] - 1,
                                torch.full_like(clip, env.max_episode_length)).max())
    with torch.inference_mode():
        for _ in range(max(horizon, 1)):
            if record:
                state, ref = env.sim.state(), env.reference()
            obs, _, dones, extras = env.step(policy(obs))
            for i in range(record):
                if active[i]:
                    r = recs[i]
                    r.body_pos.append(state.body_pos[i].double().numpy())
                    r.body_quat.append(state.body_quat[i].double().numpy())
                    r.ref_pos.append(ref.body_pos[i].double().numpy())
                    r.ref_quat.append(ref.body_quat[i].double().numpy())
                    r.joint_pos.append(state.joint_pos[i].double().numpy())
                    r.joint_vel.append(state.joint_vel[i].double().numpy())
                    r.terms.append({k: float(v[i]) for k, v in extras["reward_terms"].items()})
            for k in TRACKING_ERRORS:
                sums[k] += torch.where(active, extras["errors"][k].double(), 0.0)
            steps += active.long()
            ended = active & dones.cpu()
            for i in ended.nonzero().flatten().tolist():
                if bool(extras["diverged"][i]):
                    reason[i] = "diverged"
                elif bool(extras["terminated"][i]):
                    reason[i] = next(n for n in FAILURES[:3] if bool(extras["reasons"][n][i]))
                    failure[i] = failure_record(reason[i], float(extras["height_offsets"]["root"][i]),
                                                extras["height_offsets"]["ee"][i].tolist(), env.cfg.end_effectors,
                                                names)
                else:  # the eval env has no time-out: a done without failure is the clip's end
                    reason[i] = "completed"
            active &= ~ended
            if not bool(active.any()):
                break
    lengths = env.motion_lib.lengths[clip]
    out = []
    for i in range(e):
        n = max(int(steps[i]), 1)
        res: dict[str, Any] = {k: float(sums[k][i]) / n for k in TRACKING_ERRORS}
        res["end"] = reason[i] or "completed"
        res["success"] = res["end"] == "completed"
        res["tracked_s"] = int(steps[i]) * env.dt
        res["tracked_fraction"] = min(1.0, int(steps[i]) / max(int(lengths[i]) - 1, 1))
        res["failure"] = failure[i]
        out.append(res)
    return out, recs


def failure_record(reason: str, root_offset: float, ee_offsets: list[float], ee_names: tuple[str, ...],
                   names: dict[str, str]) -> dict[str, Any]:
    """What ended a clip (``reason`` a failure term): the failing body — for ``ee_z`` the end effector furthest
    from its reference height, else ``names[reason]`` — its signed height error (the pelvis's for ``root_z``;
    none for the tilt of ``anchor_ori``) and the pelvis's, m (< 0: below the reference)."""
    if reason == "ee_z":
        j = int(np.argmax(np.abs(ee_offsets)))
        body, offset = ee_names[j], float(ee_offsets[j])
    else:
        body, offset = names[reason], (root_offset if reason == "root_z" else None)
    return {"reason": reason, "body": body, "height_offset_m": offset, "pelvis_height_offset_m": root_offset}


def _failure_key(f: dict[str, Any]) -> str:
    off = f["height_offset_m"]
    return f["body"] if off is None else f"{f['body']} {'below' if off < 0 else 'above'}"


def _aggregate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Means over clips of the errors; completed clips, their rate and its Wilson 95 % interval; failure counts,
    the failing bodies (:func:`failure_record`, counted by body and side) and the median pelvis height error at a
    failure."""
    if not rows:
        return {"num_clips": 0}
    keys = (*TRACKING_ERRORS, "tracked_fraction", "tracked_s")
    agg: dict[str, Any] = {k: float(np.mean([r[k] for r in rows])) for k in keys}
    agg["completed"] = sum(bool(r["success"]) for r in rows)
    agg["success_rate"] = agg["completed"] / len(rows)
    agg["success_ci95"] = list(wilson_interval(agg["completed"], len(rows)))
    agg["num_clips"] = len(rows)
    agg["failures"] = {f: sum(r["end"] == f for r in rows) for f in FAILURES}
    fails = [r["failure"] for r in rows if r.get("failure")]
    agg["failure_bodies"] = dict(sorted(Counter(_failure_key(f) for f in fails).items()))
    if fails:
        agg["pelvis_height_offset_at_failure_m"] = float(np.median([f["pelvis_height_offset_m"] for f in fails]))
    return agg


def _write_mcap(path: Path, robot: G1, recs: list[_Recording], rows: list[dict[str, Any]], dt: float) -> None:
    with RolloutWriter(path, robot.body_names, parents=robot.model.body_parentid) as w:
        t0 = 0.0
        for k, r in enumerate(recs):
            for s in range(len(r.body_pos)):
                w.write_step(t0 + s * dt, r.body_pos[s], r.body_quat[s], r.ref_pos[s], r.ref_quat[s], r.joint_pos[s],
                             r.joint_vel[s], r.terms[s], env_id=k)
            t0 += len(r.body_pos) * dt
            metrics = {key: float(v) for key, v in rows[k].items() if key not in ("end", "failure")}
            w.write_episode(t0, {**metrics, "clip_index": float(k)}, env_id=k)
            t0 += 1.0


def load_eval_clips(cfg: TrackingEvalConfig, motions_path: str | Path, difficulty_path: str | Path,
                    features_dir: str | Path) -> tuple[list[MotionClip], list[str]]:
    """The clips of ``cfg.split`` (levels, exclusions, unlabeled as configured) and each one's level row."""
    ids = select_clip_ids(difficulty_path, cfg.levels, cfg.exclude_levels, features_dir, cfg.split,
                          include_unlabeled=cfg.unlabeled)
    if not ids:
        raise ValueError(f"no clips in split {cfg.split!r} for levels {cfg.levels} ({difficulty_path})")
    clips = read_motions(motions_path, ids)
    level_of = pd.read_parquet(difficulty_path, columns=["clip_id", "level"]).set_index("clip_id")["level"]
    levels = [str(int(level_of[c.clip_id])) if c.clip_id in level_of.index else UNLABELED for c in clips]
    return clips, levels


def evaluate_tracking(cfg: TrackingEvalConfig, gmt_cfg: GMTConfig, dr_cfg: DomainRandConfig, robot: G1,
                      policies: dict[str, Policy], motions_path: str | Path, difficulty_path: str | Path,
                      features_dir: str | Path, rollout_dir: str | Path | None = None,
                      action_scale: float | list[float] | torch.Tensor = 0.25,
                      action_origin: str = "default", feedforward: str = "none") -> dict[str, Any]:
    """Tracking metrics of every policy on the split's clips (see the module docstring)."""
    clips, levels = load_eval_clips(cfg, motions_path, difficulty_path, features_dir)
    return track_clips(cfg, gmt_cfg, dr_cfg, robot, policies, clips, levels, rollout_dir, action_scale,
                       action_origin, feedforward)


def track_clips(cfg: TrackingEvalConfig, gmt_cfg: GMTConfig, dr_cfg: DomainRandConfig, robot: G1,
                policies: dict[str, Policy], clips: list[MotionClip], levels: list[str],
                rollout_dir: str | Path | None = None, action_scale: float | list[float] | torch.Tensor = 0.25,
                action_origin: str = "default", feedforward: str = "none",
                feedforward_of: dict[str, str] | None = None) -> dict[str, Any]:
    """Tracking metrics of every policy on ``clips`` (any source), aggregated overall and per ``levels`` row;
    ``feedforward_of`` names policies run with another PD feedforward than ``feedforward`` (one motion library
    for all)."""
    torch.set_num_threads(max(1, cfg.torch_threads))
    lib = MotionLibrary(robot, clips, fps=gmt_cfg.motion.fps)
    no_time_out = replace(gmt_cfg.terminations, episode_length_s=float(lib.durations.max()) + 1.0)
    eval_gmt = replace(gmt_cfg, obs=replace(gmt_cfg.obs, noise=cfg.obs_noise), terminations=no_time_out)
    dr = replace(dr_cfg, enabled=cfg.domain_rand and dr_cfg.enabled)
    result: dict[str, Any] = {"num_clips": len(clips), "split": cfg.split,
                              "clips": [{"clip_id": c.clip_id, "level": lv} for c, lv in zip(clips, levels, strict=True)]}
    bar = progress(desc="eval_tracking", total=len(policies) * len(clips), unit="clip")
    for name, policy in policies.items():
        rows: list[dict[str, Any]] = []
        recs: list[_Recording] = []
        for start in range(0, len(clips), cfg.max_envs):
            order = list(range(start, min(start + cfg.max_envs, len(clips))))
            env = TrackingEnv(robot, lib, eval_gmt, len(order), dr, seed=cfg.seed + start, nthread=cfg.nthread,
                              sampler=SequentialSampler(lib, order), action_scale=action_scale,
                              action_origin=action_origin, feedforward=(feedforward_of or {}).get(name, feedforward))
            record = max(0, min(cfg.mcap_clips - start, len(order)))
            batch_rows, batch_recs = _run_batch(env, policy, record)
            rows += batch_rows
            recs += batch_recs
            bar.set_postfix(policy=name, success=f"{np.mean([r['success'] for r in rows]):.2f}", refresh=False)
            bar.update(len(order))
        per_level = {}
        for lv in sorted(set(levels), key=lambda v: (v == UNLABELED, int(v) if v.isdigit() else 0)):
            per_level[lv] = _aggregate([r for r, c_lv in zip(rows, levels, strict=True) if c_lv == lv])
        result[name] = {"overall": _aggregate(rows), "per_level": per_level,
                        "per_clip": {c.clip_id: r for r, c in zip(rows, clips, strict=True)}}
        if rollout_dir is not None and recs:
            Path(rollout_dir).mkdir(parents=True, exist_ok=True)
            _write_mcap(Path(rollout_dir) / f"{name}.mcap", robot, recs, rows, 1.0 / lib.fps)
    bar.close()
    return result


def markdown_table(result: dict[str, Any], labels: dict[str, str]) -> str:
    """Overall and per-level table: completed % (clips tracked to their end, with the Wilson 95 % interval over
    clips), tracked % of the clip and survival (s) before the first failure, MPJPE / root-relative MPJPE (mm),
    MPJAE (rad), MPJVE (rad/s); the errors are means over the steps each clip was tracked."""
    head = ("| Policy | Level | Clips | Completed (%, 95 % CI) ↑ | Tracked (%) ↑ | Survival (s) ↑ | MPJPE (mm) ↓ "
            "| MPJPE-local (mm) ↓ | MPJAE (rad) ↓ | MPJVE (rad/s) ↓ |")
    lines = [head, "|" + "---|" * 10]

    def row(label: str, level: str, a: dict[str, Any]) -> str:
        return (f"| {label} | {level} | {a['num_clips']} | {percent_interval(a['completed'], a['num_clips'])} | "
                f"{100 * a['tracked_fraction']:.1f} | {a['tracked_s']:.2f} | {1000 * a['mpjpe']:.1f} | "
                f"{1000 * a['mpjpe_local']:.1f} | {a['mpjae']:.3f} | {a['mpjve']:.3f} |")

    for key, label in labels.items():
        if key not in result:
            continue
        lines.append(row(label, "all", result[key]["overall"]))
        for lv, a in result[key]["per_level"].items():
            lines.append(row(label, lv, a))
    notes = [failure_line(labels[k], result[k]["overall"]) for k in labels if k in result]
    if any(notes):
        lines += ["", "What ended the clips (all levels; the failing body, its side of the reference height, the "
                  "pelvis's median height error at the failure):", ""] + [f"* {n}" for n in notes if n]
    return "\n".join(lines) + "\n"


def failure_line(label: str, a: dict[str, Any]) -> str:
    """``"GMT: 26 of 33 clips — left_wrist_yaw_link below 10, …; pelvis -0.23 m"`` ('' without failures)."""
    bodies = a.get("failure_bodies") or {}
    if not bodies:
        return ""
    n = sum(bodies.values())
    parts = ", ".join(f"{k} {v}" for k, v in sorted(bodies.items(), key=lambda kv: (-kv[1], kv[0])))
    return (f"{label}: {n} of {a['num_clips']} clips — {parts}; pelvis "
            f"{a['pelvis_height_offset_at_failure_m']:+.2f} m")


#: row labels of the tracking table
POLICY_LABELS = {"trained": "GMT (PPO, MLP)", "zero_action": "Zero action", "zero_action_pd": "Zero action (plain PD)"}


def evaluate_policy_file(cfg: TrackingEvalConfig, gmt_cfg: GMTConfig, dr_cfg: DomainRandConfig, robot: G1,
                         policy_path: str | Path, clips: list[MotionClip], levels: list[str],
                         rollout_dir: str | Path | None = None) -> tuple[dict[str, Any], dict[str, Any], str]:
    """A ``policy.pt`` (:func:`~phygile.gmt.policy.load_policy`) against the zero-action baseline on ``clips``:
    (metrics without the per-clip rows, per-clip rows with the clip list, markdown table). The zero action runs
    in the policy's env (its action origin and PD feedforward); a policy trained with a feedforward is also
    compared with the zero action of plain PD (``zero_action_pd``): the feedforward alone and the policy on top."""
    from phygile.gmt.policy import load_policy

    actor, meta = load_policy(policy_path)
    policies: dict[str, Policy] = {"trained": actor, "zero_action": zero_action_policy}
    action = env_action_kwargs(meta)
    labels = {**POLICY_LABELS, "trained": policy_label(meta)}
    if action["feedforward"] != "none":
        policies["zero_action_pd"] = zero_action_policy
        labels["zero_action"] = f"Zero action (PD + {action['feedforward']} feedforward)"
    result = track_clips(cfg, gmt_cfg, dr_cfg, robot, policies, clips, levels, rollout_dir=rollout_dir,
                         feedforward_of={"zero_action_pd": "none"}, **action)
    per_clip = {"clips": result.pop("clips"), **{k: result[k].pop("per_clip") for k in policies}}
    table = f"# Motion tracking ({result['split']} split)\n\n" + markdown_table(result, labels)
    return result, per_clip, table


def policy_label(meta: dict[str, Any]) -> str:
    """The table label of a policy file: the tracker and its actor (MLP, or the mixture of experts with K)."""
    cfg = meta.get("actor_cfg") or {}
    if str(cfg.get("class_name", "")).endswith("MoEModel"):
        return f"GMT (PPO, MoE K={int(cfg.get('num_experts', 0)) + int(cfg.get('spare_experts', 0))})"
    return POLICY_LABELS["trained"]
