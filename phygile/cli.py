"""``phygile``: the user's command line (the DVC stages are the scripts in ``stages/``, not this file).

    phygile generate "a person waves the left hand" --out wave.csv --render wave.gif
    phygile eval-tracking --policy models/gmt/policy.pt --out eval/       # tracking table + MCAP rollouts
    phygile eval-tracking --out eval/ --render mp4                        # + eval/renders/<policy>_<clip>.mp4
    phygile eval-tracking --motions my_clips/*.csv --fps 60 --out eval/   # any motion files (one "unlabeled" row)
    phygile perform "a person jumps forward" --seconds 6 --out jump   # executed motion + MCAP, success, MPJPE
    phygile export-onnx --policy models/gmt/policy.pt --out policy.onnx
    phygile check-params params.paper.yaml                              # every section, dotted-key errors

Each command calls the same library functions as the stages.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from phygile.core.io import atomic_path, write_json, write_text
from phygile.core.params import ParamsError, load_params, section

log = logging.getLogger("phygile")


def _robot(params: dict):
    from phygile.robot import G1, G1Config

    return G1(G1Config.from_params(params.get("robot")))


def _select_gl(cmd: str) -> int:
    """Choose the headless GL backend before mujoco is imported; 3 (after a message) when it cannot work."""
    from phygile.core.gl import gl_unavailable, select_gl_backend

    select_gl_backend()
    if why := gl_unavailable():
        print(f"{cmd}: cannot render: {why}", file=sys.stderr)
        return 3
    return 0


def _render_clip(cmd: str, robot, clip, text: str, paths: list[str]) -> int:
    """Render ``clip`` with its caption to every path (GIF and MP4 from the same frames); 3 when GL is missing."""
    from phygile.robot.render import RenderUnavailable, render_frames, write_animation
    from phygile.viz.sheet import draw_caption

    try:
        every = max(1, round(clip.fps / 25))
        frames = [draw_caption(f, f"“{text}”", f"t {k * every / clip.fps:5.2f} s")
                  for k, f in enumerate(render_frames(robot, clip.qpos, every=every, fps=clip.fps))]
        for path in paths:
            write_animation(frames, path, clip.fps / every)
    except RenderUnavailable as e:
        print(f"{cmd}: cannot render: {e}", file=sys.stderr)
        return 3
    print(f"{cmd}: rendered -> {', '.join(paths)}")
    return 0


def cmd_generate(args: argparse.Namespace) -> int:
    if args.render and (rc := _select_gl("generate")):
        return rc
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
    clip = t2m.to_clip(robot, feats, Path(args.out).stem, args.text, contact=not args.raw)
    out = resample(clip, args.fps)
    write_mjlab_csv(args.out, out)
    with atomic_path(Path(args.out).with_suffix(".npz")) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, features=feats.astype(np.float32), fps=np.float64(t2m.fps), text=np.str_(args.text))
    print(f"generate: {out.num_frames} frames at {args.fps:g} fps -> {args.out} (+ .npz features)")
    if args.render:
        return _render_clip("generate", robot, out, args.text, args.render)
    return 0


def _external_clips(params: dict, paths: list[str], fps: float | None, robot) -> list:
    """Motion files of any ingest format (mjlab CSV, npz, GMR pkl), validated and resampled like ``ingest``;
    every rejected file is printed with its reason (nothing is dropped silently)."""
    from phygile.data.ingest import IngestConfig, IngestError, ingest

    p = dict(section(params, "ingest"))
    p["sources"] = [{"path": path, "format": "auto", **({"fps": fps} if fps else {})} for path in paths]
    cfg = IngestConfig.from_params(p, fps=section(params, "features")["fps"])
    try:
        res = ingest(cfg, robot)
    except IngestError as e:
        raise SystemExit(f"eval-tracking: {e}") from None
    for rej in res.report["rejected"]:
        print(f"eval-tracking: rejected {rej['file']}: {rej['where']}: {rej['reason']}", file=sys.stderr)
    return res.clips


def _render_target(value: str, out: Path) -> tuple[Path, str]:
    """``--render`` of eval-tracking: an extension (``mp4``, ``.gif``) → ``OUT/renders/*.EXT``; else a folder
    (MP4s)."""
    ext = value.lower().lstrip(".")
    if ext in ("mp4", "gif"):
        return out / "renders", f".{ext}"
    return Path(value), ".mp4"


def cmd_eval_tracking(args: argparse.Namespace) -> int:
    if args.render and (rc := _select_gl("eval-tracking")):
        return rc
    from phygile.gmt.config import GMTConfig
    from phygile.gmt.evaluate import UNLABELED, TrackingEvalConfig, evaluate_policy_file, load_eval_clips
    from phygile.sim.randomization import DomainRandConfig

    params = load_params(args.params)
    cfg = TrackingEvalConfig.from_params(section(params, "eval_tracking"))
    if args.split:
        cfg.split = args.split
    gmt_cfg = GMTConfig.from_params(section(params, "gmt"))
    dr_cfg = DomainRandConfig.from_params(section(params, "domain_rand"))
    robot = _robot(params)
    pipeline = len(args.motions) == 1 and args.motions[0].endswith(".parquet")
    if pipeline:
        clips, levels = load_eval_clips(cfg, args.motions[0], args.difficulty, args.features)
    else:  # external files: one "unlabeled" row, every clip from its first frame to its end
        clips = _external_clips(params, args.motions, args.fps, robot)
        levels, cfg.split = [UNLABELED] * len(clips), "external"
    out = Path(args.out)
    result, per_clip, table = evaluate_policy_file(cfg, gmt_cfg, dr_cfg, robot, args.policy, clips, levels,
                                                   rollout_dir=out / "rollouts")
    write_json(out / "tracking.json", result)
    write_json(out / "tracking_clips.json", per_clip)
    write_text(out / "tracking.md", table)
    print(table)
    print(f"eval-tracking: {len(clips)} clips -> {out}/tracking.{{json,md}}, tracking_clips.json, rollouts/")
    if args.render:
        from phygile.robot.render import MotionRenderer, RenderUnavailable
        from phygile.viz.rollout import render_rollout_videos

        folder, ext = _render_target(args.render, out)
        names = [c["clip_id"] for c in per_clip["clips"]]
        try:
            with MotionRenderer(robot) as renderer:
                written = [p for mcap in sorted((out / "rollouts").glob("*.mcap"))
                           for p in render_rollout_videos(mcap, robot, gmt_cfg.tracked_bodies, names, folder, ext,
                                                          renderer=renderer, prefix=f"{mcap.stem}_")]
        except RenderUnavailable as e:
            print(f"eval-tracking: cannot render: {e}", file=sys.stderr)
            return 3
        print(f"eval-tracking: {len(written)} side-by-side videos (robot vs reference ghost) -> {folder}/")
    return 0


def cmd_perform(args: argparse.Namespace) -> int:
    """text → generate–simulate–select → the executed motion (exit 4 when it could not be executed to the end)."""
    if args.render and (rc := _select_gl("perform")):
        return rc
    import time

    from phygile.data.formats import write_mjlab_csv, write_mjlab_npz
    from phygile.finetune.execute import Tracker
    from phygile.finetune.horizon import PerformConfig, perform
    from phygile.finetune.rollout import write_performances
    from phygile.gen.inference import TextToMotion
    from phygile.gmt.config import GMTConfig

    t0 = time.perf_counter()
    params = load_params(args.params)
    cfg = PerformConfig.from_params(section(params, "perform"))
    for key in ("seed", "candidates", "max_tries", "tolerance_m", "negative"):
        if getattr(args, key) is not None:
            setattr(cfg, key, getattr(args, key))
    model, policy = Path(args.model), Path(args.policy)
    if not (model / "generator.pt").is_file():
        print(f"perform: {model}: no trained generator; run `dvc repro train_diffusion` (or pass --model)",
              file=sys.stderr)
        return 2
    if not policy.is_file():
        print(f"perform: {policy}: no trained tracker; run `dvc repro finetune_gmt` (or `train_gmt`, then pass "
              f"--policy models/gmt/policy.pt)", file=sys.stderr)
        return 2
    robot = _robot(params)
    tracker = Tracker(robot, policy, GMTConfig.from_params(section(params, "gmt")), nthread=cfg.nthread)
    gen = TextToMotion(model, threads=args.threads)
    res = perform(gen, tracker, [args.text], args.seconds, cfg)[0]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    clip = res.executed
    write_mjlab_csv(out.with_suffix(".csv"), clip)
    write_mjlab_npz(out.with_suffix(".npz"), robot, clip)
    write_mjlab_csv(out.with_name(out.name + "_reference.csv"), res.reference)
    write_performances(out.with_suffix(".mcap"), robot, [res])
    write_json(out.with_suffix(".json"), {**res.record(), "params": cfg.__dict__})
    wall = time.perf_counter() - t0
    rec = res.record()
    start_s = res.executions[0].steps / clip.fps if res.executions else 0.0
    print(f"perform: \"{args.text}\" {'EXECUTED' if res.success else 'NOT EXECUTED'}: "
          f"{rec['generated_executed_s']:.2f} of {args.seconds:g} s executed (after a {start_s:.2f} s standing start); "
          f"MPJPE {1000 * rec['mpjpe_m']:.0f} mm; {res.tries} candidates simulated in {len(res.segments)} segments; "
          f"{wall:.1f} s wall")
    if res.failure:
        print(f"perform: {res.failure}", file=sys.stderr)
    print(f"perform: -> {out.with_suffix('.csv')} (+ .npz, .mcap, .json, {out.name}_reference.csv)")
    if args.render and (rc := _render_clip("perform", robot, clip, args.text, args.render)):
        return rc
    return 0 if res.success else 4


def cmd_export_onnx(args: argparse.Namespace) -> int:
    from phygile.gmt.export import export_policy_file

    metrics = export_policy_file(args.policy, args.out)
    if args.metrics:
        write_json(args.metrics, metrics)
    print(f"export-onnx: {args.out} (obs {metrics['obs_dim']}, parity {metrics['parity_max_abs']:.1e})")
    return 0


def cmd_retarget(args: argparse.Namespace) -> int:
    """One human motion file → G1 (mjlab CSV + npz), with the quality report; params from ``retarget``."""
    if args.render and (rc := _select_gl("retarget")):
        return rc
    from phygile.data.errors import FormatError
    from phygile.data.formats import write_mjlab_csv, write_mjlab_npz
    from phygile.retarget.clip import retarget_clip
    from phygile.retarget.human import read_human
    from phygile.retarget.joint_map import load_joint_map
    from phygile.retarget.solver import Retargeter
    from phygile.retarget.stage import RetargetConfig

    params = load_params(args.params) if (args.params or Path("params.yaml").exists()) else {}
    cfg = RetargetConfig.from_params(params.get("retarget"))
    robot = _robot(params)
    try:
        human = read_human(args.path, "auto", args.fps, args.unit_scale, args.up_axis)
        rt = Retargeter(robot, load_joint_map(args.joint_map), cfg.solver)
        res = retarget_clip(human, rt, cfg.cleanup, cfg.gate)
    except (FormatError, FileNotFoundError, KeyError, ValueError) as e:
        print(f"retarget: {str(e).strip(chr(39))}", file=sys.stderr)
        return 2
    m = res.metrics
    print(f"retarget: {m['frames']} frames at {m['fps']:g} fps, scale {m['scale']}, keypoint error "
          f"{m['keypoint_error_mm']} mm, joint-limit violations {m['joint_limit_violations']}, self-collision "
          f"frames {m['self_collision_frames']}, skating {m['skating']} (input {m['input_skating']}), "
          f"{m['frames'] / max(res.solve_seconds, 1e-9):.0f} frames/s")
    if res.clip is None and not args.force:
        r = res.rejected or {}
        print(f"retarget: rejected by the quality gate: {r.get('where', '')}: {r.get('reason', '')} "
              "(--force writes it anyway)", file=sys.stderr)
        return 1
    from phygile.data.motion import MotionClip

    clip = res.clip
    if clip is None:  # --force: the cleaned-up motion the gate refused
        q = res.qpos
        clip = MotionClip(human.clip_id, human.fps, q[:, :3], q[:, 3:7], q[:, 7:], source=human.source)
    write_mjlab_csv(args.out, clip)
    write_mjlab_npz(Path(args.out).with_suffix(".npz"), robot, clip)
    if args.report:
        write_json(args.report, {"file": str(args.path), **m, "rejected": res.rejected})
    print(f"retarget: -> {args.out} (+ .npz)")
    if args.render:
        from phygile.robot.render import RenderUnavailable, render_frames, write_animation

        try:
            every = max(1, round(clip.fps / 25))
            frames = list(render_frames(robot, clip.qpos, every=every, fps=clip.fps))
            write_animation(frames, args.render, clip.fps / every)
        except RenderUnavailable as e:
            print(f"retarget: cannot render: {e}", file=sys.stderr)
            return 3
        print(f"retarget: rendered -> {args.render}")
    return 0


def check_all_sections(params: dict) -> list[str]:
    """Validate every section of a params file through its stage's config; returns the sections checked."""
    from phygile.data.ingest import IngestConfig
    from phygile.data.synth import SynthConfig
    from phygile.eval.execution import EvaluateConfig
    from phygile.eval.generation import EvalGenConfig
    from phygile.eval.train_evaluator import TrainEvaluatorConfig
    from phygile.features.extract import FeatureConfig
    from phygile.finetune.generator import FinetuneGenConfig
    from phygile.finetune.horizon import PerformConfig
    from phygile.finetune.tracker import FinetuneGMTConfig
    from phygile.gen.config import GenConfig
    from phygile.gen.train import TrainConfig
    from phygile.gmt.ablation import AblationConfig, variant_train_params
    from phygile.gmt.config import GMTConfig
    from phygile.gmt.evaluate import TrackingEvalConfig
    from phygile.gmt.train import GMTTrainConfig
    from phygile.label.config import LabelParams, TagsParams
    from phygile.retarget.stage import RetargetConfig
    from phygile.robot import G1Config
    from phygile.sim.randomization import DomainRandConfig
    from phygile.viz.previews import PreviewsConfig

    def diffusion(p: dict) -> None:
        p = dict(p)
        GenConfig.from_params(p.pop("model", None))
        TrainConfig.from_params(p)

    def evaluator(p: dict) -> None:
        p = dict(p)
        p.pop("seed", None)
        TrainEvaluatorConfig.from_params(p)

    def ablation(p: dict) -> None:  # every variant's train_gmt, as its stage builds it
        cfg = AblationConfig.from_params(p)
        for name in cfg.variants:
            variant_train_params(section(params, "train_gmt"), cfg, name)

    def features(p: dict) -> None:
        p = dict(p)
        p.pop("split", None), p.pop("split_salt", None)
        FeatureConfig.from_params(p)

    checks = {
        "robot": G1Config.from_params, "synthesize": SynthConfig.from_params, "retarget": RetargetConfig.from_params,
        "ingest": lambda p: IngestConfig.from_params(p, fps=float(section(params, "features").get("fps", 30))),
        "features": features, "label": LabelParams.from_params, "tags": TagsParams.from_params,
        "train_diffusion": diffusion, "evaluator": evaluator, "eval_generation": EvalGenConfig.from_params,
        "gmt": GMTConfig.from_params, "domain_rand": DomainRandConfig.from_params,
        "train_gmt": GMTTrainConfig.from_params, "eval_tracking": TrackingEvalConfig.from_params,
        "ablate_gmt": ablation,
        "previews": PreviewsConfig.from_params, "perform": PerformConfig.from_params,
        "finetune_gmt": FinetuneGMTConfig.from_params, "finetune_gen": FinetuneGenConfig.from_params,
        "evaluate": EvaluateConfig.from_params,
    }
    for name in params:
        checks[name](params[name] or {})
    return list(params)


def cmd_check_params(args: argparse.Namespace) -> int:
    path = args.file or args.params
    try:
        checked = check_all_sections(load_params(path))
    except ParamsError as e:
        print(f"{path or 'params.yaml'}: {e}", file=sys.stderr)
        return 2
    print(f"check-params: {path or 'params.yaml'}: {len(checked)} sections OK ({', '.join(checked)})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="phygile", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="cmd", required=True)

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
    s.add_argument("--render", nargs="+", default=None, metavar="FILE",
                   help="also render (lit scene, following camera) to FILE.gif and/or FILE.mp4, same frames")
    s.add_argument("--raw", action="store_true",
                   help="write the raw features inverse (no floor alignment / stance-foot clean-up)")
    s.set_defaults(func=cmd_generate)

    s = sub.add_parser("perform", help="text -> generate-simulate-select -> the motion the robot executed")
    s.add_argument("text")
    s.add_argument("--seconds", type=float, default=4.0, help="length after the standing start")
    s.add_argument("--out", required=True, help="output path stem: .csv/.npz (executed), .mcap, .json")
    s.add_argument("--model", default="models/gen/ours", help="a train_diffusion output folder")
    s.add_argument("--policy", default="models/gmt_ft/policy.pt", help="the tracker (default: the fine-tuned one)")
    s.add_argument("--seed", type=int, default=None, help="default: params perform.seed")
    s.add_argument("--candidates", type=int, default=None, help="continuations per round (perform.candidates)")
    s.add_argument("--max-tries", dest="max_tries", type=int, default=None, help="rounds per segment")
    s.add_argument("--tolerance", dest="tolerance_m", type=float, default=None, help="MPJPE tolerance (m)")
    s.add_argument("--negative", default=None, help="negative prompt")
    s.add_argument("--threads", type=int, default=2, help="torch threads of the generator")
    s.add_argument("--render", nargs="+", default=None, metavar="FILE", help="also render to FILE.gif / FILE.mp4")
    s.set_defaults(func=cmd_perform)

    s = sub.add_parser("eval-tracking", help="tracking table (MPJPE / MPJAE / MPJVE / success) + MCAP rollouts")
    s.add_argument("--policy", default="models/gmt/policy.pt")
    s.add_argument("--motions", nargs="+", default=["data/processed/motions.parquet"],
                   help="the pipeline's motions.parquet (then --difficulty/--features/--split apply), or motion "
                        "files / globs of any ingest format (mjlab CSV, npz, GMR pkl)")
    s.add_argument("--fps", type=float, default=None, help="frame rate of CSV motion files (npz/pkl carry theirs)")
    s.add_argument("--difficulty", default="data/processed/difficulty.parquet")
    s.add_argument("--features", default="data/processed/features")
    s.add_argument("--split", default=None, help="feature split (default: params eval_tracking.split)")
    s.add_argument("--out", required=True, help="output folder (never the pipeline's metrics/ or rollouts/)")
    s.add_argument("--render", default=None, metavar="DIR_OR_EXT",
                   help="also render each rollout clip side by side (robot solid, reference ghost, live MPJPE): "
                        "'mp4' or 'gif' -> OUT/renders/<policy>_<clip>.EXT, or a folder for MP4s")
    s.set_defaults(func=cmd_eval_tracking)

    s = sub.add_parser("retarget", help="human motion (BVH, joint positions) -> G1 mjlab CSV + npz, quality report")
    s.add_argument("path", help=".bvh, or .npz/.npy world joint positions (docs/retarget.md)")
    s.add_argument("--out", required=True, help="output mjlab CSV (an .npz is written next to it)")
    s.add_argument("--joint-map", default="generic", help="built-in map (generic, lafan1) or a YAML file")
    s.add_argument("--unit-scale", type=float, default=0.01, help="file units -> metres (default 0.01: centimetres)")
    s.add_argument("--up-axis", choices=("y", "z"), default="y")
    s.add_argument("--fps", type=float, default=None, help="override the file's frame rate")
    s.add_argument("--report", default=None, help="write the clip's quality metrics to this JSON file")
    s.add_argument("--force", action="store_true", help="write the clip even when the quality gate rejects it")
    s.add_argument("--render", default=None, metavar="GIF_OR_MP4", help="also render the result")
    s.add_argument("--params", default=None, help="params file for retarget.solver/cleanup/gate and robot")
    s.set_defaults(func=cmd_retarget)

    s = sub.add_parser("export-onnx", help="policy.pt -> ONNX (normalizer baked in), parity-checked")
    s.add_argument("--policy", default="models/gmt/policy.pt")
    s.add_argument("--out", required=True)
    s.add_argument("--metrics", default=None, help="also write the export metrics JSON here")
    s.set_defaults(func=cmd_export_onnx)

    s = sub.add_parser("check-params", help="validate every section of a params file (types, ranges, keys)")
    s.add_argument("file", nargs="?", default=None, help="params file (default: --params or ./params.yaml)")
    s.set_defaults(func=cmd_check_params)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(message)s")
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
