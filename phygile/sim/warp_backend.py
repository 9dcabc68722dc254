"""GPU physics backend: MuJoCo Warp (``mujoco_warp``) stepping E G1 robots, exposed as a torch :class:`SimState`.

The same contract as :class:`phygile.sim.mujoco_backend.MujocoBatchSim` (issue #13): one :meth:`step` is one
50 Hz control step of ``decimation`` physics substeps (paper, GMT appendix "Simulation Configuration": dt 0.005 s,
decimation 4) with the PD targets held; the returned state is that of the *new* positions and velocities
(position and velocity stages recomputed after the last substep, like ``Batch.step(stage=mjSTAGE_VEL)``); body
velocities are world-frame velocities of the body origins; ``contact_force`` is ‖cfrc_ext[b, 3:]‖ from the last
substep's constraint solve; diverged envs (NaN/inf or ``|qvel| > max_qvel``) are reset to the fallback state and
counted, never fatal. Domain randomization writes per-env model fields through :meth:`set_model_field` (Warp's
batched model arrays: leading dimension E instead of 1) and :meth:`set_const`.

Differences from the CPU backend, by design:

* **float32.** MuJoCo Warp computes in single precision; ``mujoco.batch`` in double. The parity tests
  (``tests/test_sim_warp.py``) bound the gap on short rollouts.
* **Everything stays on the device.** The state fields are zero-copy torch views of the Warp arrays
  (``wp.to_torch``); resets, pushes and PD targets are torch index operations on them, no host copy per step.
  On CUDA, torch is switched to Warp's stream of the device (``torch.cuda.set_stream``, for the whole process), so
  torch and Warp work is ordered without synchronizing, and the substeps are captured once into a CUDA graph
  (a capture cannot run on torch's legacy default stream).
* **Contacts are preallocated** (``nconmax`` per world, ``njmax`` constraint rows per world, MuJoCo Warp's
  semantics); a world that needs more drops contacts — :attr:`overflow` says whether that happened.
* No MuJoCo warnings: divergence is detected from the state alone.

Import cost: ``mujoco_warp`` compiles its kernels on first use (≈ 1 min on a CPU, cached in Warp's kernel cache).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
import torch

from phygile.core.rotations_torch import quat_rotate_inv
from phygile.robot.g1 import G1, NUM_DOF
from phygile.sim.mujoco_backend import StepResult
from phygile.sim.state import SimState

#: Model fields a domain randomizer may give per-env values (the ones ``phygile.sim.randomization`` writes).
BATCHABLE_FIELDS = ("geom_friction", "geom_solref", "body_ipos")
#: Derived model fields that ``set_const`` (INERT0 group) rewrites per world once ``body_ipos`` is per world.
_SET_CONST_OUTPUTS = ("body_invweight0", "dof_invweight0", "actuator_acc0")


def available() -> tuple[bool, str]:
    """(whether ``mujoco_warp`` imports here, the reason when not) — for skips and clear errors."""
    try:
        import mujoco_warp  # noqa: F401
        import warp  # noqa: F401
    except Exception as err:  # any import failure means "not available", with its reason
        return False, f"mujoco_warp is not importable: {err}"
    return True, ""


def _warp_device(device: torch.device) -> str:
    return "cpu" if device.type == "cpu" else f"cuda:{device.index or 0}"


class MujocoWarpSim:
    """E G1 simulations in one MuJoCo Warp ``Data`` (``nworld = E``) with the torch interface of the CPU backend.

    ``device`` is the torch device of the returned state and of Warp's arrays ("cuda", "cuda:1", or "cpu" —
    Warp's CPU device, for tests). ``nconmax`` / ``njmax``: contacts and constraint rows allocated per world.
    ``graph``: capture the substeps into a CUDA graph (ignored on the CPU).
    """

    def __init__(self, robot: G1, num_envs: int, device: str | torch.device = "cuda", max_qvel: float = 1e3,
                 nconmax: int = 32, njmax: int = 192, graph: bool = True) -> None:
        ok, why = available()
        if not ok:
            raise RuntimeError(f"backend mujoco_warp: {why} (install requirements.lock, or use mujoco_batch)")
        import mujoco_warp as mjw
        import warp as wp

        self._wp, self._mjw = wp, mjw
        self.robot = robot
        self.model = robot.model
        self.num_envs = int(num_envs)
        self.device = torch.device(device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise RuntimeError("backend mujoco_warp: device cuda requested but torch sees no CUDA device")
        self.wp_device = _warp_device(self.device)
        self.decimation = int(robot.cfg.decimation)
        self.dt = float(robot.cfg.control_dt)
        self.max_qvel = float(max_qvel)
        self.num_diverged = 0
        self.last_errors: dict[int, str] = {}
        self.diverged_per_env = torch.zeros(self.num_envs, dtype=torch.int64)
        m = self.model
        if m.nu != NUM_DOF or not np.array_equal(m.actuator_trnid[:, 0], robot.joint_ids):
            raise ValueError("expected one position actuator per joint, in JOINT_NAMES order")
        wp.init()
        key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "stand")
        data = mujoco.MjData(m)
        if key >= 0:
            mujoco.mj_resetDataKeyframe(m, data, key)
        mujoco.mj_forward(m, data)
        with wp.ScopedDevice(self.wp_device):
            self.mw = mjw.put_model(m)
            self.dw = mjw.put_data(m, data, nworld=self.num_envs, nconmax=int(nconmax), njmax=int(njmax))
        self._graph_enabled = bool(graph) and self.device.type == "cuda"
        self._graph: Any = None
        if self.device.type == "cuda":  # one stream for torch and Warp (see the module docstring)
            torch.cuda.set_stream(wp.stream_to_torch(wp.get_stream(self.wp_device)))
        self._bind()
        # contact forces of the last substep's solve, copied out of the step (the graph replays into this buffer)
        self._cfrc = wp.empty_like(self.dw.cfrc_ext)
        self._cfrc_t = wp.to_torch(self._cfrc)
        lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
        self.ctrl_range = m.actuator_ctrlrange.copy()
        self._ctrl_lo = torch.as_tensor(lo, dtype=torch.float32, device=self.device)
        self._ctrl_hi = torch.as_tensor(hi, dtype=torch.float32, device=self.device)
        self._root_of_body = torch.as_tensor(m.body_rootid.astype(np.int64), device=self.device)
        self._contact = torch.zeros(self.num_envs, m.nbody, device=self.device)
        self.set_fallback_state(data.qpos, np.zeros(m.nv))
        self.reset(torch.arange(self.num_envs), self._fallback_qpos, self._fallback_qvel)

    def _bind(self) -> None:
        """Zero-copy torch views of the Warp arrays (rebound if Warp reallocates one)."""
        wp, d = self._wp, self.dw
        self._t = {name: wp.to_torch(getattr(d, name)) for name in
                   ("qpos", "qvel", "ctrl", "time", "xpos", "xquat", "cvel", "subtree_com", "cfrc_ext")}

    def _stream(self) -> Any:
        """Warp's launches on this sim's device (on CUDA its stream, which torch also runs on)."""
        return self._wp.ScopedDevice(self.wp_device)

    # -- model fields (domain randomization) ---------------------------------------------------------
    def set_model_field(self, name: str, values: np.ndarray) -> None:
        """Per-env values (E, ...) of a model field (one of :data:`BATCHABLE_FIELDS`)."""
        if name not in BATCHABLE_FIELDS:
            raise ValueError(f"set_model_field: {name!r} is not one of {BATCHABLE_FIELDS}")
        values = np.asarray(values)
        expected = (self.num_envs, *np.shape(getattr(self.model, name)))
        if values.shape != expected:
            raise ValueError(f"set_model_field({name!r}): expected {expected}, got {values.shape}")
        wp = self._wp
        old = getattr(self.mw, name)
        setattr(self.mw, name, wp.array(values.astype(np.float32), dtype=old.dtype, device=self.wp_device))
        self._graph = None  # a captured graph holds the old array

    def set_const(self) -> None:
        """Recompute the constants that depend on ``body_ipos`` (MuJoCo Warp ``set_const``, INERT0 group) per env."""
        wp, mjw = self._wp, self._mjw
        for name in _SET_CONST_OUTPUTS:
            arr = getattr(self.mw, name, None)
            if arr is None or arr.shape[0] == self.num_envs or arr.size == 0:
                continue
            tiled = np.repeat(arr.numpy(), self.num_envs, axis=0)
            setattr(self.mw, name, wp.array(tiled, dtype=arr.dtype, device=self.wp_device))
        with self._stream():
            mjw.set_const(self.mw, self.dw, groups=mjw.SetConstGroup.INERT0)
        self._graph = None

    def model_field(self, name: str) -> np.ndarray:
        """The (E, ...) per-env values of a model field as float64 numpy (broadcast if not per env)."""
        arr = getattr(self.mw, name).numpy().astype(np.float64)
        return np.broadcast_to(arr, (self.num_envs, *arr.shape[1:])).copy()

    # -- state in ------------------------------------------------------------------------------------
    def _rows(self, x: torch.Tensor | np.ndarray, n: int, width: int, name: str) -> torch.Tensor:
        t = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x)
        t = t.to(self.device, torch.float32)
        if t.shape == (width,):
            t = t.expand(n, width)
        if tuple(t.shape) != (n, width):
            raise ValueError(f"{name}: expected ({n}, {width}) or ({width},), got {tuple(t.shape)}")
        return t

    def _ids(self, env_ids: torch.Tensor | np.ndarray) -> torch.Tensor:
        ids = torch.as_tensor(np.asarray(env_ids) if not isinstance(env_ids, torch.Tensor) else env_ids)
        if ids.dtype == torch.bool:
            ids = torch.nonzero(ids).reshape(-1)
        ids = ids.reshape(-1).to(self.device, torch.long)
        if ids.numel() > 1 and torch.unique(ids).numel() != ids.numel():
            raise ValueError("env_ids must be unique")
        return ids

    def set_fallback_state(self, qpos: torch.Tensor | np.ndarray, qvel: torch.Tensor | np.ndarray) -> None:
        """State a diverged env is reset to: (36,)/(35,) for all envs, or (E, 36)/(E, 35) per env."""
        self._fallback_qpos = self._rows(qpos, self.num_envs, self.model.nq, "fallback qpos").clone()
        self._fallback_qvel = self._rows(qvel, self.num_envs, self.model.nv, "fallback qvel").clone()

    def reset(self, env_ids: torch.Tensor | np.ndarray, qpos: torch.Tensor | np.ndarray,
              qvel: torch.Tensor | np.ndarray) -> None:
        """Put envs ``env_ids`` exactly at ``qpos`` (n, 36), ``qvel`` (n, 35); PD targets = joint positions.

        Everything else of those worlds is cleared (MuJoCo Warp ``reset_data`` with a world mask: time 0,
        warm start, applied forces); then one ``forward`` makes their derived fields consistent. The other
        worlds' contact forces are kept (a forward would replace them with those of an unstepped solve).
        """
        ids = self._ids(env_ids)
        n = int(ids.numel())
        if n == 0:
            return
        qpos_rows = self._rows(qpos, n, self.model.nq, "qpos")
        qvel_rows = self._rows(qvel, n, self.model.nv, "qvel")
        mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        mask[ids] = True
        wp, mjw, t = self._wp, self._mjw, self._t
        with self._stream():
            mjw.reset_data(self.mw, self.dw, reset=wp.from_torch(mask, dtype=wp.bool))
            t["qpos"][ids] = qpos_rows
            t["qvel"][ids] = qvel_rows
            t["ctrl"][ids] = torch.maximum(torch.minimum(qpos_rows[:, 7:], self._ctrl_hi), self._ctrl_lo)
            mjw.forward(self.mw, self.dw)
            mjw.rne_postconstraint(self.mw, self.dw)
        self._contact[ids] = torch.linalg.vector_norm(t["cfrc_ext"][ids, :, 3:], dim=-1)

    def add_root_velocity(self, env_ids: torch.Tensor | np.ndarray, lin_world: torch.Tensor | np.ndarray,
                          ang_world: torch.Tensor | np.ndarray) -> None:
        """Add world-frame linear (n, 3) and angular (n, 3) velocity to the root (pushes); body-frame ω in qvel."""
        ids = self._ids(env_ids)
        n = int(ids.numel())
        if n == 0:
            return
        lin, ang = self._rows(lin_world, n, 3, "lin"), self._rows(ang_world, n, 3, "ang")
        qpos, qvel = self._t["qpos"], self._t["qvel"]
        quat = qpos[ids, 3:7]
        quat = quat / torch.linalg.vector_norm(quat, dim=-1, keepdim=True)
        qvel[ids, 0:3] += lin
        qvel[ids, 3:6] += quat_rotate_inv(quat, ang)

    # -- stepping ------------------------------------------------------------------------------------
    def clamp_targets(self, targets: torch.Tensor) -> torch.Tensor:
        """Joint position targets clamped to the actuators' ctrlrange (the joint limits)."""
        t = targets.detach().to(self.device, torch.float32)
        return torch.maximum(torch.minimum(t, self._ctrl_hi), self._ctrl_lo)

    def _substeps(self) -> None:
        mjw = self._mjw
        for _ in range(self.decimation):
            mjw.step(self.mw, self.dw)
        mjw.rne_postconstraint(self.mw, self.dw)  # cfrc_ext of the last substep's constraint solve
        self._wp.copy(self._cfrc, self.dw.cfrc_ext)
        mjw.fwd_position(self.mw, self.dw)  # derived fields of the new state (stage VEL)
        mjw.fwd_velocity(self.mw, self.dw)

    def _run(self) -> None:
        wp = self._wp
        if not self._graph_enabled:
            self._substeps()
            return
        if self._graph is None:
            with wp.ScopedCapture(device=self.wp_device) as capture:
                self._substeps()
            self._graph = capture.graph
        wp.capture_launch(self._graph)

    def step(self, targets: torch.Tensor) -> StepResult:
        """One control step: write clamped PD targets (E, 29), run ``decimation`` substeps, check divergence."""
        if tuple(targets.shape) != (self.num_envs, NUM_DOF):
            raise ValueError(f"targets: expected ({self.num_envs}, {NUM_DOF}), got {tuple(targets.shape)}")
        self._t["ctrl"].copy_(self.clamp_targets(targets))
        with self._stream():
            self._run()
        self._contact = torch.linalg.vector_norm(self._cfrc_t[..., 3:], dim=-1)
        qpos, qvel = self._t["qpos"], self._t["qvel"]
        diverged = ~torch.isfinite(qpos).all(dim=1) | ~torch.isfinite(qvel).all(dim=1)
        diverged |= (qvel.abs() > self.max_qvel).any(dim=1)
        if bool(diverged.any()):  # one host sync per step; the reset itself stays on the device
            ids = torch.nonzero(diverged).reshape(-1)
            self.num_diverged += int(ids.numel())
            self.diverged_per_env[ids.cpu()] += 1
            self.reset(ids, self._fallback_qpos[ids], self._fallback_qvel[ids])
        return StepResult(self.state(), diverged)

    @property
    def overflow(self) -> bool:
        """Whether any world ran out of preallocated contacts or constraint rows since the data was made."""
        d = self.dw
        nacon = int(d.nacon.numpy()[0])
        return nacon > d.naconmax or bool((d.nefc.numpy() > d.njmax).any())

    # -- state out -----------------------------------------------------------------------------------
    def state(self) -> SimState:
        """The current state as float32 tensors on ``device`` (fresh tensors; the caller may keep them)."""
        t = self._t
        cvel = t["cvel"]
        offset = t["xpos"] - t["subtree_com"][:, self._root_of_body]
        lin = cvel[..., 3:] + torch.linalg.cross(cvel[..., :3], offset)
        return SimState(
            qpos=t["qpos"].clone(),
            qvel=t["qvel"].clone(),
            body_pos=t["xpos"].clone(),
            body_quat=t["xquat"].clone(),
            body_lin_vel=lin,
            body_ang_vel=cvel[..., :3].clone(),
            contact_force=self._contact.clone(),
            time=t["time"].clone(),
        )

    def ctrl(self) -> torch.Tensor:
        """The PD targets currently applied, (E, 29) float32 (after clamping)."""
        return self._t["ctrl"].clone()
