"""Stage II dynamic expert addition (phygile.gmt.expansion, MoEModel.add_expert / cap_mass / scale_expert_steps)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch
from test_gmt_curriculum import MOE, level_files  # noqa: F401 (pytest fixture)
from test_gmt_env import clips  # noqa: F401 (pytest fixture)
from test_gmt_moe import _model, _obs

from phygile.gmt import GMTConfig
from phygile.gmt.curriculum import PostTrainingConfig
from phygile.gmt.expansion import ExpertAdditionConfig, RoutingMonitor, cold_start, routing_entropy, top_gap
from phygile.gmt.moe import cap_mass, scale_expert_steps
from phygile.gmt.train import train_gmt
from phygile.sim.randomization import DomainRandConfig

ADD = ExpertAdditionConfig(enabled=True, check_interval=10, stats_ema=1.0, entropy_threshold=0.8, gap_threshold=0.2,
                           patience=2, difficult_fraction=0.5, cooldown=30, cold_start_mass=0.25,
                           cold_start_iterations=20, new_lr_scale=2.0, old_lr_scale=0.5)


def test_entropy_and_gap_of_hand_made_routings():
    w = torch.tensor([[0.5, 0.5, 0.0], [1.0, 0.0, 0.0], [0.7, 0.3, 0.0]])
    assert routing_entropy(w, 2).tolist() == pytest.approx([1.0, 0.0, -(0.7 * math.log(0.7) + 0.3 * math.log(0.3))
                                                             / math.log(2)])
    assert top_gap(w).tolist() == pytest.approx([0.0, 1.0, 0.4])


def test_addition_triggers_on_persistently_uncertain_files_only():
    mon = RoutingMonitor(num_clips=4, num_slots=3, top_k=2, cfg=ADD)
    even, sure = torch.tensor([[0.5, 0.5, 0.0]]), torch.tensor([[0.0, 1.0, 0.0]])

    def interval(uncertain_clips: list[int]) -> None:
        for c in range(4):
            mon.observe(torch.tensor([c] * 3), (even if c in uncertain_clips else sure).repeat(3, 1))

    interval([0])
    assert not mon.check(10)  # one uncertain check: not yet persistent
    interval([0, 1])
    assert not mon.check(20)  # clip 0 persistent (2 checks), clip 1 not: 1 of 4 < 50 %
    interval([0, 1])
    assert mon.check(30) and mon.difficult.tolist() == [True, True, False, False]
    assert mon.source_expert(active=2) in (0, 1)
    mon.record(30, expert=2, source=0)
    interval([0, 1])
    assert not mon.check(40)  # streaks restart after an addition, and the cooldown holds
    interval([0, 1])
    assert not mon.check(50)  # persistent again, but within the 30-iteration cooldown of iteration 30
    interval([0, 1])
    assert mon.check(60)
    back = RoutingMonitor(4, 3, 2, ADD)
    back.load_state_dict(mon.state_dict())
    assert back.additions == mon.additions and torch.equal(back.streak, mon.streak)


def test_source_is_the_expert_carrying_the_difficult_files():
    mon = RoutingMonitor(num_clips=2, num_slots=4, top_k=2, cfg=replace(ADD, patience=1, difficult_fraction=0.5))
    mon.observe(torch.tensor([0, 0]), torch.tensor([[0.0, 0.0, 0.5, 0.5], [0.0, 0.1, 0.5, 0.4]]))
    mon.observe(torch.tensor([1]), torch.tensor([[1.0, 0.0, 0.0, 0.0]]))
    assert mon.check(10)
    assert mon.source_expert(active=4) == 2 and mon.source_expert(active=2) == 1


def test_cold_start_caps_the_new_expert_then_releases_it():
    adds = [{"iteration": 100, "expert": 3, "source": 1, "difficult": 5}]
    cap, scale = cold_start(ADD, adds, 100, 4)
    assert cap.tolist() == [1, 1, 1, 0.25] and scale.tolist() == [0.5, 0.5, 0.5, 2.0]
    cap, _ = cold_start(ADD, adds, 110, 4)
    assert float(cap[3]) == pytest.approx(0.625)
    cap, scale = cold_start(ADD, adds, 120, 4)
    assert cap.tolist() == [1, 1, 1, 1] and scale.tolist() == [1, 1, 1, 1]


def test_cap_mass_moves_the_excess_to_the_other_candidates():
    w = torch.tensor([[0.2, 0.0, 0.8], [0.0, 0.0, 1.0], [0.5, 0.5, 0.0]])
    out = cap_mass(w, torch.tensor([1.0, 1.0, 0.4]))
    assert out[0].tolist() == pytest.approx([0.6, 0.0, 0.4])
    assert out[1].tolist() == [0.0, 0.0, 1.0]  # no other candidate: kept
    assert torch.equal(out[2], w[2]) and torch.equal(cap_mass(w, torch.ones(3)), w)


def test_added_expert_copies_its_source_and_gate_row():
    m = _model(k=2, spare_experts=1)
    assert m.num_experts == 3 and int(m.active) == 2
    m.release()
    assert int(m.active) == 2  # spare slots stay locked until added
    j = m.add_expert(source=1, mass_cap=0.3)
    assert j == 2 and int(m.active) == 3 and float(m.mass_cap[2]) == pytest.approx(0.3)
    assert all(torch.equal(a, b) for a, b in zip(m.experts[2].parameters(), m.experts[1].parameters(), strict=True))
    last = [x for x in m.gate.modules() if isinstance(x, torch.nn.Linear)][-1]
    assert torch.equal(last.weight[2], last.weight[1]) and torch.equal(last.bias[2], last.bias[1])
    m.release()
    assert int(m.active) == 3  # release keeps the added expert
    with pytest.raises(ValueError, match="no spare expert slot"):
        m.add_expert(0, 0.3)


def test_expert_step_sizes_scale_exactly():
    torch.manual_seed(0)
    a, b = _model(k=2), _model(k=2)
    b.load_state_dict(a.state_dict())
    b.lr_scale.copy_(torch.tensor([0.5, 2.0]))
    oa, ob = torch.optim.Adam(a.parameters(), lr=1e-2), torch.optim.Adam(b.parameters(), lr=1e-2)
    scale_expert_steps(ob, b)
    start = [p.detach().clone() for p in b.experts[1].parameters()]
    obs = _obs(32)
    for m, opt in ((a, oa), (b, ob)):
        opt.zero_grad()
        m.train()
        m(obs.clone(), stochastic_output=False).pow(2).sum().backward()
        opt.step()
    for pa, pb, p0 in zip(a.experts[1].parameters(), b.experts[1].parameters(), start, strict=True):
        assert torch.allclose(pb - p0, 2.0 * (pa - p0), atol=1e-7)
    assert torch.equal(a.gate[0].weight, b.gate[0].weight)  # not an expert: unscaled


def test_stage_two_adds_an_expert_when_routing_stays_uncertain(robot, level_files, tmp_path):  # noqa: F811
    always = replace(ADD, check_interval=1, stats_ema=1.0, entropy_threshold=0.0, gap_threshold=1.0, patience=1,
                     difficult_fraction=0.1, cooldown=100, cold_start_iterations=10)
    cfg = replace(MOE, iterations=6, actor_kwargs={**MOE.actor_kwargs, "top_k": 2, "spare_experts": 1},
                  post_training=PostTrainingConfig(start_iteration=2, expert_addition=always))
    motions, difficulty, features = level_files

    def run(out, iterations):
        return train_gmt(replace(cfg, iterations=iterations), GMTConfig(), DomainRandConfig(), robot, motions,
                         difficulty, out, features_dir=features)

    m = run(tmp_path / "ref", 6)
    adds = m["expert_addition"]["additions"]
    assert [a["iteration"] for a in adds] == [3] and adds[0]["expert"] == 2  # the first check after Stage II began
    sd = torch.load(tmp_path / "ref" / "policy.pt", weights_only=True)["actor_state_dict"]
    assert int(sd["active"]) == 3 and float(sd["mass_cap"][2]) < 1.0  # still in its cold start
    # a kill after iteration 3 (past the addition): only checkpoints up to model_2 survive
    import shutil

    shutil.copytree(tmp_path / "ref", tmp_path / "run")
    ck = tmp_path / "run" / "checkpoints"
    for f in ck.glob("model_*.pt"):
        if int(f.stem.split("_")[1]) > 2:
            f.unlink()
    (tmp_path / "run" / "policy.pt").unlink()
    again = run(tmp_path / "run", 6)
    assert again["start_iteration"] == 3
    assert again["expert_addition"] == m["expert_addition"]
    sd2 = torch.load(tmp_path / "run" / "policy.pt", weights_only=True)["actor_state_dict"]
    assert all(torch.equal(sd[k], sd2[k]) for k in sd)  # resumed across the addition: exact
