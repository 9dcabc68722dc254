"""GMT early terminations and time-outs (paper, GMT appendix; mjlab ``tasks/tracking`` terminations).

* ``root_z``: |z_pelvis − ẑ_pelvis| > 0.3 m;
* ``anchor_ori``: |g_z − ĝ_z| > 0.8 where g = gravity projected into the anchor (torso) frame, robot vs
  reference (mjlab ``bad_anchor_ori``: the z-components, i.e. the difference in tilt from upright);
* ``ee_z``: any end effector (ankle-roll, wrist-yaw links) |z − ẑ| > 0.3 m (world heights);
* time-out: ``state.time ≥ episode_length_s`` (10 s), or the motion ended when the caller says so.

Time-outs are returned apart from failures so PPO can bootstrap them; a step that is both counts as a
failure only.
"""

from __future__ import annotations

import torch

from phygile.core.rotations_torch import projected_gravity
from phygile.gmt.config import GMTIndices, TerminationConfig
from phygile.gmt.motion_lib import RefState
from phygile.sim.state import SimState

Tensor = torch.Tensor


def root_z_offset(state: SimState, ref: RefState, idx: GMTIndices) -> Tensor:
    """(E,) signed pelvis height error z − ẑ (m; < 0: below the reference)."""
    return state.body_pos[:, idx.root, 2] - ref.body_pos[:, idx.root, 2]


def root_z_error(state: SimState, ref: RefState, idx: GMTIndices) -> Tensor:
    return root_z_offset(state, ref, idx).abs()


def anchor_gravity_error(state: SimState, ref: RefState, idx: GMTIndices) -> Tensor:
    g = projected_gravity(state.body_quat[:, idx.anchor])
    g_ref = projected_gravity(ref.body_quat[:, idx.anchor])
    return (g[:, 2] - g_ref[:, 2]).abs()


def ee_z_offset(state: SimState, ref: RefState, idx: GMTIndices) -> Tensor:
    """(E, n_ee) signed end-effector height errors z − ẑ (m)."""
    e = idx.end_effectors
    return state.body_pos[:, e, 2] - ref.body_pos[:, e, 2]


def ee_z_error(state: SimState, ref: RefState, idx: GMTIndices) -> Tensor:
    """(E, n_ee) absolute height errors."""
    return ee_z_offset(state, ref, idx).abs()


def height_offsets(state: SimState, ref: RefState, idx: GMTIndices) -> dict[str, Tensor]:
    """The signed heights two failure terms threshold, for the evaluation's failure records: ``root`` (E,) and
    ``ee`` (E, n_ee), m."""
    return {"root": root_z_offset(state, ref, idx), "ee": ee_z_offset(state, ref, idx)}


def compute_terminations(state: SimState, ref: RefState, idx: GMTIndices, cfg: TerminationConfig,
                         motion_ended: Tensor | None = None) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
    """(terminated (E,) bool, time_out (E,) bool, reasons {name: (E,) bool})."""
    reasons = {
        "root_z": root_z_error(state, ref, idx) > cfg.root_z_threshold,
        "anchor_ori": anchor_gravity_error(state, ref, idx) > cfg.anchor_gravity_threshold,
        "ee_z": (ee_z_error(state, ref, idx) > cfg.ee_z_threshold).any(-1),
    }
    terminated = torch.stack(list(reasons.values())).any(0)
    time_out = state.time >= cfg.episode_length_s - 1e-6
    reasons["time_out"] = time_out
    if motion_ended is not None:
        reasons["motion_end"] = motion_ended.bool()
        time_out = time_out | reasons["motion_end"]
    return terminated, time_out & ~terminated, reasons
