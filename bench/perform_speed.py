"""Benchmark: ``phygile perform`` wall time for a 6-second prompt against the 60 s goal (issue #11).

Uses the pipeline's models (``models/gen/ours``, the fine-tuned tracker ``models/gmt_ft/policy.pt``, or
``--policy``) and ``params.yaml: perform``. Rows, each the median of ``--repeats`` runs over the prompts:

* **perform** — the whole generate–simulate–select loop for one prompt of ``--seconds`` (the command minus
  process start and model loading, which are printed separately);
* **baseline** — one-shot generation of the same length plus one tracking run of it (no prefix, no
  candidates, no retries): the least any text → executed-motion path costs.

Run: ``.venv/bin/python bench/perform_speed.py [--seconds 6] [--repeats 3]``. Prints seconds per prompt,
candidates simulated, the ratio perform / baseline and perform / the 60 s goal.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

import numpy as np

from phygile.core.params import load_params, section
from phygile.eval.execution import Pair, one_shot
from phygile.finetune.execute import Tracker
from phygile.finetune.horizon import PerformConfig, perform
from phygile.gen.inference import TextToMotion
from phygile.gmt.config import GMTConfig
from phygile.robot import G1

GOAL_S = 60.0
PROMPTS = ("a person jumps forward", "a person walks forward and waves the left hand", "a person squats down")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--model", default="models/gen/ours")
    ap.add_argument("--policy", default="models/gmt_ft/policy.pt")
    a = ap.parse_args()
    params = load_params("params.yaml")
    cfg = PerformConfig.from_params(section(params, "perform"))
    t0 = time.perf_counter()
    robot = G1()
    tracker = Tracker(robot, a.policy, GMTConfig.from_params(section(params, "gmt")), nthread=cfg.nthread)
    gen = TextToMotion(a.model, threads=2)
    load_s = time.perf_counter() - t0
    loop, base, tries, ok = [], [], [], []
    for r in range(a.repeats):
        for k, text in enumerate(PROMPTS):
            t = time.perf_counter()
            (res,) = perform(gen, tracker, [text], a.seconds, PerformConfig(**{**cfg.__dict__, "seed": 100 * r + k}))
            loop.append(time.perf_counter() - t)
            tries.append(res.tries)
            ok.append(res.success)
            t = time.perf_counter()
            _, clips = one_shot(gen, robot, [Pair("b", text, "-", a.seconds)], cfg, seed=100 * r + k)
            tracker.execute(clips)
            base.append(time.perf_counter() - t)
    p, b = statistics.median(loop), statistics.median(base)
    print(f"perform_speed: {a.seconds:g} s prompts, {len(loop)} runs; models loaded in {load_s:.1f} s")
    print(f"  perform   {p:6.2f} s/prompt (max {max(loop):.2f}), {np.mean(tries):.1f} candidates, "
          f"executed {np.mean(ok):.2f}")
    print(f"  baseline  {b:6.2f} s/prompt (one-shot generation + one tracking run)")
    print(f"  ratio perform / baseline {p / b:.1f}x; perform + load / goal {GOAL_S:g} s: {(p + load_s) / GOAL_S:.2f}")


if __name__ == "__main__":
    main()
