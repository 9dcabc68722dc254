"""Ingest hardening (issue #14): bad caption spans and encodings, corrupt clips, odd directory entries,
killed-stage temp folders and the npz / empty-clip messages. Each test names the defect it covers."""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from phygile.core.params import ParamsError, load_params
from phygile.core.rotations import wxyz_to_xyzw
from phygile.data.formats import read_motion, write_mjlab_csv
from phygile.data.ingest import IngestConfig, IngestError, ingest, validate
from phygile.data.motion import Caption, MotionClip, write_motions
from phygile.data.synth import FAMILIES, generate_clip
from tests.test_ingest import make_clip

REPO = Path(__file__).resolve().parents[1]
#: the 30 real G1 Moves clips (60 fps mjlab CSV): shipped in data/raw, or the shared copy beside the checkout
REAL_G1_MOVES = next((p for p in (REPO / "data/raw/g1-moves/motions", REPO.parent / "shared/data/g1-moves/motions")
                      if p.is_dir()), REPO / "data/raw/g1-moves/motions")


def cfg_for(sources: list[dict], **kw) -> IngestConfig:
    return IngestConfig.from_params({"sources": sources, **kw}, fps=30.0)


def run(sources: list[dict], robot, **kw) -> dict:
    return ingest(cfg_for(sources, **kw), robot, progress=False).report


def by_name(records: list[dict]) -> dict[str, dict]:
    return {Path(r["file"]).name: r for r in records}


class Hang(Exception):
    """Raised by :func:`time_limit` (not an OSError: ``glob`` swallows those, TimeoutError included)."""


@contextlib.contextmanager
def time_limit(seconds: int) -> Iterator[None]:
    """Fail (instead of hanging the suite) when the body runs longer than ``seconds``."""
    def _alarm(signum, frame):
        raise Hang(f"took longer than {seconds} s")

    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


# ------------------------------------------------------------------ defect 5: caption spans / encodings
def test_infinite_spans_are_dropped_with_file_and_line_not_a_crash(robot, tmp_path):
    """HumanML3D ``#0.5#inf``, CSV ``end=inf`` and JSON ``Infinity`` used to raise OverflowError."""
    for name in ("h", "c", "j"):
        (tmp_path / name).mkdir()
        write_mjlab_csv(tmp_path / name / f"{name}0.csv", make_clip(robot, f"{name}0"))
    (tmp_path / "texts").mkdir()
    (tmp_path / "texts" / "h0.txt").write_text("walks#walk/VERB#0.0#0.0\nwaves#wave/VERB#0.5#inf\n")
    (tmp_path / "m.csv").write_text("clip_id,text,start,end\nc0,walks,,\nc0,waves,0.5,inf\n")
    (tmp_path / "m.json").write_text('{"j0": ["walks", {"text": "waves", "start": 0.5, "end": Infinity}]}')
    rep = run([{"path": str(tmp_path / "h" / "*.csv"), "fps": 50, "captions": str(tmp_path / "texts")},
               {"path": str(tmp_path / "c" / "*.csv"), "fps": 50, "captions": str(tmp_path / "m.csv")},
               {"path": str(tmp_path / "j" / "*.csv"), "fps": 50, "captions": str(tmp_path / "m.json")}], robot)
    assert rep["accepted_files"] == 3 and rep["clips"] == 3 and rep["rejected"] == []
    w = by_name(rep["warnings"])
    assert w["h0.txt"]["where"] == "line 2" and "non-finite" in w["h0.txt"]["reason"]
    assert w["m.csv"]["where"] == "line 3" and "non-finite" in w["m.csv"]["reason"]
    assert w["m.json"]["where"] == "key 'j0'[1]" and "non-finite" in w["m.json"]["reason"]


def test_negative_start_cuts_no_subclip(robot, tmp_path):
    """A negative start used to cut a wrong sub-clip (negative indexing); now it is a warning."""
    write_mjlab_csv(tmp_path / "n0.csv", make_clip(robot, "n0"))
    (tmp_path / "m.json").write_text(json.dumps({"n0": ["walks", {"text": "back", "start": -1.5, "end": 1.0}]}))
    (tmp_path / "m.csv").write_text("clip_id,text,start,end\nn0,walks,,\nn0,back,-1.5,1.0\n")
    for manifest, where in (("m.json", "key 'n0'[1]"), ("m.csv", "line 3")):
        res = ingest(cfg_for([{"path": str(tmp_path / "n0.csv"), "fps": 50, "captions": str(tmp_path / manifest)}]),
                     robot, progress=False)
        assert [c.clip_id for c in res.clips] == ["n0"]
        assert res.clips[0].captions == [Caption("walks")]
        (warn,) = res.report["warnings"]
        assert warn["where"] == where and "0 <= start < end" in warn["reason"]


def test_span_past_the_clip_end_is_dropped_with_its_line(robot, tmp_path):
    """end <= duration (to half a source frame): a span ending after the clip is warned, not silently clamped."""
    write_mjlab_csv(tmp_path / "s0.csv", make_clip(robot, "s0", seconds=2.0))  # 2.00 s at 50 fps
    texts = tmp_path / "texts"
    texts.mkdir()
    (texts / "s0.txt").write_text("walks#walk/VERB#0.0#0.0\nto the end#end/NOUN#0.5#2.0\ntoo long#x#1.0#9.0\n")
    res = ingest(cfg_for([{"path": str(tmp_path / "s0.csv"), "fps": 50, "captions": str(texts)}], min_seconds=0.5),
                 robot, progress=False)
    assert sorted(c.clip_id for c in res.clips) == ["s0", "s0#0"]
    assert next(c for c in res.clips if c.clip_id == "s0#0").captions == [Caption("to the end")]
    (warn,) = res.report["warnings"]
    assert Path(warn["file"]) == texts / "s0.txt" and warn["where"] == "line 3"
    assert "ends after the clip" in warn["reason"] and "s0.csv" in warn["reason"]


def test_all_caption_readers_treat_non_utf8_alike(robot, tmp_path):
    """latin-1 bytes: the CSV manifest used to crash with UnicodeDecodeError, HumanML3D lost the whole file.

    Now every reader keeps the UTF-8 lines and warns about the others by file and line (key for JSON).
    """
    write_mjlab_csv(tmp_path / "e0.csv", make_clip(robot, "e0"))
    texts = tmp_path / "texts"
    texts.mkdir()
    (texts / "e0.txt").write_bytes("walks#walk/VERB#0.0#0.0\ncaf\xe9 dance#x#0.0#0.0\n".encode("latin-1"))
    (tmp_path / "m.csv").write_bytes("clip_id,text\ne0,walks\ne0,caf\xe9 dance\n".encode("latin-1"))
    (tmp_path / "m.json").write_bytes('{"e0": ["walks", "caf\xe9 dance"]}'.encode("latin-1"))
    expect = {"texts": ("e0.txt", "line 2"), "m.csv": ("m.csv", "line 3"), "m.json": ("m.json", "key 'e0'[1]")}
    for caps, (file, where) in expect.items():
        res = ingest(cfg_for([{"path": str(tmp_path / "e0.csv"), "fps": 50, "captions": str(tmp_path / caps)}]),
                     robot, progress=False)
        assert res.clips[0].captions == [Caption("walks")], caps
        (warn,) = res.report["warnings"]
        assert (Path(warn["file"]).name, warn["where"]) == (file, where)
        assert "not UTF-8" in warn["reason"] and "0xE9" in warn["reason"]
    (tmp_path / "bom.csv").write_bytes("\ufeffclip_id,text\ne0,walks\n".encode())  # Excel's UTF-8 with BOM
    res = ingest(cfg_for([{"path": str(tmp_path / "e0.csv"), "fps": 50, "captions": str(tmp_path / "bom.csv")}]),
                 robot, progress=False)
    assert res.clips[0].captions == [Caption("walks")] and res.report["warnings"] == []


# ------------------------------------------------------------------ defect 6: corrupt clips
def test_root_far_away_rejects_with_frame_and_value(robot, tmp_path):
    """Root x = 1e30 used to pass and blow feature_stats std up to 3e30."""
    bad = make_clip(robot, "far")
    bad.root_pos[10, 0] = 1e30
    write_mjlab_csv(tmp_path / "far.csv", bad)
    write_mjlab_csv(tmp_path / "ok.csv", make_clip(robot, "ok"))
    rep = run([{"path": str(tmp_path / "*.csv"), "fps": 50}], robot)
    (rej,) = rep["rejected"]
    assert Path(rej["file"]).name == "far.csv" and rej["where"] == "frame 10"
    assert "root position x = 1e+30 m" in rej["reason"] and "max_root_xy" in rej["reason"]
    assert rep["accepted_files"] == 1


def test_root_and_joint_speed_bounds(robot, tmp_path):
    jump = make_clip(robot, "jump")
    jump.root_pos[30:, 0] += 1.0  # 1 m in one 50 fps frame = 50 m/s
    spike = make_clip(robot, "spike")
    j = 15  # left_shoulder_pitch_joint, limits about [-3.09, 2.67]
    spike.dof_pos[40, j], spike.dof_pos[41, j] = -2.0, 2.5  # 4.5 rad in one frame = 225 rad/s
    for c in (jump, spike, make_clip(robot, "ok")):
        write_mjlab_csv(tmp_path / f"{c.clip_id}.csv", c)
    rep = run([{"path": str(tmp_path / "*.csv"), "fps": 50}], robot)
    rej = by_name(rep["rejected"])
    assert sorted(rej) == ["jump.csv", "spike.csv"] and rep["accepted_files"] == 1
    assert rej["jump.csv"]["where"] == "frame 30" and "max_root_speed 20" in rej["jump.csv"]["reason"]
    assert "at 50.3 m/s from frame 29 to 30" in rej["jump.csv"]["reason"]
    assert rej["spike.csv"]["where"] == "frame 41" and "left_shoulder_pitch_joint moves at 225" in rej["spike.csv"][
        "reason"] and "max_joint_speed 200" in rej["spike.csv"]["reason"]
    # the bounds are params: loosened, both clips pass
    assert run([{"path": str(tmp_path / "*.csv"), "fps": 50}], robot, max_root_speed=60.0,
               max_joint_speed=300.0)["rejected"] == []


def test_clamp_absorbs_only_a_small_excess(robot, tmp_path):
    """Under ``clamp`` a 1e30 joint angle used to be clamped to the limit; now it rejects with the frame."""
    hi = robot.joint_limits[3, 1]
    near, huge = make_clip(robot, "near"), make_clip(robot, "huge")
    near.dof_pos[3, 3] = hi + 0.3  # within joint_limit_clamp_max 0.5: clamped with a warning
    huge.dof_pos[7, 3] = 1e30
    for c in (near, huge):
        write_mjlab_csv(tmp_path / f"{c.clip_id}.csv", c)
    res = ingest(cfg_for([{"path": str(tmp_path / "*.csv"), "fps": 50}], joint_limit_policy="clamp"), robot,
                 progress=False)
    assert [c.clip_id for c in res.clips] == ["near"] and res.clips[0].dof_pos[:, 3].max() <= hi
    assert any(w["reason"].startswith("clamped: left_knee_joint") for w in res.report["warnings"])
    (rej,) = res.report["rejected"]
    assert rej["where"] == "frame 7" and "left_knee_joint = 1e+30 rad" in rej["reason"]
    assert "joint_limit_clamp_max" in rej["reason"]


def test_new_bounds_are_checked_params():
    cfg = IngestConfig.from_params({}, fps=30)
    assert (cfg.max_root_xy, cfg.max_root_speed, cfg.max_joint_speed, cfg.joint_limit_clamp_max) == (
        1000.0, 20.0, 200.0, 0.5)
    for bad in ({"max_root_speed": 0}, {"max_joint_speed": -1.0}, {"max_root_xy": "1e3"},
                {"joint_limit_clamp_max": 0.01}, {"max_root_sped": 20.0}):
        with pytest.raises(ParamsError, match="params ingest"):
            IngestConfig.from_params(bad, fps=30)
    with pytest.raises(ParamsError, match="fps must be a positive number"):
        IngestConfig.from_params({"sources": [{"path": "x/*.csv", "fps": 0}]}, fps=30)
    p = load_params(REPO / "params.yaml")["ingest"]
    IngestConfig.from_params(p, fps=30)  # the shipped params still parse


def _speeds(clip: MotionClip) -> tuple[float, float, float]:
    v = np.linalg.norm(np.diff(clip.root_pos, axis=0), axis=1) * clip.fps
    w = np.abs(np.diff(clip.dof_pos, axis=0)) * clip.fps
    return float(v.max()), float(w.max()), float(np.abs(clip.root_pos[:, :2]).max())


@pytest.mark.skipif(not REAL_G1_MOVES.is_dir(), reason="real G1 Moves clips not present")
def test_every_real_g1_moves_clip_passes_with_margin(robot):
    """Measured on the 30 real clips (60 fps): root <= 4.80 m/s, joints <= 103.6 rad/s, |x|,|y| <= 2.07 m."""
    cfg = cfg_for([{"path": str(REAL_G1_MOVES / "*.csv"), "fps": 60}])
    res = ingest(cfg, robot, progress=False)
    assert res.report["rejected"] == [] and res.report["accepted_files"] == 30
    assert all(w["reason"] == "no captions" for w in res.report["warnings"])  # nothing clamped
    v, w, xy = np.max([_speeds(read_motion(f, fps=60)) for f in sorted(REAL_G1_MOVES.glob("*.csv"))], axis=0)
    assert v * 4 < cfg.max_root_speed and w * 1.9 < cfg.max_joint_speed and xy * 100 < cfg.max_root_xy


def test_every_synth_family_passes_with_margin(robot):
    """The procedural library (every family, 50 fps) stays far inside the bounds (full library: 3.2 m/s, 31 rad/s)."""
    cfg = IngestConfig()
    for i, fam in enumerate(sorted(FAMILIES)):
        clip, _ = generate_clip(fam, np.random.default_rng(i), robot, 50.0, 4.0, fam)
        warnings: list[dict[str, str]] = []
        out = validate(clip, robot, cfg, warnings)
        assert warnings == [] and np.array_equal(out.dof_pos, clip.dof_pos), fam
        v, w, xy = _speeds(clip)
        assert v * 4 < cfg.max_root_speed and w * 4 < cfg.max_joint_speed and xy * 10 < cfg.max_root_xy, fam


# ------------------------------------------------------------------ defect 7: links, loops, special files
def _odd_tree(robot, root: Path) -> Path:
    d = root / "motions"
    (d / "sub").mkdir(parents=True)
    write_mjlab_csv(d / "good.csv", make_clip(robot, "good"))
    write_mjlab_csv(d / "sub" / "deep.csv", make_clip(robot, "deep", seed=1))
    os.symlink(".", d / "loop_a")  # two links back up: a following walk grows as 2^depth
    os.symlink("..", d / "sub" / "loop_b")
    os.symlink("self.csv", d / "self.csv")  # a link to itself
    os.symlink("missing.csv", d / "gone.csv")  # broken
    os.mkfifo(d / "pipe.csv")
    write_mjlab_csv(d / ".hidden.csv", make_clip(robot, "hidden"))  # ignored, as glob does
    return d


def test_symlink_loops_do_not_hang_and_odd_entries_are_reported(robot, tmp_path):
    d = _odd_tree(robot, tmp_path)
    with time_limit(30):
        res = ingest(cfg_for([{"path": str(d / "**" / "*.csv"), "fps": 50}]), robot, progress=False)
    assert sorted(c.clip_id for c in res.clips) == ["deep", "good"]
    rej = {os.path.relpath(r["file"], d): r["reason"] for r in res.report["rejected"]}
    assert rej == {
        "loop_a": "skipped: directory already searched (a symlink loop, or a second link to the same folder)",
        "sub/loop_b": "skipped: directory already searched (a symlink loop, or a second link to the same folder)",
        "self.csv": "skipped: symlink loop",
        "gone.csv": "skipped: broken symlink (its target does not exist)",
        "pipe.csv": "skipped: a FIFO, not a regular file",
    }
    assert res.report["sources"] == [{"path": str(d / "**" / "*.csv"), "files": 2, "accepted": 2}]


def test_directory_source_reports_what_it_skips(robot, tmp_path):
    d = _odd_tree(robot, tmp_path)
    with time_limit(30):
        rep = run([{"path": str(d), "fps": 50}], robot)
    rej = {Path(r["file"]).name: r["reason"] for r in rep["rejected"]}
    assert rep["accepted_files"] == 1
    assert rej["pipe.csv"] == "skipped: a FIFO, not a regular file"
    assert rej["gone.csv"].startswith("skipped: broken symlink") and rej["self.csv"] == "skipped: symlink loop"
    assert rej["sub"].startswith("skipped: a directory (directory sources are not searched recursively")
    assert rej["loop_a"].startswith("skipped: a directory")
    assert ".hidden.csv" not in rej


def test_caption_folder_fifo_is_skipped_not_read(robot, tmp_path):
    """A FIFO named like a HumanML3D file used to block the caption read forever."""
    write_mjlab_csv(tmp_path / "f0.csv", make_clip(robot, "f0"))
    texts = tmp_path / "texts"
    texts.mkdir()
    (texts / "f0.txt").write_text("walks#walk/VERB#0.0#0.0\n")
    os.mkfifo(texts / "f1.txt")
    with time_limit(30):
        res = ingest(cfg_for([{"path": str(tmp_path / "f0.csv"), "fps": 50, "captions": str(texts)}]), robot,
                     progress=False)
    assert res.clips[0].captions == [Caption("walks")]
    (warn,) = res.report["warnings"]
    assert Path(warn["file"]).name == "f1.txt" and warn["reason"].startswith("skipped: not a regular file")


def test_plain_glob_keeps_its_paths(robot, tmp_path, monkeypatch):
    """The default source form (relative ``dir/*.csv``) lists exactly what ``glob`` did, as the same strings."""
    import glob

    from phygile.data.ingest import Source, expand_source

    monkeypatch.chdir(tmp_path)
    (tmp_path / "raw" / "m").mkdir(parents=True)
    for i in range(3):
        write_mjlab_csv(tmp_path / "raw" / "m" / f"c{i}.csv", make_clip(robot, f"c{i}", seconds=0.2))
    (tmp_path / "raw" / "m" / "notes.txt").write_text("x")
    os.symlink("c0.csv", tmp_path / "raw" / "m" / "link.csv")  # a file link is followed, as before
    files, skipped = expand_source(Source("raw/m/*.csv"))
    assert [str(f) for f in files] == sorted(glob.glob("raw/m/*.csv")) and skipped == []


# ------------------------------------------------------------------ defect 12: temps, messages, npz fps
def _npz(path: Path, clip: MotionClip, **over: np.ndarray) -> None:
    """An mjlab-style npz with the pelvis as its only body; ``over`` replaces keys."""
    d = {"fps": np.array([50.0]), "joint_pos": clip.dof_pos, "body_pos_w": clip.root_pos[:, None],
         "body_quat_w": clip.root_quat[:, None]}
    d.update(over)
    np.savez(path, **d)


def test_empty_clip_says_empty(robot, tmp_path):
    empty = MotionClip("e", 50.0, np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 29)))
    _npz(tmp_path / "e.npz", empty)
    with open(tmp_path / "p.pkl", "wb") as f:
        pickle.dump({"fps": 50, "root_pos": np.zeros((0, 3)), "root_rot": np.zeros((0, 4)),
                     "dof_pos": np.zeros((0, 29))}, f)
    write_mjlab_csv(tmp_path / "ok.csv", make_clip(robot, "ok"))
    rep = run([{"path": str(tmp_path / "*.npz")}, {"path": str(tmp_path / "*.pkl")},
               {"path": str(tmp_path / "*.csv"), "fps": 50}], robot)
    rej = by_name(rep["rejected"])
    assert rej["e.npz"]["reason"] == "empty: 0 frames" and rej["p.pkl"]["reason"] == "empty: 0 frames"


def test_random_bytes_npz_is_not_called_a_pickle(robot, tmp_path):
    (tmp_path / "junk.npz").write_bytes(np.random.default_rng(0).bytes(4096))
    (tmp_path / "zero.npz").write_bytes(b"")
    np.save(tmp_path / "arr.npy", np.zeros(3))
    os.replace(tmp_path / "arr.npy", tmp_path / "arr.npz")  # a bare .npy array is no archive either
    _npz(tmp_path / "ok.npz", make_clip(robot, "ok"))
    rep = run([{"path": str(tmp_path / "*.npz")}], robot)
    rej = by_name(rep["rejected"])
    assert sorted(rej) == ["arr.npz", "junk.npz", "zero.npz"] and rep["accepted_files"] == 1
    for r in rej.values():
        assert r["reason"].startswith("not a valid npz/zip file") and "pickle" not in r["reason"]


@pytest.mark.parametrize("fps", [0.0, -30.0, float("nan")])
def test_npz_bad_fps_rejects_even_with_a_source_fps(robot, tmp_path, fps):
    _npz(tmp_path / "bad.npz", make_clip(robot, "bad"), fps=np.array([fps]))
    _npz(tmp_path / "ok.npz", make_clip(robot, "ok"))
    for src_fps in (None, 50):
        rep = run([{"path": str(tmp_path / "*.npz"), "fps": src_fps}], robot)
        (rej,) = rep["rejected"]
        assert Path(rej["file"]).name == "bad.npz" and rej["where"] == "key 'fps'"
    clip = make_clip(robot, "g")
    with open(tmp_path / "g.pkl", "wb") as f:
        pickle.dump({"fps": fps, "root_pos": clip.root_pos, "root_rot": wxyz_to_xyzw(clip.root_quat),
                     "dof_pos": clip.dof_pos}, f)
    with pytest.raises(IngestError, match="key 'fps'"):
        run([{"path": str(tmp_path / "g.pkl"), "fps": 50}], robot)


_KILLED_WRITER = """
import os, sys
from phygile.core.io import atomic_path
with atomic_path(sys.argv[1]) as tmp:
    tmp.mkdir()
    (tmp / "half.parquet").write_bytes(b"partial")
    os.kill(os.getpid(), 9)
"""


def test_features_stage_cleans_what_a_killed_run_left(robot, tmp_path):
    from phygile.features.stage import run_features

    out, stats = tmp_path / "features", tmp_path / "feature_stats.json"
    for target in (out, stats):  # a real SIGKILL inside atomic_path, as `kill -9` of the stage does
        proc = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(target)], cwd=REPO,
                              capture_output=True)
        assert proc.returncode == -9, proc.stderr
    stale = sorted(p.name for p in tmp_path.iterdir())
    assert len(stale) == 2 and all(n.startswith((".features.", ".feature_stats.json.")) for n in stale)
    (tmp_path / ".features.keep-me").mkdir()  # not an atomic_path name: left alone
    write_motions(tmp_path / "motions.parquet", [make_clip(robot, f"c{i}", fps=30.0, seed=i) for i in range(3)])
    p = dict(load_params(REPO / "params.yaml")["features"])
    p["split"] = {"train": 1.0, "val": 0.0, "test": 0.0}
    run_features(p, robot, tmp_path / "motions.parquet", out, stats)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".features.keep-me", "feature_stats.json", "features",
                                                          "motions.parquet"]
