"""Retarget ingest (phygile.retarget): BVH reading and FK, joint maps, the mink solver, clean-up, stage, CLI."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from phygile.data.errors import FormatError
from phygile.data.formats import read_motion
from phygile.data.ingest import resample
from phygile.retarget.bvh import BVH, Skeleton, format_bvh, parse_bvh, read_bvh
from phygile.retarget.clip import CleanupConfig, GateConfig, retarget_clip, self_collision_frames
from phygile.retarget.export import g1_to_bvh
from phygile.retarget.human import HumanMotion, bvh_to_human, read_human, read_positions, to_robot_frame
from phygile.retarget.joint_map import builtin_maps, load_joint_map
from phygile.retarget.solver import Retargeter
from phygile.retarget.stage import RetargetConfig, report_table, run_retarget
from phygile.robot.floor import floor_metrics
from phygile.robot.g1 import JOINT_NAMES

ROOT = Path(__file__).resolve().parents[1]
G1_MOVES = ROOT / "data/raw/g1-moves/motions"
HUMAN = {"legs": 1.3, "arms": 1.3, "torso": 1.3}


def _rx(d):
    c, s = math.cos(math.radians(d)), math.sin(math.radians(d))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(d):
    c, s = math.cos(math.radians(d)), math.sin(math.radians(d))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(d):
    c, s = math.cos(math.radians(d)), math.sin(math.radians(d))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


_R = {"X": _rx, "Y": _ry, "Z": _rz}

CHAIN = """HIERARCHY
ROOT Hips
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition {root}
  JOINT Knee
  {{
    OFFSET 0 -10 0
    CHANNELS 3 {child}
    End Site
    {{
      OFFSET 0 0 5
    }}
  }}
}}
MOTION
Frames: 2
Frame Time: 0.04
{rows}
"""


def _chain(order: str, root_angles, child_angles, root_pos=(1.0, 2.0, 3.0)) -> str:
    chans = " ".join(f"{a}rotation" for a in order)
    row = " ".join(str(v) for v in (*root_pos, *root_angles, *child_angles))
    return CHAIN.format(root=chans, child=chans, rows=row + "\n" + row)


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_bvh_fk_matches_hand_computed_for_every_channel_order(order):
    ra, ca = (30.0, -45.0, 60.0), (10.0, 20.0, -35.0)
    bvh = parse_bvh(_chain(order, ra, ca), "chain.bvh")
    assert bvh.skeleton.names == ["Hips", "Knee", "Knee_end"]
    assert bvh.num_frames == 2 and bvh.fps == pytest.approx(25.0)
    pos, rot = bvh.forward_kinematics()
    r_root = _R[order[0]](ra[0]) @ _R[order[1]](ra[1]) @ _R[order[2]](ra[2])
    r_knee = r_root @ _R[order[0]](ca[0]) @ _R[order[1]](ca[1]) @ _R[order[2]](ca[2])
    knee = np.array([1.0, 2.0, 3.0]) + r_root @ np.array([0.0, -10.0, 0.0])
    np.testing.assert_allclose(pos[0, 0], [1, 2, 3], atol=1e-12)
    np.testing.assert_allclose(rot[0, 0], r_root, atol=1e-12)
    np.testing.assert_allclose(pos[0, 1], knee, atol=1e-12)
    np.testing.assert_allclose(rot[0, 1], r_knee, atol=1e-12)
    np.testing.assert_allclose(pos[0, 2], knee + r_knee @ np.array([0.0, 0.0, 5.0]), atol=1e-12)


def test_bvh_single_axis_rotation_by_hand():
    # 90° about Z turns the child's offset (0, -10, 0) into (10, 0, 0)
    bvh = parse_bvh(_chain("ZXY", (90, 0, 0), (0, 0, 0), (0, 0, 0)), "z.bvh")
    pos, _ = bvh.forward_kinematics()
    np.testing.assert_allclose(pos[0, 1], [10.0, 0.0, 0.0], atol=1e-9)


def test_position_channels_replace_the_offset_and_format_round_trips():
    text = _chain("ZXY", (5, 6, 7), (8, 9, 10), (4.0, 5.0, 6.0))
    bvh = parse_bvh(text, "a.bvh")
    again = parse_bvh(format_bvh(bvh, precision=9), "b.bvh")
    assert again.skeleton.names == bvh.skeleton.names and again.skeleton.channels == bvh.skeleton.channels
    np.testing.assert_allclose(again.values, bvh.values, atol=1e-9)
    np.testing.assert_allclose(again.forward_kinematics()[0], bvh.forward_kinematics()[0], atol=1e-8)
    assert bvh.forward_kinematics()[0][0, 0].tolist() == [4.0, 5.0, 6.0]


def test_rest_pose_keeps_offsets_where_a_joint_has_position_channels():
    """Rest pose = every rotation zero; a non-root joint animated by position channels sits at its OFFSET."""
    text = _chain("ZXY", (5, 6, 7), (8, 9, 10), (4.0, 5.0, 6.0)).replace(
        "CHANNELS 3 Zrotation Xrotation Yrotation\n    End", "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n    End")
    text = "\n".join(ln + " 1 2 3" if ln.startswith("4.0 ") else ln for ln in text.splitlines()) + "\n"
    bvh = parse_bvh(text, "p.bvh")
    assert bvh.skeleton.channels[1][0] == "Xposition"
    pos, rot = bvh.rest_pose()
    np.testing.assert_allclose(pos, [[0, 0, 0], [0, -10, 0], [0, -10, 5]], atol=1e-12)
    np.testing.assert_allclose(rot, np.broadcast_to(np.eye(3), (3, 3, 3)), atol=1e-12)
    assert bvh.forward_kinematics()[0][0, 1].tolist() != [0.0, -10.0, 0.0]  # the frames move it


@pytest.mark.parametrize(("edit", "where", "reason"), [
    (lambda t: t.rsplit("\n", 2)[0] + "\n", "line 20", "truncated"),  # the second frame line is gone
    (lambda t: t.replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Xrotation"), "line 9",
     "count says 3, 2 channel names"),
    (lambda t: t.replace("0 0 0 0 0 0 0 0 0\n", "0 0 0 0 0 0 0 0\n", 1), "line 19 (frame 0)", "expected 9 channel values"),
    (lambda t: t.replace("0 0 0 0 0 0 0 0 0\n", "0 0 0 0 nan 0 0 0 0\n", 1), "line 19 (frame 0)",
     "non-finite value in channel Hips.Xrotation"),
    (lambda t: t.replace("OFFSET 0 -10 0", "OFFSET 0 -10"), "line 8", "expected 3 numbers"),
    (lambda t: t.replace("HIERARCHY", "HIERARCHI"), "line 1", "expected HIERARCHY"),
    (lambda t: t.replace("Frames: 2", "Frames: 1"), "line 20", "more frame lines"),
    (lambda t: t.replace("Frame Time: 0.04", "Frame Time: 0"), "line 18", "Frame Time must be > 0"),
])
def test_bad_bvh_names_file_and_line(tmp_path, edit, where, reason):
    good = _chain("ZXY", (0, 0, 0), (0, 0, 0), (0, 0, 0))
    parse_bvh(good, "ok.bvh")
    path = tmp_path / "bad.bvh"
    path.write_text(edit(good))
    with pytest.raises(FormatError) as e:
        read_bvh(path)
    assert e.value.path == str(path) and e.value.where == where and reason in e.value.reason, str(e.value)


def test_real_format_files_parse():
    for f in sorted((ROOT / "data/raw/bvh").glob("*.bvh")):
        bvh = read_bvh(f)
        pos, _ = bvh.forward_kinematics()
        assert bvh.num_frames > 100 and np.isfinite(pos).all()
        assert 120 < pos[..., 1].max() < 220  # centimetres, y up: a human-sized figure


# --------------------------------------------------------------------------------------- joint maps
def test_builtin_maps_load_and_name_their_joints():
    assert {"generic", "lafan1"} <= set(builtin_maps())
    for name in ("generic", "lafan1"):
        jm = load_joint_map(name)
        assert jm.legs["left"][0] == "LeftUpLeg" and "Hips" in jm.human_joints
        assert all(b.frame is not None for b in jm.bodies if b.orientation > 0)
        frames = {b.body: b.frame for b in jm.bodies if b.frame is not None}
        assert frames["left_wrist_yaw_link"].kind == "rotation" and frames["right_elbow_link"].kind == "rotation"
        assert frames["left_ankle_roll_link"].kind == "heading" and frames["left_ankle_roll_link"].rotation


@pytest.mark.parametrize(("text", "key", "reason"), [
    ("name: x\nlegs: {left: [A, B, C], right: [D, E, F]}\nfeet: {left: [C], right: [F]}\nbodies: {pelvis: {joint: A, orientation: 1}}\n",
     "key 'bodies.pelvis'", "needs a 'frame'"),
    ("name: x\nlegs: {left: [A, B, C], right: [D, E, F]}\nfeet: {left: [C], right: [F]}\nbodies: {pelvis: {joint: A, positon: 1}}\n",
     "key 'bodies.pelvis.positon'", "unknown key"),
    ("name: x\nlegs: {left: [A, B], right: [D, E, F]}\nfeet: {left: [C], right: [F]}\nbodies: {pelvis: {joint: A}}\n",
     "key 'legs.left'", "3 joint names"),
    ("name: x\nlegs: {left: [A, B, C], right: [D, E, F]}\nfeet: {left: [C], right: [F]}\nbodies: {pelvis: {joint: A}}\n",
     "key 'legs.left'", "'B' is not mapped"),
    ("name: x\nlegs: {left: [A, B, C], right: [D, E, F]}\nfeet: {left: [C], right: [F]}\nbodies:\n"
     "  pelvis: {joint: A, orientation: 1, frame: {left: Q, right: A, up_from: mid, up_to: A}}\n",
     "key 'bodies.pelvis.frame'", "uses 'Q'"),
    ("name: x\nlegs: {left: [A, B, C], right: [D, E, F]}\nfeet: {left: [C], right: [F]}\nbodies:\n"
     "  pelvis: {joint: A, orientation: 1, frame: {forward: [A, B], rotation: 1}}\n",
     "key 'bodies.pelvis.frame.rotation'", "true or false"),
    ("name: x\nlegs: {left: [A, B, C], right: [D, E, F]}\nfeet: {left: [C], right: [F]}\nbodies:\n"
     "  pelvis: {joint: A, orientation: 1, frame: rotations}\n",
     "key 'bodies.pelvis.frame'", "must be 'rotation' or a mapping"),
])
def test_bad_joint_map_names_the_key(tmp_path, text, key, reason):
    p = tmp_path / "map.yaml"
    p.write_text(text)
    with pytest.raises(FormatError) as e:
        load_joint_map(p)
    assert e.value.where == key and reason in e.value.reason, str(e.value)


# --------------------------------------------------------------------------------------- solver
def _human_from_g1(robot, qpos, fps, up="y", order="ZXY", proportions=HUMAN, toe="ToeBase") -> HumanMotion:
    bvh = parse_bvh(format_bvh(g1_to_bvh(robot, qpos, fps, order=order, up=up, proportions=proportions,
                                         toe_name=toe)), "g1.bvh")
    return bvh_to_human(bvh, "g1", fps=fps, unit_scale=0.01, up_axis=up)


def _positions_only(h: HumanMotion) -> HumanMotion:
    """The same motion as a positions file gives it (no joint rotations, no rest pose)."""
    return HumanMotion(h.clip_id, h.fps, h.names, h.positions, h.source)


@pytest.fixture(scope="module")
def generic(robot):
    return Retargeter(robot, load_joint_map("generic"))


def _procedural(robot, family, seconds=3.0):
    from phygile.data.synth.library import generate_clip

    clip, _ = generate_clip(family, np.random.default_rng(3), robot, 30.0, seconds, "x")
    return clip.qpos


@pytest.mark.parametrize("family", ["walk", "jump", "kick"])
def test_round_trip_of_procedural_g1_motion(robot, generic, family):
    """G1 motion → human-proportioned BVH (× 1.3, cm, y up) → retarget: joints back within 0.05 rad."""
    q = _procedural(robot, family)
    res = retarget_clip(_human_from_g1(robot, q, 30.0), generic, CleanupConfig(), GateConfig())
    assert res.rejected is None, res.rejected
    assert res.metrics["scale"] == pytest.approx(1 / 1.3, rel=0.02)
    err = np.abs(res.clip.dof_pos - q[:, 7:]).mean()
    assert err <= 0.05, err
    assert np.linalg.norm(res.clip.root_pos - q[:, :3], axis=1).mean() < 0.02
    assert res.metrics["skating"] <= floor_metrics(robot, q, 30.0).skating_ratio + 1e-9
    assert res.metrics["joint_limit_violations"] == 0 and res.metrics["self_collision_frames"] == 0


def test_round_trip_of_real_g1_mocap(robot, generic):
    """A real G1 Moves clip (4 s): joints back within 0.05 rad on average, keypoints within 1 cm, no more foot
    skating than the original; the wrist roll, which positions do not observe, comes from the file's rotations."""
    clip = resample(read_motion(G1_MOVES / "B_DadDance.csv", "mjlab_csv", 60.0), 30.0)
    q = clip.qpos[:120]
    h = _human_from_g1(robot, q, 30.0, order="YXZ")
    res = retarget_clip(h, generic, CleanupConfig(), GateConfig())
    assert res.rejected is None, res.rejected
    err = np.abs(res.clip.dof_pos - q[:, 7:]).mean(axis=0)
    assert err.mean() < 0.05, err.mean()
    assert res.metrics["keypoint_error_mm"] < 10
    assert res.metrics["skating"] <= floor_metrics(robot, q, 30.0).skating_ratio + 1e-9
    roll = [i for i, n in enumerate(JOINT_NAMES) if "wrist_roll" in n]
    assert err[roll].max() < 0.03, err[roll]
    # the same positions without the rotations (a positions file): the wrist roll stays at rest, off by the
    # clip's roll (this clip holds its hands turned by 0.2-0.3 rad)
    pos_only = retarget_clip(_positions_only(h), generic, CleanupConfig(), GateConfig())
    assert np.abs(pos_only.clip.dof_pos - q[:, 7:])[:, roll].mean() > 0.1


def test_rest_pose_calibration_recovers_the_g1_body_rotations(robot, generic):
    """The exporter's rest pose is the G1's zero pose; calibrated on it, the file's joint rotations give every
    `rotation` body its G1 rotation exactly, in a y-up and a z-up file alike."""
    from phygile.robot.kinematics import forward_kinematics

    q = _procedural(robot, "wave", 1.0)
    kin = forward_kinematics(robot, q)
    for up in ("y", "z"):
        h = _human_from_g1(robot, q, 30.0, up=up)
        _, rot = generic.targets(h, generic.scale_of(h))
        used = [k for k, b in enumerate(generic.active) if b.body in generic.rest_offsets(h)]
        assert {generic.active[k].body for k in used} >= {"left_wrist_yaw_link", "right_elbow_link", "left_ankle_roll_link"}
        for k in used:
            np.testing.assert_allclose(rot[:, k], kin.xmat[:, robot.body_id(generic.active[k].body)], atol=2e-3)
    z = np.zeros((1, robot.model.nq))
    z[0, 3] = 1.0
    h = _human_from_g1(robot, q, 30.0, up="z", proportions={"legs": 1.0, "arms": 1.0, "torso": 1.0})
    zero = forward_kinematics(robot, z)  # the rest pose: the zero pose, every joint's axes the world's
    np.testing.assert_allclose(h.rest_positions[h.names.index("LeftHand")],
                               zero.xpos[0, robot.body_id("left_wrist_yaw_link")], atol=1e-9)
    np.testing.assert_allclose(h.rest_rotations, np.broadcast_to(np.eye(3), h.rest_rotations.shape), atol=1e-12)


def test_rest_pose_out_of_reach_drops_the_file_rotations(robot, caplog):
    """A skeleton whose zero channels are no pose the G1 can take: warned, orientation from positions only."""
    rt = Retargeter(robot, load_joint_map("generic"))
    h = _human_from_g1(robot, _procedural(robot, "walk", 1.0), 30.0)
    h.rest_positions = h.rest_positions.copy()
    for j in ("LeftHand", "LeftHand_end", "RightHand", "RightHand_end"):  # hands a metre off their forearms
        h.rest_positions[h.names.index(j)] += [0.0, 1.0, 1.0]
    with caplog.at_level("WARNING"):
        assert rt.rest_offsets(h) == {}
    assert "rest pose" in caplog.text
    res = retarget_clip(h, rt, CleanupConfig(), GateConfig())
    ref = retarget_clip(_positions_only(h), rt, CleanupConfig(), GateConfig())
    np.testing.assert_allclose(res.qpos, ref.qpos, atol=1e-9)


def test_ground_alignment_puts_stance_feet_on_the_floor(robot, generic):
    q = _procedural(robot, "walk")
    for dz in (0.12, -0.08):  # the capture's floor above / below z = 0
        h = _human_from_g1(robot, q, 30.0)
        h.positions[..., 2] += dz / (1 / 1.3)
        res = retarget_clip(h, generic, CleanupConfig(), GateConfig())
        assert res.rejected is None, res.rejected
        fm = floor_metrics(robot, res.clip.qpos, 30.0, mask=res.stance.any(axis=1))
        assert fm.penetration_mm < 0.5 and fm.floating_mm < 3.0, (dz, fm)
        np.testing.assert_allclose(res.clip.root_pos[:, 2], q[:, 2], atol=0.01)


def test_wrong_up_axis_is_rejected_with_frames(robot, generic):
    q = _procedural(robot, "walk")
    bvh = g1_to_bvh(robot, q, 30.0, proportions=HUMAN)
    pos, _ = bvh.forward_kinematics()
    h = HumanMotion("sideways", 30.0, list(bvh.skeleton.names), to_robot_frame(pos, 0.01, "z"))  # file is y up
    res = retarget_clip(h, generic, CleanupConfig(), GateConfig())
    assert res.clip is None and "keypoint error" in res.rejected["reason"] and res.rejected["where"].startswith("frames")


def test_skeleton_without_the_maps_joints_is_named(robot):
    rt = Retargeter(robot, load_joint_map("lafan1"))
    h = _human_from_g1(robot, _procedural(robot, "walk", 1.0), 30.0)  # generic names: ToeBase, not Toe
    with pytest.raises(KeyError, match="LeftToe"):
        rt.scale_of(h)


def test_self_collision_frames_counts_an_arm_through_the_torso(robot):
    q = np.tile(np.concatenate([[0, 0, 0.79, 1, 0, 0, 0], robot.default_dof]), (3, 1))
    j = {n: i for i, n in enumerate(JOINT_NAMES)}
    q[1, 7 + j["left_shoulder_roll_joint"]] = -1.2  # the arm swung into the chest
    q[1, 7 + j["left_shoulder_yaw_joint"]] = 0.0
    q[1, 7 + j["left_elbow_joint"]] = 0.0
    frames = self_collision_frames(robot, q, 0.005)
    assert frames.tolist() == [1]


def test_positions_file_gives_the_same_result_as_the_bvh_positions(robot, generic, tmp_path):
    q = _procedural(robot, "walk", 2.0)
    h = _positions_only(_human_from_g1(robot, q, 30.0))
    np.savez(tmp_path / "p.npz", positions=h.positions, joint_names=np.array(h.names), fps=np.array(30.0))
    h2 = read_human(tmp_path / "p.npz", "positions")
    np.testing.assert_allclose(h2.positions, h.positions)
    np.save(tmp_path / "q.npy", h.positions * 100)
    with pytest.raises(FormatError, match=r"q\.json"):
        read_positions(tmp_path / "q.npy")
    (tmp_path / "q.json").write_text(json.dumps({"joint_names": h.names, "fps": 30}))
    h3 = read_human(tmp_path / "q.npy", "positions", unit_scale=0.01)
    np.testing.assert_allclose(h3.positions, h.positions, atol=1e-12)
    a = retarget_clip(h, generic, CleanupConfig(), GateConfig()).clip
    b = retarget_clip(h3, generic, CleanupConfig(), GateConfig()).clip
    np.testing.assert_allclose(a.qpos, b.qpos, atol=1e-9)
    bad = h.positions.copy()
    bad[7, 3, 1] = np.nan
    np.savez(tmp_path / "n.npz", positions=bad, joint_names=np.array(h.names), fps=np.array(30.0))
    with pytest.raises(FormatError) as e:
        read_positions(tmp_path / "n.npz")
    assert e.value.where == "frame 7"


# --------------------------------------------------------------------------------------- stage and CLI
def _config(tmp_path: Path, extra_bad: bool = True) -> RetargetConfig:
    src = tmp_path / "bvh"
    src.mkdir()
    shutil.copy(ROOT / "data/raw/bvh/demo_walk_wave.bvh", src / "walk.bvh")
    (src / "texts").mkdir()
    (src / "texts" / "walk.txt").write_text("a person walks#a/DET person/NOUN walk/VERB#0.0#0.0\n")
    if extra_bad:
        text = (ROOT / "data/raw/bvh/demo_walk_wave.bvh").read_text().splitlines()
        (src / "cut.bvh").write_text("\n".join(text[:-30]) + "\n")  # truncated
    return RetargetConfig.from_params({"sources": [{"path": str(src / "*.bvh"), "format": "bvh", "joint_map": "generic",
                                                    "unit_scale": 0.01, "up_axis": "y", "captions": str(src / "texts")}]})


def test_stage_writes_ingestable_clips_and_rejects_with_place(robot, tmp_path):
    cfg = _config(tmp_path)
    report = run_retarget(cfg, robot, tmp_path / "out", progress=False)
    assert report["accepted"] == 1
    (rej,) = report["rejected"]
    assert rej["file"].endswith("cut.bvh") and rej["where"].startswith("line ") and "truncated" in rej["reason"]
    clip = read_motion(tmp_path / "out" / "walk.npz", "mjlab_npz")
    csv = read_motion(tmp_path / "out" / "walk.csv", "mjlab_csv", clip.fps)
    assert clip.fps == pytest.approx(30.0) and clip.num_frames == 181
    np.testing.assert_allclose(csv.qpos, clip.qpos, atol=1e-6)
    assert (tmp_path / "out" / "texts" / "walk.txt").read_text().startswith("a person walks")
    assert "| walk | generic |" in report_table(report)


def test_params_are_validated_with_the_dotted_key():
    from phygile.core.params import ParamsError

    with pytest.raises(ParamsError, match=r"retarget.sources\[0\].up_axis"):
        RetargetConfig.from_params({"sources": [{"path": "x", "up_axis": "w"}]})
    with pytest.raises(ParamsError, match=r"retarget.solver.iterations"):
        RetargetConfig.from_params({"solver": {"iterations": 0}})
    with pytest.raises(ParamsError, match=r"retarget.gate.max_keypoint"):
        RetargetConfig.from_params({"gate": {"max_keypoint_eror_mm": 1}})


def test_cli_retarget_writes_csv_and_npz(tmp_path, capsys):
    from phygile.cli import main

    out = tmp_path / "clip.csv"
    rc = main(["retarget", str(ROOT / "data/raw/bvh/demo_squat_turn.bvh"), "--joint-map", "lafan1", "--out", str(out),
               "--report", str(tmp_path / "r.json")])
    assert rc == 0, capsys.readouterr().err
    assert read_motion(out.with_suffix(".npz"), "mjlab_npz").num_frames == read_motion(out, "mjlab_csv", 30.0).num_frames
    assert json.loads((tmp_path / "r.json").read_text())["joint_limit_violations"] == 0
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    assert main(["retarget", str(bad), "--out", str(tmp_path / "b.csv")]) == 2
    err = capsys.readouterr().err
    assert "bad.bvh: line 4" in err and not (tmp_path / "b.csv").exists()


def _same_to_the_printed_digit(a: str, b: str) -> tuple[bool, str]:
    """Two text files equal token by token, numbers within one unit of their last printed digit: across CPU types
    numpy's SIMD kernels move the last bits (docs/reliability.md), which may flip a rounded digit, a zero's sign or an
    Euler angle between +180° and −180° (the same rotation)."""
    ta, tb = a.split(), b.split()
    if len(ta) != len(tb) or a.count("\n") != b.count("\n"):
        return False, f"{len(ta)} vs {len(tb)} tokens"
    for i, (x, y) in enumerate(zip(ta, tb, strict=True)):
        if x == y:
            continue
        try:
            fx, fy = float(x), float(y)
        except ValueError:
            return False, f"token {i}: {x!r} vs {y!r}"
        digits = len(x.partition(".")[2])
        tol = 1.01 * 10.0**-digits
        off = abs(fx - fy)
        if "." not in x or len(y.partition(".")[2]) != digits or min(off, abs(off - 360.0)) > tol:  # ±180° alike
            return False, f"token {i}: {x} vs {y}"
    return True, ""


def test_demo_data_regenerates_to_the_printed_digit(robot, tmp_path):
    from phygile.retarget.demo import write_demo

    for path in write_demo(tmp_path, robot):
        same, where = _same_to_the_printed_digit(path.read_text(), (ROOT / "data/raw/bvh" / path.name).read_text())
        assert same, f"{path.name}: {where}"
        txt = f"texts/{path.stem}.txt"
        assert (tmp_path / txt).read_bytes() == (ROOT / "data/raw/bvh" / txt).read_bytes()


def test_bvh_export_reads_back_as_the_g1_bodies(robot):
    q = _procedural(robot, "walk", 1.0)
    h = _human_from_g1(robot, q, 30.0, proportions={"legs": 1.0, "arms": 1.0, "torso": 1.0})
    from phygile.robot.kinematics import forward_kinematics

    kin = forward_kinematics(robot, q)
    np.testing.assert_allclose(h.joint("LeftLeg"), kin.xpos[:, robot.body_id("left_knee_link")], atol=1e-5)
    np.testing.assert_allclose(h.joint("RightHand"), kin.xpos[:, robot.body_id("right_wrist_yaw_link")], atol=1e-5)


def test_skeleton_type_is_consistent():
    sk = Skeleton(["a", "a_end"], np.array([-1, 0]), np.zeros((2, 3)), [("Xposition",), ()])
    assert sk.num_channels == 1 and BVH(sk, 0.5, np.zeros((3, 1))).fps == 2.0


def test_readme_worked_example_map_retargets_its_skeleton(robot, tmp_path):
    """The README's joint-map example is valid and works on a skeleton with its names."""
    text = (ROOT / "README.md").read_text()
    block = text.split("A new skeleton's joint map", 1)[1].split("```yaml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "mocapbank.yaml").write_text(block)
    jm = load_joint_map(tmp_path / "mocapbank.yaml")
    names = {"pelvis": "Hips", "torso_link": "Chest"}
    for side, s in (("left", "Left"), ("right", "Right")):
        names |= {f"{side}_shoulder_pitch_link": f"{s}Collar", f"{side}_shoulder_roll_link": f"{s}Shoulder",
                  f"{side}_elbow_link": f"{s}Elbow", f"{side}_wrist_yaw_link": f"{s}Wrist",
                  f"{side}_hip_pitch_link": f"{s}Hip", f"{side}_knee_link": f"{s}Knee",
                  f"{side}_ankle_roll_link": f"{s}Ankle"}
    q = _procedural(robot, "walk")
    bvh = g1_to_bvh(robot, q, 30.0, names=names, proportions=HUMAN, toe_name="Ankle_end")
    h = bvh_to_human(bvh, "mb", unit_scale=0.01, up_axis="y")
    rt = Retargeter(robot, jm)
    for human in (h, _positions_only(h)):  # the rotation frames, and their position-only fallback
        res = retarget_clip(human, rt, CleanupConfig(), GateConfig())
        assert res.rejected is None, res.rejected
        assert np.abs(res.clip.dof_pos - q[:, 7:]).mean() <= 0.05
    assert {"left_wrist_yaw_link", "right_ankle_roll_link"} <= set(rt.rest_offsets(h))


def test_duplicate_joint_names_are_refused():
    text = _chain("ZXY", (0, 0, 0), (0, 0, 0)).replace("JOINT Knee", "JOINT Hips")
    with pytest.raises(FormatError, match="duplicate joint name 'Hips'") as e:
        parse_bvh(text, "dup.bvh")
    assert e.value.where == "line 7"


def test_cli_retarget_renders_a_gif(robot, tmp_path, capsys):
    from phygile.cli import main
    from phygile.retarget.bvh import write_bvh

    q = _procedural(robot, "wave", 1.0)[:12]
    write_bvh(tmp_path / "short.bvh", g1_to_bvh(robot, q, 25.0, proportions=HUMAN))
    rc = main(["retarget", str(tmp_path / "short.bvh"), "--out", str(tmp_path / "s.csv"), "--fps", "25",
               "--render", str(tmp_path / "s.gif")])
    if rc == 3:
        pytest.skip(f"no headless GL backend: {capsys.readouterr().err.strip()}")
    assert rc == 0, capsys.readouterr().err
    import imageio.v3 as iio

    frames = iio.imread(tmp_path / "s.gif", index=None)
    assert frames.shape[0] == 12 and frames.shape[1:3] == (480, 640)
    assert frames.std() > 5  # a lit scene, not a blank image


def test_stage_outputs_are_the_same_bytes_on_every_run(robot, tmp_path):
    """No timing in what the stage writes (DVC hashes it): two runs give identical reports and clip files."""
    cfg = _config(tmp_path, extra_bad=False)
    a = run_retarget(cfg, robot, tmp_path / "a", progress=False)
    b = run_retarget(cfg, robot, tmp_path / "b", progress=False)
    assert a.pop("timing")["frames"] == 181 and b.pop("timing")["frames"] == 181
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    assert report_table(a) == report_table(b)
    for name in ("walk.npz", "walk.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_printed_digit_comparison_catches_real_changes():
    assert _same_to_the_printed_digit("OFFSET 1.0000 -0.0000\n", "OFFSET 1.0001 0.0000\n")[0]
    assert _same_to_the_printed_digit("180.0000\n", "-180.0000\n")[0]
    assert not _same_to_the_printed_digit("OFFSET 1.0000\n", "OFFSET 1.0003\n")[0]
    assert not _same_to_the_printed_digit("90.0000\n", "-90.0000\n")[0]
    assert not _same_to_the_printed_digit("OFFSET 1.0000\n", "OFFSET 1.000\n")[0]
    assert not _same_to_the_printed_digit("JOINT Hips\n", "JOINT Spine\n")[0]
    assert not _same_to_the_printed_digit("1.0 2.0\n", "1.0 2.0 3.0\n")[0]
