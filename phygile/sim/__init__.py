"""Batched physics for the GMT: a backend-agnostic torch state (:class:`SimState`) and its two MuJoCo backends.

``mujoco_batch``: ``mujoco.batch`` on the CPU (float64, multi-threaded; the default). ``mujoco_warp``: MuJoCo Warp
on a GPU (float32, state kept on the device; also runs on Warp's CPU device for the parity tests). Both expose
the same methods (``reset``, ``step``, ``state``, ``set_model_field`` / ``set_const`` for domain randomization,
``add_root_velocity``); :func:`make_sim` picks one by name (``train_gmt.backend`` and the same key of the
evaluation and fine-tuning stages).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from phygile.robot.g1 import G1
    from phygile.sim.mujoco_backend import MujocoBatchSim
    from phygile.sim.warp_backend import MujocoWarpSim

BACKENDS = ("mujoco_batch", "mujoco_warp")


def make_sim(backend: str, robot: G1, num_envs: int, nthread: int = 0,
             device: str | torch.device = "cpu") -> MujocoBatchSim | MujocoWarpSim:
    """The simulator of ``num_envs`` G1 robots for ``backend`` (one of :data:`BACKENDS`) on ``device``.

    ``nthread`` is the CPU backend's thread count (ignored by MuJoCo Warp); with ``mujoco_batch`` a CUDA ``device``
    means CPU physics whose state is copied to the GPU each step. The Warp backend is imported only when chosen,
    so the CPU pipeline never needs ``mujoco_warp``.
    """
    if backend == "mujoco_batch":
        from phygile.sim.mujoco_backend import MujocoBatchSim

        return MujocoBatchSim(robot, num_envs, nthread=nthread, device=device)
    if backend == "mujoco_warp":
        from phygile.sim.warp_backend import MujocoWarpSim

        return MujocoWarpSim(robot, num_envs, device=device)
    raise ValueError(f"backend: one of {BACKENDS}, got {backend!r}")
