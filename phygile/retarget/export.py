"""G1 motion → BVH on a human-proportioned skeleton (for Blender users, and the retargeter's round trips).

The skeleton is the G1's kinematic tree (one BVH joint per body; a ``<foot>`` toe joint and a palm End
Site added) with the key bodies named after the generic BVH skeleton (``Hips``, ``LeftUpLeg``, …, see
:data:`GENERIC_NAMES`). The **rest pose** (every channel zero) is the G1's zero configuration, with every
joint's axes aligned to the world's there (as in most capture exports): a joint's axes are its body's
axes times that body's zero-pose rotation Aᵀ, offsets are the zero pose's body offsets in the file's axes
× ``proportions`` (per body group) × ``unit``, so a "human" with longer legs or arms is one argument away.
Local rotations are written as intrinsic Euler angles of ``order``; the root path is scaled with the legs
(the feet stay on the floor); the file is written ``up`` axis up. Reading the file back
(:func:`phygile.retarget.human.read_human`) gives the G1's body positions × the proportions, and each
joint's world rotation is its body's rotation × Aᵀ.
"""

from __future__ import annotations

import numpy as np

from phygile.retarget.bvh import BVH, Skeleton, euler_from_matrix
from phygile.robot.g1 import G1
from phygile.robot.kinematics import forward_kinematics

#: G1 body → generic BVH joint name (the rest keep their G1 names)
GENERIC_NAMES = {
    "pelvis": "Hips", "torso_link": "Spine",
    "left_hip_pitch_link": "LeftUpLeg", "left_knee_link": "LeftLeg", "left_ankle_roll_link": "LeftFoot",
    "right_hip_pitch_link": "RightUpLeg", "right_knee_link": "RightLeg", "right_ankle_roll_link": "RightFoot",
    "left_shoulder_pitch_link": "LeftShoulder", "left_shoulder_roll_link": "LeftArm",
    "left_elbow_link": "LeftForeArm", "left_wrist_yaw_link": "LeftHand",
    "right_shoulder_pitch_link": "RightShoulder", "right_shoulder_roll_link": "RightArm",
    "right_elbow_link": "RightForeArm", "right_wrist_yaw_link": "RightHand",
}
#: toe point in the ankle_roll_link frame (the sole's front, level with the ankle: flat foot = level)
TOE_OFFSET = np.array([0.12, 0.0, 0.0])
PALM_OFFSET = np.array([0.08, 0.0, 0.0])  # where the hand body has no ``*palm`` site (the G1's: 8 cm, 3 mm aside)


def _group(name: str) -> str:
    if any(k in name for k in ("hip", "knee", "ankle")):
        return "legs"
    if any(k in name for k in ("shoulder", "elbow", "wrist")):
        return "arms"
    return "torso"


def g1_to_bvh(robot: G1, qpos: np.ndarray, fps: float, names: dict[str, str] | None = None, unit: float = 100.0,
              up: str = "y", order: str = "ZXY", proportions: dict[str, float] | None = None,
              toe_name: str = "ToeBase") -> BVH:
    """BVH of a G1 motion ``qpos`` (T, 36) (module docstring). ``proportions`` per group (legs, arms, torso)."""
    names = GENERIC_NAMES if names is None else names
    prop = {"legs": 1.0, "arms": 1.0, "torso": 1.0, **(proportions or {})}
    m = robot.model
    kin = forward_kinematics(robot, np.asarray(qpos, dtype=np.float64))
    t = kin.xpos.shape[0]
    conv = {"z": np.eye(3), "y": np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])}[up]  # z-up → file axes
    zero = np.zeros((1, m.nq))
    zero[0, 3] = 1.0
    a = conv @ forward_kinematics(robot, zero).xmat[0]  # each body's zero-pose rotation A, in file axes
    rot = conv @ kin.xmat @ np.swapaxes(a, -1, -2)[None]  # (T, nbody, 3, 3) joint axes → file world: C·R·Aᵀ
    rot_channels = tuple(f"{a}rotation" for a in order)
    jn: list[str] = []
    parents: list[int] = []
    offsets: list[np.ndarray] = []
    channels: list[tuple[str, ...]] = []
    cols: list[np.ndarray] = []
    index: dict[int, int] = {}
    for b in range(1, m.nbody):
        name = m.body(b).name
        p = int(m.body_parentid[b])
        index[b] = len(jn)
        jn.append(names.get(name, name))
        if p == 0:  # the root: position + rotation channels in the file's axes
            parents.append(-1)
            offsets.append(np.zeros(3))
            channels.append(("Xposition", "Yposition", "Zposition", *rot_channels))
            world = rot[:, b]
            cols.append(np.concatenate([(kin.xpos[:, b] @ conv.T) * prop["legs"] * unit, euler_from_matrix(world, order)], axis=1))
        else:
            parents.append(index[p])
            offsets.append(a[p] @ m.body_pos[b] * prop[_group(name)] * unit)
            channels.append(rot_channels)
            local = np.swapaxes(rot[:, p], -1, -2) @ rot[:, b]
            cols.append(euler_from_matrix(local, order))
        if name.endswith("ankle_roll_link"):
            side = "Left" if name.startswith("left") else "Right"
            toe = len(jn)
            jn.append(f"{side}{toe_name}")
            parents.append(index[b])
            offsets.append(a[b] @ TOE_OFFSET * prop["legs"] * unit)
            channels.append(rot_channels)
            cols.append(np.zeros((t, 3)))
            jn.append(f"{side}{toe_name}_end")
            parents.append(toe)
            offsets.append(a[b] @ np.array([0.03, 0.0, 0.0]) * prop["legs"] * unit)
            channels.append(())
        if name.endswith("wrist_yaw_link"):
            jn.append(f"{names.get(name, name)}_end")
            parents.append(index[b])
            palm = next((m.site_pos[i] for i in range(m.nsite) if m.site_bodyid[i] == b and m.site(i).name.endswith("palm")),
                        PALM_OFFSET)
            offsets.append(a[b] @ palm * prop["arms"] * unit)
            channels.append(())
    sk = Skeleton(jn, np.array(parents), np.array(offsets), channels)
    return BVH(sk, 1.0 / fps, np.concatenate(cols, axis=1))
