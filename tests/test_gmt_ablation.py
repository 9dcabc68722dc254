"""The tracker ablation (issue #10 item 6): variant params from dotted overrides, validated with the variant's
dotted key; the paper-shaped table; and the two stages end to end on a tiny run."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from PIL import Image
from stage_runner import run_stage
from test_gmt_curriculum import write_level_files
from test_gmt_env import clips  # noqa: F401 (pytest fixture)

from phygile.core.params import ParamsError
from phygile.gmt.ablation import AblationConfig, ablation_table, apply_overrides, ordering, variant_train_params
from phygile.gmt.config import GMTConfig
from phygile.gmt.train import train_gmt
from phygile.robot import G1, G1Config
from phygile.sim.randomization import DomainRandConfig
from phygile.viz.routing import HIGH, LOW, routing_heatmap, utilization_matrix

ROOT = Path(__file__).resolve().parent.parent
PARAMS = yaml.safe_load((ROOT / "params.yaml").read_text())


def PARAMS_OF(root: Path) -> dict:
    return yaml.safe_load((root / "params.yaml").read_text())


def test_overrides_set_dotted_keys_on_a_copy():
    base = {"curriculum": {"enabled": False, "first_level": 1}, "iterations": 600}
    out = apply_overrides(base, {"curriculum.enabled": True, "moe.top_k": 1, "iterations": 7}, "w")
    assert out == {"curriculum": {"enabled": True, "first_level": 1}, "moe": {"top_k": 1}, "iterations": 7}
    assert base["curriculum"]["enabled"] is False and "moe" not in base  # the pipeline's params untouched
    with pytest.raises(ParamsError, match=r"params w\.iterations\.x: iterations is not a mapping"):
        apply_overrides(base, {"iterations.x": 1}, "w")


def test_the_five_variants_switch_what_the_paper_adds_and_share_the_rest():
    cfg = AblationConfig.from_params(PARAMS["ablate_gmt"])
    assert list(cfg.variants) == ["gmt", "c", "cf", "cfm", "phygile"]
    built = {n: variant_train_params(PARAMS["train_gmt"], cfg, n) for n in cfg.variants}
    switches = {n: (c.curriculum.enabled, c.adaptive_sampling.enabled and c.adaptive_sampling.freeze,
                    c.actor_class.endswith("MoEModel"), c.post_training.start_iteration is not None
                    and c.post_training.expert_addition.enabled) for n, c in built.items()}
    assert switches == {"gmt": (False, False, False, False), "c": (True, False, False, False),
                        "cf": (True, True, False, False), "cfm": (True, True, True, False),
                        "phygile": (True, True, True, True)}
    base = built["gmt"]
    for c in built.values():  # the same budget, envs, seed and PPO settings
        assert (c.iterations, c.num_envs, c.seed, c.num_steps_per_env, c.learning_rate) == (
            base.iterations, base.num_envs, base.seed, base.num_steps_per_env, base.learning_rate)
    budget = PARAMS["ablate_gmt"]["iterations"]
    assert base.iterations == (PARAMS["train_gmt"]["iterations"] if budget is None else budget)
    assert variant_train_params(PARAMS["train_gmt"], replace(cfg, iterations=None), "gmt").iterations == (
        PARAMS["train_gmt"]["iterations"])  # null: the pipeline's budget
    short = replace(cfg, iterations=12)
    assert {variant_train_params(PARAMS["train_gmt"], short, n).iterations for n in cfg.variants} == {12}


@pytest.mark.parametrize(("variants", "message"), [
    ({"c": {"label": "C", "train_gmt": {"curriculum.enabeld": True}}},
     "params ablate_gmt.variants.c.train_gmt: params train_gmt.curriculum.enabeld: unknown key (did you mean "
     "'enabled'?)"),
    ({"c": {"label": "C", "train_gmt": {"learning_rate": "1e-3"}}}, "params ablate_gmt.variants.c.train_gmt: "
     "params train_gmt.learning_rate: expected a number"),
    ({"c-1": {"label": "C"}}, "params ablate_gmt.variants.c-1: a variant name is a stage name"),
    ({"c": {"train_gmt": {}}}, "params ablate_gmt.variants.c.label: expected a string"),
    ({"c": {"label": "C", "overrides": {}}}, "params ablate_gmt.variants.c.overrides: unknown key"),
])
def test_a_bad_variant_names_its_dotted_key(variants, message):
    with pytest.raises(ParamsError) as e:
        cfg = AblationConfig.from_params({"variants": variants})
        for n in cfg.variants:
            variant_train_params(PARAMS["train_gmt"], cfg, n)
    assert message in str(e.value)
    with pytest.raises(ParamsError, match="no variant 'x'"):
        variant_train_params(PARAMS["train_gmt"], AblationConfig.from_params(PARAMS["ablate_gmt"]), "x")


def _agg(success: float, survival: float, mpjpe: float, n: int = 2) -> dict:
    return {"num_clips": n, "completed": round(success * n), "success_rate": success, "tracked_s": survival,
            "tracked_fraction": success,
            "mpjpe": mpjpe, "mpjpe_local": mpjpe / 2, "mpjae": 0.05, "mpjve": 0.5}


def _result(success: float, levels: dict[str, float]) -> dict:
    return {"split": "val",
            "trained": {"overall": _agg(success, 2.0, 0.1, 4), "per_level": {k: _agg(v, 1.5, 0.1) for k, v in
                                                                            levels.items()}},
            "zero_action": {"overall": _agg(0.0, 1.0, 0.2, 4), "per_level": {k: _agg(0.0, 1.0, 0.2) for k in
                                                                             levels}}}


def test_table_rows_follow_the_variants_with_the_zero_action_last():
    results = {"b": _result(0.25, {"1": 0.5, "unlabeled": 0.0}), "a": _result(0.5, {"1": 1.0})}
    table = ablation_table(results, {"a": "GMT (MLP)", "b": "PhyGile", "missing": "not run"})
    lines = table.splitlines()
    assert lines[0] == "# Tracker ablation (val split, 4 clips)"
    rows = [ln for ln in lines if ln.startswith("| ") and not ln.startswith("| Variant")]
    assert [r.split(" | ")[0] for r in rows] == ["| GMT (MLP)", "| PhyGile", "| Zero action"] * 2
    assert rows[0] == "| GMT (MLP) | 100.0 | 0.050 | 0.500 | 50.0 (15.0–85.0) | 2.00 | 50.0 |"  # 2 of 4: Wilson 95 %
    assert rows[2] == "| Zero action | 200.0 | 0.050 | 0.500 | 0.0 (0.0–49.0) | 1.00 | 0.0 |"
    assert "| Variant | L1 (2) |" in table  # the per-level columns of the first variant: level 1 only
    assert rows[4] == "| PhyGile | 50.0 / 1.50 |"
    results["a"]["trained"]["per_level"]["1"] = _agg(1.0, 1.5, 0.1)
    del results["b"]["trained"]["per_level"]["1"]
    assert "| PhyGile | — |" in ablation_table(results, {"a": "A", "b": "B"}).replace("| B |", "| PhyGile |")
    with pytest.raises(ValueError, match="no variant results"):
        ablation_table(results, {"x": "X"})


def test_ordering_needs_strictly_rising_success_over_every_variant():
    r = {n: _result(s, {}) for n, s in (("c", 0.1), ("cf", 0.2), ("cfm", 0.2), ("phygile", 0.4))}
    assert ordering(r, ["c", "cf", "phygile"]) == {"variants": ["c", "cf", "phygile"],
                                                   "success_rate": [0.1, 0.2, 0.4], "holds": True}
    assert ordering(r, ["c", "cf", "cfm", "phygile"])["holds"] is False  # a tie
    assert ordering(r, ["c", "absent"])["holds"] is False  # a variant without results


def test_routing_heatmap_rows_are_levels_in_order_and_cells_shade_with_the_weight():
    use = {"0": [0.5, 0.5], "10": [0.0, 1.0], "2": [1.0, 0.0]}
    labels, w = utilization_matrix(use)
    assert labels == ["L2", "L10", "unlabeled"] and w.tolist() == [[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]]
    img = routing_heatmap(use, "t", cell=30)
    assert img.shape == (46 + 3 * 30 + 10, 84 + 2 * 30 + 10, 3) and img.dtype == np.uint8
    corner = lambda i, j: img[46 + 30 * i + 2, 84 + 30 * j + 2].tolist()  # noqa: E731 (a cell's top-left pixel)
    assert corner(0, 0) == HIGH.astype(int).tolist() and corner(0, 1) == LOW.astype(int).tolist()
    assert corner(2, 0) == np.round((LOW + HIGH) / 2).astype(int).tolist()
    assert np.array_equal(img, routing_heatmap(use, "t", cell=30))
    with pytest.raises(ValueError, match="different expert counts"):
        utilization_matrix({"1": [1.0], "2": [0.5, 0.5]})


@pytest.fixture
def ablation_project(clips, tmp_path):  # noqa: F811
    """A tiny project: two train and two val clips, params.yaml with a CPU-seconds train_gmt and two variants."""
    motions, difficulty, features = write_level_files(tmp_path, clips, "_val", "val")
    p = json.loads(json.dumps(PARAMS))
    p["train_gmt"].update(num_envs=4, iterations=2, save_interval=1, num_steps_per_env=8, num_learning_epochs=1,
                          num_mini_batches=2, actor_hidden_dims=[32], critic_hidden_dims=[32], eval_steps=10,
                          nthread=1, levels=[1, 2], include_unlabeled=False, stand_share=0.0)
    p["train_gmt"]["moe"].update(num_experts=2, latent_dim=8, encoder_channels=8, gate_hidden_dims=[8])
    p["eval_tracking"].update(max_envs=4)
    p["ablate_gmt"]["variants"] = {k: p["ablate_gmt"]["variants"][k] for k in ("gmt", "phygile")}
    p["ablate_gmt"]["variants"]["phygile"]["train_gmt"]["post_training.start_iteration"] = 1  # Stage II: it 1
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    return tmp_path, motions, difficulty, features


def test_the_stages_train_evaluate_and_tabulate_each_variant(ablation_project):
    """Stage I, then Stage II resumed from it, per variant (PhyGile: Stage II from iteration 1; the MLP: nothing
    left after Stage I), equal to one uninterrupted run; then the table."""
    root, motions, difficulty, features = ablation_project
    params = str(root / "params.yaml")
    data = ("--motions", str(motions), "--difficulty", str(difficulty), "--features", str(features))
    for v in ("gmt", "phygile"):
        one = root / "models" / v / "stage_one"
        assert run_stage("ablate_gmt_stage_one", "--params", params, "--variant", v, *data, "--out", str(one)) == 0
        assert json.loads((one / "train.json").read_text())["iterations"] == {"gmt": 2, "phygile": 1}[v]
        assert run_stage("ablate_gmt", "--params", params, "--variant", v, *data, "--stage-one", str(one), "--out",
                         str(root / "models" / v), "--live", str(root / "abl" / v), "--metrics",
                         str(root / "abl" / f"{v}.json"), "--routing", str(root / "abl" / f"{v}_routing.png")) == 0
        m = json.loads((root / "abl" / f"{v}.json").read_text())
        assert m["variant"] == v and m["iterations"] == 2 and m["train"]["end_iteration"] == 2
        assert m["tracking"]["split"] == "val" and m["tracking"]["trained"]["overall"]["num_clips"] == 2
        curve = (root / "abl" / v / "plots" / "metrics" / "Metrics" / "mpjpe.tsv").read_text().splitlines()
        assert [ln.split("\t")[0] for ln in curve[1:]] == ["0", "1"]  # Stage I's step, then Stage II's
    phy = json.loads((root / "abl" / "phygile.json").read_text())
    assert phy["train"]["post_training_from"] == 1 and phy["train"]["curriculum"]["schedule"][0] == 1
    assert "utilization" in phy["train"]["routing"]
    p = yaml.safe_load((root / "params.yaml").read_text())
    cfg = variant_train_params(p["train_gmt"], AblationConfig.from_params(p["ablate_gmt"]), "phygile")
    train_gmt(cfg, GMTConfig.from_params(p["gmt"]), DomainRandConfig.from_params(p["domain_rand"]),
              G1(G1Config.from_params(p["robot"])), motions, difficulty, root / "one_run",
              features_dir=features)  # the same variant in one call: the two stages are that run, exactly
    a = torch.load(root / "one_run" / "policy.pt", weights_only=True)["actor_state_dict"]
    b = torch.load(root / "models" / "phygile" / "policy.pt", weights_only=True)["actor_state_dict"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    heights = {v: np.asarray(Image.open(root / "abl" / f"{v}_routing.png")).shape[0] for v in ("gmt", "phygile")}
    assert heights == {"gmt": 46 + 2 * 30 + 10, "phygile": 46 + 2 * 30 + 10}  # levels 1 and 2 (train clips)
    assert run_stage("ablation_table", "--params", params, "--results", str(root / "abl"), "--table",
                     str(root / "t.md"), "--metrics", str(root / "t.json")) == 0
    md = (root / "t.md").read_text()
    assert "| GMT (MLP) |" in md and "| PhyGile: + Stage II, expert addition |" in md and "| Zero action |" in md
    summary = json.loads((root / "t.json").read_text())
    assert sorted(summary["variants"]) == ["gmt", "phygile"] and summary["paper_ordering"]["variants"] == ["phygile"]
    (root / "abl" / "gmt.json").unlink()
    with pytest.raises(FileNotFoundError, match="run stage ablate_gmt@gmt"):
        run_stage("ablation_table", "--params", params, "--results", str(root / "abl"), "--table", str(root / "t.md"),
                  "--metrics", str(root / "t.json"))


def test_summary_keeps_the_overall_figures_and_adds_the_interval():
    from phygile.core.stats import wilson_interval
    from phygile.gmt.ablation import summary

    s = summary({"a": _result(0.5, {"1": 1.0})})["a"]
    assert s["success_rate"] == 0.5 and s["mpjpe"] == 0.1 and s["tracked_s"] == 2.0
    assert s["success_ci95"] == list(wilson_interval(2, 4))
