"""Tracking errors of the evaluation (paper, GMT evaluation: MPJPE, MPJAE, MPJVE), per env and step.

Pure functions of (SimState, reference at the same frame); means over the 14 tracked bodies or the 29 joints:

* ``mpjpe``       — ‖p_b − p̂_b‖ in the world frame (m);
* ``mpjpe_local`` — root-relative: ‖(p_b − p_root) − (p̂_b − p̂_root)‖ (m), the error left once the
  global drift of the root is removed;
* ``mpjae``       — |q_j − q̂_j| (rad);
* ``mpjve``       — |q̇_j − q̂̇_j| (rad/s).
"""

from __future__ import annotations

import torch

from phygile.gmt.config import GMTIndices
from phygile.gmt.motion_lib import RefState
from phygile.sim.state import SimState

Tensor = torch.Tensor

TRACKING_ERRORS: tuple[str, ...] = ("mpjpe", "mpjpe_local", "mpjae", "mpjve")


def mpjpe(state: SimState, ref: RefState, bodies: Tensor) -> Tensor:
    """(E,) mean per-body position error in metres, global frame, over ``bodies``."""
    return (state.body_pos[:, bodies] - ref.body_pos[:, bodies]).norm(dim=-1).mean(-1)


def mpjpe_local(state: SimState, ref: RefState, bodies: Tensor, root: int) -> Tensor:
    """(E,) root-relative mean per-body position error (m)."""
    p = state.body_pos[:, bodies] - state.body_pos[:, root, None]
    q = ref.body_pos[:, bodies] - ref.body_pos[:, root, None]
    return (p - q).norm(dim=-1).mean(-1)


def mpjae(state: SimState, ref: RefState) -> Tensor:
    """(E,) mean absolute joint angle error (rad)."""
    return (state.joint_pos - ref.joint_pos).abs().mean(-1)


def mpjve(state: SimState, ref: RefState) -> Tensor:
    """(E,) mean absolute joint velocity error (rad/s)."""
    return (state.joint_vel - ref.joint_vel).abs().mean(-1)


def tracking_errors(state: SimState, ref: RefState, idx: GMTIndices) -> dict[str, Tensor]:
    """{name: (E,)} for every name of :data:`TRACKING_ERRORS`."""
    return {
        "mpjpe": mpjpe(state, ref, idx.tracked),
        "mpjpe_local": mpjpe_local(state, ref, idx.tracked, idx.root),
        "mpjae": mpjae(state, ref),
        "mpjve": mpjve(state, ref),
    }
