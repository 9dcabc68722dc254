"""GMT rewards (paper, GMT appendix reward table; mjlab ``tasks/tracking/mdp/rewards``).

Tracking terms are r = exp(−e / σ²) with, over the 14 tracked bodies (B̄ = mean over bodies):

* anchor position:   e = ‖p̂_a − p_a‖²                    (world; w 0.8, σ 0.2)
* anchor orientation: e = θ(q̂_a, q_a)²                    (θ = angle of q̂⁻¹ ⊗ q; w 0.5, σ 0.4)
* body position:     e = B̄ ‖p̃_b − p_b‖²                  (w 1.0, σ 0.3)
* body orientation:  e = B̄ θ(q̃_b, q_b)²                  (w 1.0, σ 0.4)
* body lin. velocity: e = B̄ ‖v̂_b − v_b‖²                  (world; w 1.0, σ 1.0)
* body ang. velocity: e = B̄ ‖ω̂_b − ω_b‖²                  (world; w 1.0, σ 3.14)

where p̃, q̃ are the reference bodies re-anchored onto the robot (mjlab ``body_pos_relative_w``): the
reference anchor is moved to the robot anchor's x/y (keeping the reference anchor height) and rotated by
the yaw of q_a ⊗ q̂_a⁻¹. Regularizers: action rate ‖a_t − a_{t−1}‖² (w −0.1), joint-limit violations as
a count of joints outside their range (w −10), undesired contacts as a count of bodies other than the
ankle-roll and wrist-yaw links with contact force > 1 N (w −0.1). The joint-limit count has a tolerance
(``joint_limit_tolerance``, rad) for MuJoCo's soft limits: counted from the hard limit, a pure PD tracking of
the reference (the zero action of the residual action space) earns −4.8 per step from it, more than the
tracking terms' +3.7, so ending an episode early *paid* (docs/tracker.md). ``joint_limit_form: soft`` replaces
the count by mjlab's ``joint_pos_limits``: the radians by which joints leave the central
``joint_limit_soft_factor`` share of their range, summed (the tolerance is then unused).

dt: with ``RewardConfig.scale_by_dt`` (mjlab's convention; on in ``params.yaml``) every term is multiplied by the
control step the env passes in, which keeps returns in the range of PPO's absolute value-clip (docs/tracker.md).
"""

from __future__ import annotations

import torch

from phygile.core.rotations_torch import quat_conj, quat_error_angle, quat_mul, quat_rotate, yaw_quat
from phygile.gmt.config import GMTIndices, RewardConfig
from phygile.gmt.motion_lib import RefState
from phygile.sim.state import SimState

Tensor = torch.Tensor


def exp_kernel(err: Tensor, sigma: float) -> Tensor:
    return torch.exp(-err / (sigma * sigma))


def align_reference(robot_anchor_pos: Tensor, robot_anchor_quat: Tensor, ref_anchor_pos: Tensor,
                    ref_anchor_quat: Tensor, ref_body_pos: Tensor, ref_body_quat: Tensor) -> tuple[Tensor, Tensor]:
    """Reference bodies (E, N, 3|4) re-anchored on the robot anchor (x/y position and yaw), as mjlab."""
    delta_pos = torch.cat([robot_anchor_pos[:, :2], ref_anchor_pos[:, 2:]], -1)[:, None]
    delta_yaw = yaw_quat(quat_mul(robot_anchor_quat, quat_conj(ref_anchor_quat)))[:, None]
    n = ref_body_pos.shape[1]
    dq = delta_yaw.expand(-1, n, -1)
    pos = delta_pos + quat_rotate(dq, ref_body_pos - ref_anchor_pos[:, None])
    return pos, quat_mul(dq, ref_body_quat)


def anchor_pos_error(state: SimState, ref: RefState, idx: GMTIndices) -> Tensor:
    a = idx.anchor
    return (ref.body_pos[:, a] - state.body_pos[:, a]).square().sum(-1)


def anchor_ori_error(state: SimState, ref: RefState, idx: GMTIndices) -> Tensor:
    a = idx.anchor
    return quat_error_angle(ref.body_quat[:, a], state.body_quat[:, a]).square()


def _aligned(state: SimState, ref: RefState, idx: GMTIndices) -> tuple[Tensor, Tensor]:
    a, t = idx.anchor, idx.tracked
    return align_reference(state.body_pos[:, a], state.body_quat[:, a], ref.body_pos[:, a], ref.body_quat[:, a],
                           ref.body_pos[:, t], ref.body_quat[:, t])


def body_pos_error(state: SimState, ref: RefState, idx: GMTIndices) -> Tensor:
    pos, _ = _aligned(state, ref, idx)
    return (pos - state.body_pos[:, idx.tracked]).square().sum(-1).mean(-1)


def body_ori_error(state: SimState, ref: RefState, idx: GMTIndices) -> Tensor:
    _, quat = _aligned(state, ref, idx)
    return quat_error_angle(quat, state.body_quat[:, idx.tracked]).square().mean(-1)


def body_lin_vel_error(state: SimState, ref: RefState, idx: GMTIndices) -> Tensor:
    t = idx.tracked
    return (ref.body_lin_vel[:, t] - state.body_lin_vel[:, t]).square().sum(-1).mean(-1)


def body_ang_vel_error(state: SimState, ref: RefState, idx: GMTIndices) -> Tensor:
    t = idx.tracked
    return (ref.body_ang_vel[:, t] - state.body_ang_vel[:, t]).square().sum(-1).mean(-1)


def action_rate(actions: Tensor, prev_actions: Tensor) -> Tensor:
    return (actions - prev_actions).square().sum(-1)


def joint_limit_violations(joint_pos: Tensor, limits: Tensor, tolerance: float = 0.0) -> Tensor:
    """Number of joints outside [lo − tolerance, hi + tolerance] per env (float).

    ``tolerance`` (rad) absorbs the penetration of MuJoCo's *soft* joint-limit constraint: a joint held
    against its stop under load sits 0.005–0.05 rad beyond it (measured, docs/tracker.md), which the paper's
    simulator (hard limits) would not count as exceeding the range."""
    lo, hi = limits[:, 0] - tolerance, limits[:, 1] + tolerance
    return ((joint_pos < lo) | (joint_pos > hi)).sum(-1).to(joint_pos.dtype)


def joint_limit_excess(joint_pos: Tensor, limits: Tensor, factor: float = 0.9) -> Tensor:
    """Σ_j rad by which q_j leaves the soft range mid_j ± factor·(hi_j − lo_j)/2 per env (mjlab ``joint_pos_limits``)."""
    mid, half = limits.mean(-1), 0.5 * factor * (limits[:, 1] - limits[:, 0])
    return ((mid - half - joint_pos).clamp_min(0) + (joint_pos - mid - half).clamp_min(0)).sum(-1)


def joint_limit_penalty(joint_pos: Tensor, limits: Tensor, cfg: RewardConfig) -> Tensor:
    """The joint-limit term of ``cfg.joint_limit_form``: :func:`joint_limit_violations` ("count", the paper's)
    or :func:`joint_limit_excess` ("soft", mjlab's), per env."""
    if cfg.joint_limit_form == "count":
        return joint_limit_violations(joint_pos, limits, cfg.joint_limit_tolerance)
    return joint_limit_excess(joint_pos, limits, cfg.joint_limit_soft_factor)


def undesired_contacts(contact_force: Tensor, bodies: Tensor, threshold: float) -> Tensor:
    """Number of ``bodies`` with contact force above ``threshold`` per env (float)."""
    return (contact_force[:, bodies] > threshold).sum(-1).to(contact_force.dtype)


def compute_rewards(state: SimState, ref: RefState, actions: Tensor, prev_actions: Tensor, idx: GMTIndices,
                    cfg: RewardConfig, dt: float) -> tuple[Tensor, dict[str, Tensor]]:
    """(total (E,), {name: weighted term (E,)}) for the step that produced ``state`` with ``actions``; ``dt`` is
    the control step (s), which scales every term when ``cfg.scale_by_dt``."""
    c = cfg
    terms = {
        "anchor_pos": c.anchor_pos_w * exp_kernel(anchor_pos_error(state, ref, idx), c.anchor_pos_sigma),
        "anchor_ori": c.anchor_ori_w * exp_kernel(anchor_ori_error(state, ref, idx), c.anchor_ori_sigma),
        "body_pos": c.body_pos_w * exp_kernel(body_pos_error(state, ref, idx), c.body_pos_sigma),
        "body_ori": c.body_ori_w * exp_kernel(body_ori_error(state, ref, idx), c.body_ori_sigma),
        "body_lin_vel": c.body_lin_vel_w * exp_kernel(body_lin_vel_error(state, ref, idx), c.body_lin_vel_sigma),
        "body_ang_vel": c.body_ang_vel_w * exp_kernel(body_ang_vel_error(state, ref, idx), c.body_ang_vel_sigma),
        "action_rate": c.action_rate_w * action_rate(actions, prev_actions),
        "joint_limit": c.joint_limit_w * joint_limit_penalty(state.joint_pos, idx.joint_limits, c),
        "undesired_contacts": c.undesired_contacts_w
        * undesired_contacts(state.contact_force, idx.undesired_contact, c.contact_threshold),
    }
    if c.scale_by_dt:
        terms = {k: v * dt for k, v in terms.items()}
    return torch.stack(list(terms.values())).sum(0), terms
