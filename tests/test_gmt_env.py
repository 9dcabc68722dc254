"""GMT tracking env (rsl-rl VecEnv) and PPO training entry point on tiny synthetic level-1 clips."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch
from tensordict import TensorDict

from phygile.core import rotations as R
from phygile.core.params import ParamsError
from phygile.data.motion import MotionClip, read_motions, write_motions
from phygile.data.synth.library import generate_clip
from phygile.gmt import GMTConfig, MotionLibrary, ref_to_sim_state
from phygile.gmt.env import TrackingEnv
from phygile.gmt.mdp import compute_rewards
from phygile.gmt.resume import latest_checkpoint
from phygile.gmt.train import (
    GMTTrainConfig,
    evaluate_policy,
    load_policy,
    runner_config,
    select_clip_ids,
    train_gmt,
)
from phygile.sim.randomization import DomainRandConfig

TRACKING = ("anchor_pos", "anchor_ori", "body_pos", "body_ori", "body_lin_vel", "body_ang_vel")


@pytest.fixture(scope="module")
def clips(robot) -> list[MotionClip]:
    rng = np.random.default_rng(7)
    stand, _ = generate_clip("stand", rng, robot, 30.0, 2.0, cid="stand_0")
    wave, _ = generate_clip("wave", rng, robot, 30.0, 3.0, cid="wave_0")
    return [stand, wave]


@pytest.fixture(scope="module")
def lib(robot, clips) -> MotionLibrary:
    return MotionLibrary(robot, clips)


@pytest.fixture(scope="module")
def cfg() -> GMTConfig:
    return GMTConfig()


def _env(robot, lib, cfg, n: int = 4, seed: int = 0, dr: DomainRandConfig | None = None) -> TrackingEnv:
    return TrackingEnv(robot, lib, cfg, n, dr or DomainRandConfig(), seed=seed, nthread=1)


def _hold_reference(env: TrackingEnv) -> torch.Tensor:
    """Actions whose PD targets are the reference joint positions of the next frame."""
    ref = env.motion_lib.frames(env.clip, env.frame + 1)
    return (ref.joint_pos - env.default_targets) / env.action_scale


def test_vec_env_interface_and_shapes(robot, lib, cfg):
    env = _env(robot, lib, cfg)
    assert env.num_envs == 4 and env.num_actions == 29 and env.max_episode_length == 500
    obs = env.get_observations()
    assert isinstance(obs, TensorDict)
    assert obs["policy"].shape == (4, 616) and obs["critic"].shape == (4, 748)
    assert obs["future"].shape == (4, 5, 65)
    obs, rew, dones, extras = env.step(torch.zeros(4, 29))
    assert obs["policy"].shape == (4, 616) and rew.shape == (4,) and dones.shape == (4,)
    assert extras["time_outs"].shape == (4,) and extras["time_outs"].dtype == torch.bool
    log = extras["log"]
    assert {f"Reward/{k}" for k in TRACKING} <= set(log)
    assert {"Metrics/mpjpe", "Metrics/diverged"} <= set(log)
    assert torch.isfinite(rew).all() and torch.isfinite(obs["policy"]).all()
    assert (env.episode_length_buf[~dones] == 1).all()


def test_reset_is_exactly_on_reference(robot, lib, cfg):
    env = _env(robot, lib, cfg, n=6, dr=DomainRandConfig(enabled=False))
    state, ref = env.sim.state(), env.reference()
    assert torch.allclose(state.qpos, ref_to_sim_state(ref).qpos, atol=1e-5)
    assert torch.allclose(state.body_pos, ref.body_pos, atol=1e-4)
    zero = torch.zeros(6, 29)
    _, terms = compute_rewards(state, ref, zero, zero, env.idx, cfg.rewards, env.dt)
    r = cfg.rewards
    best = r.anchor_pos_w + r.anchor_ori_w + r.body_pos_w + r.body_ori_w + r.body_lin_vel_w + r.body_ang_vel_w
    tracking = sum(terms[k] for k in TRACKING)
    assert torch.allclose(tracking, torch.full((6,), best), atol=1e-3)
    # holding the reference for one step keeps tracking close to perfect
    _, _, dones, extras = env.step(_hold_reference(env))
    assert not dones.any()
    assert float(extras["mpjpe"].max()) < 0.05
    assert sum(float(extras["log"][f"Reward/{k}"]) for k in TRACKING) > 0.8 * best


def test_reset_state_noise_starts_episodes_off_the_reference(robot, lib, cfg):
    noisy = DomainRandConfig(reset_pos=(0.05, 0.05, 0.01), reset_rpy=(0.1, 0.1, 0.2), reset_joint_pos=0.1)
    env = _env(robot, lib, cfg, n=6, dr=noisy)
    state, ref = env.sim.state(), ref_to_sim_state(env.reference())
    off = (state.qpos - ref.qpos).abs()
    assert float(off[:, :2].max()) <= 0.05 + 1e-6 and float(off[:, :2].max()) > 0.01
    assert 1e-3 < float(off[:, 7:].max()) <= 0.1 + 1e-6
    assert torch.allclose(env._reset_qpos.float(), state.qpos, atol=1e-6)  # the divergence fallback is that start


def test_fallen_robot_terminates(robot, lib, cfg):
    env = _env(robot, lib, cfg, dr=DomainRandConfig(enabled=False))
    state = env.sim.state()
    qpos, qvel = state.qpos.double().clone(), torch.zeros_like(state.qvel, dtype=torch.float64)
    lying = R.quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.pi / 2)
    qpos[1:, 2] = 0.15  # envs 1..3 lie on the ground, env 0 stays on the reference
    qpos[1:, 3:7] = torch.as_tensor(lying)
    env.sim.reset(torch.arange(1, 4), qpos[1:], qvel[1:])
    _, _, dones, extras = env.step(_hold_reference(env))
    assert dones.tolist() == [False, True, True, True]
    assert extras["terminated"][1:].all() and not extras["time_outs"].any()
    assert float(extras["log"]["Termination/root_z"]) == pytest.approx(0.75)
    assert (env.episode_length_buf[1:] == 0).all()  # reset by reference state initialization
    assert torch.allclose(env.sim.state().qpos[1:], ref_to_sim_state(env.reference()).qpos[1:], atol=1e-5)


def test_step_inside_and_outside_inference_mode(robot, lib, cfg):
    env = _env(robot, lib, cfg)
    with torch.inference_mode():
        for _ in range(3):
            env.step(torch.ones(4, 29))
    _, rew, _, _ = env.step(torch.zeros(4, 29))  # rsl-rl rollouts run in inference mode, evaluation may not
    env.reset_envs(torch.arange(4))
    assert torch.isfinite(rew).all() and (env.actions == 0).all()


def test_motion_end_is_a_time_out(robot, lib, cfg):
    env = _env(robot, lib, cfg, dr=DomainRandConfig(enabled=False))
    env.start_frame[:] = lib.lengths[env.clip] - 2  # one step before the clip's last frame
    _, _, dones, extras = env.step(torch.zeros(4, 29))
    assert extras["time_outs"].all() and dones.all() and not extras["terminated"].any()


def test_rewards_scaled_by_the_control_step(robot, lib, cfg):
    """``gmt.rewards.scale_by_dt`` (the CPU default): the same rollout earns dt × the unscaled reward, so returns stay
    inside PPO's absolute value-clip range; dt is the env's own control step, not a setting of its own."""
    scaled_cfg = replace(cfg, rewards=replace(cfg.rewards, scale_by_dt=True))
    plain, scaled = _env(robot, lib, cfg), _env(robot, lib, scaled_cfg)
    assert scaled.dt == pytest.approx(0.02)
    for _ in range(3):
        a = torch.full((4, 29), 0.3)
        _, r_plain, _, _ = plain.step(a)
        _, r_scaled, _, _ = scaled.step(a)
        torch.testing.assert_close(r_scaled, r_plain * scaled.dt)
    with pytest.raises(ParamsError, match=r"gmt\.rewards\.dt: unknown key"):  # dt is not a setting of its own
        GMTConfig.from_params({"rewards": {"scale_by_dt": True, "dt": 0.01}})


def test_same_seed_same_rollout(robot, lib, cfg):
    envs = [_env(robot, lib, cfg, seed=3) for _ in range(2)]
    other = _env(robot, lib, cfg, seed=4)
    assert not torch.equal(envs[0].get_observations()["policy"], other.get_observations()["policy"])
    gen = torch.Generator().manual_seed(0)
    acts = [torch.randn(4, 29, generator=gen) for _ in range(5)]
    runs = []
    for env in envs:
        runs.append([(o["policy"].clone(), o["critic"].clone(), r.clone(), d.clone())
                     for o, r, d, _ in (env.step(a) for a in acts)])
    for a, b in zip(*runs, strict=True):
        for x, y in zip(a, b, strict=True):
            assert torch.equal(x, y)


def test_runner_config_plugs_actor_class():
    cfg = GMTTrainConfig(actor_class="my.module:MoEActor", actor_kwargs={"num_experts": 3})
    rc = runner_config(cfg)
    assert rc["actor"]["class_name"] == "my.module:MoEActor" and rc["actor"]["num_experts"] == 3
    assert rc["actor"]["obs_normalization"] and rc["critic"]["obs_normalization"]
    a = rc["algorithm"]
    assert (a["learning_rate"], a["desired_kl"], a["entropy_coef"], a["schedule"]) == (1e-3, 0.01, 0.005, "adaptive")
    assert rc["num_steps_per_env"] == 24 and a["num_learning_epochs"] == 5 and a["num_mini_batches"] == 4
    assert GMTTrainConfig.from_params({"levels": [1]}).levels == (1,)
    with pytest.raises(KeyError):
        GMTTrainConfig.from_params({"nope": 1})


@pytest.fixture(scope="module")
def train_files(clips, tmp_path_factory):
    d = tmp_path_factory.mktemp("gmt_data")
    motions, difficulty, features = d / "motions.parquet", d / "difficulty.parquet", d / "features"
    hard = replace(clips[1], clip_id="hard_0")
    held = replace(clips[0], clip_id="stand_test")
    write_motions(motions, [*clips, hard, held])
    pd.DataFrame({"clip_id": ["stand_0", "wave_0", "hard_0", "stand_test"], "level": [1, 1, 11, 1],
                  "excluded": [False, False, True, False]}).to_parquet(difficulty)
    features.mkdir()
    pd.DataFrame({"clip_id": ["stand_0", "wave_0", "hard_0", "stand_test"],
                  "split": ["train", "train", "train", "test"]}).to_parquet(features / "clips.parquet")
    return motions, difficulty, features


TINY = GMTTrainConfig(num_envs=4, iterations=2, save_interval=1, num_steps_per_env=8, num_learning_epochs=1,
                      num_mini_batches=2, actor_hidden_dims=(32,), critic_hidden_dims=(32,), eval_steps=10, nthread=1)


def test_select_clip_ids(train_files):
    _motions, difficulty, features = train_files
    assert select_clip_ids(difficulty, (1, 2, 11), (11, 12)) == ["stand_0", "stand_test", "wave_0"]
    assert select_clip_ids(difficulty, (1, 2, 11), (11, 12), features, "train") == ["stand_0", "wave_0"]
    assert select_clip_ids(difficulty, None, (), features, "test") == ["stand_test"]
    assert select_clip_ids(difficulty, None, ()) == ["stand_0", "stand_test", "wave_0"]  # "excluded" never used


def test_train_writes_checkpoint_and_resumes(robot, train_files, cfg, tmp_path):
    motions, difficulty, features = train_files
    tc = TINY
    out, live = tmp_path / "run", tmp_path / "live"
    ck = out / "checkpoints"
    m1 = train_gmt(tc, cfg, DomainRandConfig(), robot, motions, difficulty, out, live_dir=live, features_dir=features)
    assert (m1["start_iteration"], m1["end_iteration"], m1["num_clips"]) == (0, 2, 2)
    assert latest_checkpoint(ck) == (ck / "model_1.pt", 1)
    assert {"episode_length_s", "mpjpe_m", "falls_per_s"} <= set(m1["baseline"])
    assert (m1["trained"]["steps"], m1["trained"]["num_envs"]) == (10.0, 4.0)
    assert "Metrics/mpjpe" in m1["last"] and "Reward/body_pos" in m1["last"]
    assert (live / "plots" / "metrics" / "Metrics" / "mpjpe.tsv").is_file()
    assert not (live / "plots" / "metrics" / "Perf").exists()  # wall-clock figures would make dvc.lock unstable
    actor, meta = load_policy(out / "policy.pt")
    assert meta["iteration"] == 1 and meta["clip_ids"] == ["stand_0", "wave_0"] and meta["action_scale"] == 0.25
    obs = TensorDict({"policy": torch.randn(3, 616), "critic": torch.randn(3, 748), "future": torch.randn(3, 5, 65)},
                     batch_size=[3])
    assert actor(obs).shape == (3, 29)
    # the saved policy is the evaluated one: rerunning the evaluation (same seed 0 + 10 000, same clips read back from
    # motions.parquet) reproduces the "trained" figures exactly, the 10-step MPJPE included
    lib = MotionLibrary(robot, read_motions(motions, meta["clip_ids"]), fps=cfg.motion.fps)
    eval_env = TrackingEnv(robot, lib, cfg, 4, DomainRandConfig(), seed=10_000, nthread=1)
    with torch.inference_mode():
        assert evaluate_policy(eval_env, actor, tc.eval_steps) == m1["trained"]

    # a longer target resumes from the last checkpoint
    m2 = train_gmt(replace(tc, iterations=3), cfg, DomainRandConfig(), robot, motions, difficulty, out, live_dir=live,
                   features_dir=features)
    assert (m2["start_iteration"], m2["end_iteration"], m2["iterations_run"]) == (2, 3, 1)
    assert latest_checkpoint(ck) == (ck / "model_2.pt", 2)
    assert torch.load(ck / "model_2.pt", weights_only=True)["iter"] == 2
    assert m2["baseline"] == m1["baseline"]  # seeded initialization + seeded evaluation env
    m3 = train_gmt(replace(tc, iterations=3), cfg, DomainRandConfig(), robot, motions, difficulty, out,
                   features_dir=features)
    assert m3["iterations_run"] == 0 and latest_checkpoint(ck) == (ck / "model_2.pt", 2)

    # a checkpoint cut short by a kill is skipped, the previous one resumes
    (ck / "model_2.pt").write_bytes(b"truncated")
    m4 = train_gmt(replace(tc, iterations=3), cfg, DomainRandConfig(), robot, motions, difficulty, out,
                   features_dir=features)
    assert (m4["start_iteration"], m4["iterations_run"]) == (2, 1)

    # other settings: the old checkpoints are dropped and training starts afresh
    m5 = train_gmt(replace(tc, iterations=1, learning_rate=5e-4), cfg, DomainRandConfig(), robot, motions, difficulty,
                   out, features_dir=features)
    assert (m5["start_iteration"], m5["iterations_run"]) == (0, 1)
    assert latest_checkpoint(ck) == (ck / "model_0.pt", 0)


def test_policy_file_is_checked(tmp_path):
    bad = tmp_path / "x.pt"
    torch.save({"format": "something else"}, bad)
    with pytest.raises(ValueError, match="not a phygile GMT policy"):
        load_policy(bad)


def _bent(obs: TensorDict) -> torch.Tensor:
    """A bad policy: every joint target 1 rad off the default pose."""
    return torch.full((obs.batch_size[0], 29), 4.0)


def test_sequential_sampler(lib):
    from phygile.gmt import SequentialSampler

    s = SequentialSampler(lib, [1, 0])
    clip, frame = s.sample(3)
    assert clip.tolist() == [1, 0, 1] and frame.tolist() == [0, 0, 0]
    assert s.sample(1)[0].tolist() == [0]
    with pytest.raises(ValueError):
        SequentialSampler(lib, [5])


def test_evaluate_tracking_and_mcap(robot, train_files, cfg, tmp_path):
    from phygile.gmt.evaluate import TrackingEvalConfig, evaluate_tracking, markdown_table, zero_action_policy
    from phygile.gmt.mcap_log import read_rollout, read_schemas

    motions, difficulty, features = train_files
    ec = TrackingEvalConfig(split="train", mcap_clips=1, max_envs=1, nthread=1)  # 2 clips in 2 batches of 1 env
    policies = {"bent": _bent, "zero_action": zero_action_policy}
    r = evaluate_tracking(ec, cfg, DomainRandConfig(), robot, policies, motions, difficulty, features, tmp_path / "roll")
    assert r["num_clips"] == 2 and [c["clip_id"] for c in r["clips"]] == ["stand_0", "wave_0"]
    # Regression values of this deterministic run (MuJoCo of requirements.lock, DR and noise off): neither policy
    # keeps the robot up; the bent one falls (pelvis) within 0.3 s, the zero-action one (PD on the knees-bent
    # default pose, not the clip's stand pose) loses the pelvis height on the stand clip and a foot on the wave clip.
    expect = {  # clip: (end, tracked_s, mpjpe (m), mpjae (rad))
        "bent": {"stand_0": ("root_z", 0.28, 0.177, 0.648), "wave_0": ("root_z", 0.30, 0.179, 0.652)},
        "zero_action": {"stand_0": ("root_z", 1.56, 0.153, 0.0731), "wave_0": ("ee_z", 0.72, 0.0505, 0.0634)},
    }
    seconds = {"stand_0": 2.0, "wave_0": 3.0}  # clip durations: tracked_fraction = tracked_s / duration
    for name in policies:
        o, rows = r[name]["overall"], r[name]["per_clip"]
        assert o["num_clips"] == 2 and set(r[name]["per_level"]) == {"1"}
        for cid, (end, tracked_s, err, ang) in expect[name].items():
            row = rows[cid]
            assert (row["end"], row["success"]) == (end, False), (name, cid, row)
            assert row["tracked_s"] == pytest.approx(tracked_s, abs=0.061), (name, cid, row)  # ± 3 control steps
            assert row["tracked_fraction"] == pytest.approx(row["tracked_s"] / seconds[cid])
            assert row["mpjpe"] == pytest.approx(err, rel=0.1) and row["mpjae"] == pytest.approx(ang, rel=0.1)
            assert row["mpjpe_local"] < row["mpjpe"]  # part of the error is the drift of the root
        assert o["success_rate"] == 0.0
        assert o["failures"] == {"root_z": 2 if name == "bent" else 1, "anchor_ori": 0,
                                 "ee_z": 0 if name == "bent" else 1, "diverged": 0}
        for k in ("mpjpe", "mpjpe_local", "mpjae", "mpjve", "tracked_fraction"):  # overall = mean over the clips
            assert o[k] == pytest.approx((rows["stand_0"][k] + rows["wave_0"][k]) / 2), k
        assert r[name]["per_level"]["1"] == o
        # each failure names its body and the side of the reference height it left by more than the threshold
        for row in rows.values():
            f = row["failure"]
            assert f["reason"] == row["end"] and abs(f["pelvis_height_offset_m"]) < 2.0
            if row["end"] == "root_z":
                assert f["body"] == "pelvis" and f["height_offset_m"] == f["pelvis_height_offset_m"]
                assert abs(f["height_offset_m"]) > cfg.terminations.root_z_threshold
            else:
                assert f["body"] in cfg.end_effectors and abs(f["height_offset_m"]) > cfg.terminations.ee_z_threshold
        keys = [f"{row['failure']['body']} {'below' if row['failure']['height_offset_m'] < 0 else 'above'}"
                for row in rows.values()]
        assert o["failure_bodies"] == {k: keys.count(k) for k in sorted(set(keys))}
        assert o["pelvis_height_offset_at_failure_m"] == pytest.approx(
            np.median([row["failure"]["pelvis_height_offset_m"] for row in rows.values()]))
    # a fall: the bent policy's pelvis ends below its reference
    assert r["bent"]["overall"]["failure_bodies"] == {"pelvis below": 2}
    # the metrics see a policy that bends every joint by 1 rad
    bent, zero = r["bent"]["overall"], r["zero_action"]["overall"]
    assert bent["mpjae"] > zero["mpjae"] + 0.2 and bent["tracked_fraction"] <= zero["tracked_fraction"]
    # deterministic
    r2 = evaluate_tracking(ec, cfg, DomainRandConfig(), robot, {"zero_action": zero_action_policy}, motions, difficulty,
                           features)
    assert r2["zero_action"] == r["zero_action"]
    # one MCAP file per policy with Foxglove schemas; the recorded clip's steps and its episode summary
    path = tmp_path / "roll" / "zero_action.mcap"
    schemas = read_schemas(path)
    assert schemas["/tf"][0] == "foxglove.FrameTransforms" and schemas["/skeleton"][0] == "foxglove.SceneUpdate"
    msgs = read_rollout(path)
    first = r["zero_action"]["per_clip"]["stand_0"]
    assert len(msgs["/tf"]) == round(first["tracked_s"] / 0.02)
    assert len(msgs["/episode_metrics"]) == 1
    assert msgs["/episode_metrics"][0]["metrics"]["mpjpe"] == pytest.approx(first["mpjpe"])
    assert {"body_pos", "anchor_pos"} <= set(msgs["/reward_terms"][0]["terms"])
    table = markdown_table(r, {"bent": "bent", "zero_action": "zero"})
    assert table.count("\n") == 2 + 2 * 2 + 5 and "| zero | 1 | 2 |" in table
    assert "* bent: 2 of 2 clips — pelvis below 2; pelvis -" in table  # the failure lines under the table


def test_action_scale(robot):
    from phygile.gmt.train import resolve_action_scale
    from phygile.robot.g1 import JOINT_NAMES

    assert resolve_action_scale(0.3, robot) == 0.3
    s = resolve_action_scale("effort", robot)
    kp, _ = robot.actuator_gains
    knee = list(JOINT_NAMES).index("left_knee_joint")
    assert s.shape == (29,) and s[knee] == pytest.approx(0.25 * 139.0 / kp[knee], rel=1e-5)
    with pytest.raises(ValueError, match="effort"):
        resolve_action_scale("big", robot)


def test_feedforward_policy_file_and_its_baselines(robot, train_files, cfg, tmp_path):
    """A policy trained with the dynamics feedforward records it; its evaluation runs the zero action both with
    the feedforward (its env) and as plain PD, and the feedforward alone holds the stand clip plain PD drops."""
    from phygile.gmt.evaluate import TrackingEvalConfig, evaluate_policy_file, load_eval_clips

    motions, difficulty, features = train_files
    tc = replace(TINY, iterations=1, feedforward="dynamics", action_origin="reference")
    train_gmt(tc, cfg, DomainRandConfig(), robot, motions, difficulty, tmp_path / "run", features_dir=features)
    _, meta = load_policy(tmp_path / "run" / "policy.pt")
    assert (meta["feedforward"], meta["action_origin"]) == ("dynamics", "reference")
    ec = TrackingEvalConfig(split="train", mcap_clips=0, max_envs=2, nthread=1)
    clips, levels = load_eval_clips(ec, motions, difficulty, features)
    _, per_clip, table = evaluate_policy_file(ec, cfg, DomainRandConfig(), robot, tmp_path / "run" / "policy.pt",
                                              clips, levels)
    assert set(per_clip) == {"clips", "trained", "zero_action", "zero_action_pd"}
    assert "| Zero action (plain PD) | all |" in table and "| Zero action (PD + dynamics feedforward) | all |" in table
    ff, plain = per_clip["zero_action"]["stand_0"], per_clip["zero_action_pd"]["stand_0"]
    assert ff["success"] and not plain["success"], (ff, plain)
