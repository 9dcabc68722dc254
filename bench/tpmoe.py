"""Benchmark: the TP-MoE layer's training cost vs expert hidden size, tokens and frames, both implementations.

For each configuration, one forward + backward of :class:`phygile.gen.tpmoe.TPMoE` (B batch, T frames, N text
tokens, K experts, d model width, h expert hidden) is timed (median of ``--repeat`` after a warm-up), and the
memory autograd keeps for the backward is counted exactly (bytes of the distinct tensors saved for backward, via
``torch.autograd.graph.saved_tensors_hooks``). Both exact implementations are run: ``basis`` (project onto all K
experts, mix per token) and ``mixed`` (materialise every token's mixed weights); ``auto`` is the one
``TPMoE.choose_impl`` picks. The last columns are the ratios to the first row of the same sweep: a path that
scales linearly in h doubles when h doubles (issue #13: "no worse than linearly").

Run: ``.venv/bin/python bench/tpmoe.py [--device cpu] [--threads 2] [--repeat 5]``; the paper's width
(d 512, h 1024) with ``--paper`` (needs a GPU or patience).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from phygile.gen.tpmoe import TPMoE


def saved_bytes(fn) -> int:
    """Bytes of the distinct tensors autograd saves for backward while ``fn()`` runs (the training memory)."""
    seen: dict[tuple[int, int], int] = {}

    def pack(t: torch.Tensor) -> torch.Tensor:
        if t.device.type != "meta":
            key = (t.untyped_storage().data_ptr(), t.untyped_storage().nbytes())
            seen[key] = t.untyped_storage().nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        fn()
    return sum(seen.values())


def step_cost(moe: TPMoE, impl: str, B: int, T: int, N: int, enc: int, device: str, repeat: int) -> tuple[float, int]:
    """(median seconds of forward + backward, bytes saved for backward) of one TP-MoE call."""
    g = torch.Generator(device="cpu").manual_seed(0)
    x = torch.randn(B, T, moe.d, generator=g).to(device).requires_grad_(True)
    emb = torch.randn(B, N, enc, generator=g).to(device)
    tmask = torch.ones(B, N, dtype=torch.bool, device=device)
    attn = torch.rand(B, T, N, generator=g).to(device).softmax(-1)
    moe.impl = impl

    def fwd_bwd() -> None:
        dx, aux = moe(x, emb, tmask, attn)
        (dx.square().mean() + aux["lb_loss"]).backward()

    mem = saved_bytes(lambda: moe(x, emb, tmask, attn))
    fwd_bwd()  # warm-up
    times = []
    for _ in range(repeat):
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fwd_bwd()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), mem


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--paper", action="store_true", help="d 512, h up to 1024, B 128, T 196 (the paper's size)")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    if a.paper:
        d, K, enc, B, T, N, hs = 512, 12, 768, 128, 196, 32, (256, 512, 1024)
    else:  # params.yaml's generator (d 128, K 12, MiniLM 384) at its batch
        d, K, enc, B, T, N, hs = 128, 12, 384, 32, 120, 32, (64, 128, 256, 512)
    sweeps = {"hidden h": [(h, T, N) for h in hs],
              "frames T": [(hs[1], t, N) for t in (T // 2, T, 2 * T)],
              "tokens N": [(hs[1], T, n) for n in (8, 16, 32)]}
    print(f"TP-MoE forward+backward, {a.device}, {torch.get_num_threads()} threads, B {B}, K {K}, d {d}")
    print(f"{'sweep':>9} {'h':>5} {'T':>4} {'N':>3} {'auto':>6} {'basis ms':>9} {'MiB':>7} {'mixed ms':>9} "
          f"{'MiB':>7} {'auto x':>7} {'mem x':>6}")
    for name, rows in sweeps.items():
        first: tuple[float, float] | None = None
        for h, t, n in rows:
            torch.manual_seed(0)
            moe = TPMoE(d, enc, K, h).to(a.device)
            res = {impl: step_cost(moe, impl, B, t, n, enc, a.device, a.repeat) for impl in ("basis", "mixed")}
            moe.impl = "auto"
            auto = moe.choose_impl(t, n)
            at, am = res[auto]
            first = first or (at, am)
            print(f"{name:>9} {h:>5} {t:>4} {n:>3} {auto:>6} {1e3 * res['basis'][0]:9.1f} "
                  f"{res['basis'][1] / 2**20:7.1f} {1e3 * res['mixed'][0]:9.1f} {res['mixed'][1] / 2**20:7.1f} "
                  f"{at / first[0]:7.2f} {am / first[1]:6.2f}", flush=True)


if __name__ == "__main__":
    main()
