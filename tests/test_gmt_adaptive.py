"""Error-driven adaptive sampling and freeze-and-drop (paper, GMT appendix; ``phygile.gmt.adaptive``): the score and
probability formulas on hand-made histories, the EMAs, exact group shares, freeze / thaw / drop decisions, resume
state, the env's episode hook and a killed-and-resumed training run with the sampler on."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from test_gmt_env import TINY, clips, train_files  # noqa: F401 (pytest fixtures)

from phygile.core.params import ParamsError
from phygile.gmt.adaptive import AdaptiveSampler, AdaptiveSamplingConfig, sampling_probs, sampling_scores
from phygile.gmt.motion_lib import UniformSampler
from phygile.gmt.train import GMTTrainConfig, train_gmt
from phygile.sim.randomization import DomainRandConfig

PAPER = AdaptiveSamplingConfig(enabled=True)


def _lib(lengths):
    return SimpleNamespace(lengths=torch.tensor(lengths, dtype=torch.long), num_clips=len(lengths), device="cpu")


def _paper_probs(r, w_base=None):
    """The appendix formula written out independently: (1 − ε)·softmax(log(r + ϵ)/T) + ε/N (× base, normalized)."""
    r = np.asarray(r, float)
    b = np.ones_like(r) if w_base is None else np.asarray(w_base, float)
    soft = b * np.exp(np.log(r + 1e-6) / 1.05)
    return 0.8 * soft / soft.sum() + 0.2 * b / b.sum()


def test_scores_and_probabilities_follow_the_appendix_formula():
    err = torch.tensor([0.03, 0.15, 0.6], dtype=torch.float64)
    p_succ = torch.tensor([0.9, 0.5, 0.0], dtype=torch.float64)
    seen = torch.ones(3, dtype=torch.bool)
    cfg = replace(PAPER, success_warmup_iterations=10)
    before = sampling_scores(err, p_succ, seen, cfg, iteration=9)
    after = sampling_scores(err, p_succ, seen, cfg, iteration=10)
    assert before.tolist() == pytest.approx([0.1, 0.5, 1.0])  # min(E / c, 1), w = 0 during the warm-up
    assert after.tolist() == pytest.approx([0.85 * 0.1 + 0.15 * 0.1, 0.85 * 0.5 + 0.15 * 0.5, 0.85 + 0.15])
    active = torch.ones(3, dtype=torch.bool)
    p = sampling_probs(after, torch.ones(3, dtype=torch.float64), active, cfg)
    assert p.tolist() == pytest.approx(_paper_probs(after.numpy()).tolist(), rel=1e-12)
    assert float(p.sum()) == pytest.approx(1.0) and float(p.min()) >= 0.2 / 3  # ε/N minimum coverage
    # with duration weighting each part is × the clip's length
    base = torch.tensor([10.0, 40.0, 20.0], dtype=torch.float64)
    pb = sampling_probs(after, base, active, cfg)
    assert pb.tolist() == pytest.approx(_paper_probs(after.numpy(), base.numpy()).tolist(), rel=1e-12)
    # inactive files get nothing; the rest still sums to 1
    off = sampling_probs(after, base, torch.tensor([True, False, True]), cfg)
    assert float(off[1]) == 0.0 and float(off.sum()) == pytest.approx(1.0)


def test_unseen_files_get_the_highest_seen_score():
    err = torch.tensor([0.06, 0.12, 0.0], dtype=torch.float64)
    seen = torch.tensor([True, True, False])
    r = sampling_scores(err, torch.zeros(3, dtype=torch.float64), seen, PAPER, 0)
    assert r.tolist() == pytest.approx([0.2, 0.4, 0.4])
    r0 = sampling_scores(err, torch.zeros(3, dtype=torch.float64), torch.zeros(3, dtype=torch.bool), PAPER, 0)
    assert r0.tolist() == [1.0, 1.0, 1.0]


def test_an_empty_history_samples_exactly_as_the_uniform_sampler():
    lib = _lib([11, 41, 21, 501])
    groups, shares = [0, 0, 0, 1], (0.75, 0.25)
    plain = UniformSampler(lib, by_duration=True)
    plain.set_group_shares(groups, shares)
    ada = AdaptiveSampler(lib, PAPER, steps_per_iteration=3, by_duration=True, groups=groups, shares=shares)
    assert torch.allclose(ada.probs, plain.probs, rtol=0, atol=1e-15)


def test_emas_of_error_and_success_per_iteration():
    ada = AdaptiveSampler(_lib([50, 50, 50]), PAPER, steps_per_iteration=2, by_duration=False)
    t = torch.tensor
    ada.observe(t([0, 0, 1]), t([0.1, 0.3, 0.2]), t([True, False, True]))
    assert ada.iteration == 0 and not bool(ada.seen.any())  # the iteration is not closed yet
    ada.observe(t([], dtype=torch.long), t([]), t([], dtype=torch.bool))
    assert ada.iteration == 1
    assert ada.error.tolist() == pytest.approx([0.2, 0.2, 0.0])  # the first observation sets E_i
    assert ada.success.tolist() == pytest.approx([0.4, 0.4, 0.0]) and ada.failure.tolist() == pytest.approx([0.4, 0, 0])
    assert ada.seen.tolist() == [True, True, False]
    ada.observe(t([0]), t([0.4]), t([False]))
    ada.observe(t([], dtype=torch.long), t([]), t([], dtype=torch.bool))
    assert float(ada.error[0]) == pytest.approx(0.75 * 0.2 + 0.25 * 0.4)   # α = 0.25
    assert float(ada.success[0]) == pytest.approx(0.6 * 0.4)                # β = 0.4, no success this time
    assert float(ada.failure[0]) == pytest.approx(0.6 * 0.4 + 0.4)
    assert float(ada.p_success[0]) == pytest.approx(0.24 / (0.24 + 0.64), rel=1e-5)
    assert float(ada.error[1]) == pytest.approx(0.2)  # not observed: unchanged
    # the hardest file is drawn most, the unseen one as the hardest seen so far
    p = ada.probs
    r = sampling_scores(ada.error, ada.p_success, ada.seen, PAPER, ada.iteration).numpy()
    assert p.tolist() == pytest.approx(_paper_probs(r).tolist(), rel=1e-12)
    assert float(p[0]) > float(p[1])


def test_the_standing_group_keeps_its_exact_share():
    ada = AdaptiveSampler(_lib([30, 90, 60, 500]), PAPER, steps_per_iteration=1, by_duration=True,
                          groups=[0, 0, 0, 1], shares=(0.75, 0.25))
    t = torch.tensor
    for _ in range(3):
        ada.observe(t([0, 1, 2, 3]), t([0.02, 0.2, 0.5, 0.9]), t([True, True, False, False]))
    p = ada.probs
    assert float(p[3]) == pytest.approx(0.25, abs=1e-12) and float(p[:3].sum()) == pytest.approx(0.75, abs=1e-12)
    assert float(ada.error[3]) == 0.0 and not bool(ada.seen[3])  # the standing reference is never scored
    assert float(p[2] / 60) > float(p[1] / 90) > float(p[0] / 30)  # per frame: harder files are drawn more


def _freezer(**kw):
    cfg = replace(PAPER, freeze=True, freeze_min_attempts=2, freeze_check_interval=1, freeze_iterations=2,
                  freezes_to_drop=2, freeze_error=0.1, freeze_success=0.15, **kw)
    return AdaptiveSampler(_lib([50, 50, 50]), cfg, steps_per_iteration=1, by_duration=False)


def test_freeze_thaw_and_drop_decisions():
    ada = _freezer()
    t = torch.tensor
    good, bad = (t([0, 0]), t([0.02, 0.03]), t([True, True])), (t([1, 1]), t([0.5, 0.4]), t([True, True]))

    def step(*eps):
        c = torch.cat([e[0] for e in eps]) if eps else t([], dtype=torch.long)
        er = torch.cat([e[1] for e in eps]) if eps else t([])
        ok = torch.cat([e[2] for e in eps]) if eps else t([], dtype=torch.bool)
        ada.observe(c, er, ok)

    step(good, bad)  # iteration 1: file 1 has E ≥ τ_err after n_min attempts → frozen for 2 iterations
    assert ada.frozen.tolist() == [False, True, False] and ada.freezes.tolist() == [0, 1, 0]
    assert float(ada.probs[1]) == 0.0 and float(ada.probs.sum()) == pytest.approx(1.0)
    assert int(ada.attempts[1]) == 0  # judged afresh after thawing
    step(good)  # iteration 2: still frozen
    assert ada.frozen.tolist() == [False, True, False]
    step(good)  # iteration 3: thawed (frozen at 1 for 2 iterations), too few new attempts to judge
    assert ada.frozen.tolist() == [False, False, False] and float(ada.probs[1]) > 0
    step(good, (t([1]), t([0.5]), t([False])))  # 1 new attempt < n_min: not judged
    assert not bool(ada.frozen[1])
    step(good, (t([1]), t([0.5]), t([False])))  # 2 attempts, still bad → second freeze = dropped
    assert ada.dropped.tolist() == [False, True, False] and not bool(ada.frozen[1])
    for _ in range(5):
        step(good)
    assert float(ada.probs[1]) == 0.0  # dropped for good
    # a file of low success (p̂ ≤ τ_succ) freezes even with a small error
    ada2 = _freezer()
    ada2.observe(t([2, 2]), t([0.01, 0.01]), t([False, False]))
    assert ada2.frozen.tolist() == [False, False, True]
    rep = ada.report(["a", "b", "c"])
    assert rep["dropped"] == ["b"] and rep["frozen"] == [] and rep["clips"][0]["clip_id"] == "b"
    assert {r["clip_id"] for r in rep["clips"]} == {"a", "b", "c"}
    with pytest.raises(ValueError, match="one per clip"):
        ada.report(["a"])


def test_a_check_never_freezes_the_last_active_file():
    ada = _freezer()
    t = torch.tensor
    ada.observe(t([0, 0, 1, 1, 2, 2]), t([0.5] * 6), t([False] * 6))
    assert int(ada.active.sum()) == 1 and int(ada.frozen.sum()) == 2
    assert float(ada.probs.sum()) == pytest.approx(1.0)


def test_state_dict_round_trip_continues_identically():
    t = torch.tensor
    hist = [(t([0, 1]), t([0.3, 0.05]), t([False, True])), (t([2]), t([0.2]), t([True])), (t([0]), t([0.4]), t([False]))]
    a, b = _freezer(), _freezer()
    for h in hist[:2]:
        a.observe(*h)
    b.load_state_dict(a.state_dict())
    assert torch.equal(a.probs, b.probs)
    a.observe(*hist[2])
    b.observe(*hist[2])
    assert torch.equal(a.probs, b.probs) and torch.equal(a.frozen_until, b.frozen_until)
    with pytest.raises(ValueError, match="'error'"):
        b.load_state_dict({**a.state_dict(), "error": torch.zeros(7)})


def test_params_are_validated_with_the_dotted_key():
    with pytest.raises(ParamsError, match=r"train_gmt\.adaptive_sampling\.temprature: unknown key"):
        GMTTrainConfig.from_params({"adaptive_sampling": {"temprature": 1.0}})
    with pytest.raises(ParamsError, match=r"train_gmt\.adaptive_sampling\.uniform_mix"):
        GMTTrainConfig.from_params({"adaptive_sampling": {"uniform_mix": 1.5}})
    cfg = GMTTrainConfig.from_params({"adaptive_sampling": {"enabled": True, "freeze_min_attempts": 40}})
    assert cfg.adaptive_sampling == AdaptiveSamplingConfig(enabled=True, freeze_min_attempts=40)
    with pytest.raises(ValueError, match="steps_per_iteration"):
        AdaptiveSampler(_lib([10]), PAPER, steps_per_iteration=0)


def test_the_env_reports_every_ended_episode_once_per_step(robot, clips):  # noqa: F811
    from phygile.gmt import GMTConfig
    from phygile.gmt.env import TrackingEnv
    from phygile.gmt.motion_lib import MotionLibrary

    lib = MotionLibrary(robot, clips)
    calls = []

    class Recording(UniformSampler):
        def observe(self, clip, error, success):
            calls.append((clip.clone(), error.clone(), success.clone()))

    env = TrackingEnv(robot, lib, GMTConfig(), 4, DomainRandConfig(enabled=False), sampler=Recording(lib), nthread=1)
    ended = successes = 0
    for _ in range(40):
        clip_before = env.clip.clone()
        _, _, dones, extras = env.step(torch.zeros(4, 29))
        c, e, s = calls[-1]
        assert torch.equal(c, clip_before[dones])  # the clip each ended episode tracked
        assert torch.equal(s, extras["time_outs"][dones])  # success = ended without a failure
        assert bool(((e >= 0) & torch.isfinite(e)).all())
        ended += int(dones.sum())
        successes += int(s.sum())
    assert len(calls) == 40 and ended > 0


def test_killed_and_resumed_run_with_adaptive_sampling_equals_uninterrupted(robot, train_files, tmp_path):  # noqa: F811
    from phygile.gmt import GMTConfig

    motions, difficulty, features = train_files
    ada = AdaptiveSamplingConfig(enabled=True, freeze=True, freeze_min_attempts=1, freeze_check_interval=1,
                                 freeze_iterations=1, freeze_error=0.01, success_warmup_iterations=1)
    run = replace(TINY, iterations=5, save_interval=2, num_envs=3, eval_steps=5, adaptive_sampling=ada)

    def train(out, iterations):
        return train_gmt(replace(run, iterations=iterations), GMTConfig(), DomainRandConfig(), robot, motions,
                         difficulty, out, features_dir=features)

    ref = train(tmp_path / "ref", 5)
    train(tmp_path / "run", 3)
    m = train(tmp_path / "run", 5)
    assert m["start_iteration"] == 3
    a = torch.load(tmp_path / "ref" / "policy.pt", weights_only=True)["actor_state_dict"]
    b = torch.load(tmp_path / "run" / "policy.pt", weights_only=True)["actor_state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert m["sampling"] == ref["sampling"] and m["sampling"]["iteration"] == 5
    assert {r["clip_id"] for r in m["sampling"]["hardest"]} == {"stand_0", "wave_0"}
    assert sum(r["freezes"] for r in m["sampling"]["hardest"]) > 0  # the tiny thresholds froze files
    plain = train_gmt(replace(run, iterations=1, adaptive_sampling=AdaptiveSamplingConfig()), GMTConfig(),
                      DomainRandConfig(), robot, motions, difficulty, tmp_path / "plain", features_dir=features)
    assert "sampling" not in plain
