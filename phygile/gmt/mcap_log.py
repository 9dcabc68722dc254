"""GMT rollout logging to MCAP for Foxglove (JSON messages, ``jsonschema`` schemas).

Channels (log/publish time in nanoseconds, one message per step unless noted):

- ``/tf`` — ``foxglove.FrameTransforms``: one transform per body, ``world -> {robot_prefix}/{body}`` and
  ``world -> {ref_prefix}/{body}``.
- ``/skeleton`` — ``foxglove.SceneUpdate``: two entities (``{robot_prefix}/skeleton``,
  ``{ref_prefix}/skeleton``) with a sphere per body and a ``LINE_LIST`` of parent→child bones, world frame.
- ``/joint_states`` — ``phygile.JointStates`` (Foxglove has no joint-state schema): names, positions, velocities.
- ``/reward_terms`` — ``phygile.RewardTerms``: per-step weighted reward terms as the env computes them (× the control
  step under ``gmt.rewards.scale_by_dt``) + env id.
- ``/episode_metrics`` — ``phygile.EpisodeMetrics``: one message per :meth:`RolloutWriter.write_episode`.

The schemas are the subsets of Foxglove's JSON schemas this module writes; non-finite floats are logged as null.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from contextlib import ExitStack
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from phygile.core.io import atomic_path

# -- JSON schemas -----------------------------------------------------------------------------------------------
_NUM = {"type": "number"}
_TIME = {
    "title": "time",
    "type": "object",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
}
_VEC3 = {"title": "foxglove.Vector3", "type": "object", "properties": {k: _NUM for k in "xyz"}}
_POINT3 = {"title": "foxglove.Point3", "type": "object", "properties": {k: _NUM for k in "xyz"}}
_QUAT = {"title": "foxglove.Quaternion", "type": "object", "properties": {k: _NUM for k in "xyzw"}}
_COLOR = {"title": "foxglove.Color", "type": "object", "properties": {k: _NUM for k in "rgba"}}
_POSE = {"title": "foxglove.Pose", "type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}

_FRAME_TRANSFORM = {
    "title": "foxglove.FrameTransform",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _VEC3,
        "rotation": _QUAT,
    },
}
FRAME_TRANSFORMS_SCHEMA: dict[str, Any] = {
    "title": "foxglove.FrameTransforms",
    "type": "object",
    "properties": {"transforms": {"type": "array", "items": _FRAME_TRANSFORM}},
}

_SPHERE = {
    "title": "foxglove.SpherePrimitive",
    "type": "object",
    "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR},
}
_LINE = {
    "title": "foxglove.LinePrimitive",
    "type": "object",
    "properties": {
        "type": {"title": "foxglove.LineType", "type": "integer", "enum": [0, 1, 2], "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"},
        "pose": _POSE,
        "thickness": _NUM,
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": _POINT3},
        "color": _COLOR,
        "colors": {"type": "array", "items": _COLOR},
        "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}},
    },
}
_ENTITY = {
    "title": "foxglove.SceneEntity",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": {"title": "duration", "type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "frame_locked": {"type": "boolean"},
        "metadata": {
            "type": "array",
            "items": {"title": "foxglove.KeyValuePair", "type": "object", "properties": {"key": {"type": "string"}, "value": {"type": "string"}}},
        },
        "spheres": {"type": "array", "items": _SPHERE},
        "lines": {"type": "array", "items": _LINE},
    },
}
SCENE_UPDATE_SCHEMA: dict[str, Any] = {
    "title": "foxglove.SceneUpdate",
    "type": "object",
    "properties": {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {"type": "array", "items": _ENTITY},
    },
}
_NUM_ARRAY = {"type": "array", "items": {"type": ["number", "null"]}}
JOINT_STATES_SCHEMA: dict[str, Any] = {
    "title": "phygile.JointStates",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "names": {"type": "array", "items": {"type": "string"}},
        "positions": _NUM_ARRAY,
        "velocities": _NUM_ARRAY,
    },
}
_NUM_MAP = {"type": "object", "additionalProperties": {"type": ["number", "null"]}}
REWARD_TERMS_SCHEMA: dict[str, Any] = {
    "title": "phygile.RewardTerms",
    "type": "object",
    "properties": {"timestamp": _TIME, "env_id": {"type": "integer"}, "step": {"type": "integer"}, "terms": _NUM_MAP},
}
EPISODE_METRICS_SCHEMA: dict[str, Any] = {
    "title": "phygile.EpisodeMetrics",
    "type": "object",
    "properties": {"timestamp": _TIME, "env_id": {"type": "integer"}, "episode": {"type": "integer"}, "metrics": _NUM_MAP},
}

#: topic -> (schema name, JSON schema)
CHANNELS: dict[str, tuple[str, dict[str, Any]]] = {
    "/tf": ("foxglove.FrameTransforms", FRAME_TRANSFORMS_SCHEMA),
    "/skeleton": ("foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA),
    "/joint_states": ("phygile.JointStates", JOINT_STATES_SCHEMA),
    "/reward_terms": ("phygile.RewardTerms", REWARD_TERMS_SCHEMA),
    "/episode_metrics": ("phygile.EpisodeMetrics", EPISODE_METRICS_SCHEMA),
}

ROBOT_COLOR = {"r": 0.15, "g": 0.55, "b": 0.95, "a": 1.0}
REF_COLOR = {"r": 1.0, "g": 0.55, "b": 0.1, "a": 0.6}


# -- helpers ----------------------------------------------------------------------------------------------------
def _f(x: Any) -> float | None:
    v = float(x)
    return v if math.isfinite(v) else None


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _xyz(p: np.ndarray) -> dict[str, float | None]:
    return {"x": _f(p[0]), "y": _f(p[1]), "z": _f(p[2])}


def _quat_xyzw(q_wxyz: np.ndarray) -> dict[str, float | None]:
    return {"x": _f(q_wxyz[1]), "y": _f(q_wxyz[2]), "z": _f(q_wxyz[3]), "w": _f(q_wxyz[0])}


def _num_map(d: Mapping[str, Any]) -> dict[str, float | None]:
    return {str(k): _f(np.asarray(v).reshape(-1)[0] if np.ndim(v) else v) for k, v in d.items()}


_IDENTITY_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


class RolloutWriter:
    """Context manager writing one rollout to an MCAP file atomically (nothing at ``path`` on error).

    Args:
        path: target ``.mcap`` file.
        body_names: the B body names of ``body_pos`` rows (e.g. ``G1().body_names``).
        robot_prefix / ref_prefix: frame-id prefixes of the simulated robot and the reference motion.
        parents: parent index per body (e.g. ``G1().model.body_parentid``) for the skeleton bones; bones to the
            tree root (a body that is its own parent, MuJoCo's world) are skipped. ``None``: spheres only.
        joint_names: names for ``/joint_states``; default ``phygile.robot.g1.JOINT_NAMES`` for 29 joints.
        sphere_radius / bone_thickness: skeleton sizes in metres.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        body_names: Sequence[str],
        robot_prefix: str = "robot",
        ref_prefix: str = "ref",
        *,
        parents: Sequence[int] | np.ndarray | None = None,
        joint_names: Sequence[str] | None = None,
        sphere_radius: float = 0.04,
        bone_thickness: float = 0.015,
    ) -> None:
        self.path = Path(path)
        self.body_names = tuple(body_names)
        self.robot_prefix = robot_prefix
        self.ref_prefix = ref_prefix
        self.joint_names = tuple(joint_names) if joint_names is not None else None
        self.sphere_radius = float(sphere_radius)
        self.bone_thickness = float(bone_thickness)
        self.bones: list[tuple[int, int]] = []
        if parents is not None:
            par = [int(p) for p in parents]
            if len(par) != len(self.body_names):
                raise ValueError(f"parents has {len(par)} entries for {len(self.body_names)} bodies")
            self.bones = [(p, i) for i, p in enumerate(par) if p != i and par[p] != p]
        self._stack: ExitStack | None = None
        self._writer: Any = None
        self._channels: dict[str, int] = {}
        self._seq = 0
        self._step = 0
        self._episode = 0

    # -- context ------------------------------------------------------------------------------------------------
    def __enter__(self) -> RolloutWriter:
        from mcap.writer import Writer

        stack = ExitStack()
        try:
            tmp = stack.enter_context(atomic_path(self.path))
            f = stack.enter_context(open(tmp, "wb"))
            w = Writer(f)
            w.start(profile="", library="phygile")
            for topic, (name, schema) in CHANNELS.items():
                sid = w.register_schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())
                self._channels[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        except BaseException:
            stack.close()
            raise
        self._stack, self._writer = stack, w
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> bool:
        stack, self._stack = self._stack, None
        if stack is None:
            return False
        if exc_type is None:
            try:
                self._writer.finish()
            except BaseException as e:
                stack.__exit__(type(e), e, e.__traceback__)
                raise
        self._writer = None
        return bool(stack.__exit__(exc_type, exc, tb))

    # -- writing ------------------------------------------------------------------------------------------------
    def _put(self, topic: str, t_ns: int, msg: dict[str, Any]) -> None:
        if self._writer is None:
            raise RuntimeError("RolloutWriter is not open; use it as a context manager")
        data = json.dumps(msg, allow_nan=False, separators=(",", ":")).encode()
        self._writer.add_message(self._channels[topic], log_time=t_ns, data=data, publish_time=t_ns, sequence=self._seq)
        self._seq += 1

    def _transforms(self, stamp: dict[str, int], prefix: str, pos: np.ndarray, quat: np.ndarray) -> list[dict[str, Any]]:
        return [
            {
                "timestamp": stamp,
                "parent_frame_id": "world",
                "child_frame_id": f"{prefix}/{name}",
                "translation": _xyz(pos[i]),
                "rotation": _quat_xyzw(quat[i]),
            }
            for i, name in enumerate(self.body_names)
        ]

    def _entity(self, stamp: dict[str, int], prefix: str, pos: np.ndarray, color: dict[str, float]) -> dict[str, Any]:
        d = 2.0 * self.sphere_radius
        spheres = [
            {"pose": {"position": _xyz(p), "orientation": _IDENTITY_POSE["orientation"]}, "size": {"x": d, "y": d, "z": d}, "color": color}
            for p in pos
        ]
        points = [_xyz(pos[k]) for bone in self.bones for k in bone]
        lines = (
            [{"type": 2, "pose": _IDENTITY_POSE, "thickness": self.bone_thickness, "scale_invariant": False,
              "points": points, "color": color, "colors": [], "indices": []}]
            if points
            else []
        )
        return {
            "timestamp": stamp,
            "frame_id": "world",
            "id": f"{prefix}/skeleton",
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False,
            "metadata": [],
            "spheres": spheres,
            "lines": lines,
        }

    def _check(self, name: str, a: Any, cols: int) -> np.ndarray:
        a = np.asarray(a, dtype=np.float64)
        if a.shape != (len(self.body_names), cols):
            raise ValueError(f"{name}: expected shape {(len(self.body_names), cols)}, got {a.shape}")
        return a

    def write_step(
        self,
        t_sec: float,
        body_pos: np.ndarray,
        body_quat_wxyz: np.ndarray,
        ref_body_pos: np.ndarray,
        ref_body_quat: np.ndarray,
        joint_pos: np.ndarray,
        joint_vel: np.ndarray,
        reward_terms: Mapping[str, Any],
        env_id: int = 0,
    ) -> None:
        """Log one control step: ``/tf``, ``/skeleton``, ``/joint_states`` and ``/reward_terms`` at ``t_sec``.

        Positions (B, 3) in metres, world frame; quaternions (B, 4) wxyz (written xyzw as Foxglove wants).
        """
        t_ns = round(float(t_sec) * 1e9)
        if t_ns < 0:
            raise ValueError("t_sec must be >= 0")
        stamp = _stamp(t_ns)
        pos = self._check("body_pos", body_pos, 3)
        quat = self._check("body_quat_wxyz", body_quat_wxyz, 4)
        rpos = self._check("ref_body_pos", ref_body_pos, 3)
        rquat = self._check("ref_body_quat", ref_body_quat, 4)
        qpos = np.asarray(joint_pos, dtype=np.float64).reshape(-1)
        qvel = np.asarray(joint_vel, dtype=np.float64).reshape(-1)
        if qpos.shape != qvel.shape:
            raise ValueError(f"joint_pos {qpos.shape} and joint_vel {qvel.shape} differ")

        tfs = self._transforms(stamp, self.robot_prefix, pos, quat) + self._transforms(stamp, self.ref_prefix, rpos, rquat)
        self._put("/tf", t_ns, {"transforms": tfs})
        ents = [self._entity(stamp, self.robot_prefix, pos, ROBOT_COLOR), self._entity(stamp, self.ref_prefix, rpos, REF_COLOR)]
        self._put("/skeleton", t_ns, {"deletions": [], "entities": ents})
        self._put(
            "/joint_states",
            t_ns,
            {
                "timestamp": stamp,
                "names": list(self._joint_names(qpos.size)),
                "positions": [_f(v) for v in qpos],
                "velocities": [_f(v) for v in qvel],
            },
        )
        self._put(
            "/reward_terms",
            t_ns,
            {"timestamp": stamp, "env_id": int(env_id), "step": self._step, "terms": _num_map(reward_terms)},
        )
        self._step += 1

    def write_episode(self, t_sec: float, metrics: Mapping[str, Any], env_id: int = 0) -> None:
        """Log one episode's scalar metrics on ``/episode_metrics``."""
        t_ns = round(float(t_sec) * 1e9)
        msg = {"timestamp": _stamp(t_ns), "env_id": int(env_id), "episode": self._episode, "metrics": _num_map(metrics)}
        self._put("/episode_metrics", t_ns, msg)
        self._episode += 1

    def _joint_names(self, n: int) -> tuple[str, ...]:
        if self.joint_names is None:
            from phygile.robot.g1 import JOINT_NAMES

            self.joint_names = tuple(JOINT_NAMES) if n == len(JOINT_NAMES) else tuple(f"joint_{i}" for i in range(n))
        if len(self.joint_names) != n:
            raise ValueError(f"{n} joint values for {len(self.joint_names)} joint names")
        return self.joint_names


# -- reading ----------------------------------------------------------------------------------------------------
def read_rollout(path: str | os.PathLike[str]) -> dict[str, list[Any]]:
    """All messages of an MCAP file, JSON-decoded, per topic in log-time order."""
    from mcap.reader import make_reader

    out: dict[str, list[Any]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summ = reader.get_summary()
        if summ is not None:
            for ch in summ.channels.values():
                out.setdefault(ch.topic, [])
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.message_encoding != "json":
                raise ValueError(f"{channel.topic}: unsupported message encoding {channel.message_encoding!r}")
            out.setdefault(channel.topic, []).append(json.loads(message.data))
    return out


def read_schemas(path: str | os.PathLike[str]) -> dict[str, tuple[str, str, str]]:
    """topic -> (schema name, schema encoding, schema text)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summ = make_reader(f).get_summary()
    if summ is None:
        raise ValueError(f"{path}: MCAP file has no summary section")
    return {
        ch.topic: (summ.schemas[ch.schema_id].name, summ.schemas[ch.schema_id].encoding, summ.schemas[ch.schema_id].data.decode())
        for ch in summ.channels.values()
    }


def summary(path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """topic -> {"schema": schema name, "messages": message count} from the file's summary section."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summ = make_reader(f).get_summary()
    if summ is None:
        raise ValueError(f"{path}: MCAP file has no summary section")
    counts = summ.statistics.channel_message_counts if summ.statistics is not None else {}
    return {
        ch.topic: {"schema": summ.schemas[ch.schema_id].name if ch.schema_id in summ.schemas else "", "messages": int(counts.get(cid, 0))}
        for cid, ch in summ.channels.items()
    }
