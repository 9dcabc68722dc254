"""``phygile`` command line: one subcommand per pipeline stage (the DVC stages call these).

Each subcommand only reads params, calls the library and writes the stage's outputs.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from phygile.core.io import write_json
from phygile.core.params import load_params, section

log = logging.getLogger("phygile")


def _robot(params: dict):
    from phygile.robot import G1, G1Config

    return G1(G1Config.from_params(params.get("robot")))


def cmd_synthesize(args: argparse.Namespace) -> int:
    from phygile.data.synth import SynthConfig, synthesize

    params = load_params(args.params)
    cfg = SynthConfig.from_params(section(params, "synthesize"))
    metrics = synthesize(cfg, _robot(params), Path(args.out))
    write_json(args.metrics, metrics)
    log.info("synthesize: %d clips -> %s", metrics.get("num_clips", 0), args.out)
    return 0


def cmd_ingest(args: argparse.Namespace) -> int:
    from phygile.data.ingest import IngestConfig, IngestError, ingest
    from phygile.data.motion import write_motions

    params = load_params(args.params)
    cfg = IngestConfig.from_params(section(params, "ingest"), fps=section(params, "features")["fps"])
    try:
        res = ingest(cfg, _robot(params))
    except IngestError as e:
        print(str(e), file=sys.stderr)
        return 2
    write_motions(args.out, res.clips)
    write_json(args.report, res.report)
    r = res.report
    print(f"ingest: {r['clips']} clips ({r['subclips']} sub-clips, {r['total_seconds']:.0f} s) from "
          f"{r['accepted_files']} files; {len(r['rejected'])} rejected, {len(r['warnings'])} warnings -> {args.report}")
    for rej in r["rejected"][:20]:
        print(f"  rejected {rej['file']}: {rej['where']}: {rej['reason']}", file=sys.stderr)
    return 0


def cmd_features(args: argparse.Namespace) -> int:
    from phygile.features.stage import run_features

    params = load_params(args.params)
    summary = run_features(section(params, "features"), _robot(params), Path(args.motions), Path(args.out),
                           Path(args.stats))
    print(f"features: {summary}")
    return 0


def cmd_label(args: argparse.Namespace) -> int:
    from phygile.label.stage import run_label

    params = load_params(args.params)
    metrics = run_label(section(params, "label"), Path(args.motions), Path(args.manifest) if args.manifest else None,
                        Path(args.out))
    write_json(args.metrics, metrics)
    lib = metrics.get("library", {})
    hum = metrics.get("human_holdout", {})
    print(f"label [{metrics['backend']}]: {metrics['clips']} clips, {metrics['excluded']} excluded (levels 11-12), "
          f"library exact {lib.get('exact', float('nan')):.3f} / ±1 {lib.get('within_1', float('nan')):.3f}, "
          f"held-out human exact {hum.get('exact', float('nan')):.3f}, fallbacks {metrics['fallbacks']}")
    return 0


def cmd_tags(args: argparse.Namespace) -> int:
    from phygile.asfo.stage import run_tags

    params = load_params(args.params)
    summary = run_tags(section(params, "tags"), Path(args.motions), Path(args.out), Path(args.stats), Path(args.plot))
    print(f"tags: {summary}")
    return 0


def cmd_train_diffusion(args: argparse.Namespace) -> int:
    from phygile.gen.config import GenConfig
    from phygile.gen.train import Paths, TrainConfig, train_generator

    params = load_params(args.params)
    p = dict(section(params, "train_diffusion"))
    model_p = dict(p.pop("model", {}) or {})
    if args.variant == "no_tpmoe":
        model_p["moe_enabled"] = False  # the paper's ablation "Ours w/o TP-MoE", same budget
    elif args.variant != "ours":
        raise SystemExit(f"unknown variant {args.variant!r} (ours | no_tpmoe)")
    d = Path(args.data)
    paths = Paths(features=d / "features", motions=d / "motions.parquet", stats=d / "feature_stats.json",
                  asfo=d / "asfo.parquet", difficulty=d / "difficulty.parquet", out=Path(args.out),
                  live=Path(args.live) if args.live else None)
    summary = train_generator(TrainConfig.from_params(p), GenConfig.from_params(model_p), paths)
    resumed = summary.pop("resumed_from")  # run history, not a result: kept out of the DVC metrics
    write_json(args.summary or Path(args.out) / "summary.json", summary)
    print(f"train_diffusion[{args.variant}]: resumed from step {resumed}; {summary}")
    return 0


def cmd_generate(args: argparse.Namespace) -> int:
    if args.render:
        from phygile.core.gl import select_gl_backend

        select_gl_backend()  # before mujoco is imported
    import numpy as np

    from phygile.data.formats import write_mjlab_csv
    from phygile.data.ingest import resample
    from phygile.gen.inference import TextToMotion

    params = load_params(args.params) if (args.params or Path("params.yaml").exists()) else {}
    t2m = TextToMotion(args.model)
    length = round(args.seconds * t2m.fps) + 1
    feats = t2m.generate([args.text], length, negative=args.negative, guidance=args.guidance,
                         steps=None if args.steps == 0 else args.steps, seed=args.seed)[0]
    robot = _robot(params)
    clip = t2m.to_clip(robot, feats, Path(args.out).stem, args.text)
    out = resample(clip, args.fps)
    write_mjlab_csv(args.out, out)
    from phygile.core.io import atomic_path

    with atomic_path(Path(args.out).with_suffix(".npz")) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, features=feats.astype(np.float32), fps=np.float64(t2m.fps), text=np.str_(args.text))
    print(f"generate: {out.num_frames} frames at {args.fps:g} fps -> {args.out} (+ .npz features)")
    if args.render:
        from phygile.robot.render import RenderUnavailable, render_frames, write_animation

        try:
            every = max(1, round(args.fps / 25))
            write_animation(render_frames(robot, out.qpos, every=every), args.render, args.fps / every)
        except RenderUnavailable as e:
            print(f"generate: cannot render: {e}", file=sys.stderr)
            return 3
        print(f"generate: rendered -> {args.render}")
    return 0


TIMING_KEYS = ("train_seconds", "steps_per_second", "resumed_from")  # printed, kept out of DVC metrics (stable dvc.lock)


def cmd_train_evaluator(args: argparse.Namespace) -> int:
    from phygile.eval.train_evaluator import TrainEvaluatorConfig, train_evaluator

    params = load_params(args.params)
    p = dict(section(params, "evaluator"))
    seed = int(p.pop("seed", 0))
    cfg = TrainEvaluatorConfig.from_params(p)
    metrics = train_evaluator(cfg, None, args.motions, args.features, args.out, seed=seed,
                              live_dir=args.live or "dvclive/train_evaluator")
    timing = {k: metrics.pop(k) for k in TIMING_KEYS if k in metrics}
    write_json(args.metrics, metrics)
    test = metrics.get("test", {})
    print(f"train_evaluator: test R@3 {test.get('top3', float('nan')):.3f} ({timing})")
    return 0


def cmd_eval_generation(args: argparse.Namespace) -> int:
    from phygile.core.io import write_text
    from phygile.eval.generation import EvalGenConfig, evaluate_generation, markdown_table

    params = load_params(args.params)
    cfg = EvalGenConfig.from_params(section(params, "eval_generation"))
    models = {name: Path(path) for name, path in (m.split("=", 1) for m in args.model)}
    result = evaluate_generation(cfg, _robot(params), Path(args.evaluator), models, Path(args.features),
                                 Path(args.motions))
    write_json(args.metrics, result)
    labels = {"GT": "GT (test set)", "ours": "Ours", "no_tpmoe": "Ours w/o TP-MoE"}
    table = markdown_table(result, labels)
    write_text(args.table, "# Motion generation (test split)\n\n" + table)
    print(table)
    return 0


#: run history and timings: printed, kept out of the DVC metrics (a resumed run gives the same metrics file)
GMT_RUN_KEYS = ("train_time_s", "iterations_per_s", "env_steps_per_s", "start_iteration", "iterations_run", "last")


def _gmt_configs(params: dict):
    from phygile.gmt import GMTConfig
    from phygile.sim.randomization import DomainRandConfig

    return GMTConfig.from_params(section(params, "gmt")), DomainRandConfig.from_params(section(params, "domain_rand"))


def cmd_train_gmt(args: argparse.Namespace) -> int:
    from phygile.gmt.train import GMTTrainConfig, train_gmt

    params = load_params(args.params)
    cfg = GMTTrainConfig.from_params(section(params, "train_gmt"))
    gmt_cfg, dr_cfg = _gmt_configs(params)
    metrics = train_gmt(cfg, gmt_cfg, dr_cfg, _robot(params), args.motions, args.difficulty, args.out,
                        live_dir=args.live, features_dir=args.features)
    timing = {k: metrics.pop(k) for k in GMT_RUN_KEYS if k in metrics}
    write_json(args.metrics, metrics)
    b, t = metrics["baseline"], metrics["trained"]
    timing.pop("last", None)  # the last iteration's scalars are in the dvclive folder
    print(f"train_gmt: {timing}; episode {b['episode_length_s']:.2f} s -> "
          f"{t['episode_length_s']:.2f} s, MPJPE {b['mpjpe_m']:.3f} -> {t['mpjpe_m']:.3f} m, falls/s "
          f"{b['falls_per_s']:.2f} -> {t['falls_per_s']:.2f}")
    return 0


def cmd_eval_tracking(args: argparse.Namespace) -> int:
    from phygile.core.io import write_text
    from phygile.gmt.evaluate import TrackingEvalConfig, evaluate_tracking, markdown_table, zero_action_policy
    from phygile.gmt.train import load_policy

    params = load_params(args.params)
    cfg = TrackingEvalConfig.from_params(section(params, "eval_tracking"))
    gmt_cfg, dr_cfg = _gmt_configs(params)
    actor, meta = load_policy(args.policy)
    policies = {"trained": lambda obs: actor(obs), "zero_action": zero_action_policy}
    result = evaluate_tracking(cfg, gmt_cfg, dr_cfg, _robot(params), policies, args.motions, args.difficulty,
                               args.features, rollout_dir=args.rollouts, action_scale=meta["action_scale"])
    per_clip = {k: result[k].pop("per_clip") for k in policies}
    write_json(args.clips, {"clips": result.pop("clips"), **per_clip})
    write_json(args.metrics, result)
    table = markdown_table(result, {"trained": "GMT (PPO, MLP)", "zero_action": "Zero action"})
    write_text(args.table, f"# Motion tracking ({cfg.split} split)\n\n" + table)
    print(table)
    return 0


def cmd_export_onnx(args: argparse.Namespace) -> int:
    from phygile.gmt.export import check_parity, export_policy_onnx, random_observations
    from phygile.gmt.train import load_policy

    actor, meta = load_policy(args.policy)
    obs_dim = int(sum(meta["obs_shapes"][g][0] for g in meta["obs_groups"]["actor"]))
    module = export_policy_onnx(actor, None, obs_dim, args.out)
    parity = check_parity(module, args.out, obs=random_observations(actor, obs_dim))
    if parity >= 1e-5:
        raise SystemExit(f"export-onnx: {args.out} differs from the torch policy by {parity:.2e} (>= 1e-5)")
    write_json(args.metrics, {"obs_dim": obs_dim, "num_actions": meta["num_actions"], "iteration": meta["iteration"],
                              "parity_max_abs": parity})
    print(f"export-onnx: {args.out} (obs {obs_dim}, parity {parity:.1e})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="phygile", description=__doc__)
    p.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("synthesize", help="write the procedural G1 motion library (mjlab CSV + HumanML3D texts)")
    s.add_argument("--out", default="data/raw/synth")
    s.add_argument("--metrics", default="metrics/synth.json")
    s.set_defaults(func=cmd_synthesize)

    s = sub.add_parser("ingest", help="read, validate and resample motion sources into motions.parquet")
    s.add_argument("--out", default="data/processed/motions.parquet")
    s.add_argument("--report", default="data/processed/ingest_report.json")
    s.set_defaults(func=cmd_ingest)

    s = sub.add_parser("features", help="262-D robot features, block-wise stats, train/val/test split")
    s.add_argument("--motions", default="data/processed/motions.parquet")
    s.add_argument("--out", default="data/processed/features")
    s.add_argument("--stats", default="data/processed/feature_stats.json")
    s.set_defaults(func=cmd_features)

    s = sub.add_parser("label", help="12-level motor-difficulty labels (offline lexicon + MiniLM, or an LLM)")
    s.add_argument("--motions", default="data/processed/motions.parquet")
    s.add_argument("--manifest", default="data/raw/synth/manifest.json", help="ground truth for the accuracy metrics")
    s.add_argument("--out", default="data/processed/difficulty.parquet")
    s.add_argument("--metrics", default="metrics/label.json")
    s.set_defaults(func=cmd_label)

    s = sub.add_parser("tags", help="ASFO action tags, oversampling multipliers r_j and mirror probabilities")
    s.add_argument("--motions", default="data/processed/motions.parquet")
    s.add_argument("--out", default="data/processed/asfo.parquet")
    s.add_argument("--stats", default="data/processed/tag_stats.json")
    s.add_argument("--plot", default="metrics/tag_frequency.csv")
    s.set_defaults(func=cmd_tags)

    s = sub.add_parser("train-diffusion", help="train the text-to-motion generator (TP-MoE or the ablation)")
    s.add_argument("--variant", default="ours", help="ours (TP-MoE) | no_tpmoe (ablation, same budget)")
    s.add_argument("--data", default="data/processed", help="folder with features/, motions.parquet, asfo, labels")
    s.add_argument("--out", default="models/gen/ours")
    s.add_argument("--live", default=None, help="dvclive folder for curves")
    s.add_argument("--summary", default=None, help="summary metrics JSON")
    s.set_defaults(func=cmd_train_diffusion)

    s = sub.add_parser("generate", help="text -> G1 motion (mjlab CSV + .npz features), optionally rendered")
    s.add_argument("text")
    s.add_argument("--model", default="models/gen/ours", help="a train_diffusion output folder")
    s.add_argument("--seconds", type=float, default=4.0)
    s.add_argument("--negative", default=None, help="negative prompt, e.g. 'no walking'")
    s.add_argument("--guidance", type=float, default=2.5, help="classifier-free guidance scale s")
    s.add_argument("--steps", type=int, default=20, help="DDIM steps; 0 = full DDPM over all T steps")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--fps", type=float, default=50.0, help="frame rate of the written CSV")
    s.add_argument("--out", required=True, help="mjlab 36-column CSV path")
    s.add_argument("--render", default=None, help="also render to .gif (or .mp4 with imageio-ffmpeg)")
    s.set_defaults(func=cmd_generate)

    s = sub.add_parser("train-evaluator", help="contrastive text-motion evaluator for the generation metrics")
    s.add_argument("--motions", default="data/processed/motions.parquet")
    s.add_argument("--features", default="data/processed/features")
    s.add_argument("--out", default="models/evaluator")
    s.add_argument("--metrics", default="metrics/evaluator.json")
    s.add_argument("--live", default=None)
    s.set_defaults(func=cmd_train_evaluator)

    s = sub.add_parser("eval-generation", help="FID, R-precision, MM-Dist, Diversity, MModality, physics")
    s.add_argument("--evaluator", default="models/evaluator/evaluator.pt")
    s.add_argument("--model", action="append", default=[], help="NAME=DIR of a generator (repeatable)")
    s.add_argument("--features", default="data/processed/features")
    s.add_argument("--motions", default="data/processed/motions.parquet")
    s.add_argument("--metrics", default="metrics/generation.json")
    s.add_argument("--table", default="metrics/generation.md")
    s.set_defaults(func=cmd_eval_generation)

    s = sub.add_parser("train-gmt", help="PPO training of the general motion tracker (rsl-rl, MuJoCo batch)")
    s.add_argument("--motions", default="data/processed/motions.parquet")
    s.add_argument("--difficulty", default="data/processed/difficulty.parquet")
    s.add_argument("--features", default="data/processed/features", help="for the train/val/test split")
    s.add_argument("--out", default="models/gmt")
    s.add_argument("--live", default=None, help="dvclive directory")
    s.add_argument("--metrics", default="metrics/train_gmt.json")
    s.set_defaults(func=cmd_train_gmt)

    s = sub.add_parser("eval-tracking", help="MPJPE / MPJAE / MPJVE / success per level, MCAP rollouts")
    s.add_argument("--policy", default="models/gmt/policy.pt")
    s.add_argument("--motions", default="data/processed/motions.parquet")
    s.add_argument("--difficulty", default="data/processed/difficulty.parquet")
    s.add_argument("--features", default="data/processed/features")
    s.add_argument("--rollouts", default="rollouts", help="directory for <policy>.mcap")
    s.add_argument("--metrics", default="metrics/tracking.json")
    s.add_argument("--clips", default="metrics/tracking_clips.json", help="per-clip results")
    s.add_argument("--table", default="metrics/tracking.md")
    s.set_defaults(func=cmd_eval_tracking)

    s = sub.add_parser("export-onnx", help="policy.pt -> ONNX (normalizer baked in), parity-checked")
    s.add_argument("--policy", default="models/gmt/policy.pt")
    s.add_argument("--out", default="models/gmt/policy.onnx")
    s.add_argument("--metrics", default="metrics/export_onnx.json")
    s.set_defaults(func=cmd_export_onnx)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(message)s")
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
