"""Differential IK retargeting of human motion onto the G1 with mink (the IK library GMR is built on).

Per clip (:meth:`Retargeter.solve`):

1. **Scale**: s = G1 leg length / human leg length (hip → knee → ankle of both legs, the human's median
   over the clip); every human position is multiplied by s (about the origin, so the floor stays at z = 0
   and strides shrink with the legs).
2. **Targets** per frame: each mapped G1 body (or site) gets the scaled position of its human joint and,
   where the map gives an orientation cost, the orientation of its ``frame`` (see
   :mod:`phygile.retarget.joint_map`): lateral frames calibrated once against the same frame on the G1
   in its default pose, heading frames flat with x forward. Heading alignment follows from the pelvis
   frame: the robot faces where the human's hips face. A ``rotation`` frame takes the file's joint
   rotation times a constant found on the skeleton's rest pose (:meth:`Retargeter.rest_offsets`).
3. **Solve**: mink ``solve_ik`` (QP by DAQP) with one ``FrameTask`` per mapped body, a low-cost
   ``PostureTask`` towards the default pose (keeps unobserved joints, e.g. wrist roll, at rest), and as
   constraints the joint limits (``ConfigurationLimit``), joint velocity limits (``VelocityLimit``, also
   enforced exactly on the per-frame step afterwards) and self-collision avoidance
   (``CollisionAvoidanceLimit`` between the arm, torso and leg geoms). Warm start from the previous frame;
   the first frame starts from the default pose at the pelvis target and iterates longer.

Everything after the solve (floor, stance feet, quality) is :mod:`phygile.retarget.clip`.
"""

from __future__ import annotations

import itertools
import logging
import time
from dataclasses import dataclass

import mujoco
import numpy as np

from phygile.core.params import bounded, from_params
from phygile.retarget.human import HumanMotion
from phygile.retarget.joint_map import BodyTask, Frame, JointMap, check_against_robot
from phygile.robot.g1 import G1, JOINT_NAMES
from phygile.robot.kinematics import forward_kinematics

log = logging.getLogger(__name__)

#: body groups whose geoms avoid each other (names without the side prefix where a side applies)
ARM_BODIES = ("shoulder_yaw_link", "elbow_link", "wrist_roll_link", "wrist_pitch_link", "wrist_yaw_link")
LEG_BODIES = ("hip_yaw_link", "knee_link", "ankle_pitch_link", "ankle_roll_link")
TORSO_BODIES = ("pelvis", "torso_link")
#: QP iterations of the rest-pose solve (:meth:`Retargeter.rest_offsets`: from the zero pose, posture towards it)
REST_ITERATIONS = 400
#: m, mean keypoint error of the rest-pose solve above which the file's rotations are not used (a rest pose
#: the G1 cannot take, e.g. a skeleton whose zero channels are not a standing pose)
REST_MAX_ERROR = 0.03


@dataclass
class SolverConfig:
    """Params ``retarget.solver``."""

    iterations: int = bounded(4, ge=1, le=200)  # QP iterations per frame (warm-started)
    first_frame_iterations: int = bounded(80, ge=1, le=10000)
    converged_step: float = bounded(1e-4, ge=0.0)  # rad: stop a frame's iterations below this step size
    damping: float = bounded(1e-3, ge=0.0)  # Levenberg-Marquardt damping of every task
    posture_cost: float = bounded(0.005, ge=0.0)
    max_joint_velocity: float = bounded(20.0, gt=0.0)  # rad/s, every joint
    self_collision: bool = True
    collision_distance: float = bounded(0.005, ge=0.0)  # m kept between avoided geoms
    collision_detection: float = bounded(0.05, gt=0.0)  # m at which avoidance starts

    @classmethod
    def from_params(cls, p: dict | None) -> SolverConfig:
        return from_params(cls, p, "retarget.solver")


@dataclass
class Solved:
    qpos: np.ndarray  # (T, 36) MuJoCo qpos, root quat wxyz
    scale: float
    targets: np.ndarray  # (T, B, 3) scaled target positions of the position tasks
    keypoint_error: np.ndarray  # (T, B) m, FK position − target, position tasks only
    solve_seconds: float
    iterations: int


def _rotation_from_axes(y: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(…, 3, 3) rotation with columns x, y, z: y along ``y``, z along ``up`` made orthogonal to y."""
    y = y / np.maximum(np.linalg.norm(y, axis=-1, keepdims=True), 1e-9)
    z = up - (up * y).sum(-1, keepdims=True) * y
    z = z / np.maximum(np.linalg.norm(z, axis=-1, keepdims=True), 1e-9)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def heading_rotation(forward: np.ndarray) -> np.ndarray:
    """(…, 3, 3) flat rotation (z up) whose x is the horizontal part of ``forward``."""
    f = np.array(forward, dtype=np.float64)
    f[..., 2] = 0.0
    f = f / np.maximum(np.linalg.norm(f, axis=-1, keepdims=True), 1e-9)
    z = np.zeros_like(f)
    z[..., 2] = 1.0
    return np.stack([f, np.cross(z, f), z], axis=-1)


def pitch_of(forward: np.ndarray) -> np.ndarray:
    """Elevation angle (rad) of ``forward`` (…, 3) above the horizontal."""
    return np.arctan2(forward[..., 2], np.linalg.norm(forward[..., :2], axis=-1))


def frame_rotation(frame: Frame, point: dict[str, np.ndarray], rest_pitch: float | None = None) -> np.ndarray:
    """The rotation a frame rule builds from joint positions ``point[name]`` (…, 3).

    A heading frame is flat when ``rest_pitch`` is None; otherwise it pitches by the forward vector's
    elevation minus ``rest_pitch`` (the elevation of a planted foot: a human ankle → toe vector points
    20–30° down when the sole is flat, the G1 foot's x axis is horizontal).
    """
    if frame.kind == "heading":
        a, b = frame.joints
        fwd = point[b] - point[a]
        r = heading_rotation(fwd)
        if rest_pitch is None:
            return r
        theta = -(pitch_of(fwd) - rest_pitch)  # about the foot's y: positive tips x down
        c, s = np.cos(theta), np.sin(theta)
        ry = np.zeros(np.shape(theta) + (3, 3))
        ry[..., 0, 0] = c
        ry[..., 0, 2] = s
        ry[..., 1, 1] = 1.0
        ry[..., 2, 0] = -s
        ry[..., 2, 2] = c
        return r @ ry
    left, right, up_from, up_to = frame.joints
    mid = 0.5 * (point[left] + point[right])

    def at(name: str) -> np.ndarray:
        return mid if name == "mid" else point[name]

    return _rotation_from_axes(point[left] - point[right], at(up_to) - at(up_from))


class Retargeter:
    """mink IK of the G1 for one joint map; reusable across clips (module docstring)."""

    def __init__(self, robot: G1, jmap: JointMap, cfg: SolverConfig | None = None) -> None:
        import mink

        self.mink = mink
        self.robot, self.jmap, self.cfg = robot, jmap, cfg or SolverConfig()
        m = robot.model
        check_against_robot(jmap, m)
        self.model = m
        self.default_qpos = np.concatenate([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], robot.default_dof])
        self.zero_qpos = np.concatenate([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], np.zeros(len(robot.default_dof))])
        self.frame_type = {b.body: ("site" if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, b.body) >= 0 else "body")
                           for b in jmap.bodies}
        self.active = [b for b in jmap.bodies if b.position > 0 or b.orientation > 0]
        self.tasks = [mink.FrameTask(b.body, self.frame_type[b.body], position_cost=b.position,
                                     orientation_cost=b.orientation, lm_damping=0.0) for b in self.active]
        cost = np.full(m.nv, self.cfg.posture_cost)
        cost[:6] = 0.0  # the floating base follows the frame tasks only
        self.posture = mink.PostureTask(m, cost=cost)
        self.posture.set_target(self.default_qpos)
        self.limits = [mink.ConfigurationLimit(m)]
        self.velocity_limit = mink.VelocityLimit(m, {n: self.cfg.max_joint_velocity for n in JOINT_NAMES})
        if self.cfg.self_collision:
            self.limits.append(mink.CollisionAvoidanceLimit(
                m, self._collision_pairs(), minimum_distance_from_collisions=self.cfg.collision_distance,
                collision_detection_distance=self.cfg.collision_detection))
        self.g1_points = self._default_points()
        self.g1_leg = self._leg_length({j: p[None] for j, p in self.g1_points.items()})[0]
        self.offsets = {b.body: self._calibrate(b) for b in self.active
                        if b.orientation > 0 and b.frame.kind != "rotation"}  # file rotations: rest_offsets
        self._rest_cache: dict[tuple, dict[str, np.ndarray]] = {}

    # -- set-up ---------------------------------------------------------------------------------
    def _geoms(self, bodies: list[str]) -> list[int]:
        m = self.model
        ids = {m.body(b).id for b in bodies}
        return [g for g in range(m.ngeom) if m.geom_bodyid[g] in ids and (m.geom_contype[g] or m.geom_conaffinity[g])]

    def _collision_pairs(self) -> list[tuple[list[int], list[int]]]:
        arm = {s: [f"{s}_{b}" for b in ARM_BODIES] for s in ("left", "right")}
        leg = {s: [f"{s}_{b}" for b in LEG_BODIES] for s in ("left", "right")}
        torso = list(TORSO_BODIES)
        pairs = [(arm["left"], torso), (arm["right"], torso), (arm["left"], arm["right"]),
                 (leg["left"], leg["right"]), (arm["left"], leg["left"]), (arm["right"], leg["right"])]
        return [(self._geoms(a), self._geoms(b)) for a, b in pairs]

    def _default_points(self) -> dict[str, np.ndarray]:
        """G1 position of every mapped human joint (its body / site origin) in the default pose."""
        m = self.model
        d = mujoco.MjData(m)
        d.qpos[:] = self.default_qpos
        mujoco.mj_kinematics(m, d)
        out = {}
        for b in self.jmap.bodies:
            out[b.joint] = (d.site_xpos[m.site(b.body).id] if self.frame_type[b.body] == "site"
                            else d.xpos[m.body(b.body).id]).copy()
        self._default_rot = {b.body: (d.site_xmat[m.site(b.body).id] if self.frame_type[b.body] == "site"
                                      else d.xmat[m.body(b.body).id]).reshape(3, 3).copy() for b in self.jmap.bodies}
        return out

    def _leg_length(self, point: dict[str, np.ndarray]) -> np.ndarray:
        total = 0.0
        for chain in self.jmap.legs.values():
            for a, b in itertools.pairwise(chain):
                total = total + np.linalg.norm(point[b] - point[a], axis=-1)
        return np.asarray(total) / 2.0

    def _calibrate(self, b) -> np.ndarray:
        """Constant rotation from the rule's frame to the body frame (identity for heading frames)."""
        if b.frame.kind == "heading":
            return np.eye(3)
        r_rule = frame_rotation(b.frame, self.g1_points)
        return r_rule.T @ self._default_rot[b.body]

    # -- solve ------------------------------------------------------------------------------------
    def scale_of(self, human: HumanMotion) -> float:
        missing = self.jmap.missing_in(human.names)
        if missing:
            raise KeyError(f"{human.source or human.clip_id}: the skeleton lacks joints the map "
                           f"'{self.jmap.name}' needs: {', '.join(missing)} (has: {', '.join(human.names[:40])})")
        pts = {j: human.joint(j) for j in self.jmap.human_joints}
        leg = float(np.median(self._leg_length(pts)))
        if not leg > 1e-6:
            raise ValueError(f"{human.source or human.clip_id}: human leg length is zero (wrong joint map?)")
        return float(self.g1_leg / leg)

    def targets(self, human: HumanMotion, scale: float, stance: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """Scaled positions (T, B, 3) and orientations (T, B, 3, 3) of the active tasks.

        With ``stance`` (T, 2), a heading frame whose joints belong to one foot pitches relative to its
        median elevation over the frames where that foot is flat on the floor (see :meth:`_flat_frames`
        and :func:`frame_rotation`).
        """
        pts = {j: human.joint(j) * scale for j in self.jmap.human_joints}
        for b in self.active:
            if b.optional:
                pts[b.joint] = human.joint(b.joint) * scale if b.joint in human.names else np.zeros((human.num_frames, 3))
        pos = np.stack([pts[b.joint] for b in self.active], axis=1)
        rot = np.broadcast_to(np.eye(3), (human.num_frames, len(self.active), 3, 3)).copy()
        rest_offsets = self.rest_offsets(human)
        for k, b in enumerate(self.active):
            if b.orientation <= 0:
                continue
            if b.body in rest_offsets:  # the file's joint rotation (module docstring of joint_map)
                rot[:, k] = human.rotations[:, human.names.index(b.joint)] @ rest_offsets[b.body]
                continue
            if b.frame.kind == "rotation":  # a positions file: no target, the task is dropped (_unobserved)
                continue
            rest = None
            if b.frame.kind == "heading" and stance is not None:
                side = next((i for i, s in enumerate(("left", "right")) if set(b.frame.joints) <= set(self.jmap.feet[s])), None)
                if side is not None:
                    a, c = b.frame.joints
                    elev = pitch_of(pts[c] - pts[a])
                    rest = float(np.median(elev[self._flat_frames(pts[a], pts[c], stance[:, side])]))
            rot[:, k] = frame_rotation(b.frame, pts, rest) @ self.offsets[b.body]
        return pos, rot

    @staticmethod
    def _flat_frames(ankle: np.ndarray, toe: np.ndarray, stance: np.ndarray, tol: float = 0.015) -> np.ndarray:
        """Frames whose foot is flat on the floor: ankle and toe both within ``tol`` of their own lowest
        level (5th percentile); falls back to the stance frames, then to all frames."""
        flat = ((ankle[:, 2] - np.percentile(ankle[:, 2], 5) < tol) & (toe[:, 2] - np.percentile(toe[:, 2], 5) < tol)
                & stance)
        if flat.sum() >= 3:
            return flat
        return stance if stance.any() else np.ones(len(stance), bool)

    def solve(self, human: HumanMotion, stance: np.ndarray | None = None, scale: float | None = None) -> Solved:
        """IK of every frame; ``stance`` (T, 2) calibrates the foot pitch (see :meth:`targets`)."""
        scale = self.scale_of(human) if scale is None else scale
        pos, rot = self.targets(human, scale, stance)
        skipped = [k for k, b in enumerate(self.active) if b.optional and b.joint not in human.names]
        t0 = time.perf_counter()
        out, total_iters = self._solve_frames(pos, rot, 1.0 / human.fps, skipped, self._unobserved(human))
        seconds = time.perf_counter() - t0
        err = self.keypoint_error(out, pos)
        err[:, skipped] = np.nan
        return Solved(out, scale, pos, err, seconds, total_iters)

    def _unobserved(self, human: HumanMotion) -> list[int]:
        """Active tasks whose orientation the input does not carry (rotation frames of a positions file)."""
        offsets = self.rest_offsets(human)
        return [k for k, b in enumerate(self.active)
                if b.orientation > 0 and b.frame.kind == "rotation" and b.body not in offsets]

    @staticmethod
    def _from_file(b: BodyTask, human: HumanMotion) -> bool:
        """Whether body task ``b`` takes its orientation target from the file's joint rotation."""
        return b.orientation > 0 and b.frame.rotation and human.has_rotations

    def _solve_frames(self, pos: np.ndarray, rot: np.ndarray, dt: float, no_position: list[int],
                      no_orientation: list[int], first_iterations: int | None = None,
                      converged_step: float | None = None, start: np.ndarray | None = None) -> tuple[np.ndarray, int]:
        """qpos (T, nq) of the warm-started IK of every frame's targets, and the QP iterations it took; the tasks
        in ``no_position`` / ``no_orientation`` have that cost set to 0 for this call."""
        mink = self.mink
        conf = mink.Configuration(self.model)
        q0 = (self.default_qpos if start is None else start).copy()
        pelvis = next((k for k, b in enumerate(self.active) if b.body == "pelvis"), None)
        if pelvis is not None:
            q0[:3] = pos[0, pelvis]
            if self.active[pelvis].orientation > 0 and pelvis not in no_orientation:
                q0[3:7] = _mat_to_quat(rot[0, pelvis])
        conf.update(q0)
        for k in no_position:
            self.tasks[k].set_position_cost(0.0)
        for k in no_orientation:
            self.tasks[k].set_orientation_cost(0.0)
        out = np.empty((pos.shape[0], self.model.nq))
        vmax_step = self.cfg.max_joint_velocity * dt
        total_iters = 0
        try:
            for t in range(pos.shape[0]):
                for k, task in enumerate(self.tasks):
                    task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(rot[t, k]), pos[t, k]))
                prev = conf.q.copy()
                limits = self.limits if t == 0 else [*self.limits, self.velocity_limit]
                first = self.cfg.first_frame_iterations if first_iterations is None else first_iterations
                for _ in range(first if t == 0 else self.cfg.iterations):
                    v = mink.solve_ik(conf, [*self.tasks, self.posture], dt, solver="daqp",
                                      damping=self.cfg.damping, limits=limits)
                    conf.integrate_inplace(v, dt)
                    total_iters += 1
                    if np.abs(v).max() * dt < (self.cfg.converged_step if converged_step is None else converged_step):
                        break
                q = conf.q.copy()
                if t > 0:  # the velocity limit, exactly, on the frame's step
                    q[7:] = np.clip(q[7:], prev[7:] - vmax_step, prev[7:] + vmax_step)
                q[7:] = np.clip(q[7:], self.robot.joint_limits[:, 0], self.robot.joint_limits[:, 1])
                q[3:7] /= np.linalg.norm(q[3:7])
                conf.update(q)
                out[t] = q
        finally:
            for k in no_position:
                self.tasks[k].set_position_cost(self.active[k].position)
            for k in no_orientation:
                self.tasks[k].set_orientation_cost(self.active[k].orientation)
        return out, total_iters

    def rest_offsets(self, human: HumanMotion) -> dict[str, np.ndarray]:
        """Per body whose orientation target is the file's joint rotation, the constant C with body rotation =
        joint rotation · C, from the skeleton's rest pose (:mod:`phygile.retarget.joint_map`): the G1 solved
        onto the rest positions from its zero pose (the file-rotation tasks off or on their position frames),
        C = R_joint,restᵀ · R_body(solution). Empty without such bodies, without rotations in the input, or
        when the rest pose is out of the G1's reach (:data:`REST_MAX_ERROR`; warned)."""
        bodies = [b for b in self.active if self._from_file(b, human)]
        if not bodies:
            return {}
        key = (tuple(human.names), human.rest_positions.tobytes(), human.rest_rotations.tobytes())
        if key in self._rest_cache:  # one rest-pose solve per skeleton
            return self._rest_cache[key]
        rest = HumanMotion(human.clip_id, human.fps, human.names, human.rest_positions[None], human.source)
        # the rest pose's own leg scale: the clip's (a median over poses) can leave a straight rest leg a few mm
        # short of its target, which the solver then "reaches" by tipping the ankle
        pos, rot = self.targets(rest, self.scale_of(rest))
        skipped = [k for k, b in enumerate(self.active) if b.optional and b.joint not in human.names]
        self.posture.set_target(self.zero_qpos)  # the neutral of every joint (a twist no position observes: 0)
        try:
            q, _ = self._solve_frames(pos, rot, 1.0 / human.fps, skipped, self._unobserved(rest),
                                      first_iterations=REST_ITERATIONS, converged_step=0.0, start=self.zero_qpos)
            e = self.keypoint_error(q, pos)
            e[:, skipped] = np.nan
            err = float(np.nanmean(e))
        except self.mink.exceptions.NoSolutionFound:  # e.g. a rest pose with the arms through the torso
            err = float("inf")
        finally:
            self.posture.set_target(self.default_qpos)
        out: dict[str, np.ndarray] = {}
        self._rest_cache[key] = out
        if err > REST_MAX_ERROR:
            log.warning("%s: the skeleton's rest pose (every channel zero) is %.0f mm off the G1's reach (no QP solution: "
                        "inf); its joint "
                        "rotations are not used (orientation from positions only)", human.source or human.clip_id,
                        1000 * err)
            return out
        kin = forward_kinematics(self.robot, q)
        for b in bodies:
            r = (kin.site_xmat[0, self.model.site(b.body).id] if self.frame_type[b.body] == "site"
                 else kin.xmat[0, self.model.body(b.body).id]).reshape(3, 3)
            out[b.body] = human.rest_rotations[human.names.index(b.joint)].T @ r
        return out

    def keypoint_error(self, qpos: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """(T, B) distance of each active position task's body to its target (inactive ones NaN)."""
        kin = forward_kinematics(self.robot, qpos)
        err = np.full(pos.shape[:2], np.nan)
        for k, b in enumerate(self.active):
            if b.position > 0:
                idx = self.model.site(b.body).id if self.frame_type[b.body] == "site" else self.model.body(b.body).id
                p = kin.site_xpos[:, idx] if self.frame_type[b.body] == "site" else kin.xpos[:, idx]
                err[:, k] = np.linalg.norm(p - pos[:, k], axis=-1)
        return err


def _mat_to_quat(r: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r).reshape(-1))
    return q
