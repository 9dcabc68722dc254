"""Joint maps: which human joint drives which G1 body, with what weight (a YAML file per skeleton).

A map (``phygile/retarget/maps/<name>.yaml``, or any path) has:

* ``legs.left`` / ``legs.right``: the human hip → knee → ankle joints; the ratio of the G1's leg length to the
  human's (median over the clip) is the clip's scale (human height scaled to the robot);
* ``feet.left`` / ``feet.right``: the human joints of each foot (ankle, toe): stance detection uses the
  lowest of them;
* ``bodies``: ``<G1 body or site>: {joint, position, orientation, frame}``. ``position`` / ``orientation`` are
  the task costs (0 = correspondence only, used by frames and the scale). An orientation target needs a
  ``frame``; the first two kinds are built from joint positions, so every skeleton (and position-only input)
  is treated alike:
  - lateral ``{left: A, right: B, up_from: C, up_to: D}``: y along A − B, z along D − C made orthogonal,
    x = y × z; ``mid`` stands for the midpoint of A and B. Calibrated once: the same frame built from the
    G1's corresponding bodies in its default pose gives the constant offset to the body's own frame;
  - heading ``{forward: [A, B]}``: x along the horizontal part of B − A, z up (a flat foot), no calibration
    (A and B need not be mapped: e.g. ankle → toe, the G1 has no toe body);
  - ``frame: rotation``: the joint's own world rotation from the file (BVH), for what positions do not
    observe (a hand's roll about the forearm: the hand End Site lies on that axis; the upper arm's twist
    when the elbow is straight). Calibrated per skeleton on its rest pose (every channel zero): the G1 is
    solved onto the rest pose's positions from its zero pose, and the constant offset is the one that maps
    the joint's rest rotation onto the body's rotation there, so the rest pose's twist becomes the G1's
    zero (e.g. zero wrist roll). Input without rotations (a positions file) drops this orientation task
    and keeps the body's position task;
  - ``rotation: true`` inside a lateral or heading frame: the file's rotation where it has one (as
    above), this frame otherwise (e.g. a foot: its roll and pitch from a BVH, flat from positions).
* ``optional: true`` on a body: skipped for a skeleton that lacks its joint (e.g. a hand End Site).

Every problem names the file and the key.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from phygile.data.errors import FormatError

_BODY_KEYS = {"joint", "position", "orientation", "frame", "optional"}
_LATERAL = {"left", "right", "up_from", "up_to"}


@dataclass(frozen=True)
class Frame:
    kind: str  # 'lateral', 'heading' or 'rotation'
    joints: tuple[str, ...]  # lateral: (left, right, up_from, up_to); heading: (from, to); rotation: (joint,)
    rotation: bool = False  # the file's joint rotation where it has one (always for kind 'rotation')


@dataclass(frozen=True)
class BodyTask:
    body: str  # a G1 body or site name
    joint: str
    position: float
    orientation: float
    frame: Frame | None = None
    optional: bool = False  # skipped (cost 0) for a skeleton without this joint


@dataclass
class JointMap:
    name: str
    bodies: list[BodyTask]
    legs: dict[str, tuple[str, ...]]
    feet: dict[str, tuple[str, ...]]
    path: str = ""
    description: str = ""
    joint_of: dict[str, str] = field(default_factory=dict)  # human joint -> G1 body/site

    def __post_init__(self) -> None:
        self.joint_of = {b.joint: b.body for b in self.bodies}

    @property
    def human_joints(self) -> set[str]:
        out = {b.joint for b in self.bodies if not b.optional}
        for chain in (*self.legs.values(), *self.feet.values()):
            out.update(chain)
        return out

    def missing_in(self, names: list[str]) -> list[str]:
        """Human joints this map needs that a skeleton lacks."""
        have = set(names)
        return sorted(j for j in self.human_joints if j not in have)


def builtin_maps() -> list[str]:
    return sorted(p.name.removesuffix(".yaml") for p in resources.files("phygile.retarget").joinpath("maps").iterdir()
                  if p.name.endswith(".yaml"))


def map_path(name_or_path: str) -> Path:
    """A built-in map's file (``generic``, ``lafan1``) or a path to a YAML file."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    root = resources.files("phygile.retarget").joinpath("maps")
    cand = Path(str(root)) / f"{name_or_path}.yaml"
    if not cand.exists():
        raise FileNotFoundError(f"joint map {name_or_path!r}: no such file and not a built-in map "
                                f"(built-in: {', '.join(builtin_maps())})")
    return cand


def _num(path: Path, where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not v >= 0:
        raise FormatError(path, f"key '{where}'", f"must be a number >= 0, got {v!r}")
    return float(v)


def _chain(path: Path, where: str, v: Any, n: int | None = None) -> tuple[str, ...]:
    if not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v) or (n and len(v) != n):
        want = f"{n} joint names" if n else "a list of joint names"
        raise FormatError(path, f"key '{where}'", f"must be {want}, got {v!r}")
    return tuple(v)


def _frame(path: Path, where: str, v: Any, joint: str) -> Frame:
    if v == "rotation":
        return Frame("rotation", (joint,), rotation=True)
    if not isinstance(v, dict):
        raise FormatError(path, f"key '{where}'", f"must be 'rotation' or a mapping, got {v!r}")
    v = dict(v)
    rot = v.pop("rotation", False)
    if not isinstance(rot, bool):
        raise FormatError(path, f"key '{where}.rotation'", f"must be true or false, got {rot!r}")
    if set(v) == {"forward"}:
        return Frame("heading", _chain(path, f"{where}.forward", v["forward"], 2), rot)
    if set(v) == _LATERAL:
        for k in sorted(_LATERAL):
            if not isinstance(v[k], str):
                raise FormatError(path, f"key '{where}.{k}'", f"must be a joint name, got {v[k]!r}")
        if "mid" in (v["left"], v["right"]):
            raise FormatError(path, f"key '{where}'", "'mid' may only stand in up_from / up_to")
        return Frame("lateral", (v["left"], v["right"], v["up_from"], v["up_to"]), rot)
    raise FormatError(path, f"key '{where}'", f"needs 'rotation', 'forward' or all of {sorted(_LATERAL)}, got {sorted(v)}")


def load_joint_map(name_or_path: str | os.PathLike[str]) -> JointMap:
    """Load and check a joint map (module docstring)."""
    path = map_path(str(name_or_path))
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as e:
        raise FormatError(path, "", f"not readable YAML: {e}") from None
    if not isinstance(raw, dict):
        raise FormatError(path, "", "top level must be a mapping")
    unknown = set(raw) - {"name", "description", "legs", "feet", "bodies"}
    if unknown:
        raise FormatError(path, f"key '{sorted(unknown)[0]}'", "unknown key (known: name, description, legs, feet, bodies)")
    for key in ("legs", "feet", "bodies"):
        if not isinstance(raw.get(key), dict) or not raw[key]:
            raise FormatError(path, f"key '{key}'", "missing or empty")
    legs, feet = {}, {}
    for key, out, n in (("legs", legs, 3), ("feet", feet, None)):
        if set(raw[key]) != {"left", "right"}:
            raise FormatError(path, f"key '{key}'", f"needs exactly 'left' and 'right', got {sorted(raw[key])}")
        for side in ("left", "right"):
            out[side] = _chain(path, f"{key}.{side}", raw[key][side], n)
    bodies = []
    for body, spec in raw["bodies"].items():
        where = f"bodies.{body}"
        if not isinstance(spec, dict) or "joint" not in spec:
            raise FormatError(path, f"key '{where}'", "must be a mapping with at least 'joint'")
        if bad := set(spec) - _BODY_KEYS:
            raise FormatError(path, f"key '{where}.{sorted(bad)[0]}'", f"unknown key (known: {', '.join(sorted(_BODY_KEYS))})")
        frame = _frame(path, f"{where}.frame", spec["frame"], str(spec["joint"])) if "frame" in spec else None
        ori = _num(path, f"{where}.orientation", spec.get("orientation", 0.0))
        if ori > 0 and frame is None:
            raise FormatError(path, f"key '{where}'", "an orientation cost needs a 'frame' to build its target from")
        opt = spec.get("optional", False)
        if not isinstance(opt, bool):
            raise FormatError(path, f"key '{where}.optional'", f"must be true or false, got {opt!r}")
        if opt and frame is not None:
            raise FormatError(path, f"key '{where}'", "an optional body cannot carry a frame")
        bodies.append(BodyTask(str(body), str(spec["joint"]), _num(path, f"{where}.position", spec.get("position", 0.0)),
                               ori, frame, opt))
    jm = JointMap(str(raw.get("name", path.stem)), bodies, legs, feet, str(path), str(raw.get("description", "")))
    mapped = set(jm.joint_of)
    if len(mapped) != len(bodies):
        dup = next(b.joint for b in bodies if sum(c.joint == b.joint for c in bodies) > 1)
        raise FormatError(path, "key 'bodies'", f"human joint {dup!r} drives two bodies (one body per joint)")
    for b in bodies:
        for j in (b.frame.joints if b.frame and b.frame.kind == "lateral" else ()):
            if j != "mid" and j not in mapped:
                raise FormatError(path, f"key 'bodies.{b.body}.frame'",
                                  f"uses {j!r}, which no body maps (a frame needs the G1 side of each joint)")
    for side, chain in legs.items():
        for j in chain:
            if j not in mapped:
                raise FormatError(path, f"key 'legs.{side}'", f"{j!r} is not mapped to a G1 body")
    return jm


def check_against_robot(jm: JointMap, model: Any) -> None:
    """Every body of the map exists in the robot model (as a body or a site)."""
    import mujoco

    for b in jm.bodies:
        if (mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b.body) < 0
                and mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, b.body) < 0):
            raise FormatError(jm.path, f"key 'bodies.{b.body}'", "no such body or site in the robot model")
