"""Previews: the render scene (a copy of the robot's spec), camera smoothing, contact/trail markers, ghost overlay,
GIF/MP4, MCAP rollouts drawn side by side, contact sheets and the ``previews`` stage.

Tests that draw need a headless GL backend (conftest selects EGL or OSMesa before mujoco is imported); where none
works they are skipped with the renderer's own message. The pure parts run everywhere.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import yaml
from stage_runner import run_stage

from phygile.core.params import ParamsError, load_params
from phygile.gmt.config import TRACKED_BODIES
from phygile.gmt.mcap_log import RolloutWriter
from phygile.robot.kinematics import forward_kinematics
from phygile.robot.render import (
    MotionRenderer,
    RenderConfig,
    RenderUnavailable,
    decimate_mesh,
    follow_camera,
    render_frames,
    render_spec,
    sole_states,
    trail_points,
    write_animation,
)
from phygile.viz.previews import PreviewsConfig
from phygile.viz.rollout import qpos_from_body_poses, read_tracked_rollouts, render_rollout_videos, slug
from phygile.viz.sheet import contact_sheet, draw_caption, frame_indices

SMALL = RenderConfig(width=160, height=120, mesh_cell=0.01)


def stand(robot, frames: int = 1, x: float = 0.0) -> np.ndarray:
    """The default standing pose (T, 36) with the pelvis at (x, 0, 0.78)."""
    q = np.tile(robot.model.qpos0, (frames, 1))
    q[:, 0], q[:, 2], q[:, 7:] = x, 0.78, robot.default_dof
    return q


@pytest.fixture(scope="module")
def renderer(robot):
    try:
        r = MotionRenderer(robot, SMALL)
    except RenderUnavailable as e:
        pytest.skip(f"no headless GL backend: {e}")
    yield r
    r.close()


# -- pure parts ------------------------------------------------------------------------------------------------
def test_decimate_mesh_keeps_the_shape_with_fewer_faces(robot):
    m = robot.model
    i = int(np.argmax(m.mesh_facenum))
    v = m.mesh_vert[m.mesh_vertadr[i] : m.mesh_vertadr[i] + m.mesh_vertnum[i]].astype(float)
    f = m.mesh_face[m.mesh_faceadr[i] : m.mesh_faceadr[i] + m.mesh_facenum[i]]
    v2, f2 = decimate_mesh(v, f, 0.01)
    assert len(f2) < len(f) / 4 and f2.max() < len(v2)
    np.testing.assert_allclose(v2.min(0), v.min(0), atol=0.01)
    np.testing.assert_allclose(v2.max(0), v.max(0), atol=0.01)
    a, b = decimate_mesh(v, f, 0.01)
    assert np.array_equal(a, v2) and np.array_equal(b, f2)  # deterministic
    same_v, same_f = decimate_mesh(v, f, 0.0)
    assert np.array_equal(same_v, v) and np.array_equal(same_f, f)


def test_render_spec_is_a_copy_and_draws_the_same_bodies(robot):
    before = (robot.model.nlight, robot.model.ntex, robot.model.nmat, robot.model.mesh_vert.copy())
    rm = render_spec(robot, RenderConfig(mesh_cell=0.0)).compile()
    assert (robot.model.nlight, robot.model.ntex, robot.model.nmat) == before[:3]
    assert np.array_equal(robot.model.mesh_vert, before[3])
    assert robot.spec.texture("preview_checker") is None and robot.spec.light("preview_key") is None
    assert rm.nq == robot.model.nq and rm.nbody == robot.model.nbody and rm.ntex > robot.model.ntex
    # full meshes: every mesh geom's world vertices are the physics model's
    import mujoco

    q = stand(robot)[0]
    q[7:] += np.random.default_rng(0).uniform(-0.3, 0.3, 29)
    worlds = []
    for model in (robot.model, rm):
        d = mujoco.MjData(model)
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        g = next(j for j in range(model.ngeom) if model.geom_type[j] == mujoco.mjtGeom.mjGEOM_MESH
                 and model.mesh(model.geom_dataid[j]).name == "torso_link")
        k = model.geom_dataid[g]
        verts = model.mesh_vert[model.mesh_vertadr[k] : model.mesh_vertadr[k] + model.mesh_vertnum[k]]
        worlds.append(np.sort(d.geom_xpos[g] + verts @ d.geom_xmat[g].reshape(3, 3).T, axis=0))
    np.testing.assert_allclose(worlds[0], worlds[1], atol=1e-6)


def test_follow_camera_is_smooth_and_does_not_lag():
    t = np.arange(200) / 50.0
    ramp = np.column_stack([1.2 * t, 0 * t])  # a steady 1.2 m/s walk
    out = follow_camera(ramp, 0.02, 0.3)
    assert np.abs(out - ramp).max() < 1e-3  # zero phase: no lag, not even at the ends
    step = np.column_stack([(t > 2).astype(float), 0 * t])
    s = follow_camera(step, 0.02, 0.3)[:, 0]
    assert 0.0 < s[95] < s[105] < 1.0 and np.abs(np.diff(s)).max() < 0.1  # the jump spread over many frames
    assert np.array_equal(follow_camera(step, 0.02, 0.0), step)


def test_sole_states_and_trail():
    soles = np.zeros((5, 2, 3))
    soles[:, 0, 0] = np.arange(5) * 0.02  # left: 1 m/s along the floor -> sliding
    soles[:, 1, 2] = 0.2  # right: in the air
    st = sole_states(soles, 50.0)
    assert (st[:, 0] == 2).all() and (st[:, 1] == 0).all()
    assert (sole_states(soles * [1, 1, 1], 5.0)[:, 0] == 1).all()  # 0.1 m/s: planted
    tr = trail_points(np.column_stack([np.arange(300) * 0.01, np.zeros(300)]), 250, 50.0, 2.0)
    assert len(tr) <= 40 and tr[-1, 2] == 1.0 and 0.0 <= tr[0, 2] < 0.1 and np.all(np.diff(tr[:, 2]) > 0)
    assert trail_points(np.zeros((10, 2)), 0, 50.0, 2.0).shape == (0, 3)


def test_qpos_from_body_poses_round_trips(robot, rng):
    q = stand(robot, 5)
    q[:, 7:] += rng.uniform(-0.5, 0.5, (5, 29))
    q[:, 3:7] = [np.cos(0.3), 0, 0, np.sin(0.3)]
    kin = forward_kinematics(robot, q)
    quat = np.stack([[_mat_to_quat(m) for m in frame] for frame in kin.xmat])
    back = qpos_from_body_poses(robot, quat, kin.xpos[:, robot.root_body])
    np.testing.assert_allclose(back, q, atol=1e-9)
    with pytest.raises(ValueError, match="body_quat"):
        qpos_from_body_poses(robot, quat[:, :3], kin.xpos[:, 1])


def _mat_to_quat(m: np.ndarray) -> np.ndarray:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, m.reshape(-1))
    return q


def test_captions_sheets_and_indices():
    frame = np.full((60, 80, 3), 200, np.uint8)
    cap = draw_caption(frame, "clip", "t 1.00 s")
    assert cap.shape == frame.shape and cap[:5].mean() < 120 and (cap[-20:] == 200).all()
    sheet = contact_sheet([frame, frame], ["a", "b"], "title", "subtitle")
    assert sheet.shape[1] == 2 * 80 + 3 * 4 and sheet.shape[0] > 60
    with pytest.raises(ValueError, match="one caption per frame"):
        contact_sheet([frame], ["a", "b"], "t")
    assert frame_indices(100, 6) == [0, 20, 40, 59, 79, 99] and frame_indices(3, 6) == [0, 1, 2]
    assert slug("synth_00079#0") == "synth_00079-0"


def test_previews_params_are_validated():
    p = load_params("params.yaml")["previews"]
    cfg = PreviewsConfig.from_params(p)
    assert cfg.render_config().width == p["width"] and cfg.frames == p["frames"]
    with pytest.raises(ParamsError, match=r"previews\.frames"):
        PreviewsConfig.from_params({**p, "frames": 0})
    with pytest.raises(ParamsError, match=r"previews\.widht: unknown key"):
        PreviewsConfig.from_params({**p, "widht": 10})
    with pytest.raises(ParamsError, match="previews"):
        PreviewsConfig.from_params({**p, "prompts": [""]})


# -- drawing (GL) ----------------------------------------------------------------------------------------------
def _robot_mask(renderer, robot, q) -> np.ndarray:
    """Pixels where the robot is: a render of ``q`` against the same view with the robot 50 m away."""
    look = (q[0], q[1], SMALL.lookat_z)
    img = renderer.render(q, lookat=look).astype(int)
    away = q.copy()
    away[0] += 50.0
    empty = renderer.render(away, lookat=look).astype(int)
    return np.abs(img - empty).sum(-1) > 40


def test_known_pose_renders_lit_not_blank_and_centred(renderer, robot):
    q = stand(robot)[0]
    img = renderer.render(q)
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert img.std() > 20 and 60 < img.mean() < 240  # a lit scene: sky, floor, robot; not a black void
    assert img[:15].mean(axis=(0, 1))[2] > img[:15].mean(axis=(0, 1))[0]  # bluish sky at the top
    mask = _robot_mask(renderer, robot, q)
    assert 0.02 < mask.mean() < 0.4
    ys, xs = np.nonzero(mask)
    assert abs(xs.mean() - 80) < 0.15 * 160 and abs(ys.mean() - 60) < 0.2 * 120
    # the camera follows the pelvis: the robot 5 m further is drawn the same way
    far = _robot_mask(renderer, robot, stand(robot, x=5.0)[0])
    assert abs(np.nonzero(far)[1].mean() - xs.mean()) < 3


def test_markers_do_not_depend_on_what_the_scene_slots_held_before(renderer, robot):
    """mjv_initGeom leaves material, shadow, transparency and category of a scene slot as they were; the previews
    once differed in a few pixels between processes because of it (docs/previews.md). Poisoned slots must give
    the same frame as clean ones."""
    q = stand(robot)[0]
    soles = renderer.soles(q[None])[0]
    trail = np.array([[q[0] - 0.6, q[1], 0.2], [q[0] - 0.3, q[1] + 0.05, 0.6], [q[0], q[1], 1.0]])
    ghost = q.copy()
    ghost[1] += 0.4
    args = dict(lookat=(q[0], q[1], 0.3), soles=soles, sole_state=np.array([1, 2]), trail=trail, ghost_qpos=ghost)
    clean = renderer.render(q, **args)
    scn = renderer._renderer.scene
    for i in range(scn.maxgeom):  # what a reused allocation might hold
        g = scn.geoms[i]
        g.matid, g.segid, g.objid, g.objtype, g.category = 1, 7, 3, 5, 4
        g.transparent, g.castshadow, g.camdist = 1, 1, -5.0
    poisoned = renderer.render(q, **args)
    assert np.array_equal(clean, poisoned)
    bare = renderer.render(q, lookat=args["lookat"], ghost_qpos=ghost)
    assert np.abs(clean.astype(int) - bare.astype(int)).sum() > 0  # the markers are drawn


def test_ghost_overlay_is_visible_and_tinted(renderer, robot):
    q = stand(robot)[0]
    ghost = q.copy()
    ghost[1] += 0.6
    plain = renderer.render(q, lookat=(0, 0.3, 0.65)).astype(int)
    both = renderer.render(q, lookat=(0, 0.3, 0.65), ghost_qpos=ghost).astype(int)
    changed = np.abs(both - plain).sum(-1) > 40
    assert changed.mean() > 0.02
    r, g, b = (both[changed][:, k].mean() for k in range(3))
    assert r > g > b  # orange
    assert np.array_equal(renderer.render(q, lookat=(0, 0.3, 0.65)).astype(int), plain)  # no leftovers


def test_motion_frames_gif_mp4_deterministic(renderer, robot, tmp_path):
    import imageio_ffmpeg
    from PIL import Image

    q = stand(robot, 50)
    q[:, 0] = np.linspace(0.0, 1.0, 50)
    frames = renderer.render_motion(q, 50.0, every=12)
    assert len(frames) == 5
    assert all(np.array_equal(a, b) for a, b in zip(frames, renderer.render_motion(q, 50.0, every=12), strict=True))
    for ext in (".gif", ".mp4"):
        write_animation(frames, tmp_path / f"a{ext}", 10.0)
        write_animation(frames, tmp_path / f"b{ext}", 10.0)
        assert (tmp_path / f"a{ext}").read_bytes() == (tmp_path / f"b{ext}").read_bytes()
    assert Image.open(tmp_path / "a.gif").n_frames == 5
    reader = imageio_ffmpeg.read_frames(str(tmp_path / "a.mp4"))
    meta = next(reader)
    assert tuple(meta["size"]) == (160, 120) and sum(1 for _ in reader) == 5
    with pytest.raises(ValueError, match="unsupported extension"):
        write_animation(frames, tmp_path / "a.avi", 10.0)


def test_render_frames_keeps_its_public_signature(robot):
    try:
        frames = render_frames(robot, stand(robot, 3), width=64, height=48, every=2, cfg=replace(SMALL, shadows=False))
    except RenderUnavailable as e:
        pytest.skip(f"no headless GL backend: {e}")
    assert len(frames) == 2 and frames[0].shape == (48, 64, 3)


def _write_rollout(robot, path, frames: int = 30, offset: float = 0.05):
    """A fake tracking rollout: the robot walks 0.5 m; the reference is the same motion ``offset`` m to the side."""
    q = stand(robot, frames)
    q[:, 0] = np.linspace(0, 0.5, frames)
    q[:, 7 + 15] = np.linspace(0, -1.0, frames)  # left shoulder pitch: the arm rises
    ref = q.copy()
    ref[:, 1] += offset
    kin, rkin = forward_kinematics(robot, q), forward_kinematics(robot, ref)
    quat = np.stack([[_mat_to_quat(m) for m in f] for f in kin.xmat])
    rquat = np.stack([[_mat_to_quat(m) for m in f] for f in rkin.xmat])
    with RolloutWriter(path, robot.body_names, parents=robot.model.body_parentid) as w:
        for s in range(frames):
            w.write_step(s * 0.02, kin.xpos[s], quat[s], rkin.xpos[s], rquat[s], q[s, 7:], np.zeros(29), {"r": 1.0})
        w.write_episode(frames * 0.02, {"mpjpe": offset, "success": 0.0})
    return q, ref


def test_rollout_is_read_back_and_drawn_side_by_side(renderer, robot, tmp_path):
    q, ref = _write_rollout(robot, tmp_path / "trained.mcap")
    (ro,) = read_tracked_rollouts(tmp_path / "trained.mcap", robot, TRACKED_BODIES)
    np.testing.assert_allclose(ro.qpos, q, atol=1e-9)
    np.testing.assert_allclose(ro.ref_qpos, ref, atol=1e-9)
    np.testing.assert_allclose(ro.mpjpe, 0.05, atol=1e-9)
    assert ro.dt == pytest.approx(0.02) and ro.metrics["mpjpe"] == pytest.approx(0.05)
    written = render_rollout_videos(tmp_path / "trained.mcap", robot, TRACKED_BODIES, ["clip#1"], tmp_path / "v",
                                    ".gif", renderer=renderer, prefix="trained_")
    assert [p.name for p in written] == ["trained_clip-1.gif"]
    with pytest.raises(FileNotFoundError, match="rollout file not found"):
        read_tracked_rollouts(tmp_path / "missing.mcap", robot, TRACKED_BODIES)
    (tmp_path / "bad.mcap").write_bytes(b"not an mcap")
    with pytest.raises(ValueError, match=r"bad\.mcap"):
        read_tracked_rollouts(tmp_path / "bad.mcap", robot, TRACKED_BODIES)


@pytest.fixture(scope="module")
def tiny_generator(robot, tmp_path_factory):
    """A random TINY generator whose stats put every sample near the standing pose (no training needed)."""
    import torch

    from phygile.data.motion import MotionClip
    from phygile.features.extract import extract_features
    from phygile.features.stats import FeatureStats
    from phygile.gen.config import GenConfig
    from phygile.gen.sampler import Generator
    from phygile.gen.train import TrainConfig, save_generator

    out = tmp_path_factory.mktemp("gen")
    q = stand(robot, 40)
    clip = MotionClip("stand", 30.0, q[:, :3], q[:, 3:7], q[:, 7:])
    f = extract_features(robot, clip)
    stats = FeatureStats(f.mean(0), np.full(f.shape[1], 0.02), np.arange(f.shape[1]))
    stats.save(out / "stats.json")
    torch.manual_seed(0)
    gcfg = GenConfig(d_model=32, n_layers=1, n_heads=2, ffn_dim=64, moe_hidden=16, moe_experts=4, max_frames=120,
                     diffusion_steps=50)
    save_generator(out, Generator(gcfg).eval(), gcfg, TrainConfig(steps=0), out / "stats.json", 30.0)
    return out


def test_previews_stage_writes_byte_identical_sheets(robot, tiny_generator, tmp_path):
    try:
        MotionRenderer(robot, replace(SMALL, width=32, height=24)).close()
    except RenderUnavailable as e:
        pytest.skip(f"no headless GL backend: {e}")
    _write_rollout(robot, tmp_path / "roll" / "trained.mcap")
    (tmp_path / "clips.json").write_text(json.dumps({
        "clips": [{"clip_id": "fake#0", "level": "1"}],
        "trained": {"fake#0": {"end": "root_z", "mpjpe": 0.05, "tracked_s": 0.6, "tracked_fraction": 0.5}}}))
    params = load_params("params.yaml")
    params["previews"].update(prompts=["a person waves the right hand"], seconds=0.5, steps=2, frames=3,
                              tracked_clips=1, width=96, height=72, threads=1)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    args = ["--params", str(tmp_path / "params.yaml"), "--model", str(tiny_generator), "--rollouts",
            str(tmp_path / "roll"), "--clips", str(tmp_path / "clips.json")]
    assert run_stage("previews", *args, "--out", str(tmp_path / "a")) == 0
    assert run_stage("previews", *args, "--out", str(tmp_path / "b")) == 0
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert names == ["generated_0_a_person_waves_the_right_hand.png", "index.md", "tracked_0_fake-0.png"]
    for n in names:
        assert (tmp_path / "a" / n).read_bytes() == (tmp_path / "b" / n).read_bytes(), n
    from PIL import Image

    sheet = Image.open(tmp_path / "a" / "tracked_0_fake-0.png")
    assert sheet.width == 3 * 96 + 4 * 4 and sheet.height > 72
    assert "tracked_0_fake-0.png" in (tmp_path / "a" / "index.md").read_text()
    # a missing rollout is an error naming the file
    with pytest.raises(FileNotFoundError, match=r"nothing\.mcap"):
        params["previews"]["policy"] = "nothing"
        (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
        run_stage("previews", *args, "--out", str(tmp_path / "c"))


def test_foxglove_layout_uses_the_writer_topics():
    """docs/foxglove_layout.json names only topics, fields and reward terms that the MCAP writer emits."""
    import dataclasses
    import re
    from pathlib import Path

    from phygile.gmt.config import RewardConfig
    from phygile.gmt.mcap_log import CHANNELS
    from phygile.gmt.mdp import TRACKING_ERRORS

    layout = json.loads((Path(__file__).resolve().parent.parent / "docs" / "foxglove_layout.json").read_text())
    panels = layout["configById"]
    three_d = next(v for k, v in panels.items() if k.startswith("3D!"))
    assert set(three_d["topics"]) == {"/tf", "/skeleton"} and three_d["followTf"] == "robot/pelvis"
    paths = [p["value"] for v in panels.values() for p in v.get("paths", [])]
    assert {p.split(".")[0] for p in paths} == {"/reward_terms", "/episode_metrics", "/joint_states"} <= set(CHANNELS)
    terms = {f.name.removesuffix("_w") for f in dataclasses.fields(RewardConfig) if f.name.endswith("_w")}
    for p in paths:
        topic, *rest = p.split(".")
        if topic == "/reward_terms":
            assert rest[0] == "terms" and rest[1] in terms, p
        elif topic == "/episode_metrics":
            assert rest[0] == "metrics" and rest[1] in {*TRACKING_ERRORS, "success", "tracked_s", "tracked_fraction"}, p
        else:
            assert re.fullmatch(r"positions\[(\d|1\d|2[0-8])\]", rest[0]), p

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)


def test_cli_generate_renders_gif_and_mp4_from_the_same_frames(robot, tiny_generator, tmp_path):
    from PIL import Image

    from phygile.cli import main

    try:
        MotionRenderer(robot, replace(SMALL, width=32, height=24)).close()
    except RenderUnavailable as e:
        pytest.skip(f"no headless GL backend: {e}")
    gif, mp4 = tmp_path / "w.gif", tmp_path / "w.mp4"
    assert main(["generate", "a person waves the right hand", "--model", str(tiny_generator), "--seconds", "0.2",
                 "--steps", "2", "--fps", "25", "--out", str(tmp_path / "w.csv"), "--render", str(gif), str(mp4)]) == 0
    im = Image.open(gif)
    assert im.size == (640, 480) and im.n_frames == 6 and mp4.stat().st_size > 1000


def test_cli_eval_tracking_render_writes_side_by_side_videos(robot, tmp_path, monkeypatch):
    """``eval-tracking --render gif``: one video per rollout clip, named by policy and clip id."""
    import phygile.gmt.evaluate as ev
    from phygile.cli import _render_target, main

    try:
        MotionRenderer(robot, replace(SMALL, width=32, height=24)).close()
    except RenderUnavailable as e:
        pytest.skip(f"no headless GL backend: {e}")

    def fake_eval(cfg, gmt_cfg, dr_cfg, robot_, policy, clips, levels, rollout_dir=None):
        _write_rollout(robot, tmp_path / "out" / "rollouts" / "trained.mcap", frames=6)
        return {"split": "test"}, {"clips": [{"clip_id": "c#0", "level": "1"}], "trained": {}}, "| table |\n"

    monkeypatch.setattr(ev, "load_eval_clips", lambda *a: ([], []))
    monkeypatch.setattr(ev, "evaluate_policy_file", fake_eval)
    assert main(["--params", "params.yaml", "eval-tracking", "--out", str(tmp_path / "out"), "--render", "gif"]) == 0
    assert sorted(p.name for p in (tmp_path / "out" / "renders").iterdir()) == ["trained_c-0.gif"]
    assert _render_target(".MP4", tmp_path) == (tmp_path / "renders", ".mp4")
    assert _render_target(str(tmp_path / "videos"), tmp_path) == (tmp_path / "videos", ".mp4")


def test_without_gl_the_stage_exits_3_and_says_what_to_install(tmp_path, monkeypatch):
    """No usable backend: a clear message and exit code 3, nothing written (a subprocess: mujoco reads MUJOCO_GL once)."""
    from pathlib import Path

    from phygile.core import gl

    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setattr(gl.ctypes.util, "find_library", lambda name: None)
    assert "libOSMesa is not installed" in gl.gl_unavailable() and "apt-get install" in gl.gl_unavailable()
    monkeypatch.setenv("MUJOCO_GL", "glfw")
    assert gl.gl_unavailable() is None  # not a headless backend: the renderer itself reports the failure below

    root = Path(__file__).resolve().parent.parent
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")} | {"MUJOCO_GL": "glfw"}
    res = subprocess.run([sys.executable, str(root / "stages" / "previews.py"), "--out", str(tmp_path / "p")],
                         cwd=root, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 3, res.stderr[-2000:]
    assert "previews: cannot render" in res.stderr and "libegl1" in res.stderr
    assert not (tmp_path / "p").exists()

