"""Benchmark: GMT policy inference latency at batch 1 against the 20 ms (50 Hz) control budget.

Rows: the paper's actor (hidden [2048, 1024, 512]) and the CPU default ([256, 128]), both obs 616 → 29 actions,
random weights + a fitted rsl-rl ``EmpiricalNormalization`` baked into the ONNX graph
(:func:`phygile.gmt.export.export_policy_onnx`); plus ``models/gmt/policy.onnx`` when it exists (ONNX only).
Each row times onnxruntime (CPU EP) and, as the baseline, the torch eager module that was exported.

Run: ``.venv/bin/python bench/policy_latency.py [--iters 2000] [--warmup 200] [--threads 1]``.
Prints mean / p50 / p99 in ms, the share of the 20 ms budget (p99 / 20 ms) and torch-eager / onnxruntime.
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from rsl_rl.modules import EmpiricalNormalization
from torch import nn

from phygile.gmt.export import check_parity, export_policy_onnx, onnx_session

OBS_DIM, ACT_DIM = 616, 29
BUDGET_MS = 20.0
TRAINED = Path("models/gmt/policy.onnx")
SIZES: dict[str, list[int]] = {"paper [2048,1024,512]": [2048, 1024, 512], "cpu [256,128]": [256, 128]}


def build_actor(hidden: list[int], seed: int = 0) -> tuple[nn.Module, EmpiricalNormalization]:
    """ELU MLP actor (rsl-rl layout) and a normalizer fitted on shifted/scaled Gaussian observations."""
    torch.manual_seed(seed)
    dims = [OBS_DIM, *hidden]
    layers: list[nn.Module] = []
    for a, b in itertools.pairwise(dims):
        layers += [nn.Linear(a, b), nn.ELU()]
    actor = nn.Sequential(*layers, nn.Linear(dims[-1], ACT_DIM))
    norm = EmpiricalNormalization(OBS_DIM)
    norm.update(torch.randn(4096, OBS_DIM) * 2.0 + 1.0)
    return actor, norm.eval()


def time_ms(fn: Callable[[], object], iters: int, warmup: int) -> np.ndarray:
    """Per-call wall times in ms."""
    for _ in range(warmup):
        fn()
    out = np.empty(iters)
    for i in range(iters):
        t0 = time.perf_counter()
        fn()
        out[i] = (time.perf_counter() - t0) * 1e3
    return out


def _row(name: str, backend: str, t: np.ndarray) -> str:
    mean, p50, p99 = float(t.mean()), float(np.percentile(t, 50)), float(np.percentile(t, 99))
    return f"{name:<24} {backend:<12} {mean:8.3f} {p50:8.3f} {p99:8.3f} {p99 / BUDGET_MS:9.2%}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1, help="intra-op threads for onnxruntime and torch")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    obs = np.random.default_rng(0).standard_normal((1, OBS_DIM)).astype(np.float32)
    x = torch.from_numpy(obs)
    print(f"batch 1, {args.iters} iters after {args.warmup} warm-up, {args.threads} thread(s); budget {BUDGET_MS} ms")
    with tempfile.TemporaryDirectory() as tmp:
        models: list[tuple[str, Path, nn.Module | None]] = []
        for name, hidden in SIZES.items():
            actor, norm = build_actor(hidden)
            path = Path(tmp) / f"{hidden[0]}.onnx"
            module = export_policy_onnx(actor, norm, OBS_DIM, path)
            diff = check_parity(module, path, n=64)
            print(f"# {name}: {sum(p.numel() for p in module.parameters()) / 1e6:.2f} M params, parity {diff:.1e}")
            models.append((name, path, module))
        if TRAINED.exists():
            models.append((f"trained {TRAINED.name}", TRAINED, None))

        print(f"{'model':<24} {'backend':<12} {'mean ms':>8} {'p50 ms':>8} {'p99 ms':>8} {'p99/20ms':>9}")

        for name, path, module in models:
            sess = onnx_session(path, threads=args.threads)
            feed = {sess.get_inputs()[0].name: obs}
            t_ort = time_ms(lambda s=sess, f=feed: s.run(None, f), args.iters, args.warmup)
            print(_row(name, "onnxruntime", t_ort))
            if module is None:
                continue
            with torch.inference_mode():
                t_pt = time_ms(lambda m=module: m(x), args.iters, args.warmup)
            print(_row(name, "torch eager", t_pt), f"  torch/ort mean x{t_pt.mean() / t_ort.mean():.2f}")


if __name__ == "__main__":
    main()
