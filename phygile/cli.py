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
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(message)s")
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
