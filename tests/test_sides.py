"""Side canonicalization (phygile.gen.sides): caption rules, training pools, exact mirroring at inference."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from phygile.features.layout import DIM, NORMALIZED_BLOCKS, SLICES
from phygile.features.mirror import mirror_features
from phygile.features.stats import FeatureStats
from phygile.gen import GenConfig, Generator
from phygile.gen.data import caption_pools
from phygile.gen.inference import TextToMotion
from phygile.gen.sides import canonical, named_sides, needs_mirror
from phygile.gen.train import TrainConfig, save_generator


@pytest.mark.parametrize(("text", "expected"), [
    ("a person kicks with the right leg", ("a person kicks with the left leg", True)),
    ("Someone turns Right", ("Someone turns Left", True)),
    ("a person spins clockwise", ("a person spins counterclockwise", True)),
    ("a person waves the left hand", ("a person waves the left hand", False)),
    ("waves left hand, then right hand", ("waves left hand, then right hand", False)),  # both sides: as is
    ("a person jumps right away", ("a person jumps right away", False)),  # not a side
    ("all right, the man walks", ("all right, the man walks", False)),
    ("a person stands upright", ("a person stands upright", False)),
    ("spins counter-clockwise", ("spins counter-clockwise", False)),
])
def test_canonical(text, expected):
    assert canonical(text) == expected


def test_named_sides_and_needs_mirror():
    assert named_sides("turn leftwards") == (True, False)
    assert named_sides("walks rightward") == (False, True)
    assert needs_mirror("lifts the right knee") and not needs_mirror("lifts the knee")


def test_caption_pools_flip_flags():
    caps = ["kicks with the right leg", "a kick", "kicks with the left leg"]
    plain, mirrored = caption_pools(caps, True, side_canonical=True)
    assert plain == [("kicks with the left leg", True), ("a kick", False), ("kicks with the left leg", False)]
    # the ASFO mirror of the clip: a right-named caption became left (no flip), the left one right (flip back)
    assert mirrored == [("kicks with the left leg", False), ("a kick", False), ("kicks with the left leg", True)]
    off, off_m = caption_pools(caps, False, side_canonical=False)
    assert off == [(c, False) for c in caps] and off_m == []


@pytest.fixture(scope="module")
def t2m(tmp_path_factory) -> TextToMotion:
    out = tmp_path_factory.mktemp("gen")
    torch.manual_seed(0)
    cfg = GenConfig(d_model=32, n_layers=1, n_heads=4, ffn_dim=64, enc_dim=384, max_frames=64, moe_experts=2,
                    moe_hidden=16, diffusion_steps=20)
    model = Generator(cfg)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape) * 0.1)  # zero-initialised output layers would make the test trivial
    norm = np.concatenate([np.arange(DIM)[SLICES[b]] for b in NORMALIZED_BLOCKS])
    stats = FeatureStats(np.zeros(DIM), np.ones(DIM) * 0.5, norm)
    stats.save(out / "stats.json")
    save_generator(out, model, cfg, TrainConfig(side_canonical=True), out / "stats.json", 30.0)
    return TextToMotion(out)


def test_right_prompt_is_the_mirror_of_the_left_one(t2m):
    assert t2m.side_canonical
    right = t2m.generate(["a person kicks with the right leg"], 12, steps=4, seed=3)[0]
    left = t2m.generate(["a person kicks with the left leg"], 12, steps=4, seed=3)[0]
    assert np.allclose(right, mirror_features(left), atol=1e-5)
    plain = t2m.generate(["a person kicks with the right leg"], 12, steps=4, seed=3, side_canonical=False)[0]
    assert not np.allclose(plain, right, atol=1e-3)


def test_prefix_and_negative_are_mirrored_with_the_prompt(t2m):
    rng = np.random.default_rng(0)
    prefix = rng.normal(size=(3, DIM)).astype(np.float32)
    kw = dict(steps=4, seed=5, negative="walks to the left")
    right = t2m.generate(["turns right"], 10, prefix=prefix, **kw)[0]
    left = t2m.generate(["turns left"], 10, prefix=mirror_features(prefix), steps=4, seed=5,
                        negative="walks to the right")[0]
    assert np.allclose(right, mirror_features(left), atol=1e-5)
    assert np.allclose(right[:3], prefix, atol=1e-4)  # the known frames come back as given


def test_one_prefix_per_prompt(t2m):
    """Per-prompt prefixes (N, P, 262) and targets (N, 262): each prompt gets its own known frames back, a
    right-only prompt's mirrored and back; a shared prefix equals the same one given per prompt."""
    rng = np.random.default_rng(1)
    pre = rng.normal(size=(3, 4, DIM)).astype(np.float32)
    tgt = rng.normal(size=(3, DIM)).astype(np.float32)
    texts = ["a person waves", "a person kicks with the right leg", "a person jumps"]
    out = t2m.generate(texts, [10, 12, 8], steps=3, seed=2, prefix=pre, target_frame=tgt, batch_size=2)
    for f, p, t, n in zip(out, pre, tgt, [10, 12, 8], strict=True):
        assert f.shape == (n, DIM)
        assert np.allclose(f[:4], p, atol=1e-4) and np.allclose(f[-1], t, atol=1e-4)
    shared = t2m.generate(texts[:2], 10, steps=3, seed=2, prefix=pre[0])
    per = t2m.generate(texts[:2], 10, steps=3, seed=2, prefix=np.stack([pre[0], pre[0]]))
    assert all(np.array_equal(a, b) for a, b in zip(shared, per, strict=True))
    with pytest.raises(ValueError, match="per prompt"):
        t2m.generate(texts, 10, steps=2, prefix=pre[:2])
