"""GMT observations (paper, GMT appendix observation table; mjlab ``tasks/tracking`` style).

Pure functions of (SimState, reference command frames, previous actions, config). Groups:

* ``policy`` (616 = 520 + 6 + 3 + 29 + 29 + 29): command, anchor orientation error (6D), base angular
  velocity (body frame), joint positions − default, joint velocities, previous actions; uniform noise
  on the four proprioceptive/anchor terms only.
* ``critic`` (748 = 520 + 3 + 6 + 42 + 84 + 3 + 3 + 29 + 29 + 29): privileged, noise-free.
* ``future`` (E, 5, 65): the long-horizon command frames, for the future-command encoder.

Command frame (65): reference joint pos − default (29), reference joint vel (29), reference root position
(3) and root quaternion (4) in the **robot root's heading frame**: x/y of the reference root relative to
the robot root rotated by the inverse of the robot root's yaw; z the reference root's absolute height
(ground z = 0); the quaternion yaw(q_robot_root)⁻¹ ⊗ q_ref_root with w ≥ 0. The command is therefore
invariant to a yaw rotation + horizontal translation of the world (robot and reference together).
"""

from __future__ import annotations

import torch

from phygile.core.rotations_torch import quat_conj, quat_mul, quat_rotate_inv, quat_to_6d, yaw_quat
from phygile.gmt.config import GMTIndices, ObsConfig
from phygile.gmt.motion_lib import RefState
from phygile.sim.state import SimState

Tensor = torch.Tensor


def command_frames(state: SimState, ref_cmd: RefState, idx: GMTIndices) -> Tensor:
    """(E, K, 65) command from the (E, K, ...) reference frames (see the module docstring)."""
    root_pos = state.body_pos[:, idx.root]
    heading = yaw_quat(state.body_quat[:, idx.root])[:, None]  # (E, 1, 4)
    k = ref_cmd.root_pos.shape[1]
    rel = quat_rotate_inv(heading.expand(-1, k, -1), ref_cmd.root_pos - root_pos[:, None])
    pos = torch.cat([rel[..., :2], ref_cmd.root_pos[..., 2:]], -1)
    quat = quat_mul(quat_conj(heading).expand(-1, k, -1), ref_cmd.root_quat)
    quat = torch.where(quat[..., :1] < 0, -quat, quat)
    return torch.cat([ref_cmd.joint_pos - idx.default_dof, ref_cmd.joint_vel, pos, quat], -1)


def anchor_ori_error_6d(state: SimState, ref: RefState, idx: GMTIndices) -> Tensor:
    """(E, 6) reference anchor orientation in the robot anchor frame, q_robot⁻¹ ⊗ q_ref, as 6D."""
    return quat_to_6d(quat_mul(quat_conj(state.body_quat[:, idx.anchor]), ref.body_quat[:, idx.anchor]))


def anchor_pos_error(state: SimState, ref: RefState, idx: GMTIndices) -> Tensor:
    """(E, 3) reference anchor position in the robot anchor frame."""
    a = idx.anchor
    return quat_rotate_inv(state.body_quat[:, a], ref.body_pos[:, a] - state.body_pos[:, a])


def body_pos_in_anchor(state: SimState, idx: GMTIndices) -> Tensor:
    """(E, 14·3) tracked body positions relative to the robot anchor, in the anchor frame."""
    a_pos, a_quat = state.body_pos[:, idx.anchor, None], state.body_quat[:, idx.anchor, None]
    n = idx.tracked.numel()
    p = quat_rotate_inv(a_quat.expand(-1, n, -1), state.body_pos[:, idx.tracked] - a_pos)
    return p.flatten(1)


def body_ori_in_anchor(state: SimState, idx: GMTIndices) -> Tensor:
    """(E, 14·6) tracked body orientations in the robot anchor frame, as 6D."""
    n = idx.tracked.numel()
    a_quat = state.body_quat[:, idx.anchor, None].expand(-1, n, -1)
    return quat_to_6d(quat_mul(quat_conj(a_quat), state.body_quat[:, idx.tracked])).flatten(1)


def base_lin_vel(state: SimState, idx: GMTIndices) -> Tensor:
    """(E, 3) root linear velocity in the root (body) frame."""
    return quat_rotate_inv(state.body_quat[:, idx.root], state.body_lin_vel[:, idx.root])


def base_ang_vel(state: SimState, idx: GMTIndices) -> Tensor:
    """(E, 3) root angular velocity in the root (body) frame."""
    return quat_rotate_inv(state.body_quat[:, idx.root], state.body_ang_vel[:, idx.root])


def _uniform(x: Tensor, half_width: float, generator: torch.Generator | None) -> Tensor:
    u = torch.rand(x.shape, generator=generator, dtype=x.dtype, device=x.device)
    return x + (2 * u - 1) * half_width


def policy_terms(state: SimState, ref_cmd: RefState, prev_actions: Tensor, idx: GMTIndices, cfg: ObsConfig,
                 noise: bool | None = None, generator: torch.Generator | None = None,
                 command: Tensor | None = None) -> dict[str, Tensor]:
    """Named policy terms in concatenation order; noise (default ``cfg.noise``) drawn from ``generator``."""
    o = cfg
    ref = ref_cmd.select(0)
    terms = {
        "command": command_frames(state, ref_cmd, idx).flatten(1) if command is None else command,
        "anchor_ori": anchor_ori_error_6d(state, ref, idx),
        "base_ang_vel": base_ang_vel(state, idx),
        "joint_pos": state.joint_pos - idx.default_dof,
        "joint_vel": state.joint_vel,
        "actions": prev_actions,
    }
    if o.noise if noise is None else noise:
        for name, width in (("anchor_ori", o.noise_anchor_ori), ("base_ang_vel", o.noise_ang_vel),
                            ("joint_pos", o.noise_joint_pos), ("joint_vel", o.noise_joint_vel)):
            terms[name] = _uniform(terms[name], width, generator)
    return terms


def critic_terms(state: SimState, ref_cmd: RefState, prev_actions: Tensor, idx: GMTIndices,
                 command: Tensor | None = None) -> dict[str, Tensor]:
    """Named privileged (noise-free) critic terms in concatenation order."""
    ref = ref_cmd.select(0)
    return {
        "command": command_frames(state, ref_cmd, idx).flatten(1) if command is None else command,
        "anchor_pos": anchor_pos_error(state, ref, idx),
        "anchor_ori": anchor_ori_error_6d(state, ref, idx),
        "body_pos": body_pos_in_anchor(state, idx),
        "body_ori": body_ori_in_anchor(state, idx),
        "base_lin_vel": base_lin_vel(state, idx),
        "base_ang_vel": base_ang_vel(state, idx),
        "joint_pos": state.joint_pos - idx.default_dof,
        "joint_vel": state.joint_vel,
        "actions": prev_actions,
    }


def compute_observations(state: SimState, ref_cmd: RefState, prev_actions: Tensor, idx: GMTIndices,
                         cfg: ObsConfig, noise: bool | None = None,
                         generator: torch.Generator | None = None) -> dict[str, Tensor]:
    """{"policy": (E, 616), "critic": (E, 748), "future": (E, 5, 65)}.

    ``ref_cmd`` is the reference at ``cfg.command_offsets`` ((E, K, ...), current frame first), e.g.
    ``MotionLibrary.command_frames(clip, frame, cfg.command_offsets)``; ``prev_actions`` the last action.
    """
    k = cfg.num_command_frames
    if ref_cmd.root_pos.shape[1] != k:
        raise ValueError(f"ref_cmd has {ref_cmd.root_pos.shape[1]} frames, config wants {k}")
    cmd = command_frames(state, ref_cmd, idx)
    flat = cmd.flatten(1)
    pol = policy_terms(state, ref_cmd, prev_actions, idx, cfg, noise, generator, command=flat)
    crit = critic_terms(state, ref_cmd, prev_actions, idx, command=flat)
    return {"policy": torch.cat(list(pol.values()), -1), "critic": torch.cat(list(crit.values()), -1),
            "future": cmd[:, k - cfg.long_horizon:]}
