"""The batched simulator state the MDP sees (paper, GMT appendix). Backend-agnostic torch tensors.

Every backend (MuJoCo ``mujoco.batch`` on the CPU now, MuJoCo Warp on the GPU later) fills this same
structure, so observations, rewards and terminations are written once as pure functions of it.
Frames: world z up; quaternions wxyz; linear/angular body velocities in the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class SimState:
    """State of ``num_envs`` robots after the last physics step. Shapes use E envs, B bodies (incl. world 0)."""

    qpos: torch.Tensor  # (E, 36)  root pos 3, root quat 4, 29 joints
    qvel: torch.Tensor  # (E, 35)  root lin vel 3 (world), root ang vel 3 (body frame, MuJoCo), 29 joints
    body_pos: torch.Tensor  # (E, B, 3) world
    body_quat: torch.Tensor  # (E, B, 4) wxyz world
    body_lin_vel: torch.Tensor  # (E, B, 3) world, at the body origin
    body_ang_vel: torch.Tensor  # (E, B, 3) world
    contact_force: torch.Tensor  # (E, B) norm of the contact force on each body (N)
    time: torch.Tensor  # (E,) seconds since the episode's reset

    @property
    def num_envs(self) -> int:
        return int(self.qpos.shape[0])

    @property
    def joint_pos(self) -> torch.Tensor:
        return self.qpos[:, 7:]

    @property
    def joint_vel(self) -> torch.Tensor:
        return self.qvel[:, 6:]
