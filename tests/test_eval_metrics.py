"""Evaluation: HumanML3D metrics, the 36-D robot representation, the contrastive evaluator and its training."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from phygile.core.rotations import quat_from_axis_angle, quat_mul, quat_yaw
from phygile.data.motion import Caption, MotionClip, write_motions
from phygile.eval.evaluator import Evaluator, EvaluatorConfig, info_nce, pad_batch, window_starts
from phygile.eval.metrics import (
    diversity,
    fid,
    joint_jitter,
    mean_std,
    mm_dist,
    multimodality,
    physical_metrics,
    r_precision,
)
from phygile.eval.representation import (
    REPR_DIM,
    representation_from_clip,
    representation_from_features,
    representation_to_qpos,
    robot_representation,
)
from phygile.eval.train_evaluator import TrainEvaluatorConfig, train_evaluator
from phygile.features import layout as L
from phygile.features.dataset import assign_split, write_feature_dataset
from phygile.features.extract import extract_features
from phygile.robot import G1
from phygile.robot.floor import floor_metrics

FPS = 30.0
Z = np.array([0.0, 0.0, 1.0])


def unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def make_clip(robot: G1, rng: np.random.Generator, seconds: float = 3.0, kind: str = "walk",
              clip_id: str = "c", captions: list[str] | None = None) -> MotionClip:
    """Smooth clip in a random world frame: walk (forward), turn (in place) or wave (right arm)."""
    t = np.arange(round(seconds * FPS)) / FPS
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    dof = np.tile((lo + hi) / 2 * 0.2, (t.size, 1)) + 0.05 * np.sin(2 * np.pi * 0.7 * t[:, None] + np.arange(29))
    psi0 = rng.uniform(-np.pi, np.pi)
    psi = psi0 + (1.2 * t if kind == "turn" else 0.15 * np.sin(0.9 * t))
    speed = 1.0 if kind == "walk" else 0.0
    step = np.stack([np.cos(psi), np.sin(psi)], -1) * speed / FPS
    xy = rng.uniform(-3, 3, 2) + np.cumsum(step, axis=0)
    if kind == "wave":
        dof[:, 22] = 1.0 * np.sin(2 * np.pi * 1.5 * t)  # right shoulder pitch
    z = 0.76 + 0.02 * np.sin(2 * np.pi * 1.8 * t)
    quat = quat_mul(quat_from_axis_angle(Z, psi), quat_from_axis_angle(np.array([0, 1.0, 0]), 0.1 * np.sin(3 * t)))
    caps = [Caption(c) for c in (captions or [])]
    return MotionClip(clip_id, FPS, np.concatenate([xy, z[:, None]], 1), quat, np.clip(dof, lo, hi), captions=caps)


# -- metrics -------------------------------------------------------------------------------------

def test_fid_identical_zero_and_mean_shift(rng: np.random.Generator) -> None:
    a = rng.standard_normal((4000, 8))
    assert abs(fid(a, a)) < 1e-6
    b = rng.standard_normal((4000, 8))
    mu = np.array([1.0, -2.0, 0.5, 0, 0, 0, 0, 0])
    base = fid(a, b)
    shifted = fid(a, b + mu)
    assert base < 0.05
    assert shifted == pytest.approx(mu @ mu, abs=0.15)
    assert fid(a, b + 2 * mu) > shifted > base
    with pytest.raises(ValueError):
        fid(a, b[:, :4])


def test_fid_singular_covariance_is_finite(rng: np.random.Generator) -> None:
    a = np.zeros((50, 6))
    a[:, 0] = rng.standard_normal(50)  # rank-1 covariance
    assert math.isfinite(fid(a, a + 0.1))


def test_r_precision_perfect_and_random(rng: np.random.Generator) -> None:
    e = unit(rng.standard_normal((320, 16)))
    perfect = r_precision(e, e.copy(), batch=32, rng=rng)
    assert perfect == {"top1": 1.0, "top2": 1.0, "top3": 1.0}
    t = unit(rng.standard_normal((32 * 200, 16)))
    m = unit(rng.standard_normal((32 * 200, 16)))
    res = r_precision(t, m, batch=32, top_k=(1, 2, 3), rng=rng)
    for k in (1, 2, 3):
        assert res[f"top{k}"] == pytest.approx(k / 32, abs=0.015)
    # a swapped pair inside the batch is a miss at top1
    worse = e.copy()
    worse[[0, 1]] = worse[[1, 0]]
    assert r_precision(e[:32], worse[:32], batch=32, rng=None)["top1"] == pytest.approx(30 / 32)
    with pytest.raises(ValueError):
        r_precision(e[:10], e[:10], batch=32)


def test_mm_dist_and_diversity(rng: np.random.Generator) -> None:
    e = rng.standard_normal((100, 8))
    assert mm_dist(e, e) == 0.0
    assert mm_dist(e, e + np.array([3.0, 4.0, 0, 0, 0, 0, 0, 0])) == pytest.approx(5.0)
    assert diversity(np.ones((500, 8)), rng=rng) == 0.0
    assert diversity(e, rng=rng) > 1.0
    two = np.array([[0.0, 0.0], [2.0, 0.0]])
    d = diversity(np.repeat(two, 200, axis=0), n_pairs=300, rng=rng)
    assert 0.8 < d < 1.2  # half the random pairs straddle the two points


def test_multimodality_constructed_groups(rng: np.random.Generator) -> None:
    const = [np.tile(rng.standard_normal(8), (30, 1)) for _ in range(5)]
    assert multimodality(const, rng=rng) == 0.0
    groups = [rng.standard_normal((30, 8)) for _ in range(20)]
    base = multimodality(groups, n_pairs=10, rng=np.random.default_rng(7))
    scaled = multimodality([3.0 * g for g in groups], n_pairs=10, rng=np.random.default_rng(7))
    assert scaled == pytest.approx(3.0 * base)
    # points spread wider around each text → larger multimodality; a shared offset does not matter
    shifted = multimodality([g + 10.0 for g in groups], n_pairs=10, rng=np.random.default_rng(7))
    assert shifted == pytest.approx(base)
    assert 3.0 < base < 5.0  # E|x − y| for x, y ~ N(0, I_8) is ≈ 3.9 (pairs i == i pull it down a little)
    with pytest.raises(ValueError):
        multimodality([np.zeros((1, 8))])


def test_mean_std() -> None:
    out = mean_std([{"fid": 1.0, "top1": 0.5}, {"fid": 3.0, "top1": 0.5}])
    assert out["fid"]["mean"] == 2.0
    assert out["fid"]["std"] == pytest.approx(math.sqrt(2.0))
    assert out["fid"]["conf95"] == pytest.approx(1.96 * 1.0 / math.sqrt(2))
    assert out["top1"]["std"] == 0.0 and out["top1"]["n"] == 2
    with pytest.raises(ValueError):
        mean_std([{"fid": 1.0}, {"top1": 1.0}])


def test_physical_metrics_mean_over_clips(robot: G1, rng: np.random.Generator) -> None:
    clips = [make_clip(robot, rng, 1.0, "walk"), make_clip(robot, rng, 0.5, "wave")]
    clips[1].root_pos[:, 2] += 0.2  # floating
    qpos = [representation_to_qpos(representation_from_clip(c)) for c in clips]
    out = physical_metrics(robot, qpos, FPS)
    rows = [floor_metrics(robot, q, FPS) for q in qpos]
    assert out["floating_mm"] == pytest.approx(np.mean([r.floating_mm for r in rows]))
    assert out["penetration_mm"] == pytest.approx(np.mean([r.penetration_mm for r in rows]))
    assert out["skating_ratio"] == pytest.approx(np.mean([r.skating_ratio for r in rows]))
    assert rows[1].floating_mm > rows[0].floating_mm + 150
    assert out["jitter"] == pytest.approx(np.mean([joint_jitter(q, FPS) for q in qpos]))


def test_joint_jitter_is_the_mean_joint_acceleration() -> None:
    T, fps = 40, 30.0
    q = np.zeros((T, 36))
    q[:, 3] = 1.0
    t = np.arange(T) / fps
    q[:, 7:] = 0.5 * 2.0 * t[:, None] ** 2  # every joint at a constant 2 rad/s²
    assert joint_jitter(q, fps) == pytest.approx(2.0, rel=1e-6)
    rattle = q.copy()
    rattle[1::2, 7:] += 0.01  # a 0.01 rad frame-to-frame rattle on top: |q̈| = |2 ± 18| rad/s², mean 18
    assert joint_jitter(rattle, fps) == pytest.approx(2 * 0.01 * fps**2, rel=1e-6)
    rattle[:, :7] += 1.0  # the root is not a joint
    assert joint_jitter(rattle, fps) == pytest.approx(joint_jitter(rattle - np.r_[np.ones(7), np.zeros(29)], fps))
    assert joint_jitter(q[:2], fps) == 0.0


# -- representation ------------------------------------------------------------------------------

def test_representation_canonical_and_invariant(robot: G1, rng: np.random.Generator) -> None:
    clip = make_clip(robot, rng, 2.0, "turn")
    rep = representation_from_clip(clip)
    assert rep.shape == (clip.num_frames, REPR_DIM) and rep.dtype == np.float32
    np.testing.assert_allclose(rep[0, :2], 0.0, atol=1e-6)
    assert abs(quat_yaw(rep[0, 3:7].astype(np.float64))) < 1e-5
    assert (rep[:, 3] >= 0).all()
    np.testing.assert_allclose(rep[:, 7:], clip.dof_pos, atol=1e-6)
    # a global yaw + translation of the input changes nothing; neither does flipping quaternion signs
    q = quat_from_axis_angle(Z, np.array(1.3))
    moved = robot_representation(
        clip.root_pos @ np.array([[np.cos(1.3), -np.sin(1.3), 0], [np.sin(1.3), np.cos(1.3), 0], [0, 0, 1]]).T
        + np.array([4.0, -2.0, 0.0]),
        -quat_mul(np.broadcast_to(q, clip.root_quat.shape), clip.root_quat), clip.dof_pos)
    np.testing.assert_allclose(moved, rep, atol=1e-5)


def test_representation_features_round_trip(robot: G1, rng: np.random.Generator) -> None:
    clip = make_clip(robot, rng, 3.0, "walk")
    feats = extract_features(robot, clip)
    assert feats.shape[1] == L.DIM
    via_feats = representation_from_features(robot, feats, FPS)
    via_clip = representation_from_clip(clip)
    assert np.abs(via_feats - via_clip).max() < 1e-3


# -- evaluator -----------------------------------------------------------------------------------

TINY = dict(d_model=32, n_layers=1, n_heads=2, ff_dim=64, text_hidden=64, d_emb=16, max_frames=30,
            window_stride=15, dropout=0.1)


def test_window_starts() -> None:
    assert window_starts(20, 30, 15) == [0]
    assert window_starts(30, 30, 15) == [0]
    assert window_starts(50, 30, 15) == [0, 15, 20]
    assert window_starts(60, 30, 15) == [0, 15, 30]


def test_evaluator_save_load_round_trip(tmp_path, rng: np.random.Generator) -> None:
    torch.manual_seed(0)
    model = Evaluator(EvaluatorConfig(**TINY))
    model.set_stats(rng.standard_normal(REPR_DIM), rng.uniform(0.5, 2.0, REPR_DIM), min_std=0.05)
    reps = [rng.standard_normal((n, REPR_DIM)).astype(np.float32) for n in (7, 30, 31, 95)]
    for r in reps:
        r[:, 3:7] = unit(r[:, 3:7])
    sent = unit(rng.standard_normal((3, 384))).astype(np.float32)
    m0, t0 = model.embed_motion(reps), model.embed_text(["a", "b", "c"], sentence_feats=sent)
    assert model.training  # embedding does not change the mode
    np.testing.assert_array_equal(m0, model.embed_motion(reps))  # deterministic despite dropout
    np.testing.assert_allclose(np.linalg.norm(m0, axis=1), 1.0, atol=1e-5)
    # batching / order does not matter
    np.testing.assert_allclose(model.embed_motion(reps[::-1])[::-1], m0, atol=1e-5)
    np.testing.assert_allclose(model.embed_motion(reps, batch_size=1), m0, atol=1e-5)

    model.save(tmp_path / "evaluator.pt", meta={"note": "x"})
    loaded = Evaluator.load(tmp_path / "evaluator.pt")
    assert not loaded.training and loaded.meta == {"note": "x"}
    np.testing.assert_array_equal(loaded.embed_motion(reps), m0)
    np.testing.assert_array_equal(loaded.embed_text(["a", "b", "c"], sentence_feats=sent), t0)
    emb = loaded.embed_text(["a person walks forward", "a person waves"])  # real frozen MiniLM path
    assert emb.shape == (2, 16)
    np.testing.assert_array_equal(emb, Evaluator.load(tmp_path / "evaluator.pt").embed_text(
        ["a person walks forward", "a person waves"]))

    (tmp_path / "evaluator.pt").write_bytes((tmp_path / "evaluator.pt").read_bytes() + b"\0")
    with pytest.raises(ValueError, match="sha256"):
        Evaluator.load(tmp_path / "evaluator.pt")


def test_info_nce_masks_false_negatives() -> None:
    m = torch.nn.functional.normalize(torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.7, 0.7]]), dim=-1)
    t = m[[0, 1, 1]]  # texts 1 and 2 identical
    same = torch.tensor([[1, 0, 0], [0, 1, 1], [0, 1, 1]], dtype=torch.bool)
    masked = info_nce(m, t, 0.1, same)
    plain = info_nce(m, t, 0.1)
    assert masked < plain
    # manual: the identical-text column is dropped from each row's denominator
    logits = m @ t.T / 0.1
    keep = ~same | torch.eye(3, dtype=torch.bool)
    lm = -(torch.log_softmax(logits.masked_fill(~keep, -torch.inf), 1).diagonal().mean())
    lt = -(torch.log_softmax(logits.T.masked_fill(~keep, -torch.inf), 1).diagonal().mean())
    assert masked == pytest.approx(float(0.5 * (lm + lt)), rel=1e-5)


def test_info_nce_decreases_on_tiny_task(rng: np.random.Generator) -> None:
    torch.manual_seed(0)
    model = Evaluator(EvaluatorConfig(**TINY | {"dropout": 0.0, "text_dropout": 0.0}))
    t = np.arange(30) / FPS
    a = np.zeros((30, REPR_DIM), np.float32)
    a[:, 3] = 1.0
    b = a.copy()
    b[:, 0] = t  # moves forward
    b[:, 7:] = np.sin(6 * t)[:, None]
    model.set_stats(np.concatenate([a, b]).mean(0), np.concatenate([a, b]).std(0), min_std=0.05)
    x, mask = pad_batch([a, b], 30)
    sent = torch.from_numpy(unit(rng.standard_normal((2, 384))).astype(np.float32))
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(15):
        loss = info_nce(model.motion(x, mask), model.text(sent), 0.1)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.2 * losses[0]
    sim = model.embed_motion([a, b]) @ model.embed_text(["a", "b"], sentence_feats=sent.numpy()).T
    assert sim[0, 0] > sim[0, 1] and sim[1, 1] > sim[1, 0]


def test_std_floor_keeps_an_unmoved_joint_from_dominating() -> None:
    """A joint the training motions never move, offset by 0.03 rad (execution error): with the 0.05 input-std
    floor the embedding moves less than between two different motions; with the old 1e-3 floor (σ of an
    unmoved joint ≈ 0.002 in the library) the offset moved it twice as far as a different motion did."""
    t = np.arange(60) / FPS
    a = np.zeros((60, REPR_DIM), np.float32)
    a[:, 3] = 1.0
    a[:, 7:19] = 0.3 * np.sin(4 * t)[:, None]
    b = a.copy()
    b[:, 0] = 0.5 * t
    b[:, 7:19] = 0.3 * np.cos(3 * t)[:, None]
    off = a.copy()
    off[:, 30] += 0.03
    x = np.concatenate([a, b])
    dist = {}
    for floor in (1e-3, 0.05):
        torch.manual_seed(0)
        model = Evaluator(EvaluatorConfig(**TINY))
        model.set_stats(x.mean(0), x.std(0), min_std=floor)
        assert float(model.motion.std[30]) == pytest.approx(floor)
        e = model.embed_motion([a, b, off])
        dist[floor] = (float(np.linalg.norm(e[0] - e[2])), float(np.linalg.norm(e[0] - e[1])))
    assert dist[0.05][0] < 0.7 * dist[0.05][1]  # (untrained weights: the normalization alone)
    assert dist[1e-3][0] > 1.5 * dist[1e-3][1]
    with pytest.raises(ValueError, match="min_std"):
        TrainEvaluatorConfig.from_params({"min_std": 0.0})


# -- training stage ------------------------------------------------------------------------------

KIND_CAPTIONS = {"walk": ["a person walks forward", "someone walks ahead"],
                 "turn": ["a person turns around in place", "someone spins on the spot"],
                 "wave": ["a person waves the right hand", "someone waves"]}


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory) -> tuple:
    robot = G1()
    rng = np.random.default_rng(5)
    root = tmp_path_factory.mktemp("evaldata")
    clips = []
    for i in range(18):
        kind = list(KIND_CAPTIONS)[i % 3]
        clips.append(make_clip(robot, rng, rng.uniform(1.2, 2.0), kind, f"clip{i:02d}", KIND_CAPTIONS[kind]))
    clips.append(MotionClip("nocap", FPS, clips[0].root_pos, clips[0].root_quat, clips[0].dof_pos))
    write_motions(root / "motions.parquet", clips)
    feats = {c.clip_id: np.zeros((c.num_frames, L.DIM), np.float32) for c in clips}  # only the split is read
    write_feature_dataset(root / "features", feats)
    splits = [assign_split(c.clip_id) for c in clips]
    assert splits.count("train") >= 4
    return root / "motions.parquet", root / "features"


def tiny_train_cfg(**kw) -> TrainEvaluatorConfig:
    return TrainEvaluatorConfig(model=EvaluatorConfig(**TINY), steps=6, batch_size=4, warmup_steps=2,
                                min_frames=20, ckpt_every=2, log_every=2, eval_repeats=2, **kw)


def test_train_resume_matches_uninterrupted(tmp_path, tiny_dataset) -> None:
    motions, features = tiny_dataset
    full = train_evaluator(tiny_train_cfg(), None, motions, features, tmp_path / "a", seed=3, progress=False)
    assert full["resumed_from"] == 0 and full["skipped_no_caption"] == 1
    assert 0.0 <= full["train"]["top1"] <= 1.0 and full["train"]["batch"] <= 32
    assert not (tmp_path / "a" / "ckpt.pt").exists()

    part = train_evaluator(tiny_train_cfg(), None, motions, features, tmp_path / "b", seed=3, progress=False,
                           max_steps=3)
    assert part["stopped_at"] == 3
    assert (tmp_path / "b" / "ckpt.pt").exists() and not (tmp_path / "b" / "evaluator.pt").exists()
    rest = train_evaluator(tiny_train_cfg(), None, motions, features, tmp_path / "b", seed=3, progress=False)
    assert rest["resumed_from"] == 3

    a = torch.load(tmp_path / "a" / "evaluator.pt", weights_only=True)
    b = torch.load(tmp_path / "b" / "evaluator.pt", weights_only=True)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert rest["train"] == full["train"]

    train_evaluator(tiny_train_cfg(), None, motions, features, tmp_path / "c", seed=4, progress=False)
    c = torch.load(tmp_path / "c" / "evaluator.pt", weights_only=True)
    assert not all(torch.equal(a[k], c[k]) for k in a)  # the seed matters

    train_evaluator(tiny_train_cfg(), None, motions, features, tmp_path / "d", seed=3, progress=False, max_steps=2)
    other = train_evaluator(tiny_train_cfg(), None, motions, features, tmp_path / "d", seed=4, progress=False)
    assert other["resumed_from"] == 0  # a checkpoint from another seed is ignored, not resumed
    d = torch.load(tmp_path / "d" / "evaluator.pt", weights_only=True)
    assert all(torch.equal(c[k], d[k]) for k in c)


def test_train_config_from_params() -> None:
    cfg = TrainEvaluatorConfig.from_params({"steps": 10, "model": {"d_model": 64, "n_heads": 4}})
    assert cfg.steps == 10 and cfg.model.d_model == 64
    with pytest.raises(KeyError, match="evaluator"):
        TrainEvaluatorConfig.from_params({"stepz": 10})
    with pytest.raises(KeyError, match=r"evaluator\.model"):
        TrainEvaluatorConfig.from_params({"model": {"width": 3}})
    with pytest.raises(ValueError):
        TrainEvaluatorConfig.from_params({"min_frames": 500})


# -- mutation-testing follow-ups (issue #18) ---------------------------------------------------------

def test_metric_input_errors_name_the_argument(rng: np.random.Generator) -> None:
    x = rng.standard_normal((10, 4))
    with pytest.raises(ValueError, match=r"^gt_emb must be \(N, D\)"):
        fid(x[0], x)
    with pytest.raises(ValueError, match=r"^gen_emb must be \(N, D\)"):
        fid(x, x[0])
    with pytest.raises(ValueError, match="at least 2 samples"):
        fid(x[:1], x)
    # two samples per set are enough: Σ = sample covariance (ddof 1) of two points, by hand
    a, b = np.array([[0.0, 0.0], [2.0, 0.0]]), np.array([[1.0, 1.0], [1.0, 3.0]])
    # μa = (1, 0), Σa = diag(2, 0); μb = (1, 2), Σb = diag(0, 2): FID = 4 + Tr(Σa + Σb − 2 (Σa Σb)^½) = 4 + 4 − 0
    assert fid(a, b) == pytest.approx(8.0, abs=1e-6)
    with pytest.raises(ValueError, match=r"^multimodality: no groups$"):
        multimodality([])
    with pytest.raises(ValueError, match=r"^multimodality: group 1 has 1 samples \(need >= 2\)$"):
        multimodality([x, x[:1]])
    with pytest.raises(ValueError, match=r"^physical_metrics: no clips$"):
        physical_metrics(G1(), [], FPS)


def test_multimodality_sampling(rng: np.random.Generator) -> None:
    # 12 samples, the first 10 identical: pairs drawn from all 12 reach the 2 far ones, pairs from the first
    # n_pairs = 10 only would give exactly 0
    g = np.zeros((12, 3))
    g[10:] = 100.0
    vals = [multimodality([g], n_pairs=10, rng=np.random.default_rng(s)) for s in range(5)]
    assert max(vals) > 10.0
    # as many samples as pairs: both draws are permutations (no replacement), so the one far point is drawn exactly
    # once per draw: 2 pairs at distance 100 of 10 (mean 20), or the far point paired with itself (0)
    ten = np.zeros((10, 2))
    ten[3] = [60.0, 80.0]
    perm = [multimodality([ten], n_pairs=10, rng=np.random.default_rng(s)) for s in range(8)]
    assert set(perm) <= {0.0, 20.0} and 20.0 in perm
    # fewer samples than pairs: drawn with replacement (3 samples, 10 pairs), and the result is the mean distance
    tri = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]])
    m = multimodality([tri], n_pairs=10, rng=np.random.default_rng(0))
    assert 0.0 < m < 5.0
    # the rng passed is the one used: same seed same value, another seed (almost surely) another value
    groups = [rng.standard_normal((30, 8)) for _ in range(3)]
    one = multimodality(groups, rng=np.random.default_rng(1))
    assert one == multimodality(groups, rng=np.random.default_rng(1))
    assert one != multimodality(groups, rng=np.random.default_rng(2))
    assert multimodality(groups) == multimodality(groups, rng=np.random.default_rng(0))  # None → default_rng(0)


def test_mean_std_single_run_and_keys() -> None:
    one = mean_std([{"fid": 2.5}])
    assert one == {"fid": {"mean": 2.5, "std": 0.0, "conf95": 0.0, "n": 1}}


def test_physical_metrics_passes_floor_options_on(robot: G1, rng: np.random.Generator) -> None:
    clip = make_clip(robot, rng, 0.5, "wave")
    clip.root_pos[:, 2] += 0.2  # floating, far beyond the default 5 mm tolerance (not beyond 1 m)
    q = [representation_to_qpos(representation_from_clip(clip))]
    tight, loose = physical_metrics(robot, q, FPS), physical_metrics(robot, q, FPS, float_tol=1.0)
    assert tight["num_clips"] == loose["num_clips"] == 1
    assert tight["floating_mm"] == pytest.approx(floor_metrics(robot, q[0], FPS).floating_mm)
    assert tight["floating_mm"] > 100.0 and loose["floating_mm"] == 0.0


def test_frechet_distance_numerical_branches(rng: np.random.Generator) -> None:
    from phygile.eval.metrics import frechet_distance

    # full-rank Σ1, rank-1 Σ2 = b bᵀ: sqrtm(Σ1 Σ2) comes back complex with ~1e-8 imaginary noise, dropped; by hand
    # Σ1 b bᵀ has the single nonzero eigenvalue bᵀ Σ1 b, so FID = ‖Δμ‖² + tr Σ1 + |b|² − 2 √(bᵀ Σ1 b)
    a = rng.standard_normal((3, 3))
    s1, b = a @ a.T, rng.standard_normal(3)
    mu1, mu2 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 2.0, 0.0])
    expect = 5.0 + np.trace(s1) + b @ b - 2 * math.sqrt(b @ s1 @ b)
    assert frechet_distance(mu1, s1, mu2, np.outer(b, b)) == pytest.approx(expect, rel=1e-6)
    # a product without a square root (nilpotent: not a covariance, but the documented fallback): ε = 1e-6 is
    # added to both diagonals; (N + εI)(1 + ε) has the double eigenvalue ε(1 + ε): FID = 2 − 4 √(ε(1 + ε))
    nil = np.array([[0.0, 1.0], [0.0, 0.0]])
    got = frechet_distance(np.zeros(2), nil, np.zeros(2), np.eye(2))
    assert got == pytest.approx(2.0 - 4.0 * math.sqrt(1e-6 * (1 + 1e-6)), rel=1e-4)
    with pytest.raises(ValueError, match=r"^emb_groups\[1\] must be \(N, D\)"):
        multimodality([np.zeros((3, 2)), np.zeros(3)])
