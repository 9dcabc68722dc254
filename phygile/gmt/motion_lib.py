"""Reference motions for the GMT: all clips resampled to 50 Hz, FK precomputed once, stored flat.

Every per-frame quantity of every clip lives in one concatenated tensor (frame axis first), addressed
by per-clip ``offsets``/``lengths``, so a batch of E environments on E different clips is one gather.

Velocities (world frame, matching :class:`~phygile.sim.state.SimState`):

* body linear velocity = d/dt of the body origin's world position (MuJoCo ``xpos``), and joint
  velocity = d/dt of the joint angle, by ``np.gradient`` (central differences inside the clip,
  one-sided at its two ends);
* body angular velocity (world) = log(q_{t+1} ⊗ q_{t−1}⁻¹) / (2·dt) inside the clip and the one-sided
  log(q_{t+1} ⊗ q_t⁻¹) / dt at its ends — the left-multiplied (spatial) increment, as MuJoCo's world
  frame ``cvel`` angular part.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Protocol

import numpy as np
import torch

from phygile.core import rotations as R
from phygile.core.rotations_torch import quat_rotate_inv
from phygile.data.ingest import resample
from phygile.data.motion import MotionClip
from phygile.robot.contact import foot_lowest_points
from phygile.robot.dynamics import reference_torques
from phygile.robot.g1 import G1
from phygile.robot.kinematics import forward_kinematics, lowest_point
from phygile.sim.state import SimState


@dataclass
class RefState:
    """Reference at some frames. Leading dims are the index shape (E,) or (E, K); world frame, wxyz."""

    joint_pos: torch.Tensor  # (..., 29)
    joint_vel: torch.Tensor  # (..., 29)
    root_pos: torch.Tensor  # (..., 3)
    root_quat: torch.Tensor  # (..., 4)
    root_lin_vel: torch.Tensor  # (..., 3) world
    root_ang_vel: torch.Tensor  # (..., 3) world
    body_pos: torch.Tensor  # (..., B, 3)
    body_quat: torch.Tensor  # (..., B, 4)
    body_lin_vel: torch.Tensor  # (..., B, 3) world, at the body origin
    body_ang_vel: torch.Tensor  # (..., B, 3) world

    def map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> RefState:
        return RefState(**{f.name: fn(getattr(self, f.name)) for f in fields(self)})

    def select(self, k: int) -> RefState:
        """Frame k of an (E, K, ...) command gather → (E, ...)."""
        return self.map(lambda t: t[:, k])


def _angular_velocity(quat: np.ndarray, dt: float) -> np.ndarray:
    """World angular velocity (T, ..., 3) of a quaternion track (T, ..., 4) by finite differences."""
    t = quat.shape[0]
    w = np.zeros(quat.shape[:-1] + (3,))
    if t < 2:
        return w
    w[0] = R.quat_log(R.quat_mul(quat[1], R.quat_conj(quat[0]))) / dt
    w[-1] = R.quat_log(R.quat_mul(quat[-1], R.quat_conj(quat[-2]))) / dt
    if t > 2:
        w[1:-1] = R.quat_log(R.quat_mul(quat[2:], R.quat_conj(quat[:-2]))) / (2 * dt)
    return w


def _linear_velocity(x: np.ndarray, dt: float) -> np.ndarray:
    return np.gradient(x, dt, axis=0) if x.shape[0] > 1 else np.zeros_like(x)


class MotionLibrary:
    """Reference motions resampled to ``fps`` with FK of all bodies precomputed (flat torch tensors)."""

    def __init__(self, robot: G1, clips: list[MotionClip], fps: float = 50.0, device: str | torch.device = "cpu",
                 dtype: torch.dtype = torch.float32) -> None:
        if not clips:
            raise ValueError("MotionLibrary needs at least one clip")
        self.fps = float(fps)
        self.dt = 1.0 / self.fps
        self.device = torch.device(device)
        self.robot = robot
        self.body_names = robot.body_names
        self.clip_ids = [c.clip_id for c in clips]
        root = robot.root_body
        cols: dict[str, list[np.ndarray]] = {f.name: [] for f in fields(RefState)}
        lengths = []
        for clip in clips:
            c = resample(clip, self.fps)
            kin = forward_kinematics(robot, c.qpos)
            bquat = R.mat_to_quat(kin.xmat)
            blin = _linear_velocity(kin.xpos, self.dt)
            bang = _angular_velocity(bquat, self.dt)
            parts = {
                "joint_pos": c.dof_pos, "joint_vel": _linear_velocity(c.dof_pos, self.dt),
                "root_pos": c.root_pos, "root_quat": R.quat_normalize(c.root_quat),
                "root_lin_vel": blin[:, root], "root_ang_vel": bang[:, root],
                "body_pos": kin.xpos, "body_quat": bquat, "body_lin_vel": blin, "body_ang_vel": bang,
            }
            for k, v in parts.items():
                cols[k].append(v)
            lengths.append(c.num_frames)
        self._data = {k: torch.as_tensor(np.concatenate(v), dtype=dtype, device=self.device) for k, v in cols.items()}
        self.lengths = torch.tensor(lengths, dtype=torch.long, device=self.device)
        self.offsets = torch.cumsum(self.lengths, 0) - self.lengths
        self._torques: torch.Tensor | None = None

    # -- sizes ----------------------------------------------------------------------------------
    @property
    def num_clips(self) -> int:
        return len(self.clip_ids)

    @property
    def num_frames(self) -> int:
        return int(self.lengths.sum())

    @property
    def durations(self) -> torch.Tensor:
        """(C,) seconds, (length − 1) / fps."""
        return (self.lengths - 1).to(torch.float64) / self.fps

    # -- gather ---------------------------------------------------------------------------------
    def frames(self, clip_idx: torch.Tensor, frame: torch.Tensor) -> RefState:
        """Reference at (clip, frame) pairs of any broadcastable shape; frames clamp to [0, length − 1]."""
        g = self.rows(*torch.broadcast_tensors(clip_idx.to(self.device).long(), frame.to(self.device).long()))
        return RefState(**{k: v[g] for k, v in self._data.items()})

    def rows(self, clip_idx: torch.Tensor, frame: torch.Tensor) -> torch.Tensor:
        """Flat row of (clip, frame) pairs in the concatenated tensors, frames clamped like :meth:`frames`."""
        clip_idx, frame = clip_idx.to(self.device).long(), frame.to(self.device).long()
        return self.offsets[clip_idx] + torch.minimum(frame.clamp_min(0), self.lengths[clip_idx] - 1)

    def joint_pos(self, clip_idx: torch.Tensor, frame: torch.Tensor) -> torch.Tensor:
        """(..., 29) reference joint positions only (the residual action origin), frames clamped like :meth:`frames`."""
        return self._data["joint_pos"][self.rows(clip_idx, frame)]

    def joint_vel(self, clip_idx: torch.Tensor, frame: torch.Tensor) -> torch.Tensor:
        """(..., 29) reference joint velocities only (the PD feedforward), frames clamped like :meth:`frames`."""
        return self._data["joint_vel"][self.rows(clip_idx, frame)]

    def joint_torques(self) -> torch.Tensor:
        """(num_frames, 29) inverse-dynamics joint torques of every frame (N·m; :func:`~phygile.robot.dynamics.
        reference_torques`, accelerations by ``np.gradient`` of the velocities inside each clip); computed on the
        first call (≈ 0.1 ms per frame), then cached. Row ``offsets[c] + f`` is clip c's frame f."""
        if self._torques is None:
            d = {k: v.double().cpu().numpy() for k, v in self._data.items()}
            qpos = np.concatenate([d["root_pos"], d["root_quat"], d["joint_pos"]], axis=1)
            root_ang_b = R.quat_rotate(R.quat_conj(d["root_quat"]), d["root_ang_vel"])  # MuJoCo: free joint's, local
            qvel = np.concatenate([d["root_lin_vel"], root_ang_b, d["joint_vel"]], axis=1)
            qacc = np.concatenate([_linear_velocity(qvel[o:o + n], self.dt) for o, n in
                                   zip(self.offsets.tolist(), self.lengths.tolist(), strict=True)])
            low = foot_lowest_points(self.robot, forward_kinematics(self.robot, qpos, with_geoms=True))
            tau = reference_torques(self.robot, qpos, qvel, qacc, low)
            self._torques = torch.as_tensor(tau, dtype=self._data["joint_pos"].dtype, device=self.device)
        return self._torques

    def command_frames(self, clip_idx: torch.Tensor, frame: torch.Tensor, offsets: Sequence[int]) -> RefState:
        """(E, K, ...) reference at ``frame + offsets`` (e.g. :attr:`ObsConfig.command_offsets`)."""
        off = torch.as_tensor(list(offsets), dtype=torch.long, device=self.device)
        return self.frames(clip_idx[:, None], frame.to(self.device).long()[:, None] + off)


def ref_to_sim_state(ref: RefState, time: torch.Tensor | None = None,
                     contact_force: torch.Tensor | None = None) -> SimState:
    """The SimState of a robot exactly at the reference (perfect tracking; also a reset state)."""
    n = ref.root_pos.shape[0]
    root_ang_b = quat_rotate_inv(ref.root_quat, ref.root_ang_vel)  # MuJoCo: free-joint ang vel in body frame
    z = ref.root_pos.new_zeros
    return SimState(
        qpos=torch.cat([ref.root_pos, ref.root_quat, ref.joint_pos], -1),
        qvel=torch.cat([ref.root_lin_vel, root_ang_b, ref.joint_vel], -1),
        body_pos=ref.body_pos.clone(),
        body_quat=ref.body_quat.clone(),
        body_lin_vel=ref.body_lin_vel.clone(),
        body_ang_vel=ref.body_ang_vel.clone(),
        contact_force=z(ref.body_pos.shape[:-1]) if contact_force is None else contact_force,
        time=z(n) if time is None else time,
    )


class MotionSampler(Protocol):
    """Strategy that picks (clip, start frame) for environment resets; replaceable (e.g. a curriculum)."""

    def sample(self, n: int, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(clip_idx (n,) long, frame (n,) long)."""
        ...


def check_weights(weights: torch.Tensor | Sequence[float], n: int, device: torch.device | str) -> torch.Tensor:
    """``weights`` as (n,) float64 on ``device``; raises unless all are ≥ 0 and not all zero (a sampler's
    per-clip weights)."""
    w = torch.as_tensor(weights, dtype=torch.float64, device=device)
    if w.shape != (n,) or bool((w < 0).any()) or not bool((w > 0).any()):
        raise ValueError(f"per-clip weights must be ({n},), ≥ 0, not all zero")
    return w


class UniformSampler:
    """Clip ∝ duration (or uniform over clips) × optional per-clip weights; start frame uniform.

    ``set_weights`` is the hook a later curriculum / level sampler uses to reweight clips; ``groups`` / ``shares``
    give each group of clips an exact share (:meth:`set_group_shares`).
    """

    def __init__(self, lib: MotionLibrary, by_duration: bool = True, weights: torch.Tensor | None = None,
                 groups: Sequence[int] | None = None, shares: Sequence[float] | None = None) -> None:
        self.lengths = lib.lengths
        self.by_duration = by_duration
        self.weights = torch.ones(lib.num_clips, dtype=torch.float64, device=lib.device)
        if weights is not None:
            self.set_weights(weights)
        if groups is not None or shares is not None:  # exact group shares (replace ``weights``)
            if groups is None or shares is None:
                raise ValueError("groups and shares go together")
            self.set_group_shares(groups, shares)
        self.initial_weights = self.weights.clone()  # as constructed (exact group shares): a schedule's base

    def set_weights(self, weights: torch.Tensor) -> None:
        self.weights = check_weights(weights, self.weights.numel(), self.lengths.device)

    def set_plain(self, weights: torch.Tensor) -> None:
        """The per-clip weights a schedule (the level curriculum) sets: :meth:`set_weights` here; samplers that
        reweight on top of them (adaptive sampling) keep them as their base."""
        self.set_weights(weights)

    def set_group_shares(self, groups: Sequence[int], shares: Sequence[float]) -> None:
        """Per-clip weights so that clips of group ``g`` are drawn with probability ``shares[g]`` in all (clip ∝
        duration, or uniform, inside a group, as the sampler draws). An empty group's share goes to the others;
        when no clip is in a group with a positive share, every clip is drawn as without groups."""
        g = torch.as_tensor(list(groups), dtype=torch.long, device=self.lengths.device)
        if g.shape != self.weights.shape:
            raise ValueError(f"groups must have one entry per clip ({self.weights.numel()}), got {g.numel()}")
        if g.numel() and (int(g.min()) < 0 or int(g.max()) >= len(shares)):
            raise ValueError(f"group ids must lie in [0, {len(shares)}) (one share each), got {sorted(set(g.tolist()))}")
        if any(not math.isfinite(v) or v < 0 for v in shares):
            raise ValueError(f"shares must be finite and >= 0, got {list(shares)}")
        base = self.base
        present = [k for k in range(len(shares)) if bool((g == k).any()) and shares[k] > 0]
        if not present:
            self.set_weights(torch.ones_like(self.weights))
            return
        total = sum(shares[k] for k in present)
        w = torch.zeros_like(self.weights)
        for k in present:
            w[g == k] = shares[k] / total / base[g == k].sum()
        self.set_weights(w)

    @property
    def base(self) -> torch.Tensor:
        """(N,) float64 draw weight of each clip before the per-clip weights: its length in frames − 1 when
        drawing ∝ duration, else 1."""
        return (self.lengths - 1).clamp_min(1).to(torch.float64) if self.by_duration else torch.ones_like(self.weights)

    @property
    def probs(self) -> torch.Tensor:
        p = self.base * self.weights
        return p / p.sum()

    def sample(self, n: int, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        clip = torch.multinomial(self.probs, n, replacement=True, generator=generator)
        u = torch.rand(n, generator=generator, dtype=torch.float64, device=self.lengths.device)
        frame = (u * self.lengths[clip]).long().clamp_max(self.lengths[clip] - 1)
        return clip, frame


class SequentialSampler:
    """Clips in a fixed order, each from its first frame (evaluation: env i of the first reset gets ``order[i]``).

    Every call continues the cycle through ``order`` (default: all clips), so later resets replay clips.
    """

    def __init__(self, lib: MotionLibrary, order: Sequence[int] | None = None) -> None:
        ids = list(range(lib.num_clips)) if order is None else [int(i) for i in order]
        if not ids or min(ids) < 0 or max(ids) >= lib.num_clips:
            raise ValueError(f"order must hold clip indices in [0, {lib.num_clips})")
        self.order = torch.tensor(ids, dtype=torch.long, device=lib.device)
        self._next = 0

    def sample(self, n: int, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        k = (self._next + torch.arange(n, device=self.order.device)) % self.order.numel()
        self._next = (self._next + n) % self.order.numel()
        clip = self.order[k]
        return clip, torch.zeros_like(clip)


def standing_clip(robot: G1, seconds: float, fps: float = 50.0, dof: np.ndarray | None = None) -> MotionClip:
    """A standing pose held for ``seconds`` at the origin, heading 0: joint angles ``dof`` (default: the robot's
    'stand' keyframe; the tracker's q_default is :meth:`GMTConfig.default_dof`), the pelvis at the height where
    the lowest collision geom touches the floor."""
    n = max(2, round(seconds * fps) + 1)
    q = np.concatenate([[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0], robot.default_dof if dof is None else dof])
    q[2] -= float(lowest_point(robot, forward_kinematics(robot, q[None], with_geoms=True))[0])
    return MotionClip("stand", fps, np.tile(q[:3], (n, 1)), np.tile(q[3:7], (n, 1)), np.tile(q[7:], (n, 1)),
                      source="phygile stand")
