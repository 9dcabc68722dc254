"""The mixture-of-experts GMT actor (phygile.gmt.moe): routing terms on hand-made batches, the curriculum's
expert masks and copies, the auxiliary losses, PPO's replay of the rollout's routing, ONNX parity."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from phygile.gmt.config import ROUTE_SLOTS, route_width
from phygile.gmt.moe import (
    LOCKED,
    MoEModel,
    OnnxMoE,
    candidate_weights,
    expert_labels,
    hard_route,
    hard_route_draw,
    load_balance,
    mask_locked,
    routing_ce,
    topk_mask,
    with_aux_loss,
)

DIST = {"class_name": "GaussianDistribution", "init_std": 0.5, "std_type": "scalar"}
OBS, FRAMES, DIM = 40, 5, 7


def _obs(n: int, k: int | None = None, levels=None, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    d = {"policy": torch.randn(n, OBS, generator=g), "future": torch.randn(n, FRAMES, DIM, generator=g)}
    if k is not None:
        d["route"] = torch.zeros(n, route_width(k))
        if levels is not None:
            d["route"][:, 0] = torch.as_tensor(levels, dtype=torch.float32)
    return TensorDict(d, batch_size=[n])


def _model(k: int = 4, **kw) -> MoEModel:
    torch.manual_seed(0)
    args = {"num_experts": k, "top_k": 2, "latent_dim": 8, "encoder_channels": 8, "gate_hidden_dims": (8,), **kw}
    return MoEModel(_obs(2), {"actor": ["policy"]}, "actor", 3, (16,), "elu", True, DIST, **args)


# -- routing terms ---------------------------------------------------------------------------------------------------
def test_locked_experts_are_never_candidates_nor_weighted():
    logits = torch.tensor([[0.1, 5.0, 3.0, -1.0], [2.0, 1.0, 9.0, 8.0]])
    masked = mask_locked(logits, active=2)
    assert torch.equal(masked[:, 2:], torch.full((2, 2), LOCKED)) and torch.equal(masked[:, :2], logits[:, :2])
    cand = topk_mask(masked, 2)
    assert cand.tolist() == [[True, True, False, False], [True, True, False, False]]
    assert topk_mask(mask_locked(logits, 1), 2).tolist() == [[True, False, False, False]] * 2  # fewer than k
    w = candidate_weights(masked, cand, temperature=1.0)
    assert torch.allclose(w[0, :2], torch.softmax(torch.tensor([0.1, 5.0]), 0)) and (w[:, 2:] == 0).all()


def test_candidate_weights_are_a_tempered_softmax_over_the_candidates_only():
    logits = torch.tensor([[1.0, 2.0, 3.0]])
    cand = torch.tensor([[True, False, True]])
    w = candidate_weights(logits, cand, temperature=0.5)
    e1, e3 = math.exp(1 / 0.5), math.exp(3 / 0.5)
    assert w[0].tolist() == pytest.approx([e1 / (e1 + e3), 0.0, e3 / (e1 + e3)])


def test_hard_routing_probability_and_target():
    levels = torch.tensor([3.0] * 20000 + [2.0] * 100 + [0.0] * 100)
    u = torch.rand(levels.numel(), generator=torch.Generator().manual_seed(1))
    hard = hard_route_draw(levels, max_level=3, prob=0.8, u=u)
    assert hard[:20000].float().mean().item() == pytest.approx(0.8, abs=0.01)  # ρ_hard of the newest level
    assert not hard[20000:].any()  # earlier levels and unlabeled files use the gate
    assert not hard_route_draw(levels, max_level=0, prob=1.0, u=u).any()  # Stage II: no hard routing
    w = torch.tensor([[0.5, 0.5, 0.0], [0.2, 0.0, 0.8]])
    out = hard_route(w, torch.tensor([2, -1]))
    assert torch.equal(out, torch.tensor([[0.0, 0.0, 1.0], [0.2, 0.0, 0.8]]))


def test_ce_labels_are_level_minus_one_and_skip_unlabeled_and_locked():
    assert expert_labels(torch.tensor([1.0, 2.0, 10.0, 0.0, 12.0]), 10).tolist() == [0, 1, 9, -1, 9]
    logits = torch.tensor([[2.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 9.0], [5.0, 5.0, 5.0]])
    levels = torch.tensor([1.0, 2.0, 3.0, 0.0])
    ce = routing_ce(logits, levels, active=2)  # level 3's expert is locked, level 0 unlabeled: 2 samples count
    expected = torch.nn.functional.cross_entropy(mask_locked(logits, 2)[:2], torch.tensor([0, 1]))
    assert ce.item() == pytest.approx(expected.item())
    assert routing_ce(logits, torch.zeros(4), active=3).item() == 0.0
    # with spare slots (K = 2 curriculum experts of 3 slots) level 3 is expert 2's, as hard routing sends it
    ce_k = routing_ce(logits, levels, active=3, num_experts=2)
    expected = torch.nn.functional.cross_entropy(logits[:3], torch.tensor([0, 1, 1]))
    assert ce_k.item() == pytest.approx(expected.item())


def test_load_balance_on_a_hand_made_batch():
    collapsed = torch.tensor([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    assert load_balance(collapsed).item() == pytest.approx(2.0)  # K when one expert takes everything
    even = torch.tensor([[0.9, 0.1], [0.1, 0.9], [0.8, 0.2], [0.2, 0.8]])
    assert load_balance(even).item() == pytest.approx(1.0)  # f = (0.5, 0.5), p̄ = (0.5, 0.5)
    w = torch.tensor([[0.7, 0.3, 0.0], [0.6, 0.0, 0.4], [0.1, 0.9, 0.0]])
    f, p = torch.tensor([2 / 3, 1 / 3, 0.0]), w.mean(0)
    assert load_balance(w).item() == pytest.approx(3 * float((f * p).sum()))


def test_aux_loss_reaches_the_gradient_exactly_once():
    x = torch.tensor([1.0, 2.0], requires_grad=True)
    a = torch.tensor(3.0, requires_grad=True)
    (with_aux_loss(x, a * a).sum() * 2).backward()
    assert x.grad.tolist() == [2.0, 2.0] and a.grad.item() == pytest.approx(6.0)  # d(a²)/da, not scaled by 2


# -- the actor -------------------------------------------------------------------------------------------------------
def test_candidates_refresh_every_m_steps_and_at_resets():
    m = _model(k=4, refresh_steps=3, top_k=1).eval()
    chosen = []
    with torch.no_grad():
        for t in range(7):
            obs = _obs(2, seed=t)  # new look-ahead every step: the gate's top-1 moves around
            m(obs)
            chosen.append(m._cand.clone())
            fresh = topk_mask(m.routing_logits(obs), 1)
            if t % 3 == 0:
                assert torch.equal(m._cand, fresh)  # refreshed
            else:
                assert torch.equal(m._cand, chosen[t - 1])  # kept between refreshes
        m.reset(torch.tensor([True, False]))  # env 0's episode ended
        obs = _obs(2, seed=99)
        m(obs)
        assert torch.equal(m._cand[0], topk_mask(m.routing_logits(obs), 1)[0])
        assert torch.equal(m._cand[1], chosen[-1][1])


def test_curriculum_masks_then_copies_the_previous_expert_on_promotion():
    m = _model(k=4)
    m.start_curriculum(1)
    assert int(m.active) == 1 and int(m.max_level) == 1
    with torch.no_grad():
        m(_obs(16))
    assert (m.last_routing["weights"][:, 0] == 1).all()  # only expert 1 is unlocked
    before = {k: v.clone() for k, v in m.experts[0].state_dict().items()}
    m.unlock(2)
    assert int(m.active) == 2 and int(m.max_level) == 2
    assert all(torch.equal(m.experts[1].state_dict()[k], v) for k, v in before.items())  # θ_E2 ← θ_E1
    third = {k: v.clone() for k, v in m.experts[2].state_dict().items()}
    m.unlock(2)  # idempotent: a resumed run repeats it
    assert all(torch.equal(m.experts[2].state_dict()[k], v) for k, v in third.items())
    m.unlock(7)  # past K: every expert unlocked, hard routing to the last
    assert int(m.active) == 4 and int(m.max_level) == 7
    m.release()
    assert int(m.active) == 4 and int(m.max_level) == 0
    m2 = _model(k=3)
    m2.start_curriculum(1)
    m2.release()  # Stage II before Stage I reached K: the rest start as copies, as on promotions
    assert all(torch.equal(a, b) for a, b in zip(m2.experts[2].parameters(), m2.experts[0].parameters(), strict=True))


def test_rollout_writes_its_routing_and_the_update_replays_it_exactly():
    m = _model(k=4, hard_route_prob=0.5, ce_weight=0.1)
    m.start_curriculum(2)
    obs = _obs(64, k=4, levels=[2.0] * 32 + [1.0] * 32)
    with torch.inference_mode():  # the rollout: sample, log-prob as PPO stores it
        actions = m(obs, stochastic_output=True)
        old_logp = m.get_output_log_prob(actions)
    route = obs["route"]
    c0, c1 = ROUTE_SLOTS, ROUTE_SLOTS + 4
    assert (route[:, c0:c1].sum(-1) >= 1).all()  # candidate masks written
    hard = route[:, c1] > 0
    assert 8 < int(hard[:32].sum()) < 24 and not hard[32:].any()  # ≈ ρ_hard of level 2, none of level 1
    assert (route[hard, c1] == 2).all()  # expert 2 (index 1) + 1
    stored = obs.clone()
    m.train()
    m(stored, stochastic_output=True)  # the update path: the routing comes from the sample, not the state
    new_logp = m.get_output_log_prob(actions)
    assert torch.allclose(new_logp, old_logp, atol=1e-5)  # the PPO ratio is exactly 1 before any step
    assert (m.last_routing["weights"][hard, 1] == 1).all()


def test_ce_loss_trains_the_gate_through_ppo_s_loss():
    m = _model(k=3, ce_weight=1.0)
    m.start_curriculum(3)
    m.max_level.fill_(0)  # no hard routing: only the CE shapes the gate here
    obs = _obs(256, k=3, levels=[1.0, 2.0, 3.0, 0.0] * 64)
    opt = torch.optim.Adam(m.parameters(), lr=1e-2)
    levels = obs["route"][:, 0]

    def ce() -> float:
        with torch.no_grad():
            return routing_ce(m.routing_logits(obs), levels, 3).item()

    start = ce()
    for _ in range(60):
        batch = obs.clone()
        out = m(batch, stochastic_output=True)
        loss = 0.0 * out.sum() + 0.0 * m.get_output_log_prob(out.detach()).sum()  # PPO's loss, weight 0 here
        opt.zero_grad()
        loss.backward()
        opt.step()
        m.reset()
    assert ce() < 0.5 * start  # the gate learned level → expert from the auxiliary gradient alone


def test_moe_actor_round_trips_through_the_policy_file(tmp_path):
    from phygile.gmt.policy import load_policy, write_policy

    m = _model(k=3)
    m.start_curriculum(1)
    m.unlock(2)
    obs = _obs(4)
    cfg = {"class_name": "phygile.gmt.moe:MoEModel", "hidden_dims": [16], "activation": "elu",
           "obs_normalization": True, "distribution_cfg": DIST, "num_experts": 3, "top_k": 2, "latent_dim": 8,
           "encoder_channels": 8, "gate_hidden_dims": [8]}
    write_policy(tmp_path / "p.pt", m, cfg, {"actor": ["policy"]}, obs, 3, 7, 0.25)
    back, meta = load_policy(tmp_path / "p.pt")
    assert isinstance(back, MoEModel) and int(back.active) == 2 and meta["iteration"] == 7
    with torch.no_grad():
        m.eval()
        m.reset()
        assert torch.equal(back(obs), m(obs))


@pytest.mark.parametrize("ema", [0.0, 0.6])
def test_onnx_export_matches_torch_and_the_rollout_routing(tmp_path, ema):
    from phygile.gmt.export import check_parity, export_policy_onnx, onnx_session, random_observations

    m = _model(k=4, logit_ema=ema, refresh_steps=3).eval()
    m.start_curriculum(1)
    m.unlock(3)
    for s in range(3):
        m.update_normalization(_obs(64, seed=10 + s))
    path = tmp_path / "moe.onnx"
    module = export_policy_onnx(m, None, OBS, path)
    assert isinstance(module, OnnxMoE)
    assert check_parity(module, path, obs=random_observations(m, OBS)) < 1e-5
    import onnx

    assert onnx.load(str(path)).opset_import[0].version == 17  # the deployment opset, as the MLP's
    # the deployed graph, fed its own routing state back, acts as the torch actor does in a rollout
    sess = onnx_session(path)
    n = 6
    cand, ema_s, age = np.zeros((n, 4), np.float32), np.zeros((n, 4), np.float32), np.zeros((n, 1), np.float32)
    m.reset()
    for t in range(8):
        obs = _obs(n, seed=100 + t)
        with torch.no_grad():
            ref = m(obs).numpy()
        act, cand, ema_s, age = sess.run(None, {"obs": obs["policy"].numpy(), "future": obs["future"].numpy(),
                                                 "candidates": cand, "ema": ema_s, "age": age})
        assert np.abs(act - ref).max() < 1e-5
        assert np.array_equal(cand > 0.5, m._cand.numpy())


def test_bad_settings_fail_at_construction():
    with pytest.raises(ValueError, match="top_k"):
        _model(k=2, top_k=3)
    with pytest.raises(ValueError, match="no \\(N, frames, dim\\) group 'fut'"):
        _model(future_group="fut")


def test_training_envs_get_the_route_group_only_for_a_moe_actor():
    from phygile.gmt.train import GMTTrainConfig, actor_route_width, runner_config

    mlp = GMTTrainConfig()
    assert actor_route_width(mlp) == 0 and "num_experts" not in runner_config(mlp)["actor"]
    moe = GMTTrainConfig(actor_class="phygile.gmt.moe:MoEModel", moe={"num_experts": 3, "spare_experts": 1})
    assert actor_route_width(moe) == route_width(4)
    actor = runner_config(moe)["actor"]
    assert actor["num_experts"] == 3 and actor["spare_experts"] == 1 and actor["top_k"] == 2
    assert actor_route_width(GMTTrainConfig(actor_class="not.a.module:Thing")) == 0  # a plug-in: not a MoE
