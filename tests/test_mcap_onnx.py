"""MCAP rollout logging (Foxglove schemas) and ONNX policy export (normalization baked in, parity)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch import nn

from phygile.core.rotations import mat_to_quat
from phygile.gmt.export import check_parity, export_policy_onnx, onnx_session
from phygile.gmt.mcap_log import RolloutWriter, read_rollout, read_schemas, summary
from phygile.robot.kinematics import forward_kinematics

OBS, ACT, HIDDEN = 616, 29, [256, 128]
STEPS = 4


@pytest.fixture(scope="module")
def fk_pose(robot):
    dof = robot.default_dof
    qpos = np.concatenate([[0.0, 0.0, 0.79, 1.0, 0.0, 0.0, 0.0], dof])[None]
    kin = forward_kinematics(robot, qpos)
    return kin.xpos[0], mat_to_quat(kin.xmat[0]), dof


@pytest.fixture(scope="module")
def rollout(tmp_path_factory, robot, fk_pose):
    pos, quat, dof = fk_pose
    path = tmp_path_factory.mktemp("mcap") / "rollout.mcap"
    with RolloutWriter(path, robot.body_names, parents=robot.model.body_parentid) as w:
        for k in range(STEPS):
            ref = pos + np.array([0.0, 0.5, 0.0])
            w.write_step(0.02 * k, pos, quat, ref, quat, dof, np.zeros_like(dof), {"track_pos": 0.5 + k, "alive": 1.0}, env_id=3)
        w.write_episode(0.02 * STEPS, {"success": 1.0, "mpjpe": 0.031, "bad": float("nan")})
    return path


def test_mcap_channels_and_counts(rollout, robot):
    assert len(robot.body_names) == 31
    s = summary(rollout)
    assert s["/tf"] == {"schema": "foxglove.FrameTransforms", "messages": STEPS}
    assert s["/skeleton"] == {"schema": "foxglove.SceneUpdate", "messages": STEPS}
    assert s["/joint_states"] == {"schema": "phygile.JointStates", "messages": STEPS}
    assert s["/reward_terms"]["messages"] == STEPS
    assert s["/episode_metrics"]["messages"] == 1
    for topic, (name, enc, text) in read_schemas(rollout).items():
        assert enc == "jsonschema", topic
        assert json.loads(text)["title"] == name


def test_mcap_content(rollout, robot, fk_pose):
    pos, quat, dof = fk_pose
    msgs = read_rollout(rollout)
    assert set(msgs) == {"/tf", "/skeleton", "/joint_states", "/reward_terms", "/episode_metrics"}
    tf = msgs["/tf"][2]["transforms"]
    assert len(tf) == 2 * 31
    i = robot.body_names.index("left_ankle_roll_link")
    t = tf[i]
    assert (t["parent_frame_id"], t["child_frame_id"]) == ("world", "robot/left_ankle_roll_link")
    assert [t["translation"][k] for k in "xyz"] == pytest.approx(pos[i].tolist(), abs=1e-12)
    assert [t["rotation"][k] for k in "wxyz"] == pytest.approx(quat[i].tolist(), abs=1e-12)
    assert t["timestamp"] == {"sec": 0, "nsec": 40_000_000}
    assert tf[31 + i]["child_frame_id"] == "ref/left_ankle_roll_link"
    assert tf[31 + i]["translation"]["y"] == pytest.approx(pos[i, 1] + 0.5)

    ents = [m["entities"] for m in msgs["/skeleton"]]
    assert all([e["id"] for e in es] == ["robot/skeleton", "ref/skeleton"] for es in ents)
    robot_ent, ref_ent = ents[0]
    assert len(robot_ent["spheres"]) == 31 and robot_ent["spheres"][0]["color"] != ref_ent["spheres"][0]["color"]
    line = robot_ent["lines"][0]
    assert line["type"] == 2 and len(line["points"]) == 2 * 29  # bones: 30 links minus pelvis-to-world
    js = msgs["/joint_states"][0]
    assert len(js["names"]) == len(js["positions"]) == 29 and js["positions"] == pytest.approx(dof.tolist())
    assert msgs["/reward_terms"][1] == {"timestamp": {"sec": 0, "nsec": 20_000_000}, "env_id": 3, "step": 1,
                                        "terms": {"track_pos": 1.5, "alive": 1.0}}
    assert msgs["/episode_metrics"][0]["metrics"] == {"success": 1.0, "mpjpe": 0.031, "bad": None}


def test_mcap_atomic(tmp_path, robot, fk_pose):
    pos, quat, dof = fk_pose
    path = tmp_path / "broken.mcap"
    with pytest.raises(RuntimeError, match="boom"), RolloutWriter(path, robot.body_names) as w:
        w.write_step(0.0, pos, quat, pos, quat, dof, dof, {})
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="shape"), RolloutWriter(path, robot.body_names) as w:
        w.write_step(0.0, pos[:-1], quat, pos, quat, dof, dof, {})
    assert not path.exists()


# -- ONNX ---------------------------------------------------------------------------------------------------------
def _fitted_normalizer(gen: torch.Generator):
    from rsl_rl.modules import EmpiricalNormalization

    norm = EmpiricalNormalization(OBS)
    norm.update(torch.randn(2048, OBS, generator=gen) * (0.5 + 4 * torch.rand(OBS, generator=gen)) + 3.0)
    assert norm.mean.abs().min() > 1.0 and (norm.std - 1).abs().max() > 0.3  # non-trivial statistics
    return norm.eval()


@pytest.fixture(scope="module")
def rsl_actor():
    from rsl_rl.models import MLPModel
    from tensordict import TensorDict

    gen = torch.Generator().manual_seed(0)
    obs = TensorDict({"policy": torch.zeros(2, OBS)}, batch_size=[2])
    actor = MLPModel(obs, {"actor": ["policy"]}, "actor", ACT, hidden_dims=HIDDEN, activation="elu",
                     obs_normalization=True, distribution_cfg={"class_name": "GaussianDistribution", "init_std": 1.0})
    actor.obs_normalizer = _fitted_normalizer(gen)
    return actor


def test_onnx_rsl_mlp_model(tmp_path, rsl_actor):
    from tensordict import TensorDict

    path = tmp_path / "policy.onnx"
    module = export_policy_onnx(rsl_actor, None, OBS, path)
    assert check_parity(module, path) < 1e-5
    sess = onnx_session(path)
    assert [i.name for i in sess.get_inputs()] == ["obs"] and [o.name for o in sess.get_outputs()] == ["actions"]
    raw = (np.random.default_rng(1).standard_normal((7, OBS)) * 3 + 3).astype(np.float32)
    (out7,) = sess.run(None, {"obs": raw})
    (out1,) = sess.run(None, {"obs": raw[:1]})
    assert out7.shape == (7, ACT) and out1.shape == (1, ACT)
    np.testing.assert_allclose(out1, out7[:1], atol=1e-5)
    with torch.no_grad():
        expect = rsl_actor.eval()(TensorDict({"policy": torch.from_numpy(raw)}, batch_size=[7])).numpy()
        unnorm = rsl_actor.mlp(torch.from_numpy(raw)).numpy()
    np.testing.assert_allclose(out7, expect, atol=1e-5)
    assert np.abs(out7 - unnorm).max() > 1e-2  # the normalization really is in the graph
    with pytest.raises(ValueError, match="already normalizes"):
        export_policy_onnx(rsl_actor, rsl_actor.obs_normalizer, OBS, tmp_path / "x.onnx")


@pytest.mark.parametrize("dynamo", [True, False])
def test_onnx_sequential_normalizer(tmp_path, dynamo):
    gen = torch.Generator().manual_seed(1)
    norm = _fitted_normalizer(gen)
    mlp = nn.Sequential(nn.Linear(OBS, HIDDEN[0]), nn.ELU(), nn.Linear(HIDDEN[0], HIDDEN[1]), nn.ELU(), nn.Linear(HIDDEN[1], ACT))
    path = tmp_path / "seq.onnx"
    module = export_policy_onnx(mlp, norm, OBS, path, dynamo=dynamo)
    assert check_parity(module, path, n=64) < 1e-5
    raw = (np.random.default_rng(2).standard_normal((5, OBS)) * 3 + 3).astype(np.float32)
    (out,) = onnx_session(path).run(None, {"obs": raw})
    with torch.no_grad():
        x = torch.from_numpy(raw)
        np.testing.assert_allclose(out, mlp(norm(x)).numpy(), atol=1e-5)
        assert np.abs(out - mlp(x).numpy()).max() > 1e-2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq.onnx"]  # atomic: no temp left behind
