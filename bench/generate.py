"""Benchmark: generation latency per sample and real-time factor, DDPM-1000 vs DDIM-{50,10}, batch 1 and 32.

Run: ``.venv/bin/python bench/generate.py [--model models/gen/ours] [--seconds 3] [--ddpm-steps 1000]``.
Uses the trained generator when ``--model`` exists, else a freshly initialized model of the
``params.yaml: train_diffusion.model`` size (latency does not depend on the weights). Real-time factor =
seconds of motion generated per wall second (all samples of the batch counted). The baseline is DDPM
with all T steps, measured in the same run; each row prints its speed-up over it.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from phygile.core.params import load_params
from phygile.core.text_encoder import cached_encoder
from phygile.gen.config import GenConfig
from phygile.gen.sampler import Generator
from phygile.gen.train import load_generator

PROMPT = "a person walks forward then waves the right hand"


def load(model_dir: str | None) -> tuple[Generator, float, str]:
    if model_dir and (Path(model_dir) / "generator.pt").exists():
        model, _, meta = load_generator(model_dir)
        return model, float(meta["fps"]), f"trained model {model_dir}"
    p = dict(load_params().get("train_diffusion", {}).get("model", {}))
    return Generator(GenConfig.from_params(p)).eval(), 30.0, "untrained model of the params.yaml size"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--model", default="models/gen/ours")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--ddpm-steps", type=int, default=None, help="default: the model's T (1000)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--guidance", type=float, default=2.5)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model, fps, what = load(args.model)
    T = args.ddpm_steps or model.cfg.diffusion_steps
    length = round(args.seconds * fps)
    emb, mask = cached_encoder().tokens([PROMPT])
    print(f"# {what}; {length} frames ({args.seconds:g} s at {fps:g} fps), CFG s={args.guidance}, "
          f"{args.threads} threads")
    print(f"{'sampler':>10} {'batch':>5} {'s/batch':>9} {'ms/sample':>10} {'RTF':>8} {'speed-up':>9}")
    base: dict[int, float] = {}
    for steps, name in ((None, f"DDPM-{T}"), (50, "DDIM-50"), (10, "DDIM-10")):
        for batch in (1, 32):
            e, m = emb.expand(batch, -1, -1), mask.expand(batch, -1)
            g = torch.Generator().manual_seed(0)
            if steps is None and T != model.cfg.diffusion_steps:
                sampler_steps = T  # DDIM over T evenly spaced steps stands in for a shortened DDPM run
            else:
                sampler_steps = steps
            t0 = time.perf_counter()
            model.sample(e, m, length, steps=sampler_steps, guidance=args.guidance, generator=g)
            dt = time.perf_counter() - t0
            if steps is None:
                base[batch] = dt
            rtf = batch * args.seconds / dt
            print(f"{name:>10} {batch:>5} {dt:>9.2f} {1000 * dt / batch:>10.1f} {rtf:>8.2f} "
                  f"{base[batch] / dt:>8.1f}x")


if __name__ == "__main__":
    main()
