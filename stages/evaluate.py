"""DVC stage ``evaluate``: the final report — execution table (GT clips / Ours / Ours [Fine-tuned] / Ours w/o
prefix guidance, per difficulty level; with ``--finetuned-generator`` the fine-tuned generator's rows), the
generation table with the fine-tuned rows, the tracking table;
``metrics/report.md``, ``metrics/report.json``, ``dvc plots`` CSVs and MCAP rollouts of the loop.

Params: ``evaluate``, ``perform``, ``gmt``, ``robot``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from phygile.core.io import write_csv, write_json, write_text
from phygile.core.params import load_params, section
from phygile.eval.execution import EvaluateConfig, evaluate, markdown_report, plot_rows
from phygile.finetune.horizon import PerformConfig
from phygile.finetune.rollout import write_performances
from phygile.gmt.config import GMTConfig
from phygile.robot import G1, G1Config


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--evaluator", default="models/evaluator/evaluator.pt")
    ap.add_argument("--generator", default="models/gen/ours")
    ap.add_argument("--policy", default="models/gmt/policy.pt", help="the trained tracker")
    ap.add_argument("--finetuned", default="models/gmt_ft/policy.pt", help="the fine-tuned tracker")
    ap.add_argument("--finetuned-generator", default=None,
                    help="the fine-tuned generator (finetune_gen): adds its rows; none by default")
    ap.add_argument("--features", default="data/processed/features")
    ap.add_argument("--motions", default="data/processed/motions.parquet")
    ap.add_argument("--difficulty", default="data/processed/difficulty.parquet")
    ap.add_argument("--tracking", default="metrics/tracking.md", help="eval_tracking's table, quoted in the report")
    ap.add_argument("--rollouts", default="rollouts/perform", help="folder for the loop's MCAP rollouts")
    ap.add_argument("--metrics", default="metrics/report.json")
    ap.add_argument("--report", default="metrics/report.md")
    ap.add_argument("--plots", default="metrics/report", help="folder for the dvc plots CSVs")
    a = ap.parse_args(argv)
    params = load_params(a.params)
    cfg = EvaluateConfig.from_params(section(params, "evaluate"))
    pcfg = PerformConfig.from_params(section(params, "perform"))
    robot = G1(G1Config.from_params(params.get("robot")))
    result, perf = evaluate(cfg, pcfg, GMTConfig.from_params(section(params, "gmt")), robot, Path(a.evaluator),
                            Path(a.generator), {"trained": Path(a.policy), "finetuned": Path(a.finetuned)},
                            Path(a.features), Path(a.motions), Path(a.difficulty),
                            finetuned_generator=Path(a.finetuned_generator) if a.finetuned_generator else None)
    write_json(a.metrics, result)
    tracking = Path(a.tracking).read_text(encoding="utf-8") if Path(a.tracking).is_file() else None
    report = markdown_report(result, tracking)
    write_text(a.report, report)
    per_level, physics = plot_rows(result)
    write_csv(Path(a.plots) / "executed_per_level.csv", per_level)
    write_csv(Path(a.plots) / "physics.csv", physics)
    for name, runs in perf.items():
        write_performances(Path(a.rollouts) / f"{name}.mcap", robot, runs[: cfg.mcap_prompts])
    print(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
