"""Forward kinematics of whole clips with MuJoCo (``mj_kinematics`` per frame, one MjData reused).

Also the robot's *collision surface points* (a few points per collision geom) used to find the lowest
point of the body over time: penetration / floating / foot-contact figures rely on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from phygile.robot.g1 import G1


@dataclass
class Kinematics:
    """FK of T frames. Positions in metres, world frame; ``xmat`` rotates body → world."""

    xpos: np.ndarray  # (T, nbody, 3)
    xmat: np.ndarray  # (T, nbody, 3, 3)
    site_xpos: np.ndarray  # (T, nsite, 3)
    geom_xpos: np.ndarray | None = None  # (T, ngeom, 3), with_geoms=True only
    geom_xmat: np.ndarray | None = None  # (T, ngeom, 3, 3)


def qpos_from(root_pos: np.ndarray, root_quat: np.ndarray, dof_pos: np.ndarray) -> np.ndarray:
    """Stack the motion record's arrays into MuJoCo qpos (T, 7 + 29), root quat wxyz."""
    return np.concatenate([root_pos, root_quat, dof_pos], axis=-1)


def forward_kinematics(robot: G1, qpos: np.ndarray, with_geoms: bool = False) -> Kinematics:
    """Run ``mj_kinematics`` on every row of ``qpos`` (T, nq)."""
    m = robot.model
    d = mujoco.MjData(m)
    t = qpos.shape[0]
    xpos = np.empty((t, m.nbody, 3))
    xmat = np.empty((t, m.nbody, 9))
    site = np.empty((t, m.nsite, 3))
    gpos = np.empty((t, m.ngeom, 3)) if with_geoms else None
    gmat = np.empty((t, m.ngeom, 9)) if with_geoms else None
    q = np.ascontiguousarray(qpos, dtype=np.float64)
    for i in range(t):
        d.qpos[:] = q[i]
        mujoco.mj_kinematics(m, d)
        xpos[i] = d.xpos
        xmat[i] = d.xmat
        site[i] = d.site_xpos
        if with_geoms:
            gpos[i] = d.geom_xpos
            gmat[i] = d.geom_xmat
    return Kinematics(
        xpos=xpos,
        xmat=xmat.reshape(t, m.nbody, 3, 3),
        site_xpos=site,
        geom_xpos=gpos,
        geom_xmat=None if gmat is None else gmat.reshape(t, m.ngeom, 3, 3),
    )


def surface_points(robot: G1, per_geom: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """Points on the robot's collision geometry, in each geom's frame.

    Returns (geom_ids (P,), local_points (P, 3)). Spheres contribute their bottom point at run time
    (see :func:`lowest_point`), so here they contribute their centre and are tagged by radius.
    Meshes contribute up to ``per_geom`` vertices chosen by farthest-point sampling over the hull.
    """
    m = robot.model
    ids: list[int] = []
    pts: list[np.ndarray] = []
    for g in range(m.ngeom):
        if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
            continue  # visual only
        if m.geom_bodyid[g] == 0:
            continue  # floor / world geoms
        gtype = m.geom_type[g]
        size = m.geom_size[g]
        if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
            local = np.zeros((1, 3))
        elif gtype == mujoco.mjtGeom.mjGEOM_MESH:
            mid = m.geom_dataid[g]
            adr, n = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
            local = _farthest_points(m.mesh_vert[adr : adr + n].astype(np.float64), per_geom)
        elif gtype in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE):
            r, h = size[0], size[1]
            ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
            ring = np.stack([r * np.cos(ang), r * np.sin(ang), np.zeros_like(ang)], -1)
            local = np.concatenate([ring + [0, 0, h], ring - [0, 0, h]])
        elif gtype == mujoco.mjtGeom.mjGEOM_BOX:
            signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
            local = signs * size
        else:
            continue
        ids.extend([g] * len(local))
        pts.append(local)
    return np.asarray(ids), np.concatenate(pts)


def _farthest_points(v: np.ndarray, k: int) -> np.ndarray:
    if len(v) <= k:
        return v
    chosen = [int(np.argmin(v[:, 2]))]  # start from the lowest vertex: keeps the sole
    dist = np.linalg.norm(v - v[chosen[0]], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(dist))
        chosen.append(i)
        dist = np.minimum(dist, np.linalg.norm(v - v[i], axis=1))
    return v[chosen]


def lowest_point(robot: G1, kin: Kinematics, points: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Height (m) of the lowest point of the robot's collision surface per frame, (T,)."""
    if kin.geom_xpos is None or kin.geom_xmat is None:
        raise ValueError("lowest_point needs forward_kinematics(..., with_geoms=True)")
    gid, local = points if points is not None else surface_points(robot)
    world_z = kin.geom_xpos[:, gid, 2] + (kin.geom_xmat[:, gid, 2, :] * local).sum(-1)
    m = robot.model
    radius = np.where(m.geom_type[gid] == mujoco.mjtGeom.mjGEOM_SPHERE, m.geom_size[gid, 0], 0.0)
    return np.min(world_z - radius, axis=1)
