"""CPU physics backend: ``mujoco.batch.Batch`` stepping E G1 robots, exposed as a torch :class:`SimState`.

Timing follows the paper's GMT appendix ("Simulation Configuration"): physics dt 0.005 s, control
decimation 4 → one :meth:`MujocoBatchSim.step` is one 50 Hz control step, run as a single
``Batch.step(nstep=4)``. ``ctrl`` is a state field that ``mj_step`` never writes, so the position
targets are held constant over the 4 substeps (zero-order hold), as in the paper's PD control.

Conventions of the returned state (see :mod:`phygile.sim.state`):

* The batch is persistent and every step ends with ``stage=mjSTAGE_VEL``, so positions, orientations
  and velocities are those of the *new* state (as after ``mj_step1``), not one substep behind.
* Body velocities are world-frame linear/angular velocities of each body *origin* (``xpos``), the
  semantics of ``mujoco.mj_objectVelocity(..., mjOBJ_XBODY, flg_local=0)`` (``mjOBJ_BODY`` would give
  the velocity at the body's CoM ``xipos`` instead); the root's equals the free joint's ``qvel[0:3]``. From MuJoCo's com-based
  spatial velocity ``cvel = [ω; v_c]`` (``v_c`` is the velocity of the point at the subtree CoM of
  the body's root, ``subtree_com[body_rootid]``), ``v_origin = v_c + ω × (xpos − subtree_com[root])``.
* Contact force per body is ``‖cfrc_ext[b, 3:]‖``: the norm of the net external force on the body
  (all its contacts, including robot self-contacts, plus ``xfrc_applied``, which this backend leaves
  at zero), computed in the last substep's constraint solve.

Divergence (a NaN/inf, ``|qvel| > max_qvel``, a MuJoCo error in the call, or MuJoCo's own
BADQPOS/BADQVEL/BADQACC warning, after which MuJoCo silently resets the simulation to ``qpos0``) is
detected every step; diverged envs are reset to the caller's fallback state and reported in the
returned mask and in :attr:`MujocoBatchSim.num_diverged` — never fatal.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import mujoco
import numpy as np
import torch
from mujoco.batch import Batch, SimulationError

from phygile.core.rotations import quat_conj, quat_normalize, quat_rotate
from phygile.robot.g1 import G1, NUM_DOF
from phygile.sim.state import SimState

_STAGE_VEL = mujoco.mjtStage.mjSTAGE_VEL.value
_STAGE_ACC = mujoco.mjtStage.mjSTAGE_ACC.value
_STAGE_NONE = mujoco.mjtStage.mjSTAGE_NONE.value
#: MuJoCo warnings that mean the simulation blew up (MuJoCo resets it to qpos0 on these).
_DIVERGENCE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS.value,
    mujoco.mjtWarning.mjWARN_BADQVEL.value,
    mujoco.mjtWarning.mjWARN_BADQACC.value,
)


class StepResult(NamedTuple):
    """What :meth:`MujocoBatchSim.step` returns: the new state and the envs that diverged (and were reset)."""

    state: SimState
    diverged: torch.Tensor  # (E,) bool


def _torch_view(arr: np.ndarray) -> torch.Tensor:
    """Zero-copy torch view of a (possibly read-only) live Batch array; only ever read through."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # non-writable numpy arrays
        return torch.from_numpy(arr)


def _sorted_ids(env_ids: torch.Tensor | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sorted unique int32 ids for Batch, the permutation that sorts the caller's rows)."""
    ids = np.asarray(env_ids.cpu() if isinstance(env_ids, torch.Tensor) else env_ids).reshape(-1)
    if ids.dtype == bool:
        ids = np.flatnonzero(ids)
    order = np.argsort(ids, kind="stable")
    ids = ids[order].astype(np.int32)
    if ids.size > 1 and not (ids[1:] > ids[:-1]).all():
        raise ValueError("env_ids must be unique")
    return ids, order


def _rows(x: torch.Tensor | np.ndarray, n: int, width: int, name: str) -> np.ndarray:
    """Caller rows as float64 numpy (n, width); a single (width,) row is broadcast."""
    a = np.asarray(x.detach().cpu() if isinstance(x, torch.Tensor) else x, dtype=np.float64)
    if a.shape == (width,):
        a = np.broadcast_to(a, (n, width))
    if a.shape != (n, width):
        raise ValueError(f"{name}: expected ({n}, {width}) or ({width},), got {a.shape}")
    return a


class MujocoBatchSim:
    """E persistent MuJoCo simulations of the G1 (``mujoco.batch.Batch``) with a torch state interface.

    ``robot`` supplies the compiled model (PD position actuators: ``ctrl`` = joint position targets).
    ``nthread=0`` uses all CPUs. ``max_qvel`` is the divergence threshold on any ``|qvel|`` entry.
    """

    def __init__(
        self, robot: G1, num_envs: int, nthread: int = 0, device: str | torch.device = "cpu", max_qvel: float = 1e3
    ) -> None:
        self.robot = robot
        self.model = robot.model
        self.num_envs = int(num_envs)
        self.device = torch.device(device)
        self.decimation = int(robot.cfg.decimation)
        self.dt = float(robot.cfg.control_dt)
        self.max_qvel = float(max_qvel)
        self.batch = Batch(self.model, self.num_envs, nthread=nthread, persistent=True)
        self._check_actuators()
        self.ctrl_range = self.model.actuator_ctrlrange.copy()  # (29, 2)
        self._ctrl_lo = torch.from_numpy(self.ctrl_range[:, 0])
        self._ctrl_hi = torch.from_numpy(self.ctrl_range[:, 1])
        b = self.batch
        self._np = {name: b.bind(name) for name in ("qpos", "qvel", "ctrl", "time")}
        outputs = ("xpos", "xquat", "cvel", "subtree_com", "cfrc_ext")
        self._np.update({name: b.bind(name) for name in outputs})
        self._t = {name: _torch_view(arr) for name, arr in self._np.items()}
        self._root_of_body = self.model.body_rootid.astype(np.intp)
        self._warn_count = np.zeros((self.num_envs, len(_DIVERGENCE_WARNINGS)), np.int64)
        self.num_diverged = 0
        #: MuJoCo error messages of the last step that raised (env id → message), for logging.
        self.last_errors: dict[int, str] = {}
        self.diverged_per_env = torch.zeros(self.num_envs, dtype=torch.int64)
        key = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_KEY, "stand")
        qpos0 = self.model.key_qpos[key] if key >= 0 else self.model.qpos0
        self.set_fallback_state(qpos0, np.zeros(self.model.nv))
        self.reset(torch.arange(self.num_envs), self._fallback_qpos, self._fallback_qvel)

    def _check_actuators(self) -> None:
        m = self.model
        if m.nu != NUM_DOF or not np.array_equal(m.actuator_trnid[:, 0], self.robot.joint_ids):
            raise ValueError("expected one position actuator per joint, in JOINT_NAMES order")

    # -- model fields (domain randomization) -------------------------------------------------------
    def set_model_field(self, name: str, values: np.ndarray) -> None:
        """Per-env values (E, ...) of a model field (``Batch.expand``: every env gets its own)."""
        field = self.batch.expand(name)
        values = np.asarray(values)
        if values.shape != field.shape:
            raise ValueError(f"set_model_field({name!r}): expected {field.shape}, got {values.shape}")
        field[...] = values

    def set_const(self) -> None:
        """Recompute the derived model constants of every env (``mj_setConst``) after a model-field change."""
        self.batch.set_const()

    # -- state in --------------------------------------------------------------------------------
    def set_fallback_state(self, qpos: torch.Tensor | np.ndarray, qvel: torch.Tensor | np.ndarray) -> None:
        """State a diverged env is reset to: (36,)/(35,) for all envs, or (E, 36)/(E, 35) per env."""
        self._fallback_qpos = _rows(qpos, self.num_envs, self.model.nq, "fallback qpos").copy()
        self._fallback_qvel = _rows(qvel, self.num_envs, self.model.nv, "fallback qvel").copy()

    def reset(
        self, env_ids: torch.Tensor | np.ndarray, qpos: torch.Tensor | np.ndarray, qvel: torch.Tensor | np.ndarray
    ) -> None:
        """Reference state initialization: put envs ``env_ids`` exactly at ``qpos`` (n, 36), ``qvel`` (n, 35).

        Everything else is cleared (time 0, warm start, applied forces); the PD targets are set to the
        new joint positions; then ``mj_forward`` makes the derived fields (xpos, cvel, cfrc_ext) consistent.
        """
        ids, order = _sorted_ids(env_ids)
        if ids.size == 0:
            return
        n = ids.size
        qpos_rows = _rows(qpos, n, self.model.nq, "qpos")[order]
        qvel_rows = _rows(qvel, n, self.model.nv, "qvel")[order]
        b = self.batch
        b.reset(ids, stage=_STAGE_NONE)
        self._np["qpos"][ids] = qpos_rows
        self._np["qvel"][ids] = qvel_rows
        self._np["ctrl"][ids] = np.clip(qpos_rows[:, 7:], self.ctrl_range[:, 0], self.ctrl_range[:, 1])
        b.forward(ids, stage=_STAGE_ACC)
        self._warn_count[ids] = self._warnings()[ids]

    def add_root_velocity(
        self,
        env_ids: torch.Tensor | np.ndarray,
        lin_world: torch.Tensor | np.ndarray,
        ang_world: torch.Tensor | np.ndarray,
    ) -> None:
        """Add world-frame linear (n, 3) and angular (n, 3) velocity to the root (pushes, GMT appendix).

        MuJoCo's free-joint angular velocity is in the body frame, so ``ang_world`` is rotated into it.
        Takes effect at the next :meth:`step`.
        """
        ids, order = _sorted_ids(env_ids)
        if ids.size == 0:
            return
        lin = _rows(lin_world, ids.size, 3, "lin")[order]
        ang = _rows(ang_world, ids.size, 3, "ang")[order]
        quat = quat_normalize(self._np["qpos"][ids, 3:7])
        ang_body = quat_rotate(quat_conj(quat), ang)
        self._np["qvel"][ids, 0:3] += lin
        self._np["qvel"][ids, 3:6] += ang_body

    # -- stepping --------------------------------------------------------------------------------
    def clamp_targets(self, targets: torch.Tensor) -> torch.Tensor:
        """Joint position targets clamped to the actuators' ctrlrange (the joint limits)."""
        t = targets.detach().to("cpu", torch.float64)
        return torch.maximum(torch.minimum(t, self._ctrl_hi), self._ctrl_lo)

    def step(self, targets: torch.Tensor) -> StepResult:
        """One control step: write clamped PD targets (E, 29), run ``decimation`` substeps, check divergence."""
        if tuple(targets.shape) != (self.num_envs, NUM_DOF):
            raise ValueError(f"targets: expected ({self.num_envs}, {NUM_DOF}), got {tuple(targets.shape)}")
        self._t["ctrl"].copy_(self.clamp_targets(targets))
        failed = np.zeros(self.num_envs, bool)
        try:
            self.batch.step(nstep=self.decimation, stage=_STAGE_VEL)
        except SimulationError as err:  # those sims kept their pre-call state; the rest ran
            failed[err.ids] = True
            self.last_errors = {int(i): self.batch.error(int(i)) for i in err.ids}
        diverged = self._detect_divergence() | failed
        if diverged.any():
            self._handle_divergence(diverged)
        return StepResult(self.state(), torch.from_numpy(diverged).to(self.device))

    def _warnings(self) -> np.ndarray:
        """(E, 3) cumulative counts of the divergence warnings since each env's last reset."""
        return self.batch.warning[:, _DIVERGENCE_WARNINGS, 1].astype(np.int64)

    def _detect_divergence(self) -> np.ndarray:
        qpos, qvel = self._np["qpos"], self._np["qvel"]
        bad = ~np.isfinite(qpos).all(axis=1) | ~np.isfinite(qvel).all(axis=1)
        with np.errstate(invalid="ignore"):
            bad |= (np.abs(qvel) > self.max_qvel).any(axis=1)
        count = self._warnings()
        bad |= (count > self._warn_count).any(axis=1)
        self._warn_count = count
        return bad

    def _handle_divergence(self, diverged: np.ndarray) -> None:
        ids = np.flatnonzero(diverged)
        self.num_diverged += int(ids.size)
        self.diverged_per_env[torch.from_numpy(ids)] += 1
        self.reset(ids, self._fallback_qpos[ids], self._fallback_qvel[ids])

    # -- state out -------------------------------------------------------------------------------
    def state(self) -> SimState:
        """The current state as float32 tensors on ``device`` (fresh tensors; the caller may keep them)."""
        t, a = self._t, self._np
        cvel = a["cvel"]
        offset = a["xpos"] - np.take(a["subtree_com"], self._root_of_body, axis=1)
        lin = torch.from_numpy(cvel[..., 3:] + np.cross(cvel[..., :3], offset))
        force = torch.from_numpy(np.linalg.norm(a["cfrc_ext"][..., 3:], axis=-1))

        def out(x: torch.Tensor) -> torch.Tensor:
            return x.to(device=self.device, dtype=torch.float32, copy=True)

        return SimState(
            qpos=out(t["qpos"]),
            qvel=out(t["qvel"]),
            body_pos=out(t["xpos"]),
            body_quat=out(t["xquat"]),
            body_lin_vel=out(lin),
            body_ang_vel=out(t["cvel"][..., :3]),
            contact_force=out(force),
            time=out(t["time"]),
        )

    def ctrl(self) -> torch.Tensor:
        """The PD targets currently applied, (E, 29) float32 (after clamping)."""
        return self._t["ctrl"].to(self.device, torch.float32, copy=True)
