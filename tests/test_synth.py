from dataclasses import replace

import numpy as np
import pytest

from phygile.core.io import read_json
from phygile.data.synth import (
    FAMILIES,
    SynthConfig,
    chain_level,
    composite_level,
    generate_clip,
    read_csv_clip,
    synthesize,
)
from phygile.data.synth.captions import parse_line
from phygile.data.synth.ik import safe_limits
from phygile.robot.floor import SOLE_POINT
from phygile.robot.kinematics import forward_kinematics

G = 9.81


def _clip(robot, family, seed=0, seconds=4.0):
    return generate_clip(family, np.random.default_rng(seed), robot, 50.0, seconds, "t")


def test_config_rejects_unknown_keys():
    assert SynthConfig.from_params({"num_clips": 3}).num_clips == 3
    with pytest.raises(KeyError):
        SynthConfig.from_params({"bogus": 1})


def test_composite_rule():
    assert composite_level([2, 1]) == 2
    assert composite_level([2, 3, 1]) == 4
    assert composite_level([4, 4, 4]) == 4
    assert composite_level([6, 2, 1]) == 7
    assert composite_level([7, 1, 1]) == 7
    assert chain_level(["walk", "stand", "wave"]) == 3  # R22: standing still is no primitive
    assert chain_level(["walk", "jump", "walk"]) == 6  # R14: walking again adds none
    assert chain_level(["walk", "squat", "wave"]) == 4
    assert chain_level(["jog", "turn", "jog"]) == 6 and chain_level(["walk", "turn", "walk"]) == 4  # R16: a path
    assert chain_level(["run", "turn", "run"]) == 7 and chain_level(["walk", "turn", "jog"]) == 6  # three different
    with pytest.raises(ValueError):
        chain_level([])
    assert composite_level([9, 2, 2]) == 10


@pytest.fixture(scope="module")
def library(tmp_path_factory, robot):
    out = tmp_path_factory.mktemp("synth") / "lib"
    fams = [*sorted(FAMILIES), ["walk", "wave"], ["squat", "clap", "turn"]]
    cfg = SynthConfig(num_clips=len(fams), min_seconds=2.5, max_seconds=3.5, seed=7, captions_per_clip=2)
    metrics = synthesize(cfg, robot, out, families=fams)
    return cfg, out, metrics, fams


def test_library_files_and_manifest(library, robot):
    cfg, out, metrics, _ = library
    manifest = read_json(out / "manifest.json")
    assert sorted(manifest) == [f"synth_{i:05d}" for i in range(cfg.num_clips)]
    assert {m["family"] for m in manifest.values()} >= set(FAMILIES)
    lim = safe_limits(robot, 0.0)
    for cid, m in manifest.items():
        if m["family"] != "composite":
            assert m["level"] == FAMILIES[m["family"]].level
        arr = read_csv_clip(out / "motions" / f"{cid}.csv")
        assert arr.shape[1] == 36 and arr.shape[0] == round(m["seconds"] * m["fps"]) + 1
        assert np.allclose(np.linalg.norm(arr[:, 3:7], axis=1), 1.0, atol=1e-6)
        assert np.all(arr[:, 7:] >= lim[:, 0] - 1e-7) and np.all(arr[:, 7:] <= lim[:, 1] + 1e-7)
        assert abs(arr[0, 2] - 0.755) < 0.02  # standing start
        lines = (out / "texts" / f"{cid}.txt").read_text().splitlines()
        assert len(lines) >= cfg.captions_per_clip
        for line in lines:
            text, toks, start, end = parse_line(line)
            assert text and toks and all(p.isupper() for _, p in toks) and 0 <= start <= end
    comp = [m for m in manifest.values() if m["family"] == "composite"]
    assert {len(m["segments"]) for m in comp} == {2, 3}
    # R13 / R14 / R22 over distinct families: walk 3 + wave; squat 2 + clap + turn 2 (three primitives, +1)
    assert {tuple(m["components"]): m["level"] for m in comp} == {("walk", "wave"): 3, ("squat", "clap", "turn"): 3}
    assert metrics["num_clips"] == cfg.num_clips
    assert metrics["penetration_mm"] < 1.0 and metrics["skating_ratio"] < 0.02
    assert metrics["floating_stance_mm"] < 1.0


def test_deterministic(library, robot, tmp_path):
    """The same bytes again, and from 2 worker processes (each clip has its own generator)."""
    cfg, out, metrics, fams = library
    assert cfg.workers == 1
    out2 = tmp_path / "lib2"
    assert synthesize(replace(cfg, workers=2), robot, out2, families=fams) == metrics
    files = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(out2) for p in out2.rglob("*") if p.is_file())
    for f in files:
        assert (out / f).read_bytes() == (out2 / f).read_bytes(), f


def test_csv_quat_is_xyzw(robot):
    clip, _ = _clip(robot, "turn")
    from phygile.data.synth.library import clip_csv

    rows = np.array([[float(v) for v in r.split(",")] for r in clip_csv(clip).splitlines()])
    assert np.allclose(rows[:, 3:7], np.concatenate([clip.root_quat[:, 1:], clip.root_quat[:, :1]], 1), atol=1e-7)


def test_stance_feet_locked(robot):
    clip, meta = _clip(robot, "walk", seed=3, seconds=5.0)
    kin = forward_kinematics(robot, clip.qpos)
    contact = meta["contact"]
    assert (~contact).any(), "the walk must have swing phases"
    for side, name in enumerate(("left_ankle_roll_link", "right_ankle_roll_link")):
        b = robot.body_id(name)
        pos = kin.xpos[:, b]
        sole_z = pos[:, 2] + kin.xmat[:, b, 2, :] @ np.array([0.0, 0.0, -0.035])
        c = contact[:, side]
        assert np.all(np.abs(sole_z[c]) < 2e-3)
        both = c[1:] & c[:-1]
        step = np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1)
        assert step[both].max() < 1e-3
    assert SOLE_POINT.shape == (3,)


def test_jump_flight_is_ballistic(robot):
    clip, meta = _clip(robot, "jump_forward", seed=2, seconds=3.0)
    fl = meta["flight"]
    inner = np.where(fl[1:-1] & fl[:-2] & fl[2:])[0] + 1
    assert len(inner) >= 5
    dt = 1.0 / clip.fps
    z = clip.root_pos[:, 2]
    dd = z[inner + 1] - 2 * z[inner] + z[inner - 1]
    assert np.allclose(dd, -G * dt * dt, atol=1e-9)
    x = clip.root_pos[:, :2]
    assert np.allclose(x[inner + 1] - 2 * x[inner] + x[inner - 1], 0.0, atol=1e-9)
    # C1 across takeoff/landing: no velocity jump larger than one frame of gravity.
    v = np.diff(z) / dt
    assert np.abs(np.diff(v)).max() < 0.5


def test_run_has_ballistic_flights(robot):
    clip, meta = _clip(robot, "run", seed=1, seconds=4.0)
    fl = meta["flight"]
    inner = np.where(fl[1:-1] & fl[:-2] & fl[2:])[0] + 1
    assert len(inner) > 0
    z = clip.root_pos[:, 2]
    assert np.allclose(z[inner + 1] - 2 * z[inner] + z[inner - 1], -G / clip.fps**2, atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1])
def test_wave_side_words(robot, seed):
    clip, meta = _clip(robot, "wave", seed=seed, seconds=3.0)
    side = meta["params"][0]["side"]
    left = np.ptp(clip.dof_pos[:, 15:22], axis=0).sum()
    right = np.ptp(clip.dof_pos[:, 22:29], axis=0).sum()
    assert (right > left) == (side == "right")
    assert all(side in c.text for c in clip.captions)
    assert all(("left" if side == "right" else "right") not in c.text for c in clip.captions)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_knee_raise_lifts_the_named_knee_on_one_stance_leg(robot, seed):
    """knee_raise: the named knee rises ≥ 0.15 m, its foot leaves the floor, the other foot stays planted."""
    clip, meta = _clip(robot, "knee_raise", seed=seed, seconds=4.0)
    side = meta["params"][0]["side"]
    up, stance = (0, 1) if side == "left" else (1, 0)
    kin = forward_kinematics(robot, clip.qpos)
    knees = [robot.body_id(n) for n in ("left_knee_link", "right_knee_link")]
    rise = kin.xpos[:, knees, 2] - kin.xpos[0, knees, 2]
    assert rise[:, up].max() > 0.15 and rise[:, stance].max() < 0.05
    assert meta["contact"][:, stance].all() and not meta["contact"][:, up].all()
    # one leg only while the pelvis is fully over the stance foot (the weight shift ramps in and out around it)
    off = ~meta["contact"][:, up]
    lateral = np.abs(clip.root_pos[:, 1] - clip.root_pos[0, 1])  # the clip is rotated: use the plan-frame shift
    assert off.any() and lateral[off].min() > 0.9 * lateral.max() - 1e-3
    err = _foot_errors(robot, clip, meta)
    assert err[:, stance].max() < 3e-3 and err[:, up].max() < 0.03
    assert all(side in c.text for c in clip.captions)
    assert all(("left" if side == "right" else "right") not in c.text for c in clip.captions)


def _foot_errors(robot, clip, meta):
    kin = forward_kinematics(robot, clip.qpos)
    bids = [robot.body_id(n) for n in ("left_ankle_roll_link", "right_ankle_roll_link")]
    return np.linalg.norm(kin.xpos[:, bids] - meta["foot_targets"], axis=-1)


def test_double_stance_reachable_every_family(robot):
    """Both feet planned on the floor ⇒ the leg IK meets both targets (regression: fast spins, 0.37)."""
    for k, fam in enumerate(sorted(FAMILIES)):
        seconds = max(FAMILIES[fam].min_seconds, 2.5)
        _, meta = generate_clip(fam, np.random.default_rng(k), robot, 50.0, seconds, "t")
        both = meta["contact"].all(axis=1)
        assert both.any(), fam
        assert meta["ik_residual"][both].max() < 5e-3, fam


@pytest.mark.parametrize("seed", [0, 1])
def test_spin_short_clip_reachable(robot, seed):
    _, meta = _clip(robot, "spin", seed=seed, seconds=FAMILIES["spin"].min_seconds)
    assert meta["ik_residual"].max() < 5e-3
    assert meta["params"][0]["turns"] >= 1.0


@pytest.mark.parametrize("family", ["run", "jog"])
def test_run_swing_feet_reachable(robot, family):
    for seed in (0, 4):
        clip, meta = _clip(robot, family, seed=seed, seconds=5.0)
        err = _foot_errors(robot, clip, meta)
        c = meta["contact"]
        assert err[~c].max() < 0.02, family
        assert err[c].max() < 3e-3, family  # stance: no out-of-reach touchdown / takeoff


@pytest.mark.parametrize(("lo", "hi"), [(1.0, 2.0), (8.0, 12.0)])
def test_short_and_long_durations(robot, tmp_path, lo, hi):
    fams = ["walk", "run", "spin", "step_over", "dance", ["jog", "turn"], "jump_forward", "kneel"]
    cfg = SynthConfig(num_clips=len(fams), min_seconds=lo, max_seconds=hi, seed=3, captions_per_clip=1)
    m = synthesize(cfg, robot, tmp_path / "lib", families=fams)
    assert m["num_clips"] == len(fams)
    assert m["max_double_stance_ik_residual"] < 5e-3
