"""Domain randomization for GMT training (paper, GMT appendix "Domain randomization").

Per env, at startup: ground friction (static U[0.3, 1.6], dynamic U[0.3, 1.2]), restitution U[0, 0.5],
a joint default-position offset U[±0.01] rad, and a torso CoM offset (x ±0.025, y ±0.05, z ±0.05 m).
During training: pushes every U[1, 3] s (per-env timer) adding U[±0.5] m/s linear and U[±0.78] rad/s
angular velocity to the root; optionally (not in the paper; mjlab's tracking task) uniform noise on the reference
state each episode starts from (:func:`perturb_reset_state`, ``reset_*``, off by default).

``mujoco.batch.Batch.expand`` gives model fields per-simulation values, so every env gets its *own*
parameters (no grouping into model variants). Mapping onto MuJoCo:

* **Friction.** MuJoCo has one sliding coefficient per geom (plus torsional and rolling ones) and a
  contact uses the higher-priority geom's values (G1's foot geoms have priority 1), else the maximum.
  Both the static and the dynamic coefficient are sampled (so the random streams match the paper's
  description), and the env's *dynamic* one is written as the sliding friction of every collision
  geom of that env (floor and robot), so whatever the mixing rule, every contact uses it. The static
  coefficient is kept for logging only; torsional/rolling coefficients are untouched.
* **Restitution.** MuJoCo has no restitution coefficient; contacts are mass-spring-dampers through
  ``solref = (timeconst, dampratio)``. A linear damped oscillator that separates after half a period
  rebounds with ``e = exp(−ζπ / √(1 − ζ²))``, so ``ζ = −ln e / √(π² + ln² e)`` (``e = 0`` → ``ζ = 1``,
  MuJoCo's default, critically damped; ``e = 0.5`` → ``ζ ≈ 0.215``). This is written into the
  dampratio of every collision geom's ``solref`` (time constant unchanged). The map is approximate:
  MuJoCo's impedance (``solimp``) and its constraint softness shape the real bounce.
* **Joint offsets** are not applied to the model: they are returned (``joint_offset``, (E, 29)) for the
  action/observation code to add to the default pose.
* **Torso CoM** offsets are added to ``body_ipos`` of ``torso_link``, followed by ``set_const`` so the
  derived constants (inverse weights, ...) follow.

Everything is drawn from a seeded ``torch.Generator``: same seed → same parameters and push schedule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from phygile.core.params import from_params
from phygile.core.rotations_torch import axis_quat, quat_mul, quat_normalize, quat_rotate, quat_rotate_inv
from phygile.robot.g1 import NUM_DOF

if TYPE_CHECKING:
    from phygile.sim.mujoco_backend import MujocoBatchSim
    from phygile.sim.warp_backend import MujocoWarpSim

    Simulator = MujocoBatchSim | MujocoWarpSim

Range = tuple[float, float]
#: the (x, y, z) half-ranges of the reset-state noise (``DomainRandConfig``; with ``reset_joint_pos``)
RESET_NOISE = ("reset_pos", "reset_rpy", "reset_lin_vel", "reset_ang_vel")


@dataclass
class DomainRandConfig:
    """Randomization ranges (``params.yaml: domain_rand``); defaults are the paper's values."""

    enabled: bool = True
    friction_static: Range = (0.3, 1.6)
    friction_dynamic: Range = (0.3, 1.2)
    restitution: Range = (0.0, 0.5)
    joint_offset: float = 0.01  # ± rad
    torso_body: str = "torso_link"
    torso_com_offset: tuple[float, float, float] = (0.025, 0.05, 0.05)  # ± m, body frame x, y, z
    push_enabled: bool = True
    push_interval_s: Range = (1.0, 3.0)
    push_lin_vel: float = 0.5  # ± m/s per world axis
    push_ang_vel: float = 0.78  # ± rad/s per world axis
    # reset-state noise (not in the paper; mjlab's tracking task: 0.05, 0.05, 0.01 / 0.1, 0.1, 0.2 / 0.5, 0.5, 0.2 /
    # 0.52, 0.52, 0.78 / 0.1): the reference state a training episode starts from, perturbed
    reset_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)  # ± m, root x, y, z (world)
    reset_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)  # ± rad, root roll, pitch, yaw (world axes)
    reset_lin_vel: tuple[float, float, float] = (0.0, 0.0, 0.0)  # ± m/s, root (world)
    reset_ang_vel: tuple[float, float, float] = (0.0, 0.0, 0.0)  # ± rad/s, root (world axes)
    reset_joint_pos: float = 0.0  # ± rad per joint, clipped to the joint's range

    def __post_init__(self) -> None:
        for name in ("friction_static", "friction_dynamic", "restitution", "push_interval_s", "torso_com_offset",
                     *RESET_NOISE):
            value = tuple(float(v) for v in getattr(self, name))
            setattr(self, name, value)
            if name in RESET_NOISE or name == "torso_com_offset":
                if len(value) != 3 or min(value) < 0:
                    raise ValueError(f"domain_rand.{name}: expected 3 half-ranges >= 0, got {value}")
            elif len(value) != 2 or value[0] > value[1]:
                raise ValueError(f"domain_rand.{name}: expected [low, high] with low <= high, got {value}")
        if self.reset_joint_pos < 0:
            raise ValueError(f"domain_rand.reset_joint_pos: a half-range >= 0, got {self.reset_joint_pos}")
        if not 0.0 <= self.restitution[0] <= self.restitution[1] < 1.0:
            raise ValueError("domain_rand.restitution must lie in [0, 1)")

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> DomainRandConfig:
        return from_params(cls, p, "domain_rand")


@dataclass
class EnvParams:
    """Per-env startup parameters, float64 CPU tensors."""

    friction_static: torch.Tensor  # (E,) logged only (see module docstring)
    friction_dynamic: torch.Tensor  # (E,) → MuJoCo sliding friction
    restitution: torch.Tensor  # (E,)
    damping_ratio: torch.Tensor  # (E,) solref dampratio from restitution
    joint_offset: torch.Tensor  # (E, 29) rad, for the action/observation code
    torso_com_offset: torch.Tensor  # (E, 3) m, added to torso body_ipos


def restitution_to_damping_ratio(e: torch.Tensor) -> torch.Tensor:
    """ζ with rebound ``exp(−ζπ/√(1−ζ²)) = e`` for a linear spring-damper; e = 0 → ζ = 1."""
    e = torch.as_tensor(e, dtype=torch.float64)
    log_e = torch.log(e.clamp_min(1e-12))
    zeta = -log_e / torch.sqrt(math.pi**2 + log_e**2)
    return torch.where(e <= 1e-12, torch.ones_like(zeta), zeta)


def _uniform(gen: torch.Generator, shape: tuple[int, ...], low: Any, high: Any) -> torch.Tensor:
    low_t = torch.as_tensor(low, dtype=torch.float64)
    high_t = torch.as_tensor(high, dtype=torch.float64)
    return low_t + (high_t - low_t) * torch.rand(shape, generator=gen, dtype=torch.float64)


def sample_env_params(cfg: DomainRandConfig, num_envs: int, gen: torch.Generator) -> EnvParams:
    """Draw the startup parameters of ``num_envs`` envs (fixed draw order: deterministic by seed)."""
    e = num_envs
    fs = _uniform(gen, (e,), *cfg.friction_static)
    fd = _uniform(gen, (e,), *cfg.friction_dynamic)
    rest = _uniform(gen, (e,), *cfg.restitution)
    joint = _uniform(gen, (e, NUM_DOF), -cfg.joint_offset, cfg.joint_offset)
    com = torch.tensor(cfg.torso_com_offset, dtype=torch.float64)
    torso = _uniform(gen, (e, 3), -com, com)
    return EnvParams(fs, fd, rest, restitution_to_damping_ratio(rest), joint, torso)


def collision_geoms(model: Any) -> np.ndarray:
    """Ids of geoms that take part in contacts (contype or conaffinity non-zero), floor included."""
    return np.flatnonzero((model.geom_contype != 0) | (model.geom_conaffinity != 0))


def apply_env_params(sim: Simulator, params: EnvParams, torso_body: str = "torso_link") -> None:
    """Write per-env friction, contact damping ratio and torso CoM into the sim's per-env model fields.

    Backend-agnostic: ``sim.set_model_field(name, (E, ...) values)`` then ``sim.set_const()`` (``mujoco.batch``'s
    ``expand`` / ``set_const``, or MuJoCo Warp's batched model arrays / ``set_const``).
    """
    m, e = sim.model, sim.num_envs
    geoms = collision_geoms(m)

    def per_env(name: str) -> np.ndarray:
        base = np.asarray(getattr(m, name), dtype=np.float64)
        return np.broadcast_to(base, (e, *base.shape)).copy()

    friction = per_env("geom_friction")
    friction[:, geoms, 0] = params.friction_dynamic.numpy()[:, None]
    sim.set_model_field("geom_friction", friction)
    solref = per_env("geom_solref")
    solref[:, geoms, 1] = params.damping_ratio.numpy()[:, None]
    sim.set_model_field("geom_solref", solref)
    ipos = per_env("body_ipos")
    body = m.body(torso_body).id
    ipos[:, body] = m.body_ipos[body] + params.torso_com_offset.numpy()
    sim.set_model_field("body_ipos", ipos)
    sim.set_const()  # body_ipos is a set_const input


class PushScheduler:
    """Per-env push timers (GMT appendix): every U[1, 3] s add U[±0.5] m/s, U[±0.78] rad/s to the root."""

    def __init__(self, cfg: DomainRandConfig, num_envs: int, dt: float, gen: torch.Generator) -> None:
        self.cfg, self.num_envs, self.dt, self.gen = cfg, num_envs, float(dt), gen
        self.timer = self._interval(num_envs)

    def _interval(self, n: int) -> torch.Tensor:
        return _uniform(self.gen, (n,), *self.cfg.push_interval_s)

    def reset(self, env_ids: torch.Tensor) -> None:
        """Restart the timers of ``env_ids`` (e.g. at episode reset)."""
        ids = torch.as_tensor(env_ids, dtype=torch.int64).reshape(-1)
        self.timer[ids] = self._interval(int(ids.numel()))

    def step(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Advance one control step; (env ids to push, lin (n, 3), ang (n, 3)) world-frame velocity deltas."""
        self.timer -= self.dt
        ids = torch.nonzero(self.timer <= 0.0).reshape(-1)
        n = int(ids.numel())
        lin = _uniform(self.gen, (n, 3), -self.cfg.push_lin_vel, self.cfg.push_lin_vel)
        ang = _uniform(self.gen, (n, 3), -self.cfg.push_ang_vel, self.cfg.push_ang_vel)
        if n:
            self.timer[ids] = self._interval(n)
        return ids, lin, ang


def perturb_reset_state(cfg: DomainRandConfig, qpos: torch.Tensor, qvel: torch.Tensor, joint_range: torch.Tensor,
                        gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Reset-state noise (mjlab's tracking task; ``cfg.reset_*``): a reference state (qpos (n, 36), qvel (n, 35),
    float64) with uniform noise on the root position, orientation (roll/pitch/yaw about world axes, applied as a
    world-frame rotation q ← Δq ⊗ q), linear and angular velocity (world frame; MuJoCo's free joint holds the
    angular velocity in the body frame) and joint positions (clipped to ``joint_range`` (29, 2)).
    Draw order fixed (position, orientation, linear, angular, joints): deterministic by ``gen``."""
    n = qpos.shape[0]

    def box(half: Any, shape: tuple[int, ...]) -> torch.Tensor:
        h = torch.as_tensor(half, dtype=torch.float64)
        return _uniform(gen, shape, -h, h).to(qpos.device)

    q, v = qpos.clone(), qvel.clone()
    q[:, :3] += box(cfg.reset_pos, (n, 3))
    rpy = box(cfg.reset_rpy, (n, 3))
    qx, qy, qz = (axis_quat(k, rpy[:, k]) for k in range(3))
    old = qpos[:, 3:7]
    q[:, 3:7] = quat_normalize(quat_mul(quat_mul(quat_mul(qz, qy), qx), old))
    v[:, :3] += box(cfg.reset_lin_vel, (n, 3))
    ang_w = quat_rotate(old, qvel[:, 3:6]) + box(cfg.reset_ang_vel, (n, 3))
    v[:, 3:6] = quat_rotate_inv(q[:, 3:7], ang_w)
    joints = q[:, 7:] + box(cfg.reset_joint_pos, (n, q.shape[1] - 7))
    rng = joint_range.to(qpos.device, torch.float64)
    q[:, 7:] = torch.minimum(torch.maximum(joints, rng[:, 0]), rng[:, 1])
    return q, v


class DomainRandomizer:
    """Startup parameters + pushes for one simulator (:class:`MujocoBatchSim` or :class:`MujocoWarpSim`),
    deterministic from ``seed``.

    Construct once after the sim (startup randomization is written into its batch). Each control step:
    ``push()`` then ``sim.step(...)``; at episode resets ``pushes.reset(env_ids)`` restarts the timers.
    """

    def __init__(self, cfg: DomainRandConfig, sim: Simulator, seed: int = 0) -> None:
        self.cfg, self.sim = cfg, sim
        self.gen = torch.Generator().manual_seed(int(seed))
        self.params = sample_env_params(cfg, sim.num_envs, self.gen)
        if cfg.enabled:
            apply_env_params(sim, self.params, cfg.torso_body)
        else:  # same random stream, neutral values: the model is left as it is
            self.params.joint_offset.zero_()
        self.pushes = PushScheduler(cfg, sim.num_envs, sim.dt, self.gen)
        # the reset-state noise has its own stream: switching it on leaves the parameters and pushes as they were
        self.reset_gen = torch.Generator().manual_seed(int(seed) + 2)
        self.reset_noise = cfg.enabled and (any(max(getattr(cfg, k)) > 0 for k in RESET_NOISE)
                                            or cfg.reset_joint_pos > 0)
        self.joint_range = torch.as_tensor(np.asarray(sim.model.jnt_range)[1:1 + NUM_DOF], dtype=torch.float64)

    def reset_state(self, qpos: torch.Tensor, qvel: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The state an episode starts from: the reference state, with the reset-state noise when it is on."""
        if not self.reset_noise:
            return qpos, qvel
        return perturb_reset_state(self.cfg, qpos, qvel, self.joint_range, self.reset_gen)

    @property
    def joint_offset(self) -> torch.Tensor:
        """(E, 29) float32 default-joint offsets on the sim's device, for actions/observations."""
        return self.params.joint_offset.to(self.sim.device, torch.float32)

    def push(self) -> torch.Tensor:
        """Call once per control step before ``sim.step``; applies due pushes, returns the (E,) pushed mask."""
        mask = torch.zeros(self.sim.num_envs, dtype=torch.bool)
        if not (self.cfg.enabled and self.cfg.push_enabled):
            return mask.to(self.sim.device)
        ids, lin, ang = self.pushes.step()
        if ids.numel():
            self.sim.add_root_velocity(ids, lin, ang)
            mask[ids] = True
        return mask.to(self.sim.device)
