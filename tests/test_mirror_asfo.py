"""Mirror map (robot), motion mirroring, caption/tag mirroring and the ASFO formulas."""

from __future__ import annotations

import numpy as np
import pytest

from phygile.asfo.mirror import mirror_captions, mirror_tags, mirror_text
from phygile.asfo.oversampling import asfo, oversampled_frequencies, round_half_up
from phygile.core.rotations import quat_to_mat, quat_yaw
from phygile.data.mirror import REFLECT, mirror_clip
from phygile.data.motion import Caption, MotionClip
from phygile.robot import JOINT_NAMES
from phygile.robot.kinematics import forward_kinematics


def random_clip(robot, rng, n=20, yaw_rate=0.5) -> MotionClip:
    lo, hi = robot.joint_limits.T
    dof = rng.uniform(lo, hi, size=(n, 29))
    t = np.arange(n) / 30
    yaw = 0.3 + yaw_rate * t
    tilt = 0.2 * np.sin(t)
    half = np.stack([yaw, tilt], -1) / 2
    qz = np.stack([np.cos(half[:, 0]), 0 * t, 0 * t, np.sin(half[:, 0])], -1)
    qx = np.stack([np.cos(half[:, 1]), np.sin(half[:, 1]), 0 * t, 0 * t], -1)
    from phygile.core.rotations import quat_mul

    quat = quat_mul(qz, qx)
    pos = np.stack([t, 0.3 + 0.2 * t, 0.75 + 0 * t], -1)
    return MotionClip("c", 30.0, pos, quat, dof)


def test_mirror_map_pairs(robot):
    perm, sign = robot.mirror_perm, robot.mirror_sign
    assert np.array_equal(perm[perm], np.arange(29))
    for i, j in enumerate(perm):
        a, b = JOINT_NAMES[i], JOINT_NAMES[j]
        assert a.replace("left_", "right_") == b or a.replace("right_", "left_") == b or a == b
        kind = a.split("_")[-2]
        assert sign[i] == (1.0 if kind == "pitch" or a.endswith("knee_joint") or a.endswith("elbow_joint") else -1.0)
    # mirrored joint limits are the counterpart's limits (after the sign flip)
    lim = robot.joint_limits
    mirrored = np.sort(lim[perm] * sign[:, None], axis=1)
    np.testing.assert_allclose(mirrored, lim, atol=1e-4)


def test_mirrored_fk_equals_reflected_fk(robot, rng):
    clip = random_clip(robot, rng)
    mir = mirror_clip(robot, clip)
    k0 = forward_kinematics(robot, clip.qpos)
    k1 = forward_kinematics(robot, mir.qpos)
    bp = robot.body_mirror_perm
    np.testing.assert_allclose(k1.xpos[:, bp], k0.xpos * REFLECT, atol=2e-4)
    s = np.diag(REFLECT)
    np.testing.assert_allclose(k1.xmat[:, bp], s @ k0.xmat @ s, atol=1e-3)


def test_mirror_is_involution_and_left_turn_becomes_right(robot, rng):
    clip = random_clip(robot, rng, yaw_rate=1.0)
    twice = mirror_clip(robot, mirror_clip(robot, clip))
    np.testing.assert_allclose(twice.qpos, clip.qpos, atol=1e-12)
    yaw = np.unwrap(quat_yaw(clip.root_quat))
    yaw_m = np.unwrap(quat_yaw(mirror_clip(robot, clip).root_quat))
    assert np.diff(yaw).mean() > 0 > np.diff(yaw_m).mean()
    np.testing.assert_allclose(quat_to_mat(mirror_clip(robot, clip).root_quat)[:, 2, 2],
                               quat_to_mat(clip.root_quat)[:, 2, 2], atol=1e-12)


def test_caption_and_tag_mirroring():
    assert mirror_text("Turns LEFT, then waves the Right hand clockwise") == \
        "Turns RIGHT, then waves the Left hand counterclockwise"
    assert mirror_text("lefty leftover") == "lefty leftover"
    caps = [Caption("kicks with the left leg", 0.0, 0.0)]
    assert mirror_captions(mirror_captions(caps)) == caps
    assert mirror_tags(["kick_left", "walk", "wave_right"]) == ["kick_right", "walk", "wave_left"]


def test_asfo_formulas():
    tags = {"a": ["walk"], "b": ["walk"], "c": ["walk"], "d": ["walk", "wave_right"], "e": ["kick_left"],
            "f": ["run"], "g": ["run"], "h": []}
    res = asfo(tags, rho_max=3, alpha=0.5)
    assert res.tag_freq == {"kick_left": 1, "run": 2, "walk": 4, "wave_right": 1}
    assert res.tau == 1.5  # median of [1, 1, 2, 4]
    assert res.rho == {"kick_left": 2, "run": 1, "walk": 1, "wave_right": 2}  # round(1.5/1)=2, 1.5/4→0 → floor 1
    assert res.r == {"a": 1, "b": 1, "c": 1, "d": 2, "e": 2, "f": 1, "g": 1, "h": 1}
    assert res.p_mir["d"] == 0.5 and res.p_mir["a"] == 0.0
    assert oversampled_frequencies(tags, res.r)["kick_left"] == 2
    capped = asfo({"x": ["rare"], **{f"c{i}": ["common"] for i in range(40)}, **{f"m{i}": ["mid"] for i in range(20)}},
                  rho_max=5, alpha=1.0)
    assert capped.rho["rare"] == 5 and capped.p_mir["x"] == 1.0
    assert round_half_up(2.5) == 3 and round_half_up(0.49) == 0
    with pytest.raises(ValueError):
        asfo({"a": []})


def test_feature_mirror_matches_motion_mirror(robot, rng):
    from phygile.features.extract import extract_features
    from phygile.features.mirror import mirror_features, mirror_map

    clip = random_clip(robot, rng, n=40, yaw_rate=0.8)
    clip.dof_pos = np.clip(robot.default_dof + 0.3 * np.sin(np.arange(40)[:, None] / 5 + np.arange(29)),
                           *robot.joint_limits.T)
    f = extract_features(robot, clip)
    fm = extract_features(robot, mirror_clip(robot, clip))
    np.testing.assert_allclose(mirror_features(f), fm, atol=2e-3)
    np.testing.assert_array_equal(mirror_features(mirror_features(f)), f)
    perm, _ = mirror_map()
    assert np.array_equal(np.sort(perm), np.arange(262))


def test_mirror_whole_sample(robot, rng):
    from phygile.asfo.mirror import Sample, maybe_mirror, mirror_sample
    from phygile.features.extract import extract_features

    clip = random_clip(robot, rng, n=30)
    clip.captions = [Caption("a person turns left and kicks with the right leg")]
    s = Sample(clip, extract_features(robot, clip), list(clip.captions), ["kick_right", "turn_left"])
    m = mirror_sample(robot, s)
    assert m.captions[0].text == "a person turns right and kicks with the left leg"
    assert m.clip.captions == m.captions and m.tags == ["kick_left", "turn_right"]
    foot = slice(256, 260)
    np.testing.assert_array_equal(m.features[:, foot], s.features[:, foot][:, [2, 3, 0, 1]])
    back = mirror_sample(robot, m)
    np.testing.assert_allclose(back.clip.qpos, s.clip.qpos, atol=1e-12)
    np.testing.assert_array_equal(back.features, s.features)
    assert back.captions == s.captions and back.tags == s.tags
    g = np.random.default_rng(0)
    assert maybe_mirror(robot, s, 0.0, g) is s and maybe_mirror(robot, s, 1.0, g).tags == m.tags


# ------------------------------------------------------------------- mutation-testing follow-ups (issue #18)
def test_median_of_tag_frequencies():
    from phygile.asfo.oversampling import median

    assert median([3.0, 1.0, 2.0]) == 2.0 and median([5.0]) == 5.0 and median([7.0, 1.0, 3.0, 9.0, 2.0]) == 3.0
    assert median([4.0, 1.0, 3.0, 2.0]) == 2.5 and median([1.0, 3.0, 3.0, 3.0]) == 3.0
    with pytest.raises(ValueError, match=r"^median of no tag frequencies: no clip has a tag$"):
        median([])
    assert asfo({"a": ["x"]}, rho_max=1).rho == {"x": 1}  # ρ_max = 1 is valid (no oversampling)
    with pytest.raises(ValueError, match="rho_max"):
        asfo({"a": ["x"]}, rho_max=0)


def test_mirrored_captions_keep_their_span_and_the_original_case():
    caps = [Caption("Kicks with the LEFT leg, then turns Right", 0.5, 2.25)]
    assert mirror_captions(caps) == [Caption("Kicks with the RIGHT leg, then turns Left", 0.5, 2.25)]


def test_mirror_sample_without_features(robot, rng):
    from phygile.asfo.mirror import Sample, mirror_sample

    clip = random_clip(robot, rng, n=5)
    m = mirror_sample(robot, Sample(clip, None, [Caption("waves the left hand")], ["wave_left"]))
    assert m.features is None and m.tags == ["wave_right"] and m.captions[0].text == "waves the right hand"


def test_tags_stage_outputs_by_hand(tmp_path):
    """run_tags on 11 captioned clips (+1 captionless): tags walk ×3, run ×3, wave_right ×3, kick_left ×1, one clip
    with none. By hand: τ = median(1, 3, 3, 3) = 3; ρ(kick_left) = min(round(3/1), ρ_max = 2) = 2, the others
    round(3/3) = 1; r = 2 on the kick clip only, p_mir = min(α (r − 1), 1) = 0.5 there (α = 0.5)."""
    import json

    import pyarrow.parquet as pq

    from phygile.asfo.stage import run_tags
    from phygile.data.motion import write_motions

    texts = (["a person walks forward"] * 3 + ["a man runs quickly"] * 3 + ["a person waves with the right hand"] * 3
             + ["someone kicks with the left leg", "the man seems happy today", ""])
    clips = [MotionClip(f"c{i:02d}", 30.0, np.tile([0, 0, 0.79], (31, 1)), np.tile([1.0, 0, 0, 0], (31, 1)),
                        np.zeros((31, 29)), "test", [Caption(t)] if t else []) for i, t in enumerate(texts)]
    motions, out, stats, plot = (tmp_path / n for n in ("motions.parquet", "asfo.parquet", "stats.json", "f.csv"))
    write_motions(motions, clips)
    summary = run_tags({"backend": "offline", "rho_max": 2, "alpha": 0.5}, motions, out, stats, plot)
    assert summary == {"clips": 11, "tags": 4, "tau": 3.0, "mirrored_expected": 0.5}
    table = pq.read_table(out)
    assert str(table.schema.field("r").type) == "int16" and str(table.schema.field("p_mir").type) == "float"
    assert str(table.schema.field("tags").type) == "list<element: string>"
    assert pq.ParquetFile(out).metadata.row_group(0).column(0).compression == "ZSTD"
    rows = {r["clip_id"]: r for r in table.to_pylist()}
    assert set(rows) == {f"c{i:02d}" for i in range(11)}  # the captionless clip has no row
    assert rows["c09"]["tags"] == ["kick_left"] and rows["c10"]["tags"] == []
    assert {k: (r["r"], r["p_mir"]) for k, r in rows.items() if (r["r"], r["p_mir"]) != (1, 0.0)} == {"c09": (2, 0.5)}
    assert json.loads(stats.read_text()) == {
        "tau": 3.0, "rho_max": 2, "alpha": 0.5, "tag_freq": {"kick_left": 1, "run": 3, "walk": 3, "wave_right": 3},
        "rho": {"kick_left": 2, "run": 1, "walk": 1, "wave_right": 1},
        "tag_freq_oversampled": {"kick_left": 2, "run": 3, "walk": 3, "wave_right": 3}, "clips_without_tags": 1}
    # most frequent first (ties in tag order), the oversampled count beside
    assert plot.read_text().splitlines() == ["tag,before,after", "run,3,3", "walk,3,3", "wave_right,3,3",
                                             "kick_left,1,2"]


def test_asfo_defaults_are_the_papers():
    """ρ_max = 5, α = 0.25 by default: τ = median(1, 2, 6, 6) = 4 → ρ(rare) = min(4, 5) = 4 … and with
    τ = median(1, 6, 6) = 6 → ρ(rare) = 5 (capped); p_mir = min(0.25·(r − 1), 1)."""
    common = {**{f"a{i}": ["a"] for i in range(6)}, **{f"b{i}": ["b"] for i in range(6)}}
    capped = asfo({"x": ["rare"], **common})
    assert capped.tau == 6.0 and capped.rho["rare"] == 5 and capped.p_mir["x"] == 1.0
    res = asfo({"x": ["rare"], "y": ["mid"], "z": ["mid"], **common})
    assert res.tau == 4.0 and res.rho == {"a": 1, "b": 1, "mid": 2, "rare": 4}
    assert res.p_mir["y"] == 0.25 and res.p_mir["x"] == 0.75 and res.p_mir["a0"] == 0.0


def test_tags_stage_defaults(tmp_path):
    """Without rho_max / alpha in params the stage uses the paper's 5 and 0.25: walk ×6, run ×6, kick_left ×1 →
    τ = median(1, 6, 6) = 6, ρ(kick_left) = min(6, 5) = 5, p_mir = min(0.25·4, 1) = 1."""
    import json

    import pyarrow.parquet as pq

    from phygile.asfo.stage import run_tags
    from phygile.data.motion import write_motions

    texts = ["a person walks forward"] * 6 + ["a man runs quickly"] * 6 + ["someone kicks with the left leg"]
    clips = [MotionClip(f"c{i:02d}", 30.0, np.tile([0, 0, 0.79], (31, 1)), np.tile([1.0, 0, 0, 0], (31, 1)),
                        np.zeros((31, 29)), "test", [Caption(t)]) for i, t in enumerate(texts)]
    write_motions(tmp_path / "m.parquet", clips)
    out, stats = tmp_path / "a.parquet", tmp_path / "s.json"
    run_tags({"backend": "offline"}, tmp_path / "m.parquet", out, stats, tmp_path / "f.csv")
    rows = {r["clip_id"]: r for r in pq.read_table(out).to_pylist()}
    assert (rows["c12"]["r"], rows["c12"]["p_mir"]) == (5, 1.0) and (rows["c00"]["r"], rows["c00"]["p_mir"]) == (1, 0)
    s = json.loads(stats.read_text())
    assert (s["tau"], s["rho_max"], s["alpha"], s["rho"]["kick_left"]) == (6.0, 5, 0.25, 5)
    # α = 0.25 where it is not saturated: wave_right ×3 beside walk ×6, run ×6 → τ = 6, ρ = round(6/3) = 2, p_mir 0.25
    texts = texts[:12] + ["a person waves with the right hand"] * 3
    clips = [MotionClip(f"c{i:02d}", 30.0, np.tile([0, 0, 0.79], (31, 1)), np.tile([1.0, 0, 0, 0], (31, 1)),
                        np.zeros((31, 29)), "test", [Caption(t)]) for i, t in enumerate(texts)]
    write_motions(tmp_path / "m2.parquet", clips)
    run_tags({"backend": "offline"}, tmp_path / "m2.parquet", out, stats, tmp_path / "f.csv")
    rows = {r["clip_id"]: r for r in pq.read_table(out).to_pylist()}
    assert (rows["c13"]["r"], rows["c13"]["p_mir"]) == (2, 0.25)
