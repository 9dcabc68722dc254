"""Tracker training reliability: exact resume after a kill, checkpoints never lost, policy files checked."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from test_gmt_env import TINY, clips, train_files  # noqa: F401 (pytest fixtures)

from phygile.core.io import truncate_curves
from phygile.core.params import ParamsError
from phygile.gmt.curriculum import PostTrainingConfig
from phygile.gmt.policy import load_policy
from phygile.gmt.resume import chunks, clips_digest, continue_from, latest_checkpoint, resume_point, run_signature
from phygile.gmt.train import (
    GMTTrainConfig,
    save_policy,
    scaled_terminations,
    stage_one_config,
    termination_scale,
    train_gmt,
)
from phygile.sim.randomization import DomainRandConfig

RUN = replace(TINY, iterations=5, save_interval=2, num_envs=3, eval_steps=5)


def _train(robot, cfg, files, out: Path, live: Path | None, iterations: int,
           dr: DomainRandConfig | None = None) -> dict:
    motions, difficulty, features = files
    return train_gmt(replace(RUN, iterations=iterations), cfg, dr or DomainRandConfig(), robot, motions, difficulty,
                     out, live_dir=live, features_dir=features)


def _curves(live: Path) -> dict[str, str]:
    root = live / "plots" / "metrics"
    return {str(p.relative_to(root)): p.read_text() for p in sorted(root.rglob("*.tsv"))}


def test_chunks_end_on_checkpoint_iterations():
    assert chunks(0, 5, 2) == [(0, 1), (1, 2), (3, 2)]
    assert chunks(3, 5, 2) == [(3, 2)]
    assert chunks(0, 1, 50) == [(0, 1)]
    assert chunks(51, 120, 50) == [(51, 50), (101, 19)]
    assert chunks(5, 5, 2) == []


def test_run_signature_covers_what_shapes_a_run_but_not_its_length():
    from phygile.gmt import GMTConfig

    gmt, dr, ids = GMTConfig(), DomainRandConfig(), ["a", "b"]
    base = run_signature(RUN, gmt, dr, ids)
    assert run_signature(replace(RUN, iterations=99, quiet=not RUN.quiet), gmt, dr, ids) == base
    assert run_signature(replace(RUN, save_interval=RUN.save_interval + 1), gmt, dr, ids) != base  # episodes restart there
    assert run_signature(replace(RUN, seed=RUN.seed + 1), gmt, dr, ids) != base
    assert run_signature(RUN, gmt, dr, ["a"]) != base


def test_clips_digest_sees_a_change_of_content_under_the_same_ids():
    import numpy as np

    from phygile.data.motion import MotionClip

    def clip(shift: float) -> MotionClip:
        q = np.zeros((5, 4))
        q[:, 0] = 1.0
        return MotionClip("a", 50.0, np.zeros((5, 3)) + shift, q, np.zeros((5, 29)))

    assert clips_digest([clip(0.0)]) == clips_digest([clip(0.0)])
    assert clips_digest([clip(0.0)]) != clips_digest([clip(1e-9)])


def test_termination_curriculum_scales_every_failure_threshold_down_to_the_paper_values():
    from phygile.gmt import GMTConfig

    cfg = replace(RUN, termination_scale_start=2.0, termination_curriculum_iterations=100)
    assert [termination_scale(cfg, i) for i in (0, 50, 100, 400)] == [2.0, 1.5, 1.0, 1.0]
    assert termination_scale(RUN, 0) == 1.0  # off by default
    gmt = GMTConfig()
    t = scaled_terminations(gmt, 1.5).terminations
    base = gmt.terminations
    assert (t.root_z_threshold, t.ee_z_threshold, t.anchor_gravity_threshold) == pytest.approx(
        (1.5 * base.root_z_threshold, 1.5 * base.ee_z_threshold, 1.5 * base.anchor_gravity_threshold))
    assert t.episode_length_s == base.episode_length_s  # the time-out is not a failure threshold
    with pytest.raises(ParamsError, match="termination_scale_start"):
        GMTTrainConfig.from_params({"termination_scale_start": 0.5})


def test_mirror_clips_adds_each_train_clip_mirrored(robot, train_files, tmp_path):  # noqa: F811
    from phygile.gmt import GMTConfig

    motions, difficulty, features = train_files
    run = replace(RUN, iterations=1, eval_steps=2)
    plain = train_gmt(run, GMTConfig(), DomainRandConfig(), robot, motions, difficulty, tmp_path / "a",
                      features_dir=features)
    mirrored = train_gmt(replace(run, mirror_clips=True), GMTConfig(), DomainRandConfig(), robot, motions, difficulty,
                         tmp_path / "b", features_dir=features)
    assert mirrored["num_clips"] == 2 * plain["num_clips"]
    ids = load_policy(tmp_path / "b" / "policy.pt")[1]["clip_ids"]
    assert ids == load_policy(tmp_path / "a" / "policy.pt")[1]["clip_ids"]  # the source clips; mirrors are derived


def test_truncate_curves_drops_rows_after_the_checkpoint(tmp_path):
    f = tmp_path / "plots" / "metrics" / "Metrics" / "mpjpe.tsv"
    f.parent.mkdir(parents=True)
    f.write_text("step\tmpjpe\n0\t0.5\n1\t0.4\n2\t0.3\n3\t0.2\n")
    truncate_curves(tmp_path, 1)
    assert f.read_text() == "step\tmpjpe\n0\t0.5\n1\t0.4\n"


def test_killed_and_resumed_run_equals_uninterrupted(robot, train_files, tmp_path):  # noqa: F811
    from phygile.gmt import GMTConfig

    gmt = GMTConfig()
    dr = DomainRandConfig(reset_pos=(0.05, 0.05, 0.01), reset_joint_pos=0.1)  # its random stream resumes too
    ref_out, ref_live = tmp_path / "ref", tmp_path / "ref_live"
    m_ref = _train(robot, gmt, train_files, ref_out, ref_live, 5, dr)

    out, live = tmp_path / "run", tmp_path / "live"
    _train(robot, gmt, train_files, out, live, 3, dr)  # iterations 0..2: checkpoints model_0, model_2
    ck = out / "checkpoints"
    # what a kill during iteration 3 leaves: curve rows past the checkpoint and a checkpoint cut short
    for tsv in (live / "plots" / "metrics").rglob("*.tsv"):
        tsv.write_text(tsv.read_text() + "3\t123.0\n")
    (ck / "model_3.pt").write_bytes(b"cut short")
    m = _train(robot, gmt, train_files, out, live, 5, dr)

    assert m["start_iteration"] == 3 and m["iterations_run"] == 2
    assert (ck / "unreadable" / "model_3.pt").is_file()  # set aside, not deleted
    a = torch.load(ref_out / "policy.pt", weights_only=True)["actor_state_dict"]
    b = torch.load(out / "policy.pt", weights_only=True)["actor_state_dict"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert m["trained"] == m_ref["trained"]
    assert _curves(live) == _curves(ref_live)  # no duplicate or stale steps


def test_a_lowered_budget_ends_as_the_shorter_run(robot, train_files, tmp_path):  # noqa: F811
    """Lowering ``iterations`` after a longer run resumes inside the new budget (not from the longer run's end)."""
    from phygile.gmt import GMTConfig

    gmt = GMTConfig()
    m_ref = _train(robot, gmt, train_files, tmp_path / "ref", tmp_path / "ref_live", 4)  # model_0, _2, _3
    out, live = tmp_path / "run", tmp_path / "live"
    _train(robot, gmt, train_files, out, live, 5)  # model_0, _2, _4
    m = _train(robot, gmt, train_files, out, live, 4)
    assert (m["start_iteration"], m["iterations_run"]) == (3, 1)  # from model_2, not model_4
    ck = out / "checkpoints"
    assert [p.name for p in (ck / "past-budget-4").iterdir()] == ["model_4.pt"]  # kept, out of the way
    assert latest_checkpoint(ck)[1] == 3  # what finetune_gmt starts from
    a = torch.load(tmp_path / "ref" / "policy.pt", weights_only=True)["actor_state_dict"]
    b = torch.load(out / "policy.pt", weights_only=True)["actor_state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert m["trained"] == m_ref["trained"]
    assert _curves(live) == _curves(tmp_path / "ref_live")


def test_stage_one_signature_ignores_only_the_stage_two_settings():
    from phygile.gmt import GMTConfig

    gmt, dr, ids = GMTConfig(), DomainRandConfig(), ["a"]
    s2 = replace(RUN, post_training=PostTrainingConfig(start_iteration=3, balance_weight=0.05))
    one = run_signature(s2, gmt, dr, ids, stage_one=True)
    assert run_signature(RUN, gmt, dr, ids, stage_one=True) == one != run_signature(s2, gmt, dr, ids)
    assert run_signature(replace(s2, seed=1), gmt, dr, ids, stage_one=True) != one
    assert stage_one_config(s2).iterations == 3 and stage_one_config(RUN).iterations == RUN.iterations
    assert stage_one_config(replace(s2, iterations=2)).iterations == 2  # the run ends before Stage II


def _fake_checkpoints(ck: Path, iterations: list[int], signature: dict) -> None:
    ck.mkdir(parents=True, exist_ok=True)
    for it in iterations:
        torch.save({"iter": it, "infos": {"run": {}}}, ck / f"model_{it}.pt")
    (ck / "signature.json").write_text(json.dumps(signature))


def test_checkpoints_made_before_stage_two_serve_new_stage_two_settings(tmp_path):
    ck = tmp_path / "checkpoints"
    _fake_checkpoints(ck, [1, 3, 5, 7], {"signature": "old", "stage_one": "one", "stage_two_from": 5})
    state, it = resume_point(ck, "new", stage_one="one", stage_two_from=6)  # Stage II of the old run began at 5
    assert it == 3 and state["iter"] == 3
    assert sorted(p.name for p in (ck / "superseded-old").iterdir()) == ["model_5.pt", "model_7.pt"]  # kept
    assert json.loads((ck / "signature.json").read_text())["signature"] == "new"
    _fake_checkpoints(ck, [1, 3], {"signature": "new", "stage_one": "one", "stage_two_from": 6})
    assert resume_point(ck, "new2", stage_one="one", stage_two_from=2)[1] == 1  # a Stage II that starts earlier
    assert resume_point(ck, "other", stage_one="other-one", stage_two_from=None) is None  # other Stage I settings
    assert latest_checkpoint(ck) is None
    assert json.loads((ck / "signature.json").read_text()) == {"signature": "other"}  # no Stage II: as before
    _fake_checkpoints(ck, [4], {"signature": "old"})  # a folder of before this record: only a full match serves
    assert resume_point(ck, "new", stage_one="one", stage_two_from=None) is None


def test_stage_two_is_seeded_from_stage_one_and_reseeded_only_by_a_new_stage_one(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    _fake_checkpoints(one / "checkpoints", [1, 3], {"signature": "s"})
    (one / "live" / "plots").mkdir(parents=True)
    (one / "live" / "plots" / "a.tsv").write_text("step\ta\n0\t1\n")
    with pytest.raises(FileNotFoundError, match=r"must end with model_4\.pt \(its last checkpoint is model_3\.pt\)"):
        continue_from(one, two, 4)
    assert continue_from(one, two, 3, (one / "live", tmp_path / "curves")) is True
    assert sorted(p.name for p in (two / "checkpoints").iterdir()) == ["model_3.pt", "signature.json", "stage_one.json"]
    assert (tmp_path / "curves" / "plots" / "a.tsv").read_text() == "step\ta\n0\t1\n"
    torch.save({"iter": 5, "infos": {"run": {}}}, two / "checkpoints" / "model_5.pt")  # Stage II's own progress
    assert continue_from(one, two, 3) is False and (two / "checkpoints" / "model_5.pt").is_file()  # kept: resumes
    torch.save({"iter": 3, "infos": {"run": {}}, "new": True}, one / "checkpoints" / "model_3.pt")  # Stage I rerun
    assert continue_from(one, two, 3) is True
    aside = [p for p in (two / "checkpoints").iterdir() if p.name.startswith("superseded-stage-one-")]
    assert len(aside) == 1 and sorted(p.name for p in aside[0].iterdir()) == ["model_3.pt", "model_5.pt"]
    assert torch.load(two / "checkpoints" / "model_3.pt", weights_only=True)["new"] is True


def test_other_settings_set_old_checkpoints_aside(robot, train_files, tmp_path):  # noqa: F811
    from phygile.gmt import GMTConfig

    out = tmp_path / "run"
    _train(robot, GMTConfig(), train_files, out, None, 1)
    ck = out / "checkpoints"
    assert latest_checkpoint(ck) == (ck / "model_0.pt", 0)
    motions, difficulty, features = train_files
    train_gmt(replace(RUN, iterations=1, learning_rate=5e-4), GMTConfig(), DomainRandConfig(), robot, motions,
              difficulty, out, features_dir=features)
    aside = [p for p in ck.iterdir() if p.name.startswith("superseded-")]
    assert len(aside) == 1 and (aside[0] / "model_0.pt").is_file()  # kept, never deleted
    assert latest_checkpoint(ck) == (ck / "model_0.pt", 0)


def test_params_typo_fails_before_anything_is_touched():
    with pytest.raises(ParamsError, match=r"train_gmt\.learning_rate: expected a number.*1\.0e-3"):
        GMTTrainConfig.from_params({"learning_rate": "1e-3"})
    with pytest.raises(ParamsError, match=r"train_gmt\.iterations: must be >= 0"):
        GMTTrainConfig.from_params({"iterations": -5})
    with pytest.raises(ParamsError, match=r"train_gmt\.itrations: unknown key \(did you mean 'iterations'\?\)"):
        GMTTrainConfig.from_params({"itrations": 5})
    with pytest.raises(ParamsError, match=r"train_gmt\.schedule: must be one of"):
        GMTTrainConfig.from_params({"schedule": "cosine"})


def _policy_file(robot, tmp_path: Path, class_name: str) -> Path:
    from tensordict import TensorDict

    from phygile.gmt.train import runner_config

    rc = runner_config(TINY)
    obs = TensorDict({"policy": torch.zeros(1, 616), "critic": torch.zeros(1, 748)}, batch_size=[1])
    cls_actor = torch.nn.Linear(1, 1)
    path = tmp_path / "policy.pt"
    save_policy(path, cls_actor, TINY, obs, 0, 0.25)
    state = torch.load(path, weights_only=True)
    state["actor_cfg"] = {**rc["actor"], "class_name": class_name}
    torch.save(state, path)
    return path


def test_policy_file_cannot_choose_the_imported_code(robot, tmp_path):
    path = _policy_file(robot, tmp_path, "subprocess:Popen")
    with pytest.raises(ValueError, match="'subprocess:Popen' is not an allowed actor class"):
        load_policy(path)


def test_truncated_policy_file_names_the_path(robot, tmp_path):
    path = _policy_file(robot, tmp_path, "rsl_rl.models:MLPModel")
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match=rf"{path.name}: cannot read the policy file"):
        load_policy(path)


def test_stand_share_adds_the_standing_reference_to_training_only(robot, train_files, tmp_path,  # noqa: F811
                                                                   monkeypatch):
    import phygile.gmt.train as train_mod
    from phygile.gmt import GMTConfig
    from phygile.gmt.motion_lib import standing_clip

    motions, difficulty, features = train_files
    run = replace(RUN, iterations=1, eval_steps=2)
    plain = train_gmt(run, GMTConfig(), DomainRandConfig(), robot, motions, difficulty, tmp_path / "a",
                      features_dir=features)
    drawn = []  # (num_envs, P(standing reference)) of every env train_gmt builds
    env_cls = train_mod.TrackingEnv

    def recording_env(*args, sampler, **kw):
        drawn.append((args[3], float(sampler.probs[-1])))
        return env_cls(*args, sampler=sampler, **kw)

    monkeypatch.setattr(train_mod, "TrackingEnv", recording_env)
    stand = train_gmt(replace(run, stand_share=0.5, stand_s=2.0), GMTConfig(), DomainRandConfig(), robot, motions,
                      difficulty, tmp_path / "b", features_dir=features)
    assert stand["num_clips"] == plain["num_clips"] and stand["stand_share"] == 0.5
    assert drawn[0] == (RUN.num_envs, pytest.approx(0.5))  # the training env: half its episodes stand
    assert drawn[1:] and all(p == 0.0 for _, p in drawn[1:])  # the evaluation envs never draw it
    assert plain["baseline"] == stand["baseline"]  # the evaluation draws from the train clips only
    assert load_policy(tmp_path / "b" / "policy.pt")[1]["clip_ids"] == load_policy(tmp_path / "a" / "policy.pt")[1]["clip_ids"]
    c = standing_clip(robot, 2.0, 50.0, GMTConfig().default_dof(robot))
    assert c.num_frames == 101 and float(abs(c.dof_pos - c.dof_pos[0]).max()) == 0.0
    with pytest.raises(ParamsError, match=r"train_gmt\.stand_share"):
        GMTTrainConfig.from_params({"stand_share": 1.0})
