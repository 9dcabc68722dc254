"""Follow-up tests for the surviving mutants of the ``data.ingest`` group (issue #18, ``docs/testing.md``).

Each test pins what a survivor changed: the exact ``file`` / ``where`` / ``reason`` of a ``FormatError`` or of a
report entry, a bound at exactly its value (passes) and just past it (rejects), the shape checks of the npz / pkl
keys, the glob walker's handling of sub-directories and hidden patterns, and the report's totals. Expected values
are written out by hand from the messages in ``phygile/data/ingest.py`` / ``formats.py``.
"""

from __future__ import annotations

import errno
import os
import pickle
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import phygile
from phygile.core.rotations import wxyz_to_xyzw
from phygile.data.errors import FormatError
from phygile.data.formats import read_motion, write_mjlab_csv
from phygile.data.ingest import (
    IngestConfig,
    Source,
    expand_source,
    ingest,
    load_clip,
    resample,
    split_captions,
    validate,
)
from phygile.data.motion import Caption, MotionClip
from phygile.robot.g1 import JOINT_NAMES
from tests.test_ingest import make_clip

REPO = Path(__file__).resolve().parents[1]


def still_clip(robot, n: int = 20, fps: float = 50.0, clip_id: str = "still") -> MotionClip:
    """A motionless clip well inside every bound: pelvis at (0, 0, 0.78), identity orientation, joints 0.1 rad
    inside their limits."""
    lo, hi = robot.joint_limits.T
    dof = np.tile(np.clip(robot.default_dof, lo + 0.1, hi - 0.1), (n, 1))
    pos = np.tile([0.0, 0.0, 0.78], (n, 1))
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    return MotionClip(clip_id, fps, pos, quat, dof, source="still.csv")


def raises(fn, *args, **kw) -> FormatError:
    with pytest.raises(FormatError) as ei:
        fn(*args, **kw)
    return ei.value


# ===================================================================================== formats.py
def _npz(path: Path, clip: MotionClip, **over) -> Path:
    d = {"fps": np.array([50.0]), "joint_pos": clip.dof_pos, "body_pos_w": clip.root_pos[:, None],
         "body_quat_w": clip.root_quat[:, None]}
    d.update(over)
    np.savez(path, **d)
    return path


@pytest.mark.parametrize("key, value, ndim", [
    ("joint_pos", np.zeros(29), 2),
    ("body_pos_w", np.zeros((41, 3)), 3),
    ("body_quat_w", np.zeros((41, 4)), 3),
    ("body_names", np.array([["pelvis"]]), 1),
])
def test_npz_key_of_the_wrong_rank_names_key_and_shape(robot, tmp_path, key, value, ndim):
    clip = make_clip(robot, seconds=0.8)  # 41 frames
    p = _npz(tmp_path / "m.npz", clip, **{key: value})
    e = raises(read_motion, p)
    assert (e.path, e.where, e.reason) == (str(p), f"key '{key}'", f"expected {ndim}-D array, got shape {value.shape}")


def test_npz_body_arrays_must_match_the_joint_frames(robot, tmp_path):
    clip = make_clip(robot, seconds=0.8)  # 41 frames
    p = _npz(tmp_path / "m.npz", clip, body_pos_w=clip.root_pos[:-1, None])
    e = raises(read_motion, p)
    assert e.where == "key 'body_pos_w'/'body_quat_w'"
    assert e.reason == "shapes (40, 1, 3), (41, 1, 4) do not match (T=41, nb, 3/4)"


def test_npz_that_passes_the_zip_check_but_cannot_be_opened(tmp_path):
    """Starts with PK and has an end-of-central-directory record (``is_zipfile`` is true), but the central
    directory it points at is garbage: ``np.load`` raises BadZipFile, reported by name."""
    eocd = struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, 1, 1, 46, 0, 0)
    p = tmp_path / "broken.npz"
    p.write_bytes(b"PK\x03\x04" + b"\x00" * 60 + eocd)
    e = raises(read_motion, p)
    assert (e.path, e.where) == (str(p), "")
    assert e.reason == "not a readable .npz archive (BadZipFile: Bad magic number for central directory)"


@pytest.mark.parametrize("fps, shown", [(np.array([50.0, 60.0]), "[50.0, 60.0]"), (np.zeros(0), "[]")])
def test_stored_fps_must_be_exactly_one_number(robot, tmp_path, fps, shown):
    p = _npz(tmp_path / "m.npz", make_clip(robot), fps=fps)
    e = raises(read_motion, p)
    assert (e.where, e.reason) == ("key 'fps'", f"expected one positive number, got {shown}")


def _pkl(path: Path, obj) -> Path:
    with open(path, "wb") as f:
        pickle.dump(obj, f)
    return path


def _gmr(clip: MotionClip, **over) -> dict:
    d = {"fps": 50, "root_pos": clip.root_pos, "root_rot": wxyz_to_xyzw(clip.root_quat), "dof_pos": clip.dof_pos}
    d.update(over)
    return d


def test_pkl_top_level_must_be_a_dict(tmp_path):
    p = _pkl(tmp_path / "l.pkl", [1, 2, 3])
    e = raises(read_motion, p)
    assert (e.path, e.where, e.reason) == (str(p), "", "expected a dict at top level, got list")


@pytest.mark.parametrize("key, value", [("root_rot", np.array([0.0, 0.0, 0.0, 1.0])), ("dof_pos", np.zeros(29))])
def test_pkl_key_of_the_wrong_rank_names_key_and_shape(robot, tmp_path, key, value):
    p = _pkl(tmp_path / "g.pkl", _gmr(make_clip(robot), **{key: value}))
    e = raises(read_motion, p)
    assert (e.where, e.reason) == (f"key '{key}'", f"expected 2-D array, got shape {value.shape}")


def test_pkl_wrong_widths_and_frame_counts(robot, tmp_path):
    clip = make_clip(robot, seconds=0.8)  # 41 frames
    p = _pkl(tmp_path / "w.pkl", _gmr(clip, root_pos=clip.root_pos[:, :2]))
    e = raises(read_motion, p)
    assert (e.path, e.where) == (str(p), "")
    assert e.reason == "shapes root_pos (41, 2), root_rot (41, 4), dof_pos (41, 29) (want (T,3), (T,4) xyzw, (T,29))"
    p = _pkl(tmp_path / "n.pkl", _gmr(clip, dof_pos=clip.dof_pos[:-1]))
    e = raises(read_motion, p)
    assert (e.path, e.where, e.reason) == (str(p), "", "root_pos, root_rot and dof_pos have different frame counts")


def test_rejected_and_unreadable_pickles_name_the_file(tmp_path):
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(b"cos\nsystem\n(S'true'\ntR.")  # protocol 0: os.system('true')
    e = raises(read_motion, evil)
    assert (e.path, e.where, e.reason) == (str(evil), "", "rejected pickle: forbidden global 'os.system' (only numpy "
                                                          "arrays and plain containers)")
    empty = tmp_path / "empty.pkl"
    empty.write_bytes(b"")
    e = raises(read_motion, empty)
    assert (e.path, e.where, e.reason) == (str(empty), "", "not a readable pickle (EOFError: Ran out of input)")


def _csv_rows(robot, n: int = 3) -> list[str]:
    clip = make_clip(robot, seconds=(n - 1) / 50)
    a = np.concatenate([clip.root_pos, wxyz_to_xyzw(clip.root_quat), clip.dof_pos], axis=1)
    return [",".join(f"{x:.9g}" for x in row) for row in a]


def test_csv_nul_byte_and_blank_line_name_their_line(robot, tmp_path):
    rows = _csv_rows(robot, 4)
    p = tmp_path / "nul.csv"
    p.write_text("\n".join(rows[:2] + [rows[2][:10] + "\x00" + rows[2][10:], rows[3]]) + "\n")
    e = raises(read_motion, p, fps=50)
    assert (e.path, e.where, e.reason) == (str(p), "line 3", "not a text CSV (NUL byte)")
    p = tmp_path / "blank.csv"
    p.write_text("\n".join([rows[0], "", rows[1]]) + "\n")
    e = raises(read_motion, p, fps=50)
    assert (e.where, e.reason) == ("line 2", "empty line inside the data")


def test_csv_truncation_hint_only_for_a_short_last_line(robot, tmp_path):
    rows = _csv_rows(robot, 3)
    cases = {
        "short_middle.csv": ([rows[0], ",".join(rows[1].split(",")[:35]), rows[2]], "line 2",
                             "expected 36 columns, got 35"),
        "long_last.csv": ([rows[0], rows[1], rows[2] + ",0"], "line 3", "expected 36 columns, got 37"),
        "short_last.csv": ([rows[0], rows[1], ",".join(rows[2].split(",")[:20])], "line 3",
                           "expected 36 columns, got 20 (truncated last line?)"),
    }
    for name, (lines, where, reason) in cases.items():
        (tmp_path / name).write_text("\n".join(lines) + "\n")
        e = raises(read_motion, tmp_path / name, fps=50)
        assert (e.where, e.reason) == (where, reason), name


def test_read_motion_csv_without_fps_and_unknown_format(robot, tmp_path):
    p = tmp_path / "a.csv"
    write_mjlab_csv(p, make_clip(robot))
    e = raises(read_motion, p)
    assert (e.path, e.where, e.reason) == (
        str(p), "", "CSV motions carry no frame rate: set 'fps' on the source in params")
    e = raises(read_motion, p, "bvh")
    assert (e.where, e.reason) == ("", "unknown format 'bvh' (known: mjlab_csv, mjlab_npz, gmr_pkl)")


_WRITE_WITH_ENCODING_WARNINGS = """
import sys, warnings
import numpy as np
import phygile
from phygile.data.formats import write_mjlab_csv
from phygile.data.motion import MotionClip
clip = MotionClip("w", 50.0, np.full((3, 3), 0.5), np.tile([1.0, 0, 0, 0], (3, 1)), np.zeros((3, 29)))
warnings.simplefilter("error", EncodingWarning)
write_mjlab_csv(sys.argv[1], clip)
print(phygile.__file__)
"""


def test_csv_writer_names_its_encoding(tmp_path):
    """The CSV is written as UTF-8 explicitly, not in the locale's encoding (PEP 597: under
    ``-X warn_default_encoding`` an implicit encoding raises EncodingWarning, here made an error)."""
    out, ref = tmp_path / "w.csv", tmp_path / "ref.csv"
    proc = subprocess.run([sys.executable, "-X", "warn_default_encoding", "-c", _WRITE_WITH_ENCODING_WARNINGS,
                           str(out)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()).resolve() == Path(phygile.__file__).resolve()  # the same package as here
    write_mjlab_csv(ref, MotionClip("w", 50.0, np.full((3, 3), 0.5), np.tile([1.0, 0, 0, 0], (3, 1)),
                                    np.zeros((3, 29))))  # the same clip written in this process
    assert out.read_bytes() == ref.read_bytes()
    assert read_motion(out, fps=50).root_pos.tolist() == [[0.5, 0.5, 0.5]] * 3


# ===================================================================================== ingest.py: checks
def test_root_height_names_the_first_bad_frame(robot):
    clip = still_clip(robot)
    clip.root_pos[5, 2] = 7.8
    clip.root_pos[9, 2] = 0.01
    e = raises(validate, clip, robot, IngestConfig(), [])
    assert (e.path, e.where, e.reason) == ("still.csv", "frame 5",
                                           "root height 7.800 m outside [0.05, 2.5] (units or up-axis?)")


def test_root_speed_exactly_at_the_bound_passes(robot):
    """32 fps and a 0.625 m step (both exact in binary): exactly 20 m/s = max_root_speed passes; more rejects."""
    cfg = IngestConfig(max_root_speed=20.0)
    clip = still_clip(robot, fps=32.0)
    clip.root_pos[10:, 0] = 0.625
    assert validate(clip, robot, cfg, []).num_frames == 20
    clip.root_pos[10:, 0] = 0.625 + 1e-9
    e = raises(validate, clip, robot, cfg, [])
    assert e.where == "frame 10" and e.reason == ("root moves at 20 m/s from frame 9 to 10 (> max_root_speed 20 m/s: "
                                                  "a jump in the data, or the wrong source fps?)")


def test_joint_speed_exactly_at_the_bound_passes(robot):
    j = JOINT_NAMES.index("left_shoulder_pitch_joint")  # limits about [-3.09, 2.67]
    cfg = IngestConfig(max_joint_speed=32.0)
    clip = still_clip(robot, fps=32.0)
    clip.dof_pos[:, j] = 0.0
    clip.dof_pos[12:, j] = 1.0  # 1 rad in 1/32 s = 32 rad/s
    assert validate(clip, robot, cfg, []).num_frames == 20
    clip.dof_pos[12:, j] = 1.0 + 1e-9
    e = raises(validate, clip, robot, cfg, [])
    assert e.where == "frame 12"
    assert e.reason == "left_shoulder_pitch_joint moves at 32 rad/s from frame 11 to 12 (> max_joint_speed 32 rad/s)"


@pytest.mark.parametrize("side", ["hi", "lo"])
def test_joint_limit_margin_boundary(robot, side):
    """Up to ``joint_limit_margin`` past a limit is clamped silently (exactly at the margin included); further is
    clamped with a warning that names the joint, frame, limits and margin."""
    j = JOINT_NAMES.index("left_knee_joint")
    lo, hi = robot.joint_limits[j]
    m = 0.05
    cfg = IngestConfig(joint_limit_margin=m)
    sign, limit = (1.0, hi) if side == "hi" else (-1.0, lo)
    for past in (0.03, m):  # inside the margin, and exactly at it: no warning
        clip = still_clip(robot, fps=10.0)
        clip.dof_pos[3, j] = (hi + past) if side == "hi" else (lo - past)
        warnings: list[dict[str, str]] = []
        out = validate(clip, robot, cfg, warnings)
        assert warnings == [], past
        assert out.dof_pos[3, j] == limit
    clip = still_clip(robot, fps=10.0)
    val = limit + sign * (m + 1e-6)
    clip.dof_pos[3, j] = val
    warnings = []
    out = validate(clip, robot, cfg, warnings)
    assert out.dof_pos[3, j] == limit
    assert warnings == [{"file": "still.csv", "where": "frame 3",
                         "reason": f"clamped: left_knee_joint = {val:.4f} rad outside [{lo:.4f}, {hi:.4f}] "
                                   f"+ margin 0.05 (1 frames)"}]


# ===================================================================================== ingest.py: captions
def test_resample_keeps_source_and_captions(robot):
    clip = make_clip(robot, seconds=1.0, fps=50.0)
    clip.captions = [Caption("walks")]
    r = resample(clip, 30.0)
    assert (r.clip_id, r.source, r.captions, r.num_frames) == ("clip", "test", [Caption("walks")], 31)


def test_split_captions_drops_an_empty_span_with_its_place(robot):
    clip = resample(make_clip(robot, seconds=2.0, fps=50.0), 30.0)  # 61 frames, 2.00 s
    clip.captions = [Caption("walks"), Caption("blinks", 0.5, 0.51), Caption("late", 1.99, 2.5),
                     Caption("steps", 0.5, 1.0)]
    warnings: list[dict[str, str]] = []
    out = split_captions(clip, warnings)
    assert [(c.clip_id, c.num_frames, c.captions) for c in out] == [
        ("clip", 61, [Caption("walks")]), ("clip#0", 16, [Caption("steps")])]
    assert warnings == [
        {"file": "test", "where": "caption span 0.5-0.51 s",
         "reason": "outside the clip (2.00 s) or empty; caption dropped"},  # frames 15..15
        {"file": "test", "where": "caption span 1.99-2.5 s",
         "reason": "outside the clip (2.00 s) or empty; caption dropped"},  # starts on the last frame
    ]


# ===================================================================================== ingest.py: sources
def _tree(root: Path) -> Path:
    d = root / "m"
    for sub in ("sub", "sub2"):
        (d / sub).mkdir(parents=True)
    for rel in ("a.csv", ".hidden.csv", "sub/b.csv", "sub/c.csv", "sub2/c.csv"):
        (d / rel).write_text("x\n")
    return d


def test_glob_with_a_directory_wildcard_then_a_plain_name(tmp_path):
    d = _tree(tmp_path)
    assert expand_source(Source(str(d / "*" / "b.csv"))) == ([d / "sub" / "b.csv"], [])
    assert expand_source(Source(str(d / "*" / "c.csv"))) == ([d / "sub" / "c.csv", d / "sub2" / "c.csv"], [])


def test_glob_pattern_starting_with_a_dot_matches_hidden_names(tmp_path):
    d = _tree(tmp_path)
    assert expand_source(Source(str(d / ".h*.csv"))) == ([d / ".hidden.csv"], [])
    assert expand_source(Source(str(d / "*.csv"))) == ([d / "a.csv"], [])


@pytest.mark.parametrize("exc, shown", [(PermissionError(errno.EACCES, "Permission denied"), "Permission denied"),
                                        (OSError("odd failure"), "odd failure")])
def test_unlistable_directory_is_reported(tmp_path, monkeypatch, exc, shown):
    d = _tree(tmp_path)
    real = os.scandir

    def scandir(path="."):
        if str(path) == str(d):
            raise exc
        return real(path)

    monkeypatch.setattr(os, "scandir", scandir)
    assert expand_source(Source(str(d))) == (
        [], [{"file": str(d), "where": "", "reason": f"skipped: cannot list the directory ({shown})"}])


def test_source_params_are_checked_and_kept():
    for bad in ({"path": "x", "colour": 1}, {"format": "mjlab_csv"}):
        with pytest.raises(KeyError, match="needs 'path', may have format/fps/captions"):
            Source.from_params(bad)
    assert Source.from_params({"path": "x", "format": "gmr_pkl"}) == Source("x", "gmr_pkl")
    assert Source.from_params({"path": "x"}) == Source("x", "auto")
    for fps in (0.5, 1, 1.0):  # any positive rate, below 1 fps too
        assert Source.from_params({"path": "x", "fps": fps}).fps == fps


# ===================================================================================== ingest.py: driver
def test_load_clip_refuses_a_non_utf8_file_name(robot):
    f = Path(os.fsdecode(b"bad\xff.csv"))  # a surrogate-escaped byte, as os.listdir returns it
    e = raises(load_clip, f, Source("x", fps=50), IngestConfig(), robot, {}, [])
    assert (e.where, e.reason) == ("", "file name is not UTF-8 (rename the file)")


def test_report_records_and_totals(robot, tmp_path, monkeypatch):
    """Exact rejected / warning records and totals: a source whose listing fails, a reader that crashes, two good
    clips of 2.0 s and 1.5 s without captions."""
    import phygile.data.ingest as ing

    d = tmp_path / "d"
    d.mkdir()
    write_mjlab_csv(d / "a.csv", make_clip(robot, "a", seconds=2.0))
    write_mjlab_csv(d / "b.csv", make_clip(robot, "b", seconds=1.5, seed=1))
    write_mjlab_csv(d / "c.csv", make_clip(robot, "c", seed=2))
    deep = str(tmp_path / "deep" / "**" / "*.csv")
    real_expand, real_read = ing.expand_source, ing.read_motion

    def expand(src):
        if src.path == deep:
            raise RecursionError("maximum recursion depth exceeded")
        return real_expand(src)

    def read(path, *a, **k):
        if Path(path).name == "c.csv":
            raise IndexError("boom")
        return real_read(path, *a, **k)

    monkeypatch.setattr(ing, "expand_source", expand)
    monkeypatch.setattr(ing, "read_motion", read)
    rep = ingest(IngestConfig.from_params({"sources": [{"path": deep, "fps": 50}, {"path": str(d / "*.csv"),
                                                                                   "fps": 50}]}, fps=30.0),
                 robot, progress=False).report
    assert rep["rejected"] == [
        {"file": deep, "where": "", "reason": "cannot list: RecursionError: maximum recursion depth exceeded"},
        {"file": deep, "where": "", "reason": "no files match this source (missing or empty)"},
        {"file": str(d / "c.csv"), "where": "", "reason": "unexpected IndexError: boom"},
    ]
    assert rep["warnings"] == [{"file": str(d / "a.csv"), "where": "", "reason": "no captions"},
                               {"file": str(d / "b.csv"), "where": "", "reason": "no captions"}]
    assert (rep["accepted_files"], rep["clips"], rep["subclips"], rep["total_seconds"], rep["fps"]) == (
        2, 2, 0, 3.5, 30.0)
    assert rep["sources"] == [{"path": deep, "files": 0, "accepted": 0},
                              {"path": str(d / "*.csv"), "files": 3, "accepted": 2}]


def test_progress_bar_only_when_asked(robot, tmp_path, capsys):
    """``progress=True`` shows the bar even when stderr is not a terminal (a DVC log); ``False`` shows none."""
    write_mjlab_csv(tmp_path / "a.csv", make_clip(robot, "a"))
    cfg = IngestConfig.from_params({"sources": [{"path": str(tmp_path / "*.csv"), "fps": 50}]}, fps=30.0)
    ingest(cfg, robot, progress=False)
    assert capsys.readouterr().err == ""
    ingest(cfg, robot, progress=True)
    assert f"ingest {tmp_path / '*.csv'}" in capsys.readouterr().err
