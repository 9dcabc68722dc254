"""Ingest: real-format readers, validation, resampling, sub-clips, and bad input that never sinks good clips."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from phygile.core.rotations import quat_normalize, wxyz_to_xyzw
from phygile.data.captions import read_captions
from phygile.data.errors import FormatError
from phygile.data.formats import read_motion, write_mjlab_csv
from phygile.data.ingest import IngestConfig, IngestError, ingest, resample
from phygile.data.motion import Caption, MotionClip, read_motions, write_motions


def make_clip(robot, clip_id="clip", seconds=2.0, fps=50.0, seed=0) -> MotionClip:
    """A smooth, in-limits clip: standing root drifting forward with a slow yaw, joints oscillating."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * fps) + 1) / fps
    lo, hi = robot.joint_limits.T
    mid, amp = (lo + hi) / 2, (hi - lo) / 2
    base = np.clip(robot.default_dof, lo + 0.1, hi - 0.1)
    phase = rng.uniform(0, 2 * np.pi, 29)
    dof = base + 0.2 * np.minimum(amp, 0.5) * np.sin(2 * np.pi * 0.7 * t[:, None] + phase)
    dof = np.clip(dof, lo, hi)
    yaw = 0.3 * t
    quat = np.stack([np.cos(yaw / 2), np.zeros_like(t), np.zeros_like(t), np.sin(yaw / 2)], -1)
    pos = np.stack([0.3 * t, 0.05 * np.sin(t), 0.78 + 0.01 * np.sin(3 * t)], -1)
    _ = mid
    return MotionClip(clip_id, fps, pos, quat, dof, source="test")


def write_texts(dirpath: Path, clip_id: str, lines: list[str]) -> None:
    dirpath.mkdir(parents=True, exist_ok=True)
    (dirpath / f"{clip_id}.txt").write_text("\n".join(lines) + "\n")


def cfg_for(sources, **kw) -> IngestConfig:
    return IngestConfig.from_params({"sources": sources, **kw}, fps=30.0)


# ------------------------------------------------------------------------------------ formats
def test_csv_round_trip_xyzw(robot, tmp_path):
    clip = make_clip(robot)
    write_mjlab_csv(tmp_path / "a.csv", clip)
    row = np.loadtxt(tmp_path / "a.csv", delimiter=",")[0]
    assert row.shape == (36,)
    np.testing.assert_allclose(row[3:7], wxyz_to_xyzw(clip.root_quat[0]), atol=1e-8)  # file stores xyzw
    back = read_motion(tmp_path / "a.csv", fps=50)
    np.testing.assert_allclose(back.root_quat, clip.root_quat, atol=1e-8)
    np.testing.assert_allclose(back.dof_pos, clip.dof_pos, atol=1e-8)


def test_npz_reader_uses_pelvis_body(robot, tmp_path):
    clip = make_clip(robot)
    t = clip.num_frames
    body_pos = np.zeros((t, 3, 3))
    body_quat = np.tile([1.0, 0, 0, 0], (t, 3, 1))
    body_pos[:, 1] = clip.root_pos
    body_quat[:, 1] = clip.root_quat
    np.savez(tmp_path / "m.npz", fps=np.array([50]), joint_pos=clip.dof_pos, joint_vel=np.zeros_like(clip.dof_pos),
             body_pos_w=body_pos, body_quat_w=body_quat, body_names=np.array(["torso_link", "pelvis", "x"]))
    back = read_motion(tmp_path / "m.npz")
    assert back.fps == 50
    np.testing.assert_array_equal(back.root_pos, clip.root_pos)
    np.testing.assert_array_equal(back.root_quat, clip.root_quat)


def test_gmr_pickle_reader(robot, tmp_path):
    clip = make_clip(robot)
    data = {"fps": 50, "root_pos": clip.root_pos, "root_rot": wxyz_to_xyzw(clip.root_quat),
            "dof_pos": clip.dof_pos.astype(np.float32), "local_body_pos": None, "link_body_list": ["pelvis"]}
    with open(tmp_path / "g.pkl", "wb") as f:
        pickle.dump(data, f)
    back = read_motion(tmp_path / "g.pkl")
    np.testing.assert_allclose(back.root_quat, clip.root_quat)
    np.testing.assert_allclose(back.dof_pos, clip.dof_pos, atol=1e-6)


class _Exploit:
    def __init__(self, target: str) -> None:
        self.target = target

    def __reduce__(self):
        return (os.system, (f"touch {self.target}",))


def test_malicious_pickle_is_rejected_not_executed(tmp_path):
    sentinel = tmp_path / "pwned"
    with open(tmp_path / "evil.pkl", "wb") as f:
        pickle.dump({"fps": 30, "root_pos": _Exploit(str(sentinel))}, f)
    with pytest.raises(FormatError, match="forbidden global"):
        read_motion(tmp_path / "evil.pkl")
    assert not sentinel.exists()


def test_humanml3d_and_manifests(tmp_path):
    write_texts(tmp_path / "texts", "c1", ["a person walks.#a/DET person/NOUN walk/VERB#0.0#0.0",
                                           "then waves#then/ADV wave/VERB#1.0#2.0",
                                           "#broken line#x#y"])
    idx = read_captions(tmp_path / "texts")
    assert idx.get("c1") == [Caption("a person walks.", 0.0, 0.0), Caption("then waves", 1.0, 2.0)]
    assert idx.warnings and idx.warnings[0]["where"] == "line 3"
    (tmp_path / "m.json").write_text(json.dumps({"c1": ["jumps", {"text": "hops", "start": 0.5, "end": 1.5}]}))
    assert read_captions(tmp_path / "m.json").get("c1") == [Caption("jumps"), Caption("hops", 0.5, 1.5)]
    (tmp_path / "m.csv").write_text("clip_id,text,start,end\nc1,kicks,,\nc2,,0,0\n")
    idx = read_captions(tmp_path / "m.csv")
    assert idx.get("c1") == [Caption("kicks")] and idx.warnings[0]["where"] == "line 3"


# ------------------------------------------------------------------------------------ ingest
def test_resample_keeps_endpoints_and_unit_quats(robot):
    clip = make_clip(robot, seconds=2.0, fps=50)
    r = resample(clip, 30.0)
    assert r.num_frames == 61 and r.fps == 30
    np.testing.assert_allclose(r.root_pos[-1], clip.root_pos[-1], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(r.root_quat, axis=1), 1.0, atol=1e-9)
    # lerp at an exact shared time (t = 0.2 s = source frame 10, target frame 6)
    np.testing.assert_allclose(r.dof_pos[6], clip.dof_pos[10], atol=1e-9)


def test_ingest_mixed_good_and_bad(robot, tmp_path):
    d = tmp_path / "motions"
    d.mkdir()
    good = [make_clip(robot, f"good{i}", seed=i) for i in range(3)]
    for c in good:
        write_mjlab_csv(d / f"{c.clip_id}.csv", c)
    lines = (d / "good0.csv").read_text().splitlines()
    (d / "nan.csv").write_text("\n".join(lines[:5] + [lines[5].replace(lines[5].split(",")[2], "nan", 1)] + lines[6:]))
    (d / "cols35.csv").write_text("\n".join(",".join(line.split(",")[:35]) for line in lines))
    (d / "trunc.csv").write_text("\n".join(lines[:-1] + [",".join(lines[-1].split(",")[:20])]))
    bad_q = make_clip(robot, "badquat")
    bad_q.root_quat[7] *= 0.5
    write_mjlab_csv(d / "badquat.csv", bad_q)
    (d / "garbage.csv").write_bytes(bytes(range(256)) * 4)
    write_texts(tmp_path / "texts", "good0", ["a robot turns slowly#a/DET robot/NOUN turn/VERB slowly/ADV#0.0#0.0",
                                              "it walks#it/PRON walk/VERB#0.0#1.5"])
    cfg = cfg_for([{"path": str(d / "*.csv"), "fps": 50, "captions": str(tmp_path / "texts")},
                   {"path": str(tmp_path / "does_not_exist"), "fps": 30},
                   {"path": str(tmp_path / "empty_dir"), "fps": 30}], min_seconds=0.5)
    (tmp_path / "empty_dir").mkdir()
    res = ingest(cfg, robot, progress=False)
    ids = sorted(c.clip_id for c in res.clips)
    assert ids == ["good0", "good0#0", "good1", "good2"]
    rej = {Path(r["file"]).name: r for r in res.report["rejected"]}
    assert rej["nan.csv"]["where"] == "frame 5" and "non-finite" in rej["nan.csv"]["reason"]
    assert rej["cols35.csv"]["where"] == "line 1" and "35" in rej["cols35.csv"]["reason"]
    assert rej["trunc.csv"]["where"] == f"line {len(lines)}" and "truncated" in rej["trunc.csv"]["reason"]
    assert rej["badquat.csv"]["where"] == "frame 7" and "norm" in rej["badquat.csv"]["reason"]
    assert "not a text CSV" in rej["garbage.csv"]["reason"]
    assert rej["does_not_exist"]["reason"].startswith("no files") and rej["empty_dir"]["reason"].startswith("no files")
    g0 = next(c for c in res.clips if c.clip_id == "good0")
    assert g0.fps == 30 and [c.text for c in g0.captions] == ["a robot turns slowly"]
    sub = next(c for c in res.clips if c.clip_id == "good0#0")
    assert sub.num_frames == 46 and sub.captions == [Caption("it walks")]
    np.testing.assert_allclose(sub.root_pos[0], g0.root_pos[0])


def test_joint_limit_policy(robot, tmp_path):
    clip = make_clip(robot, "over")
    clip.dof_pos[3, 3] = robot.joint_limits[3, 1] + 0.5  # knee far past its limit
    write_mjlab_csv(tmp_path / "over.csv", clip)
    src = [{"path": str(tmp_path / "over.csv"), "fps": 50}]
    res = ingest(cfg_for(src, joint_limit_policy="clamp"), robot, progress=False)
    assert res.clips[0].dof_pos[:, 3].max() <= robot.joint_limits[3, 1]
    assert any("clamped" in w["reason"] and "left_knee_joint" in w["reason"] for w in res.report["warnings"])
    with pytest.raises(IngestError, match="frame 3"):
        ingest(cfg_for(src, joint_limit_policy="reject"), robot, progress=False)


def test_zero_good_clips_fails_clearly(robot, tmp_path):
    (tmp_path / "x.csv").write_text("1,2,3\n")
    with pytest.raises(IngestError, match=r"no clip survived.*x\.csv: line 1"):
        ingest(cfg_for([{"path": str(tmp_path / "*.csv"), "fps": 30}]), robot, progress=False)


def test_root_height_sanity(robot, tmp_path):
    clip = make_clip(robot, "mm")
    clip.root_pos[:, 2] *= 1000  # millimetres by mistake
    write_mjlab_csv(tmp_path / "mm.csv", clip)
    with pytest.raises(IngestError, match="root height"):
        ingest(cfg_for([{"path": str(tmp_path / "mm.csv"), "fps": 50}]), robot, progress=False)


def test_motions_parquet_round_trip_exact(robot, tmp_path):
    clips = [make_clip(robot, f"c{i}", seed=i) for i in range(3)]
    clips[0].captions = [Caption("a person waves", 0.0, 0.0), Caption("x", 0.5, 1.0)]
    clips[0].root_quat = quat_normalize(clips[0].root_quat + 1e-3)
    write_motions(tmp_path / "m.parquet", clips)
    back = read_motions(tmp_path / "m.parquet")
    for a, b in zip(clips, back, strict=True):
        assert a.clip_id == b.clip_id and a.fps == b.fps and a.captions == b.captions and a.source == b.source
        assert np.array_equal(a.root_pos, b.root_pos) and np.array_equal(a.root_quat, b.root_quat)
        assert np.array_equal(a.dof_pos, b.dof_pos)


def test_unexpected_reader_failure_is_a_reject_not_a_crash(robot, tmp_path, monkeypatch):
    import phygile.data.ingest as ing

    for i in range(2):
        write_mjlab_csv(tmp_path / f"c{i}.csv", make_clip(robot, f"c{i}", seed=i))
    real = ing.read_motion

    def flaky(path, *a, **k):
        if Path(path).name == "c1.csv":
            raise IndexError("boom")
        return real(path, *a, **k)

    monkeypatch.setattr(ing, "read_motion", flaky)
    res = ingest(cfg_for([{"path": str(tmp_path / "*.csv"), "fps": 50}]), robot, progress=False)
    assert [c.clip_id for c in res.clips] == ["c0"]
    assert res.report["rejected"][0]["reason"] == "unexpected IndexError: boom"
