"""Benchmark: GMT policy inference latency at batch 1 against the 20 ms (50 Hz) control budget.

Rows: the paper's actor (hidden [2048, 1024, 512]) and the CPU default ([256, 128]), both obs 616 → 29 actions,
random weights + a fitted rsl-rl ``EmpiricalNormalization`` baked into the ONNX graph
(:func:`phygile.gmt.export.export_policy_onnx`); the paper's mixture of experts at both sizes (K = 10 experts, top-2,
:class:`phygile.gmt.moe.MoEModel`, random weights and fitted normalizers; its graph runs the 2 candidate experts
only, fed its routing state at a carry-over step); plus ``models/gmt/policy.onnx`` when it exists (ONNX only).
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

from phygile.gmt.export import check_parity, export_policy_onnx, moe_parity_inputs, onnx_session, random_observations
from phygile.gmt.moe import MoEModel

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


def build_moe(hidden: list[int], experts: int = 10, top_k: int = 2, latent: int = 128) -> MoEModel:
    """The MoE actor (all ``experts`` unlocked) with normalizers fitted on shifted/scaled Gaussian observations."""
    from tensordict import TensorDict

    torch.manual_seed(0)
    obs = TensorDict({"policy": torch.randn(4096, OBS_DIM) * 2.0 + 1.0, "future": torch.randn(4096, 5, 65)},
                     batch_size=[4096])
    dist = {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "scalar"}
    m = MoEModel(obs, {"actor": ["policy"]}, "actor", ACT_DIM, hidden, "elu", True, dist, num_experts=experts,
                 top_k=top_k, latent_dim=latent, encoder_channels=latent, gate_hidden_dims=(2 * latent,))
    m.update_normalization(obs)
    return m.eval()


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
        for name, hidden in SIZES.items():
            moe = build_moe(hidden)
            path = Path(tmp) / f"moe{hidden[0]}.onnx"
            module = export_policy_onnx(moe, None, OBS_DIM, path)
            diff = check_parity(module, path, obs=random_observations(moe, OBS_DIM, n=16))
            print(f"# moe K=10 top-2 {name}: {sum(p.numel() for p in moe.parameters()) / 1e6:.2f} M params, "
                  f"parity {diff:.1e}")
            models.append((f"moe {name.split()[0]} K10 top2", path, module))
        if TRAINED.exists():
            models.append((f"trained {TRAINED.name}", TRAINED, None))

        print(f"{'model':<24} {'backend':<12} {'mean ms':>8} {'p50 ms':>8} {'p99 ms':>8} {'p99/20ms':>9}")

        for name, path, module in models:
            sess = onnx_session(path, threads=args.threads)
            if len(sess.get_inputs()) > 1 and module is None:
                print(f"{name:<24} (a MoE graph without its torch module: timed in the moe rows)")
                continue
            if len(sess.get_inputs()) > 1:  # the MoE graph: its routing state at a step that keeps the candidates
                feed = moe_parity_inputs(module, obs)
                feed["age"][:] = 1.0
                args_pt = tuple(torch.from_numpy(feed[k]) for k in module.input_names)
            else:
                feed, args_pt = {sess.get_inputs()[0].name: obs}, (x,)
            t_ort = time_ms(lambda s=sess, f=feed: s.run(None, f), args.iters, args.warmup)
            print(_row(name, "onnxruntime", t_ort))
            if module is None:
                continue
            with torch.inference_mode():
                t_pt = time_ms(lambda m=module, a=args_pt: m(*a), args.iters, args.warmup)
            print(_row(name, "torch eager", t_pt), f"  torch/ort mean x{t_pt.mean() / t_ort.mean():.2f}")


if __name__ == "__main__":
    main()
