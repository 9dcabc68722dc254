"""Stage I level curriculum (phygile.gmt.curriculum) and its wiring into train_gmt with the MoE actor."""

from __future__ import annotations

from dataclasses import replace

import pandas as pd
import pytest
import torch
from test_gmt_env import TINY, clips  # noqa: F401 (pytest fixture)

from phygile.core.params import ParamsError
from phygile.data.motion import write_motions
from phygile.gmt import GMTConfig
from phygile.gmt.adaptive import AdaptiveSampler, AdaptiveSamplingConfig
from phygile.gmt.curriculum import CurriculumConfig, LevelCurriculum, intro_ratio, pool_weights
from phygile.gmt.motion_lib import MotionLibrary
from phygile.gmt.train import NORMALIZER_WARMUP_ROLLOUTS, GMTTrainConfig, train_gmt
from phygile.sim.randomization import DomainRandConfig

CFG = CurriculumConfig(enabled=True, check_interval=10, min_iterations=30, max_iterations=100, min_improvement=0.03,
                       patience=2, intro_start=0.2, intro_iterations=40, intro_extra_iterations=20,
                       intro_extra_from_level=3, replay_share=0.3)


def test_gradual_introduction_ratio():
    assert intro_ratio(0, 2, CFG) == pytest.approx(0.2)
    assert intro_ratio(20, 2, CFG) == pytest.approx(0.6)
    assert intro_ratio(40, 2, CFG) == intro_ratio(500, 2, CFG) == 1.0
    assert intro_ratio(30, 3, CFG) == pytest.approx(0.2 + 30 / 60 * 0.8)  # + T_extra from level 3


def test_pool_weights_introduce_files_in_order_and_keep_the_replay_quota():
    levels = torch.tensor([1, 1, 2, 2, 2, 2, 2, 0, 3])
    rank = torch.tensor([0, 1, 0, 1, 2, 3, 4, 0, 0])
    base = torch.tensor([1.0, 1.0, 4.0, 4.0, 4.0, 4.0, 4.0, 9.0, 9.0])
    w = pool_weights(levels, rank, base, max_level=2, ratio=0.4, replay_share=0.3)
    assert (w[[5, 6, 7, 8]] == 0).all()  # not yet introduced, unlabeled, locked level
    assert (w[[2, 3, 4]] == 0).sum() == 1 and (w[[2, 3]] > 0).all()  # ⌈0.4 · 5⌉ = 2 files, by rank
    p = base * w
    assert float(p.sum()) == pytest.approx(1.0)
    assert float(p[:2].sum()) == pytest.approx(0.3)  # natural share 2 / 10 < quota 0.3
    w = pool_weights(levels, rank, base, max_level=2, ratio=1.0, replay_share=0.05)
    assert float((base * w)[:2].sum()) == pytest.approx(2 / 22)  # above the quota: the natural share
    w = pool_weights(levels, rank, base, max_level=1, ratio=0.5, replay_share=0.3)
    assert float((base * w)[0]) == pytest.approx(1.0) and float(w[1]) == 0  # first level: no replay part


def test_promotion_on_convergence_after_min_iterations_or_forced_at_max():
    cur = LevelCurriculum(torch.tensor([1, 1, 2, 4]), CFG)  # level 3 has no file: skipped
    assert cur.schedule == [1, 2, 4] and cur.level == 1

    def feed(err: float) -> None:
        cur.observe(torch.tensor([0, 1]), torch.tensor([err, err]), torch.tensor([True, True]))

    promoted = []
    for it, err in zip(range(10, 41, 10), (0.10, 0.099, 0.098, 0.097), strict=True):
        feed(err)
        promoted.append(cur.step(it))
    # evaluations at 10, 20, 30: 20 and 30 stall (< 3 %), patience 2 reached at 30 = min_iterations
    assert promoted == [False, False, True, False] and cur.level == 2
    assert cur.promotions[0]["iteration"] == 30 and cur.promotions[0]["forced"] is False
    # level 2 keeps improving by 10 % per check: promoted only at max_iterations (forced)
    err = 0.2
    for it in range(40, 131, 10):
        cur.observe(torch.tensor([2]), torch.tensor([err]), torch.tensor([True]))
        err *= 0.9
        if cur.step(it):
            break
    assert cur.level == 4 and cur.promotions[1]["iteration"] == 130 and cur.promotions[1]["forced"] is True
    assert cur.done and not cur.step(10_000)  # the last level stays


def test_episodes_of_other_levels_do_not_feed_the_check_and_state_round_trips():
    cur = LevelCurriculum(torch.tensor([1, 2]), CFG, seed=3)
    cur.observe(torch.tensor([1, 1]), torch.tensor([0.5, 0.5]), torch.tensor([False, False]))  # level 2: ignored
    cur.step(10)
    assert cur.previous is None
    cur.observe(torch.tensor([0]), torch.tensor([0.25]), torch.tensor([True]))
    cur.step(20)
    assert cur.previous == pytest.approx(0.25)
    back = LevelCurriculum(torch.tensor([1, 2]), CFG, seed=3)
    back.load_state_dict(cur.state_dict())
    assert back.state_dict() == cur.state_dict() and torch.equal(back.rank, cur.rank)


def test_curriculum_params_are_validated_with_their_dotted_key():
    with pytest.raises(ParamsError, match=r"train_gmt\.curriculum\.replay_share"):
        GMTTrainConfig.from_params({"curriculum": {"replay_share": 1.5}})
    with pytest.raises(ParamsError, match=r"train_gmt\.curriculum\.patiense: unknown key"):
        GMTTrainConfig.from_params({"curriculum": {"patiense": 2}})


def test_freeze_never_empties_a_level(robot, clips):  # noqa: F811
    lib = MotionLibrary(robot, [clips[0], clips[1], clips[0], clips[1]])
    cfg = AdaptiveSamplingConfig(enabled=True, freeze=True, freeze_error=0.1, freeze_min_attempts=1,
                                 freeze_check_interval=1, freeze_iterations=5)
    s = AdaptiveSampler(lib, cfg, 1, by_duration=False, strata=[1, 2, 2, 2])
    s.observe(torch.tensor([0, 1, 2, 3]), torch.tensor([0.5, 0.5, 0.5, 0.01]), torch.ones(4, dtype=torch.bool))
    assert s.frozen.tolist() == [False, True, True, False]  # level 1's only file kept; level 2's good file kept
    assert float(s.probs[0]) > 0


def test_adaptive_sampling_runs_inside_each_level_keeping_the_level_shares(robot, clips):  # noqa: F811
    lib = MotionLibrary(robot, [clips[0], clips[1], clips[0], clips[1]])
    s = AdaptiveSampler(lib, AdaptiveSamplingConfig(enabled=True, success_warmup_iterations=0), 1,
                        by_duration=False, strata=[1, 1, 2, 2])
    s.set_plain(torch.tensor([0.35, 0.35, 0.15, 0.15], dtype=torch.float64))  # level 1: 70 %, level 2: 30 %
    s.observe(torch.tensor([0, 1, 2, 3]), torch.tensor([0.3, 0.03, 0.3, 0.3]), torch.ones(4, dtype=torch.bool))
    p = s.probs
    assert float(p[:2].sum()) == pytest.approx(0.7) and float(p[2:].sum()) == pytest.approx(0.3)
    assert float(p[0]) > float(p[1])  # the harder file of level 1 is drawn more
    s.set_plain(torch.tensor([0.5, 0.5, 0.0, 0.0], dtype=torch.float64))  # level 2 out of the pool
    assert float(s.probs[2:].sum()) == 0.0 and not s.active[2:].any()


def write_level_files(d, clips, suffix: str, second_split: str):  # noqa: F811
    """motions / difficulty / features files of the two clips (levels 1, 2; train) and their copies ``<id><suffix>``
    (the same levels, split ``second_split``)."""
    motions, difficulty, features = d / "motions.parquet", d / "difficulty.parquet", d / "features"
    more = [replace(c, clip_id=f"{c.clip_id}{suffix}") for c in clips]
    write_motions(motions, [*clips, *more])
    ids = [c.clip_id for c in [*clips, *more]]
    levels = {"stand": 1, "wave": 2}
    pd.DataFrame({"clip_id": ids, "level": [levels[i.split("_")[0]] for i in ids],
                  "excluded": [False] * len(ids)}).to_parquet(difficulty)
    features.mkdir()
    pd.DataFrame({"clip_id": ids, "split": ["train"] * len(clips) + [second_split] * len(more)}).to_parquet(
        features / "clips.parquet")
    return motions, difficulty, features


@pytest.fixture(scope="module")
def level_files(clips, tmp_path_factory):  # noqa: F811
    return write_level_files(tmp_path_factory.mktemp("curriculum_data"), clips, "_b", "train")


MOE = replace(TINY, levels=(1, 2), save_interval=2, eval_steps=4, actor_class="phygile.gmt.moe:MoEModel",
              actor_kwargs={"num_experts": 2, "top_k": 1, "refresh_steps": 3, "latent_dim": 8,
                            "encoder_channels": 8, "gate_hidden_dims": [8], "ce_weight": 0.1},
              curriculum=CurriculumConfig(enabled=True, check_interval=1, min_iterations=1, max_iterations=2,
                                          patience=1, intro_iterations=2))


def _run(robot, files, out, iterations):
    motions, difficulty, features = files
    return train_gmt(replace(MOE, iterations=iterations), GMTConfig(), DomainRandConfig(), robot, motions,
                     difficulty, out, features_dir=features)


def test_stage_one_promotes_unlocks_the_next_expert_and_resumes_exactly(robot, level_files, tmp_path):
    ref = _run(robot, level_files, tmp_path / "ref", 5)
    assert ref["curriculum"]["schedule"] == [1, 2] and ref["curriculum"]["level"] == 2
    shares = [ref["last"][f"Routing/expert_{j}"] for j in range(2)]  # the routing curves (dvclive)
    assert sum(shares) == pytest.approx(1.0) and min(shares) >= 0
    assert ref["curriculum"]["promotions"][0]["iteration"] == 2  # forced at max_iterations
    pol = torch.load(tmp_path / "ref" / "policy.pt", weights_only=True)
    assert int(pol["actor_state_dict"]["active"]) == 2 and int(pol["actor_state_dict"]["max_level"]) == 2
    _run(robot, level_files, tmp_path / "run", 3)  # stopped after iteration 2 (checkpoint model_2)
    m = _run(robot, level_files, tmp_path / "run", 5)
    assert m["start_iteration"] == 3
    a = torch.load(tmp_path / "ref" / "policy.pt", weights_only=True)["actor_state_dict"]
    b = torch.load(tmp_path / "run" / "policy.pt", weights_only=True)["actor_state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert m["curriculum"] == ref["curriculum"] and m["trained"] == ref["trained"]


def test_a_run_resumed_at_its_end_reports_what_it_ended_with(robot, level_files, tmp_path):
    """Nothing left to train (a DVC stage rerun, or Stage II of a variant without one): the sampler's pool, the
    curriculum, the routing and the evaluation are those the run ended with."""
    slow = replace(MOE.curriculum, min_iterations=50, max_iterations=50)  # level 2 still locked at the end
    cfg = replace(MOE, iterations=2, curriculum=slow, adaptive_sampling=AdaptiveSamplingConfig(enabled=True))
    motions, difficulty, features = level_files

    def run():
        return train_gmt(cfg, GMTConfig(), DomainRandConfig(), robot, motions, difficulty, tmp_path / "r",
                         features_dir=features)

    end, again = run(), run()
    assert again["iterations_run"] == 0 and end["curriculum"]["level"] == 1
    assert {r["clip_id"]: r["prob"] for r in end["sampling"]["hardest"]}["wave_0_b"] == 0.0  # not in the pool
    for key in ("sampling", "curriculum", "routing", "trained"):
        assert again[key] == end[key], key


def test_stage_two_splits_the_run_and_releases_every_expert(robot, level_files, tmp_path):
    from phygile.gmt.curriculum import PostTrainingConfig
    from phygile.gmt.train import stage2_start, stage_chunks

    cfg = replace(MOE, iterations=7, post_training=PostTrainingConfig(start_iteration=4, balance_weight=0.01))
    assert stage2_start(cfg) == 4
    assert stage_chunks(cfg, 0) == [(0, 1), (1, 2), (3, 1), (4, 1), (5, 2)]  # checkpoints every 2, split at 4
    long = replace(cfg, iterations=10, curriculum=replace(cfg.curriculum, check_interval=4), save_interval=4)
    assert stage_chunks(long, 0) == [(0, 1), (1, 3), (4, 1), (5, 4), (9, 1)]  # split at 4
    assert stage_chunks(replace(cfg, iterations=3), 0) == [(0, 1), (1, 2)]  # ends before Stage II
    assert stage_chunks(replace(MOE, iterations=5), 0) == [(0, 1), (1, 2), (3, 2)]  # no Stage II: the checkpoints
    motions, difficulty, features = level_files
    m = train_gmt(cfg, GMTConfig(), DomainRandConfig(), robot, motions, difficulty, tmp_path / "s2",
                  features_dir=features)
    assert m["post_training_from"] == 4
    sd = torch.load(tmp_path / "s2" / "policy.pt", weights_only=True)["actor_state_dict"]
    assert int(sd["active"]) == 2 and int(sd["max_level"]) == 0  # masks and hard routing off
    util = m["routing"]["utilization"]
    assert set(util) == {"1", "2"} and all(sum(v) == pytest.approx(1.0, abs=1e-3) for v in util.values())


def test_stage_one_keeps_the_observation_statistics_of_every_training_file(robot, level_files, tmp_path):
    """The normalizers learn from NORMALIZER_WARMUP_ROLLOUTS rollouts' worth of steps over all files, then from no
    rollout drawn while a level is still locked; without the curriculum they learn from every rollout as before."""
    motions, difficulty, features = level_files
    slow = CurriculumConfig(enabled=True, check_interval=1, min_iterations=50, max_iterations=50, patience=1)
    cfg = replace(TINY, levels=(1, 2), iterations=3, save_interval=3, curriculum=slow)
    per_rollout = cfg.num_envs * cfg.num_steps_per_env

    def count(c, name):
        train_gmt(c, GMTConfig(), DomainRandConfig(), robot, motions, difficulty, tmp_path / name,
                  features_dir=features)
        return int(torch.load(tmp_path / name / "policy.pt", weights_only=True)["actor_state_dict"][
            "obs_normalizer.count"])

    assert count(cfg, "stage1") == NORMALIZER_WARMUP_ROLLOUTS * per_rollout  # frozen: level 2 still locked
    fast = replace(slow, min_iterations=1, max_iterations=1)  # level 2 (the last) unlocked after iteration 0:
    # the updates after rollouts 1 and 2 learn from them (all files), the one after rollout 0 (level 1) does not
    assert count(replace(cfg, curriculum=fast), "unlocked") == (NORMALIZER_WARMUP_ROLLOUTS + 2) * per_rollout
    assert count(replace(cfg, curriculum=CurriculumConfig()), "plain") == 3 * per_rollout  # no curriculum
