"""Execution of reference motion by the trained GMT in MuJoCo: what the simulated robot actually does.

Paper, "Closed-Loop Refinement": every generated motion is validated in simulation with the trained GMT
tracker and scored by MPJPE (mean over tracked bodies and steps of the distance between the tracked and
the target body positions, :func:`phygile.gmt.mdp.metrics.tracking_errors`). :meth:`Tracker.execute` runs a
batch of references, one env each, with the policy's deterministic action, no domain randomization and no
observation noise, from either the reference's first frame (reference state initialization) or a given
simulator state (:class:`SimStart`: where an executed prefix ended, the receding-horizon loop), until the
first of a failure termination (the paper's: pelvis z, anchor gravity, end-effector z), a diverged
simulation, or the end of the reference. Result per reference: the executed trajectory (qpos at the 50 Hz
control rate, world frame, the start state included), success, the end reason and the errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from phygile.data.motion import MotionClip
from phygile.gmt.config import GMTConfig
from phygile.gmt.env import TrackingEnv
from phygile.gmt.motion_lib import MotionLibrary, SequentialSampler, standing_clip
from phygile.gmt.policy import env_action_kwargs, load_policy
from phygile.robot.g1 import G1, NUM_DOF
from phygile.sim.randomization import DomainRandConfig

#: how an execution ends: failures (as in eval_tracking) or the end of the reference
ENDS = ("completed", "root_z", "anchor_ori", "ee_z", "diverged")


@dataclass
class SimStart:
    """Simulator state an execution starts from: qpos (36,), qvel (35,), the last action (29,)."""

    qpos: np.ndarray
    qvel: np.ndarray
    action: np.ndarray = field(default_factory=lambda: np.zeros(NUM_DOF))


@dataclass
class Execution:
    """One executed reference. Arrays have one row per control step plus the start state (S + 1 rows)."""

    qpos: np.ndarray  # (S+1, 36) executed, world frame
    ref_qpos: np.ndarray  # (S+1, 36) the reference at the same instants (50 Hz)
    body_pos: np.ndarray  # (S+1, B, 3) executed bodies (world), for MCAP
    body_quat: np.ndarray  # (S+1, B, 4)
    ref_body_pos: np.ndarray  # (S+1, B, 3)
    ref_body_quat: np.ndarray  # (S+1, B, 4)
    qvel: np.ndarray  # (S+1, 35)
    actions: np.ndarray  # (S+1, 29) the last action applied at each row (row 0: the start's)
    end: str  # one of ENDS
    mpjpe_steps: np.ndarray  # (S,) per-step MPJPE (m)
    fps: float

    @property
    def mpjpe(self) -> float:
        """Mean MPJPE (m) over the steps run (0 steps: 0)."""
        return float(self.mpjpe_steps.mean()) if len(self.mpjpe_steps) else 0.0

    @property
    def end_state(self) -> SimStart:
        """Where the robot is after the last step (the next segment's start)."""
        return SimStart(self.qpos[-1].copy(), self.qvel[-1].copy(), self.actions[-1].copy())

    def truncate(self, steps: int) -> Execution:
        """The first ``steps`` control steps of this execution (``completed`` if it ran that far)."""
        k = min(int(steps), self.steps)
        end = "completed" if k < self.steps else self.end
        return Execution(self.qpos[: k + 1], self.ref_qpos[: k + 1], self.body_pos[: k + 1], self.body_quat[: k + 1],
                         self.ref_body_pos[: k + 1], self.ref_body_quat[: k + 1], self.qvel[: k + 1],
                         self.actions[: k + 1], end, self.mpjpe_steps[:k], self.fps)

    @property
    def success(self) -> bool:
        return self.end == "completed"

    @property
    def steps(self) -> int:
        return int(self.qpos.shape[0]) - 1

    def clip(self, clip_id: str, text: str = "") -> MotionClip:
        """The executed motion as a :class:`MotionClip` (world frame, control rate)."""
        from phygile.data.motion import Caption

        q = self.qpos
        return MotionClip(clip_id, self.fps, q[:, :3].copy(), q[:, 3:7].copy(), q[:, 7:].copy(),
                          source="phygile execute", captions=[Caption(text)] if text else [])


class Tracker:
    """A trained GMT policy (``policy.pt``) with the env settings it was trained under, executing references."""

    def __init__(self, robot: G1, policy_path: str | Path, gmt_cfg: GMTConfig, nthread: int = 0,
                 torch_threads: int = 1) -> None:
        path = Path(policy_path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no trained tracker; run `dvc repro train_gmt` first")
        self.robot, self.gmt_cfg, self.nthread = robot, gmt_cfg, int(nthread)
        self.path = path
        self.actor, self.meta = load_policy(path)
        self.action_kwargs = env_action_kwargs(self.meta)  # action scale, origin, feedforward
        self.torch_threads = max(1, int(torch_threads))

    def standing(self, seconds: float) -> MotionClip:
        """The tracker's default pose (q_default) standing on the floor for ``seconds`` at the control rate."""
        return standing_clip(self.robot, seconds, self.gmt_cfg.motion.fps, self.gmt_cfg.default_dof(self.robot))

    def execute(self, clips: list[MotionClip], starts: list[SimStart | None] | None = None,
                record_bodies: bool = True, seed: int = 0) -> list[Execution]:
        """Track each clip once (one env per clip); see the module docstring."""
        if not clips:
            return []
        if starts is not None and len(starts) != len(clips):
            raise ValueError(f"{len(starts)} start states for {len(clips)} clips")
        threads = torch.get_num_threads()  # the generator's, restored below
        torch.set_num_threads(self.torch_threads)  # MuJoCo's batch threads need the cores while it steps
        try:
            return self._execute(clips, starts, record_bodies, seed)
        finally:
            torch.set_num_threads(threads)

    def _execute(self, clips: list[MotionClip], starts: list[SimStart | None] | None, record_bodies: bool,
                 seed: int) -> list[Execution]:
        lib = MotionLibrary(self.robot, clips, fps=self.gmt_cfg.motion.fps)
        term = replace(self.gmt_cfg.terminations, episode_length_s=float(lib.durations.max()) + 1.0)
        cfg = replace(self.gmt_cfg, obs=replace(self.gmt_cfg.obs, noise=False), terminations=term)
        n = len(clips)
        env = TrackingEnv(self.robot, lib, cfg, n, DomainRandConfig(enabled=False), seed=seed, nthread=self.nthread,
                          sampler=SequentialSampler(lib), auto_reset=False, **self.action_kwargs)
        obs = env.get_observations()
        given = [i for i, s in enumerate(starts or []) if s is not None]
        if given:
            s = [starts[i] for i in given]  # type: ignore[index]
            obs = env.set_state(torch.tensor(given), torch.as_tensor(np.stack([x.qpos for x in s])),
                                torch.as_tensor(np.stack([x.qvel for x in s])),
                                torch.as_tensor(np.stack([x.action for x in s]), dtype=torch.float32))
        lengths = (lib.lengths - 1).clamp_min(1)
        horizon = int(lengths.max())
        active = torch.ones(n, dtype=torch.bool)
        end = ["completed"] * n
        steps = torch.zeros(n, dtype=torch.long)
        rows: list[tuple[np.ndarray, ...]] = []

        def snapshot() -> tuple[np.ndarray, ...]:
            st, ref = env.sim.state(), env.reference()
            q = st.qpos.double().numpy()
            rq = np.concatenate([ref.root_pos, ref.root_quat, ref.joint_pos], -1).astype(np.float64)
            if not record_bodies:
                return q, st.qvel.double().numpy(), rq, None, None, None, None
            return (q, st.qvel.double().numpy(), rq, st.body_pos.double().numpy(), st.body_quat.double().numpy(),
                    ref.body_pos.double().numpy(), ref.body_quat.double().numpy())

        errs: list[np.ndarray] = []
        acts: list[np.ndarray] = []
        rows.append(snapshot())
        if hasattr(self.actor, "reset"):  # a mixture-of-experts actor routes each batch afresh
            self.actor.reset()
        with torch.inference_mode():
            for _ in range(horizon):
                action = self.actor(obs)
                obs, _, dones, extras = env.step(action)
                rows.append(snapshot())
                errs.append(extras["mpjpe"].double().numpy())
                acts.append(env.actions.double().numpy().copy())
                steps += active.long()
                ended = active & dones.cpu()
                for i in ended.nonzero().flatten().tolist():
                    if bool(extras["diverged"][i]):
                        end[i] = "diverged"
                    elif bool(extras["terminated"][i]):
                        end[i] = next(k for k in ENDS[1:4] if bool(extras["reasons"][k][i]))
                active &= ~ended
                if not bool(active.any()):
                    break
        nb = self.robot.model.nbody
        out = []
        for i in range(n):
            k = int(steps[i])

            def col(j: int, width: tuple[int, ...], k: int = k, i: int = i) -> np.ndarray:
                if rows[0][j] is None:
                    return np.zeros((k + 1, nb, *width))
                return np.stack([r[j][i] for r in rows[: k + 1]])

            start = starts[i] if starts is not None else None
            a0 = start.action if start is not None else np.zeros(NUM_DOF)
            out.append(Execution(
                qpos=col(0, ()), ref_qpos=col(2, ()), body_pos=col(3, (3,)), body_quat=col(4, (4,)),
                ref_body_pos=col(5, (3,)), ref_body_quat=col(6, (4,)), qvel=col(1, ()),
                actions=np.stack([np.asarray(a0, np.float64), *[a[i] for a in acts[:k]]]),
                end=end[i], mpjpe_steps=np.array([e[i] for e in errs[:k]]), fps=float(lib.fps)))
        return out
