"""End to end through the stage scripts on a small library: synthesize → ingest → features → label → tags.

Also the features inverse on real-format clips (written as mjlab CSV, read back by ingest).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from stage_runner import run_stage

from phygile.cli import main
from phygile.core.params import load_params
from phygile.data.motion import read_motions
from phygile.features.dataset import load_clips, load_split
from phygile.features.inverse import features_to_motion
from phygile.features.stats import FeatureStats

REAL = Path(__file__).resolve().parent.parent / "data" / "raw" / "g1-moves" / "motions"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("pipeline")
    params = load_params("params.yaml")
    params["synthesize"].update(num_clips=10, min_seconds=2.0, max_seconds=3.0, seed=7)
    params["ingest"]["sources"] = [{"path": str(d / "synth/motions/*.csv"), "format": "mjlab_csv", "fps": 50,
                                    "captions": str(d / "synth/texts")},
                                   {"path": str(REAL / "M_ShortMove1[24].csv"), "format": "mjlab_csv", "fps": 60}]
    params["label"]["human_eval"] = {}
    (d / "params.yaml").write_text(yaml.safe_dump(params))
    p = ["--params", str(d / "params.yaml")]
    assert run_stage("synthesize", *p, "--out", str(d / "synth"), "--metrics", str(d / "synth.json")) == 0
    assert run_stage("ingest", *p, "--out", str(d / "motions.parquet"), "--report", str(d / "report.json")) == 0
    assert run_stage("features", *p, "--motions", str(d / "motions.parquet"), "--out", str(d / "features"),
                 "--stats", str(d / "stats.json")) == 0
    assert run_stage("label", *p, "--motions", str(d / "motions.parquet"), "--manifest", str(d / "synth/manifest.json"),
                 "--out", str(d / "difficulty.parquet"), "--metrics", str(d / "label.json")) == 0
    assert run_stage("tags", *p, "--motions", str(d / "motions.parquet"), "--out", str(d / "asfo.parquet"),
                 "--stats", str(d / "tag_stats.json"), "--plot", str(d / "freq.csv")) == 0
    return d


def test_stage_outputs(run_dir):
    report = json.loads((run_dir / "report.json").read_text())
    assert report["accepted_files"] == 12 and report["rejected"] == []  # 10 procedural + 2 real, unlabeled
    clips = load_clips(run_dir / "features")
    assert len(clips) == report["clips"]
    x, index = load_split(run_dir / "features", "train")
    assert x.dtype == np.float32 and x.shape[1] == 262 and len(x) == index["num_frames"].sum()
    stats = FeatureStats.load(run_dir / "stats.json")
    z = stats.normalize(x)
    assert np.abs(z[:, :7].mean(0)).max() < 1e-3  # train-split stats: z-scored blocks are centred
    lab = json.loads((run_dir / "label.json").read_text())
    assert lab["library"]["n"] == 10 and lab["library"]["exact"] >= 0.8
    assert lab["unlabeled"] == 2 and lab["clips"] == report["clips"] - 2  # real mocap: no caption, no label
    synth = json.loads((run_dir / "synth.json").read_text())
    assert synth["penetration_mm"] < 1.0 and synth["skating_ratio"] < 0.05


def test_inverse_on_real_format_clips(run_dir, robot):
    """features → (root, joints) reproduces the ingested CSV clips (canonical frame)."""
    from phygile.features.extract import canonicalize, extract_features

    for clip in read_motions(run_dir / "motions.parquet")[:4]:
        feats = extract_features(robot, clip)
        root_pos, _, dof = features_to_motion(robot, feats, clip.fps)
        np.testing.assert_allclose(dof, clip.dof_pos, atol=1e-3)
        can_pos, _ = canonicalize(clip.root_pos, clip.root_quat)
        drift = np.linalg.norm(root_pos - can_pos, axis=1).max()
        assert drift < 0.01 * max(clip.duration / 10.0, 1.0)


def test_rerun_is_byte_identical(run_dir, tmp_path):
    """Same params + seed → same bytes (what keeps dvc.lock stable)."""
    p = ["--params", str(run_dir / "params.yaml")]
    assert run_stage("features", *p, "--motions", str(run_dir / "motions.parquet"), "--out", str(tmp_path / "f"),
                 "--stats", str(tmp_path / "s.json")) == 0
    for name in ("train.parquet", "clips.parquet"):
        assert (tmp_path / "f" / name).read_bytes() == (run_dir / "features" / name).read_bytes()
    assert (tmp_path / "s.json").read_bytes() == (run_dir / "stats.json").read_bytes()


TINY = {"d_model": 32, "n_layers": 1, "n_heads": 2, "ffn_dim": 64, "moe_hidden": 16, "moe_experts": 4,
        "max_frames": 120, "diffusion_steps": 50}


def _train(run_dir, out, steps, **kw):
    from phygile.gen.config import GenConfig
    from phygile.gen.train import Paths, TrainConfig, train_generator

    d = run_dir
    paths = Paths(d / "features", d / "motions.parquet", d / "stats.json", d / "asfo.parquet",
                  d / "difficulty.parquet", out)
    tcfg = TrainConfig(steps=steps, batch_size=4, max_frames=30, ckpt_every=3, log_every=1, val_every=3, warmup=2,
                       threads=1, **kw)
    return train_generator(tcfg, GenConfig(**TINY), paths, progress=False)


def test_finished_run_does_not_repeat_its_curves(run_dir, tmp_path):
    """Rerunning a finished generator run (dvc repro with a persisted checkpoint) leaves the dvclive curves as
    they were; with the live folder gone it writes the final figures again."""
    import shutil
    from dataclasses import replace

    from phygile.gen.config import GenConfig
    from phygile.gen.train import Paths, TrainConfig, train_generator

    d, live = run_dir, tmp_path / "live"
    paths = Paths(d / "features", d / "motions.parquet", d / "stats.json", d / "asfo.parquet", d / "difficulty.parquet",
                  tmp_path / "gen", live=live)
    tcfg = TrainConfig(steps=4, batch_size=4, max_frames=30, ckpt_every=2, log_every=2, val_every=2, warmup=1, threads=1)
    train_generator(tcfg, GenConfig(**TINY), paths, progress=False)
    tsv = live / "plots" / "metrics" / "train_diffusion" / "loss.tsv"
    first = tsv.read_text()
    assert first.count("\n") == 3  # header + steps 2 and 4
    train_generator(tcfg, GenConfig(**TINY), paths, progress=False)
    assert tsv.read_text() == first
    shutil.rmtree(live)
    train_generator(tcfg, GenConfig(**TINY), replace(paths, live=live), progress=False)
    assert tsv.read_text().splitlines()[-1] == first.splitlines()[-1]


def test_killed_run_resumes_without_repeating_curve_rows(run_dir, tmp_path):
    """A run killed after logging steps past its last checkpoint (it logged steps 4 and 5, its checkpoint is
    step 3) resumes at the checkpoint with one curve row per step, the values of an uninterrupted run (the
    validation curve too)."""
    from phygile.gen.config import GenConfig
    from phygile.gen.train import Paths, TrainConfig, train_generator

    d = run_dir

    def run(out, steps):
        paths = Paths(d / "features", d / "motions.parquet", d / "stats.json", d / "asfo.parquet",
                      d / "difficulty.parquet", out, live=out / "live")
        tcfg = TrainConfig(steps=steps, batch_size=4, max_frames=30, ckpt_every=3, log_every=1, val_every=3,
                           warmup=4, threads=1)
        return train_generator(tcfg, GenConfig(**TINY), paths, progress=False)

    def rows(out, curve="lr"):  # (step, value) of a curve
        tsv = out / "live" / "plots" / "metrics" / "train_diffusion" / f"{curve}.tsv"
        return [tuple(ln.split("\t")) for ln in tsv.read_text().splitlines()[1:]]

    run(tmp_path / "full", 6)
    run(tmp_path / "killed", 3)
    tsv = tmp_path / "killed" / "live" / "plots" / "metrics" / "train_diffusion" / "lr.tsv"
    tsv.write_text(tsv.read_text() + "4\t9.0\n5\t9.0\n")  # logged, then killed before the next checkpoint
    assert run(tmp_path / "killed", 6)["resumed_from"] == 3
    assert [r[0] for r in rows(tmp_path / "killed")] == ["1", "2", "3", "4", "5", "6"]
    assert rows(tmp_path / "killed") == rows(tmp_path / "full")
    # the validation loss of step 3 is repeated at steps 4 and 5 as in the uninterrupted run (it is in the checkpoint)
    assert [r[0] for r in rows(tmp_path / "full", "val_x0_mse")] == ["3", "4", "5", "6"]
    assert rows(tmp_path / "killed", "val_x0_mse") == rows(tmp_path / "full", "val_x0_mse")


def test_generator_training_resumes_exactly(run_dir, tmp_path):
    import torch

    full = _train(run_dir, tmp_path / "full", 6)
    _train(run_dir, tmp_path / "resumed", 3)  # "killed" after its step-3 checkpoint
    (tmp_path / "resumed" / "generator.pt").unlink()
    again = _train(run_dir, tmp_path / "resumed", 6)
    assert again["resumed_from"] == 3 and full["resumed_from"] == 0
    a = torch.load(tmp_path / "full" / "generator.pt", weights_only=True)
    b = torch.load(tmp_path / "resumed" / "generator.pt", weights_only=True)
    assert all(torch.equal(a[k], b[k]) for k in a)
    # rerunning a finished run trains nothing and reports the same figures (no NaN in the summary)
    rerun = _train(run_dir, tmp_path / "full", 6)
    assert rerun["resumed_from"] == 6 and rerun["final_loss"] == full["final_loss"]
    assert rerun["val_x0_mse"] == pytest.approx(full["val_x0_mse"])
    # a checkpoint made with other params is not resumed
    assert _train(run_dir, tmp_path / "resumed", 4, lr=1e-3)["resumed_from"] == 0


def test_weight_ema_is_the_warmed_up_average():
    """θ̄_n = d_n θ̄_{n−1} + (1 − d_n) θ_n with d_n = min(decay, (1 + n) / (10 + n)), on every float tensor."""
    import torch

    from phygile.gen.train import WeightEMA

    net = torch.nn.Linear(3, 2)
    ema = WeightEMA(net, 0.9)
    expect = net.weight.detach().clone()
    for n in range(1, 40):
        with torch.no_grad():
            net.weight.add_(torch.randn_like(net.weight))
        ema.update(net)
        d = min(0.9, (1 + n) / (10 + n))
        expect = d * expect + (1 - d) * net.weight.detach()
        assert torch.allclose(ema.model.weight, expect, atol=1e-6)
    assert not ema.model.training and not ema.model.weight.requires_grad
    assert not torch.allclose(ema.model.weight, net.weight)  # an average, not a copy


def test_generator_with_weight_ema_ships_and_resumes_the_average(run_dir, tmp_path):
    """With ``ema_decay`` the shipped ``generator.pt`` is the EMA of the weights (not the last step's), and a
    killed run resumes it exactly from the checkpoint."""
    import torch

    full = _train(run_dir, tmp_path / "full", 6, ema_decay=0.5)
    _train(run_dir, tmp_path / "resumed", 3, ema_decay=0.5)
    (tmp_path / "resumed" / "generator.pt").unlink()
    assert _train(run_dir, tmp_path / "resumed", 6, ema_decay=0.5)["resumed_from"] == 3
    a = torch.load(tmp_path / "full" / "generator.pt", weights_only=True)
    b = torch.load(tmp_path / "resumed" / "generator.pt", weights_only=True)
    assert all(torch.equal(a[k], b[k]) for k in a)
    raw = torch.load(tmp_path / "full" / "ckpt.pt", weights_only=True)["model"]
    assert any(not torch.equal(a[k], raw[k]) for k in a)  # shipped: the average
    plain = _train(run_dir, tmp_path / "plain", 6)  # same seed, no EMA: the same raw trajectory
    c = torch.load(tmp_path / "plain" / "generator.pt", weights_only=True)
    assert all(torch.equal(c[k], raw[k]) for k in c) and plain["final_loss"] == full["final_loss"]


def test_generator_checkpoint_of_other_data_is_not_resumed(run_dir, tmp_path):
    """Same params, other training data (a clip's labels changed): the run starts afresh, so a clean
    ``dvc repro`` and one with a persisted checkpoint write the same model."""
    import shutil

    import pyarrow.parquet as pq

    data = tmp_path / "data"
    shutil.copytree(run_dir, data, ignore=shutil.ignore_patterns("gen*", "live*"))
    assert _train(data, tmp_path / "gen", 3)["resumed_from"] == 0
    assert _train(data, tmp_path / "gen", 3)["resumed_from"] == 3
    t = pq.read_table(data / "difficulty.parquet").to_pandas()
    t.loc[t.index[0], "level"] = int(t["level"].iloc[0]) % 10 + 1
    t.to_parquet(data / "difficulty.parquet")
    assert _train(data, tmp_path / "gen", 3)["resumed_from"] == 0


def test_generate_command_writes_robot_motion(run_dir, tmp_path):
    _train(run_dir, tmp_path / "gen", 2)
    out = tmp_path / "wave.csv"
    rc = main(["--params", str(run_dir / "params.yaml"), "generate", "a person waves the right hand", "--model",
               str(tmp_path / "gen"), "--seconds", "1.0", "--steps", "3", "--negative", "no walking", "--fps", "50",
               "--out", str(out)])
    assert rc == 0
    rows = np.loadtxt(out, delimiter=",")
    assert rows.shape == (51, 36) and np.all(np.isfinite(rows))
    np.testing.assert_allclose(np.linalg.norm(rows[:, 3:7], axis=1), 1.0, atol=1e-6)  # xyzw unit quaternions
    npz = np.load(out.with_suffix(".npz"))
    assert npz["features"].shape == (31, 262) and float(npz["fps"]) == 30.0
    raw = tmp_path / "raw.csv"
    assert main(["--params", str(run_dir / "params.yaml"), "generate", "a person waves the right hand", "--model",
                 str(tmp_path / "gen"), "--seconds", "1.0", "--steps", "3", "--negative", "no walking", "--fps", "50", "--raw",
                 "--out", str(raw)]) == 0
    raw_rows = np.loadtxt(raw, delimiter=",")
    assert np.allclose(raw_rows[:, 3:], rows[:, 3:], atol=1e-6)  # post-processing moves the root position only


def test_eval_generation_table(run_dir, tmp_path):
    """train-evaluator + eval-generation through the CLI with tiny models: every row and column is there."""
    params = yaml.safe_load((run_dir / "params.yaml").read_text())
    params["evaluator"].update(steps=4, batch_size=4, warmup_steps=1, min_frames=20, ckpt_every=2, log_every=2,
                               eval_repeats=1, dvclive=False)
    params["evaluator"]["model"].update(d_model=32, n_layers=1, n_heads=2, ff_dim=32, d_emb=16, max_frames=60)
    params["eval_generation"].update(seeds=2, check_seeds=2, steps=2, max_frames=30, mm_texts=2, mm_samples=2, diversity_pairs=10,
                                     check_frames=16)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    p = ["--params", str(tmp_path / "params.yaml")]
    assert run_stage("train_evaluator", *p, "--motions", str(run_dir / "motions.parquet"), "--features",
                 str(run_dir / "features"), "--out", str(tmp_path / "ev"), "--metrics", str(tmp_path / "ev.json")) == 0
    _train(run_dir, tmp_path / "gen", 2)
    assert run_stage("eval_generation", *p, "--evaluator", str(tmp_path / "ev" / "evaluator.pt"), "--model",
                 f"ours={tmp_path / 'gen'}", "--features", str(run_dir / "features"), "--motions",
                 str(run_dir / "motions.parquet"), "--metrics", str(tmp_path / "g.json"), "--table",
                 str(tmp_path / "g.md")) == 0
    res = json.loads((tmp_path / "g.json").read_text())
    assert {"GT", "ours"} <= set(res["rows"]) <= {"GT", "ours", "mocap"}
    gt, ours = res["rows"]["GT"], res["rows"]["ours"]
    assert ours["fid"]["n"] == 2 and "multimodality" in ours and "multimodality" not in gt
    assert gt["fid"]["mean"] < ours["fid"]["mean"]  # an untrained generator is far from the data
    assert 0.0 <= ours["r_precision_top3"]["mean"] <= 1.0 and ours["penetration_mm"]["mean"] >= 0
    assert ours["post_penetration_mm"]["mean"] < 1e-6  # floor-aligned output never goes below the floor
    sides = res["side_accuracy"]
    assert set(sides) == {"ours", "ours/no_side_canonical"}  # the ablation row of a side-canonical model
    assert sides["ours"]["samples"] == 2 * res["protocol"]["side_prompts"] and 0 <= sides["ours"]["all"] <= 1
    assert set(res["action_checks"]["ours"]) == {"jump", "squat", "walk", "turn_left", "turn_right"}
    md = (tmp_path / "g.md").read_text()
    assert "| Ours |" in md and "| GT (test set) |" in md and "FID" in md
    assert "Side accuracy" in md and "w/o side canonicalization (inference)" in md and "Action checks" in md


def test_gmt_stages_through_the_cli(run_dir, tmp_path):
    """train-gmt → eval-tracking → export-onnx with a tiny PPO run on the library's level 1–2 train clips."""
    from phygile.gmt.export import onnx_session
    from phygile.gmt.mcap_log import read_schemas

    params = yaml.safe_load((run_dir / "params.yaml").read_text())
    params["train_gmt"].update(num_envs=4, iterations=2, save_interval=1, num_steps_per_env=8, num_learning_epochs=1,
                               num_mini_batches=2, actor_hidden_dims=[32], critic_hidden_dims=[32], eval_steps=10,
                               nthread=1, levels=list(range(1, 11)), include_unlabeled=True)
    params["eval_tracking"].update(mcap_clips=1, nthread=1, split="train", levels=[1, 2])
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    p = ["--params", str(tmp_path / "params.yaml")]
    data = ["--motions", str(run_dir / "motions.parquet"), "--difficulty", str(run_dir / "difficulty.parquet"),
            "--features", str(run_dir / "features")]
    gmt = tmp_path / "gmt"
    assert run_stage("train_gmt", *p, *data, "--out", str(gmt), "--metrics", str(tmp_path / "train_gmt.json")) == 0
    tm = json.loads((tmp_path / "train_gmt.json").read_text())
    assert tm["end_iteration"] == 2 and "train_time_s" not in tm  # timings are printed, not DVC metrics
    assert (gmt / "policy.pt").is_file() and (gmt / "checkpoints" / "model_1.pt").is_file()
    assert run_stage("eval_tracking", *p, "--policy", str(gmt / "policy.pt"), *data, "--rollouts", str(tmp_path / "roll"),
                 "--metrics", str(tmp_path / "tracking.json"), "--clips", str(tmp_path / "clips.json"),
                 "--table", str(tmp_path / "tracking.md")) == 0
    res = json.loads((tmp_path / "tracking.json").read_text())
    assert {"trained", "zero_action"} <= set(res) and res["trained"]["overall"]["num_clips"] == res["num_clips"] > 0
    assert "per_clip" not in res["trained"] and len(json.loads((tmp_path / "clips.json").read_text())["trained"])
    assert "| GMT (PPO, MLP) | all |" in (tmp_path / "tracking.md").read_text()
    for name in ("trained", "zero_action"):
        assert read_schemas(tmp_path / "roll" / f"{name}.mcap")["/tf"][0] == "foxglove.FrameTransforms"
    assert run_stage("export_onnx", "--policy", str(gmt / "policy.pt"), "--out", str(gmt / "policy.onnx"), "--metrics",
                 str(tmp_path / "onnx.json")) == 0
    onnx = json.loads((tmp_path / "onnx.json").read_text())
    assert onnx["obs_dim"] == 616 and onnx["parity_max_abs"] < 1e-5
    assert onnx_session(gmt / "policy.onnx").get_inputs()[0].shape[1] == 616
    # the user CLI calls the same library functions, writing only under --out
    cli = tmp_path / "cli"
    assert main([*p, "eval-tracking", "--policy", str(gmt / "policy.pt"), *data, "--out", str(cli)]) == 0
    assert json.loads((cli / "tracking.json").read_text()) == res
    assert (cli / "rollouts" / "trained.mcap").is_file() and (cli / "tracking.md").is_file()
    assert main(["export-onnx", "--policy", str(gmt / "policy.pt"), "--out", str(cli / "p.onnx")]) == 0
    assert (cli / "p.onnx").read_bytes() == (gmt / "policy.onnx").read_bytes()
    # any motion files: validated and resampled like ingest, one "unlabeled" row, a bad file reported, not fatal
    bad = tmp_path / "broken.csv"
    bad.write_text("1,2,3\n")
    ext = tmp_path / "ext"
    assert main([*p, "eval-tracking", "--policy", str(gmt / "policy.pt"), "--motions", str(REAL / "M_ShortMove16.csv"),
                 str(bad), "--fps", "60", "--out", str(ext)]) == 0
    res = json.loads((ext / "tracking.json").read_text())
    assert res["num_clips"] == 1 and res["split"] == "external" and set(res["trained"]["per_level"]) == {"unlabeled"}
    assert "| GMT (PPO, MLP) | unlabeled | 1 |" in (ext / "tracking.md").read_text()


def test_finetune_evaluate_and_perform_with_tiny_models(run_dir, tmp_path, monkeypatch):
    """train_gmt (tiny) → finetune_gmt → finetune_gen → evaluate → `phygile perform`: every output is written, the
    report has every row, a killed fine-tuning resumes after its last round, and perform explains a missing
    tracker."""
    params = yaml.safe_load((run_dir / "params.yaml").read_text())
    params["train_gmt"].update(num_envs=4, iterations=2, save_interval=1, num_steps_per_env=8, num_learning_epochs=1,
                               num_mini_batches=2, actor_hidden_dims=[32], critic_hidden_dims=[32], eval_steps=5,
                               nthread=1, levels=list(range(1, 11)))
    params["finetune_gmt"].update(rounds=2, iterations=1, prompts=2, seconds=1.0, stand_s=1.0)
    params["perform"].update(candidates=2, max_tries=1, steps=2, nthread=1)
    params["evaluate"].update(max_pairs=3, seconds=1.0, diversity_pairs=5, mcap_prompts=1, threads=1)
    params["evaluator"].update(steps=2, batch_size=4, warmup_steps=1, min_frames=20, ckpt_every=2, log_every=2,
                               eval_repeats=1, dvclive=False)
    params["evaluator"]["model"].update(d_model=32, n_layers=1, n_heads=2, ff_dim=32, d_emb=16, max_frames=60)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    p = ["--params", str(tmp_path / "params.yaml")]
    data = ["--motions", str(run_dir / "motions.parquet"), "--difficulty", str(run_dir / "difficulty.parquet"),
            "--features", str(run_dir / "features")]
    gmt, ft, gen = tmp_path / "gmt", tmp_path / "gmt_ft", tmp_path / "gen"
    assert run_stage("train_gmt", *p, *data, "--out", str(gmt), "--metrics", str(tmp_path / "train_gmt.json")) == 0
    _train(run_dir, gen, 2)
    ft_args = [*p, "--gmt", str(gmt), "--generator", str(gen), *data, "--out", str(ft), "--metrics",
               str(tmp_path / "ft.json")]
    assert run_stage("finetune_gmt", *ft_args) == 0
    m = json.loads((tmp_path / "ft.json").read_text())
    assert [r["round"] for r in m["rounds"]] == [0, 1] and m["init_checkpoint"] == "model_1.pt"
    assert (ft / "policy.pt").is_file() and not (ft / ".policy_tmp.pt").exists()
    first = (ft / "policy.pt").read_bytes()
    # "killed" after round 0: the rerun resumes there and ends with the same policy
    (ft / "checkpoints" / "round_1.pt").unlink()
    (ft / "policy.pt").unlink()
    assert run_stage("finetune_gmt", *ft_args) == 0
    assert json.loads((tmp_path / "ft.json").read_text()) == m
    import torch

    a = torch.load(ft / "policy.pt", weights_only=True)
    b = torch.load(__import__("io").BytesIO(first), weights_only=True)
    sd = "actor_state_dict"
    assert all(torch.equal(a[sd][k], b[sd][k]) for k in a[sd])
    # seeded: a second run from scratch elsewhere writes the same policy (dvc.lock reproduces from a clean clone)
    other = [x if x != str(ft) else str(tmp_path / "gmt_ft2") for x in ft_args]
    assert run_stage("finetune_gmt", *other) == 0
    c = torch.load(tmp_path / "gmt_ft2" / "policy.pt", weights_only=True)
    assert all(torch.equal(a[sd][k], c[sd][k]) for k in a[sd])
    gft = _finetune_generator(run_dir, tmp_path, p, gen, ft / "policy.pt", monkeypatch)
    assert run_stage("train_evaluator", *p, "--motions", str(run_dir / "motions.parquet"), "--features",
                     str(run_dir / "features"), "--out", str(tmp_path / "ev"), "--metrics", str(tmp_path / "ev.json")) == 0
    out = tmp_path / "report"
    assert run_stage("evaluate", *p, "--evaluator", str(tmp_path / "ev" / "evaluator.pt"), "--generator", str(gen),
                     "--policy", str(gmt / "policy.pt"), "--finetuned", str(ft / "policy.pt"), "--finetuned-generator",
                     str(gft), *data, "--tracking",
                     str(tmp_path / "none.md"), "--rollouts", str(out / "roll"), "--metrics", str(out / "r.json"),
                     "--report", str(out / "r.md"), "--plots", str(out)) == 0
    res = json.loads((out / "r.json").read_text())
    assert set(res["execution"]) == {"gt/trained", "gt/finetuned", "no_prefix/trained", "no_prefix/finetuned",
                                     "ours", "ours_ft", "no_prefix_gft/finetuned", "ours_gft"}
    assert res["protocol"]["pairs"] == 3
    assert set(res["generation"]) == {"gt", "gt_executed", "ours", "ours_ft", "ours_gft", "ours_gft_executed"}
    assert "| Ours [Fine-tuned + generator] (fine-tuned GMT) |" in (out / "r.md").read_text()
    assert (out / "roll" / "finetuned_generator.mcap").is_file()
    for row in res["execution"].values():
        assert 0.0 <= row["overall"]["executed"] <= 1.0 and row["overall"]["pairs"] == 3
    md = (out / "r.md").read_text()
    assert "| Ours [Fine-tuned] (fine-tuned GMT) |" in md and "| Ours [Fine-tuned] (executed) |" in md
    assert "| GT clips (executed by the fine-tuned GMT) |" in md
    assert (out / "executed_per_level.csv").read_text().startswith("level,method,executed\n")
    from phygile.gmt.mcap_log import read_schemas

    assert read_schemas(out / "roll" / "finetuned.mcap")["/tf"][0] == "foxglove.FrameTransforms"
    # the user's command
    jump = tmp_path / "perf" / "jump"
    rc = main([*p, "perform", "a person jumps forward", "--seconds", "1.0", "--model", str(gen), "--policy",
               str(ft / "policy.pt"), "--out", str(jump)])
    assert rc in (0, 4)  # 4: not executed to the end (a 1-iteration tracker) — still every file is written
    rec = json.loads(jump.with_suffix(".json").read_text())
    assert rec["success"] == (rc == 0) and rec["tries"] >= 2 and len(rec["segments"]) >= 1
    rows = np.loadtxt(jump.with_suffix(".csv"), delimiter=",")
    assert rows.shape[1] == 36 and len(rows) >= 26 and np.isfinite(rows).all()
    assert np.load(jump.with_suffix(".npz"))["body_pos_w"].shape[0] == len(rows)
    assert jump.with_suffix(".mcap").is_file() and (tmp_path / "perf" / "jump_reference.csv").is_file()
    assert main([*p, "perform", "x", "--model", str(gen), "--policy", str(tmp_path / "nope.pt"), "--out",
                 str(jump)]) == 2


def _finetune_generator(run_dir, tmp_path, p, gen, policy, monkeypatch):
    """finetune_gen with the tiny models: kept motions are what was executed, captioned with their prompt; a run
    killed mid-training resumes from its checkpoint and ends with the uninterrupted run's weights and metrics."""
    import torch

    import phygile.finetune.generator as G
    from phygile.data.motion import read_motions
    from phygile.gen.inference import TextToMotion

    params = yaml.safe_load(Path(p[1]).read_text())
    # keep: partial with no minimum keeps the standing start too: the 1-iteration tracker executes little else
    params["finetune_gen"].update(rounds=2, prompts=2, seconds=1.0, keep="partial", min_generated_s=0.0, steps=3,
                                  batch_size=4, warmup=1, ckpt_every=2, log_every=1, threads=1)
    params["perform"]["stand_s"] = 1.0  # ≥ 16 frames at 30 fps: a standing start alone is a training window
    cfg_path = tmp_path / "params_gen.yaml"
    cfg_path.write_text(yaml.safe_dump(params))

    def run(out):
        return run_stage("finetune_gen", "--params", str(cfg_path), "--generator", str(gen), "--policy", str(policy),
                         "--motions", str(run_dir / "motions.parquet"), "--difficulty", str(run_dir / "difficulty.parquet"),
                         "--asfo", str(run_dir / "asfo.parquet"), "--features", str(run_dir / "features"), "--out",
                         str(out), "--metrics", str(out.parent / f"{out.name}.json"), "--live", str(out.parent / f"{out.name}_live"))

    def curves(out):  # {curve: [(step, value), ...]}; a resumed run must not repeat the rows its checkpoint lacks
        live = out.parent / f"{out.name}_live" / "plots" / "metrics"
        return {str(f.relative_to(live)): [tuple(ln.split("\t")) for ln in f.read_text().splitlines()[1:]]
                for f in sorted(live.rglob("*.tsv"))}

    whole = tmp_path / "gen_ft_whole"
    assert run(whole) == 0
    m = json.loads((tmp_path / "gen_ft_whole.json").read_text())
    assert [r["round"] for r in m["rounds"]] == [0, 1] and m["executed_clips"] == sum(r["kept_clips"] for r in m["rounds"])
    assert m["executed_clips"] >= 2 and m["rounds"][0]["trained_steps"] == 3
    kept = read_motions(whole / "executed.parquet")
    assert len(kept) == m["executed_clips"] and all(c.fps == 50 and c.captions[0].text for c in kept)
    assert json.loads((whole / "generator.json").read_text())["finetuned_from"] == str(gen)
    a, b = TextToMotion(whole).model.state_dict(), TextToMotion(gen).model.state_dict()
    assert set(a) == set(b) and any(not torch.equal(a[k], b[k]) for k in a)  # trained
    # killed at its 5th optimizer step (round 1, after the checkpoint of round 1's collection): resumes there;
    calls, step = [0], G.train_step

    def dying_at(at, *args, **kw):
        calls[0] += 1
        if calls[0] == at:
            raise KeyboardInterrupt
        return step(*args, **kw)

    # and killed after its 3rd step (round 0, after the step-2 checkpoint): resumes mid-round
    for at, name in ((5, "gen_ft_killed"), (3, "gen_ft_killed_mid")):
        calls[0] = 0
        killed = tmp_path / name
        monkeypatch.setattr(G, "train_step", lambda *a, at=at, **k: dying_at(at, *a, **k))
        with pytest.raises(KeyboardInterrupt):
            run(killed)
        assert not (killed / "generator.pt").exists() and (killed / "ckpt.pt").is_file()
        monkeypatch.setattr(G, "train_step", step)
        assert run(killed) == 0
        assert json.loads((tmp_path / f"{name}.json").read_text()) == m
        assert curves(killed) == curves(whole) and len(curves(whole)["finetune_gen/loss.tsv"]) == 6
        c = TextToMotion(killed).model.state_dict()
        assert all(torch.equal(a[k], c[k]) for k in a)
        assert (killed / "executed.parquet").read_bytes() == (whole / "executed.parquet").read_bytes()
    return whole


GEN_DDP = """
import sys
from pathlib import Path

import torch

import phygile.gen.train as T
from phygile.core.distributed import Ranks
from phygile.gen.config import GenConfig

d, out, tiny = Path(sys.argv[1]), Path(sys.argv[2]), eval(sys.argv[3])
made, drawn = [], []
init, sample = T.Generator.__init__, T.MotionTextData.sample_batch


def record_init(self, *a, **k):
    init(self, *a, **k)
    made.append(self)


def record_sample(self, *a, **k):
    batch = sample(self, *a, **k)
    drawn.append(float(batch["x0"].sum()))
    return batch


T.Generator.__init__, T.MotionTextData.sample_batch = record_init, record_sample
paths = T.Paths(d / "features", d / "motions.parquet", d / "stats.json", d / "asfo.parquet", d / "difficulty.parquet",
                out)
tcfg = T.TrainConfig(steps=3, batch_size=4, max_frames=30, ckpt_every=3, log_every=1, val_every=3, warmup=1, threads=1)
T.train_generator(tcfg, GenConfig(**tiny), paths, progress=False)
rank = Ranks.from_env().rank
torch.save({"model": made[0].state_dict(), "drawn": drawn}, out.parent / f"gen_rank{rank}.pt")
"""


def test_generator_two_gloo_ranks_agree_and_only_rank0_writes(run_dir, tmp_path):
    """torchrun with 2 CPU ranks (gloo): each rank its own batches, averaged gradients → identical weights."""
    import torch
    from stage_runner import torchrun

    script = tmp_path / "gen_ddp.py"
    script.write_text(GEN_DDP)
    run = torchrun(script, str(run_dir), str(tmp_path / "gen"), repr(TINY))
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    r0, r1 = (torch.load(tmp_path / f"gen_rank{r}.pt", weights_only=True) for r in (0, 1))
    assert r0["drawn"] != r1["drawn"]  # different batches ...
    assert all(torch.equal(v, r1["model"][k]) for k, v in r0["model"].items())  # ... the same model
    single = torch.load(tmp_path / "gen" / "generator.pt", weights_only=True)
    assert all(torch.equal(v, r0["model"][k]) for k, v in single.items())  # rank 0 wrote it
    assert sorted(p.name for p in (tmp_path / "gen").iterdir()) == ["ckpt.pt", "feature_stats.json",
                                                                    "generator.json", "generator.pt"]


def test_generator_data_mixes_in_executed_clips(run_dir):
    """MotionTextData's ``extra`` clips (finetune_gen's executed motions) are drawn with probability
    ``extra_share``; the split's clips keep their ASFO proportions; captions are side-canonicalized like the
    split's; a clip of the wrong shape is named."""
    from phygile.core.text_encoder import cached_encoder
    from phygile.gen.data import MotionTextData

    d, enc = run_dir, cached_encoder(None)
    stats = FeatureStats.load(d / "stats.json")
    x, _ = load_split(d / "features", "train")
    args = (d / "features", "train", d / "motions.parquet", stats, enc, d / "asfo.parquet", d / "difficulty.parquet",
            16, True, True)
    base = MotionTextData(*args)
    extra = [(x[:40], "a person raises the right knee"), (x[40:100], "a person walks forward")]
    mixed = MotionTextData(*args, extra=extra, extra_share=0.4)
    n = len(base)
    assert len(mixed) == n + 2 and np.allclose(mixed.prob[:n] / 0.6, base.prob) and np.allclose(mixed.prob[n:], 0.2)
    picks = mixed.sample_batch(np.random.default_rng(0), 3000, 30)["clip"].numpy()
    assert abs(np.mean(picks >= n) - 0.4) < 0.03
    knee = mixed.clips[n]
    (tid, flip), = knee.captions
    assert mixed.text.texts[tid] == "a person raises the left knee" and flip  # trained as its left mirror
    assert np.array_equal(mixed.window(mixed.clips[n + 1], 0, 60, False), x[40:100])
    with pytest.raises(ValueError, match="extra clip 1"):
        MotionTextData(*args, extra=[extra[0], (x[:40, :10], "bad")], extra_share=0.4)
    with pytest.raises(ValueError, match="extra_share"):
        MotionTextData(*args, extra=extra, extra_share=0.0)
