"""Text-to-motion generator (phygile.gen): shapes, masking, CFG, TP-MoE exactness, schedule, sampling."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from phygile.gen import (
    PAPER,
    CosineSchedule,
    Denoiser,
    GenConfig,
    Generator,
    TextCond,
    TPMoE,
    cfg_combine,
    load_balance_loss,
    naive_reference,
    route,
    spatial_mask,
    timestep_embedding,
)

FEAT = 262
ENC = 16


def tiny_cfg(**kw) -> GenConfig:
    base = dict(
        d_model=32,
        n_layers=2,
        n_heads=4,
        ffn_dim=64,
        dropout=0.1,
        enc_dim=ENC,
        max_frames=64,
        moe_experts=4,
        moe_hidden=24,
        diffusion_steps=50,
    )
    base.update(kw)
    return GenConfig(**base)


def randomize(module: nn.Module, std: float = 0.1, seed: int = 0) -> nn.Module:
    """Perturb every parameter (the zero-initialised adaLN/out layers would make tests trivial)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(torch.randn(p.shape, generator=g) * std)
    return module


def tokens(B: int, N: int, valid: list[int], seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    emb = torch.randn(B, N, ENC, generator=g)
    mask = torch.arange(N)[None] < torch.tensor(valid)[:, None]
    return emb, mask


@pytest.fixture
def gen() -> Generator:
    torch.manual_seed(0)
    return randomize(Generator(tiny_cfg())).eval()


# --- config ---------------------------------------------------------------------------------------
def test_config_params_and_paper() -> None:
    cfg = GenConfig.from_params({"d_model": 64, "n_heads": 4, "moe_top_k": 2})
    assert cfg.d_model == 64 and cfg.moe_top_k == 2 and cfg.feat_dim == FEAT
    with pytest.raises(KeyError, match=r"train_diffusion\.model"):
        GenConfig.from_params({"d_modell": 64})
    with pytest.raises(ValueError):
        GenConfig(moe_top_k=13)
    p = GenConfig.paper(enc_dim=768)
    assert (p.n_layers, p.d_model, p.ffn_dim, p.n_heads, p.moe_experts, p.moe_hidden) == (8, 512, 1024, 4, 12, 1024)
    assert p.enc_dim == 768 and PAPER["dropout"] == 0.1
    small = GenConfig()
    assert (small.n_layers, small.d_model, small.ffn_dim, small.moe_hidden, small.moe_experts) == (4, 128, 256, 256, 12)


# --- schedule -------------------------------------------------------------------------------------
def test_cosine_schedule_sanity() -> None:
    s = CosineSchedule(1000)
    ab = s.alphas_cumprod
    assert ab.shape == (1000,)
    assert bool((ab[1:] < ab[:-1]).all())
    assert ab[0] > 0.999 and ab[-1] < 1e-3
    assert bool((s.betas > 0).all()) and bool((s.betas <= 0.999).all())
    assert s.ddim_timesteps(5).tolist() == [999, 749, 500, 250, 0]
    assert s.ddim_timesteps(1000).tolist() == list(range(999, -1, -1))

    emb = timestep_embedding(torch.tensor([0, 7]), 10)
    assert emb.shape == (2, 10)
    assert torch.allclose(emb[0, :5], torch.ones(5)) and torch.allclose(emb[0, 5:], torch.zeros(5))


def test_q_sample_and_steps_are_consistent() -> None:
    """With the exact x0, a deterministic DDIM step maps q_sample(x0, t, ε) to q_sample(x0, t', ε)."""
    s = CosineSchedule(100)
    g = torch.Generator().manual_seed(0)
    x0, eps = torch.randn(3, 4, 5, generator=g), torch.randn(3, 4, 5, generator=g)
    t, tp = torch.tensor([90, 50, 10]), torch.tensor([60, 20, -1])
    x_t = s.q_sample(x0, t, eps)
    assert torch.allclose(s.predict_eps(x_t, t, x0), eps, atol=1e-4)
    x_prev = s.ddim_step(x_t, t, tp, x0)
    expect = torch.where(tp[:, None, None] >= 0, s.q_sample(x0, tp.clamp(min=0), eps), x0)
    assert torch.allclose(x_prev, expect, atol=1e-4)
    # DDPM at t = 0 returns the predicted x0 (no noise)
    z = s.ddpm_step(x_t, torch.zeros(3, dtype=torch.long), x0, g)
    assert torch.allclose(z, x0, atol=1e-5)
    # masked x0 loss ignores padded frames
    mask = torch.tensor([[1, 1, 0, 0]] * 3, dtype=torch.bool)
    bad = x0.clone()
    bad[:, 2:] += 100.0
    assert float(s.x0_loss(x0, bad, mask)) == 0.0 and float(s.x0_loss(x0, bad)) > 0


# --- TP-MoE ---------------------------------------------------------------------------------------
def _moe_inputs(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    B, T, N, d, E = 2, 5, 4, 8, 7
    x = torch.randn(B, T, d, generator=g, dtype=torch.float64)
    c = torch.randn(B, N, E, generator=g, dtype=torch.float64)
    attn = torch.randn(B, T, N, generator=g, dtype=torch.float64).softmax(-1) * 0.8
    token_mask = torch.tensor([[1, 1, 1, 0], [1, 1, 1, 1]], dtype=torch.bool)  # a padded token
    frame_mask = torch.tensor([[1, 1, 1, 1, 0], [1] * 5], dtype=torch.bool)
    return x, c, token_mask, attn, frame_mask


@pytest.mark.parametrize("impl", ["basis", "mixed"])
@pytest.mark.parametrize("top_k", [None, 2])
def test_tpmoe_matches_naive_reference(impl: str, top_k: int | None) -> None:
    torch.manual_seed(0)
    moe = TPMoE(8, 7, num_experts=3, hidden=6, top_k=top_k, impl=impl).double()
    x, c, tmask, attn, fmask = _moe_inputs()
    dx, aux = moe(x, c, tmask, attn, fmask)
    ref = naive_reference(moe, x, c, tmask, attn, fmask)
    assert dx.shape == x.shape
    torch.testing.assert_close(dx, ref, rtol=1e-5, atol=1e-10)
    assert aux["lb_loss"].ndim == 0 and aux["p_bar"].shape == (3,)

    # mixing expert *outputs* instead of parameters is a different function (GELU): the test can fail
    w, _ = route(moe.gate(c), top_k)
    m = spatial_mask(attn, tmask, fmask, moe.gamma, moe.beta)
    outs = torch.stack([F.gelu(x @ moe.w1[k] + moe.b1[k]) @ moe.w2[k] + moe.b2[k] for k in range(3)], dim=2)
    out_mix = torch.einsum("btn,bnk,btkd->btd", m, w, outs)
    assert not torch.allclose(out_mix, ref, rtol=1e-3)


def test_tpmoe_padded_token_has_no_effect() -> None:
    torch.manual_seed(0)
    moe = TPMoE(8, 7, num_experts=3, hidden=6).double()
    x, c, tmask, attn, fmask = _moe_inputs()
    c2, attn2 = c.clone(), attn.clone()
    c2[0, 3] = 50.0  # garbage at the padded token
    attn2[0, :, 3] = 0.9
    torch.testing.assert_close(moe(x, c, tmask, attn, fmask)[0], moe(x, c2, tmask, attn2, fmask)[0])
    lb1, lb2 = (float(moe(x, e, tmask, a, fmask)[1]["lb_loss"].detach()) for e, a in ((c, attn), (c2, attn2)))
    assert lb1 == pytest.approx(lb2) and lb1 > 0


def test_route_top_k_renormalises() -> None:
    logits = torch.tensor([[0.0, 1.0, 2.0, 3.0]])
    w, p = route(logits, top_k=2)
    assert torch.allclose(p, logits.softmax(-1))
    assert w[0, 0] == 0 and w[0, 1] == 0 and torch.allclose(w.sum(-1), torch.ones(1))
    assert torch.allclose(w[0, 3] / w[0, 2], torch.tensor(math.e))


def test_spatial_mask_formula() -> None:
    A = torch.tensor([[[0.8, 0.1], [0.2, 0.1], [0.05, 0.4]]])  # (B=1, T=3, N=2)
    sig = lambda z: 1.0 / (1.0 + math.exp(-z))  # noqa: E731
    M = spatial_mask(A, gamma=24.0, beta=0.25)
    # column maxima 0.8 and 0.4 → thresholds 0.2 and 0.1
    expect = [[sig(24 * 0.6), sig(0.0)], [sig(0.0), sig(0.0)], [sig(24 * -0.15), sig(24 * 0.3)]]
    torch.testing.assert_close(M, torch.tensor([expect]))
    # max over valid frames only; padded frame / token rows are zero
    fm = torch.tensor([[False, True, True]])
    tm = torch.tensor([[True, False]])
    M2 = spatial_mask(A, tm, fm, gamma=24.0, beta=0.25)
    expect2 = [[0.0, 0.0], [sig(24 * (0.2 - 0.05)), 0.0], [sig(24 * (0.05 - 0.05)), 0.0]]
    torch.testing.assert_close(M2, torch.tensor([expect2]))


def test_load_balance_loss() -> None:
    K = 6
    uniform = torch.full((3, 5, K), 1.0 / K)
    assert float(load_balance_loss(uniform)) == pytest.approx(0.0, abs=1e-12)
    collapsed = F.one_hot(torch.zeros(3, 5, dtype=torch.long), K).float()
    assert float(load_balance_loss(collapsed)) == pytest.approx(K - 1)  # K((1−1/K)² + (K−1)/K²)
    mixed = uniform.clone()
    mixed[:, 4] = collapsed[:, 4]
    mask = torch.ones(3, 5, dtype=torch.bool)
    mask[:, 4] = False  # the collapsed tokens are padding
    assert float(load_balance_loss(mixed, mask)) == pytest.approx(0.0, abs=1e-12)
    assert float(load_balance_loss(mixed)) > 0
    assert float(load_balance_loss(collapsed, torch.zeros(3, 5, dtype=torch.bool))) == 0.0


# --- denoiser -------------------------------------------------------------------------------------
def _denoise_inputs(gen: Generator, lengths: list[int], valid: list[int], N: int = 6, seed: int = 3):
    g = torch.Generator().manual_seed(seed)
    B, T = len(lengths), max(lengths)
    x_t = torch.randn(B, T, FEAT, generator=g)
    fm = torch.arange(T)[None] < torch.tensor(lengths)[:, None]
    t = torch.tensor([5, 40][:B])
    emb, tm = tokens(B, N, valid, seed)
    return x_t, t, fm, emb, tm


def test_output_shapes(gen: Generator) -> None:
    x_t, t, fm, emb, tm = _denoise_inputs(gen, [12, 8], [4, 6])
    cond = gen.conditioner(emb, tm)
    assert isinstance(cond, TextCond)
    assert (
        cond.memory.shape == (2, 1 + 6, 32) and cond.memory_mask.shape == (2, 7) and bool(cond.memory_mask[:, 0].all())
    )
    x0, aux = gen.denoise(x_t, t, cond, fm)
    assert x0.shape == (2, 12, FEAT)
    assert aux["lb_loss"].ndim == 0 and aux["p_bar"].shape == (2, 4) and aux["mask_mean"].shape == (2,)
    assert bool((x0[1, 8:] == 0).all())  # padded frames zeroed
    # without TP-MoE
    d = randomize(Denoiser(tiny_cfg(moe_enabled=False))).eval()
    y, a = d(x_t, t, cond.memory, cond.memory_mask, cond.token_emb, cond.token_mask, fm)
    assert y.shape == x0.shape and float(a["lb_loss"]) == 0.0
    # sinusoidal positions allow any length
    d2 = randomize(Denoiser(tiny_cfg(pos_encoding="sinusoidal", max_frames=4))).eval()
    assert d2(x_t, t, cond.memory, cond.memory_mask, cond.token_emb, cond.token_mask, fm)[0].shape == x0.shape


@pytest.mark.parametrize("kernel", [1, 3])  # per-frame layers, frame convolutions (temporal_kernel)
def test_padding_frames_do_not_affect_valid_frames(kernel: int) -> None:
    torch.manual_seed(0)
    gen = randomize(Generator(tiny_cfg(temporal_kernel=kernel))).eval()
    x_t, t, fm, emb, tm = _denoise_inputs(gen, [12, 7], [4, 6])
    cond = gen.conditioner(emb, tm)
    with torch.no_grad():
        y1, a1 = gen.denoise(x_t, t, cond, fm)
        x2 = x_t.clone()
        x2[1, 7:] = 1e3 * torch.randn(5, FEAT)
        y2, a2 = gen.denoise(x2, t, cond, fm)
    torch.testing.assert_close(y1[fm], y2[fm], rtol=1e-5, atol=1e-5)
    assert float(a1["lb_loss"]) == pytest.approx(float(a2["lb_loss"]))
    # and the test can fail: without the mask the padded frames do leak
    with torch.no_grad():
        y3, _ = gen.denoise(x2, t, cond, torch.ones_like(fm))
    assert not torch.allclose(y1[1, :7], y3[1, :7], atol=1e-3)


def test_frame_convolutions_see_their_neighbours() -> None:
    """``temporal_kernel`` 3: the input projection and every FFN's first layer mix a frame with its neighbours
    (a frame's output moves when only its neighbour's input does, attention and TP-MoE off; padding: the test
    above); kernel 1 keeps the paper's per-frame ``nn.Linear`` (its checkpoints' keys)."""
    from phygile.gen.denoiser import FrameConv

    torch.manual_seed(0)
    g3 = Generator(tiny_cfg(temporal_kernel=3))
    assert isinstance(g3.denoiser.in_proj, FrameConv) and isinstance(g3.denoiser.layers[0].ffn[0], FrameConv)
    assert isinstance(Generator(tiny_cfg()).denoiser.in_proj, nn.Linear)
    local = randomize(Generator(tiny_cfg(temporal_kernel=3, moe_enabled=False))).eval()  # TP-MoE's mask: a max
    for layer in local.denoiser.layers:  # no attention: frames interact through the convolutions only
        layer.self_attn = lambda x, frame_mask: torch.zeros_like(x)
    x_t, t, fm, emb, tm = _denoise_inputs(local, [12, 7], [4, 6])
    cond = local.conditioner(emb, tm)
    x3 = x_t.clone()
    x3[0, 5] += 1.0
    with torch.no_grad():
        y0, _ = local.denoise(x_t, t, cond, fm)
        y3, _ = local.denoise(x3, t, cond, fm)
    moved = (y3[0] - y0[0]).abs().amax(-1) > 1e-6
    assert moved[2:9].all() and not moved[:2].any() and not moved[9:].any()  # input + 2 layers of 3 taps: ±3 frames
    with pytest.raises(ValueError, match="temporal_kernel"):
        tiny_cfg(temporal_kernel=2)


def test_padding_tokens_do_not_affect_output(gen: Generator) -> None:
    x_t, t, fm, emb, tm = _denoise_inputs(gen, [10, 10], [3, 5], N=5)
    emb2 = torch.cat([emb, torch.zeros(2, 4, ENC)], dim=1)
    tm2 = torch.cat([tm, torch.zeros(2, 4, dtype=torch.bool)], dim=1)
    emb2[~tm2] = 7.0 * torch.randn(int((~tm2).sum()), ENC)  # garbage in padded slots (incl. inside row 0)
    with torch.no_grad():
        y1, a1 = gen.denoise(x_t, t, gen.conditioner(emb, tm), fm)
        y2, a2 = gen.denoise(x_t, t, gen.conditioner(emb2, tm2), fm)
        # also at the denoiser level, with untrimmed padded memory
        c = gen.conditioner(emb, tm)
        mem = torch.cat([c.memory, torch.randn(2, 4, 32)], dim=1)
        mm = torch.cat([c.memory_mask, torch.zeros(2, 4, dtype=torch.bool)], dim=1)
        te = torch.cat([c.token_emb, torch.randn(2, 4, ENC)], dim=1)
        tk = torch.cat([c.token_mask, torch.zeros(2, 4, dtype=torch.bool)], dim=1)
        y3, _ = gen.denoiser(x_t, t, mem, mm, te, tk, fm)
    torch.testing.assert_close(y1, y2, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(y1, y3, rtol=1e-5, atol=1e-5)
    assert float(a1["lb_loss"]) == pytest.approx(float(a2["lb_loss"]), abs=1e-6)


def test_dropped_text_is_prompt_independent(gen: Generator) -> None:
    x_t, t, fm, emb, tm = _denoise_inputs(gen, [9, 9], [3, 6])
    drop = torch.tensor([True, True])
    c1 = gen.conditioner(emb, tm, drop)
    c2 = gen.conditioner(torch.randn(2, 11, ENC), torch.ones(2, 11, dtype=torch.bool), drop)
    assert not bool(c1.token_mask.any()) and bool(c1.memory_mask[:, 0].all())
    torch.testing.assert_close(c1.memory[:, 0], c2.memory[:, 0], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(c1.memory[0, 0], c1.memory[1, 0], rtol=1e-5, atol=1e-6)
    with torch.no_grad():
        torch.testing.assert_close(gen.denoise(x_t, t, c1, fm)[0], gen.denoise(x_t, t, c2, fm)[0], rtol=1e-5, atol=1e-5)


# --- CFG --------------------------------------------------------------------------------------------
class MockDenoiser(nn.Module):
    """Output depends on the conditioning; records every call's batch size and token embeddings."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[int, torch.Tensor]] = []

    def forward(self, x_t, t, memory, memory_mask, token_emb, token_mask, frame_mask):
        self.calls.append((x_t.shape[0], token_emb.clone()))
        m = token_mask[..., None].float()
        s = (token_emb * m).sum(dim=(1, 2)) + 0.3 * memory[:, 0].sum(-1)
        return 0.5 * x_t + s[:, None, None] + 0.01 * t[:, None, None].float(), {"lb_loss": x_t.new_zeros(())}


def test_cfg_and_negative_prompt_arithmetic(gen: Generator) -> None:
    gen.denoiser = MockDenoiser()
    x_t, t, fm, emb, tm = _denoise_inputs(gen, [6, 6], [3, 4])
    neg_emb, neg_tm = tokens(2, 3, [2, 3], seed=9)
    cond = gen.conditioner(emb, tm)
    unc = gen.conditioner(emb, tm, drop=torch.ones(2, dtype=torch.bool))
    neg = gen.conditioner(neg_emb, neg_tm)
    p_c, p_u, p_n = (gen.denoise(x_t, t, c, fm)[0] for c in (cond, unc, neg))
    assert not torch.allclose(p_c, p_u) and not torch.allclose(p_c, p_n)
    s = 2.5
    torch.testing.assert_close(gen.predict_x0(x_t, t, fm, cond, unc, s), p_u + s * (p_c - p_u))
    torch.testing.assert_close(gen.predict_x0(x_t, t, fm, cond, neg, s), p_n + s * (p_c - p_n))
    torch.testing.assert_close(gen.predict_x0(x_t, t, fm, cond, unc, 1.0), p_c)
    torch.testing.assert_close(cfg_combine(p_c, p_u, 0.0), p_u)
    # one batched forward per guided prediction
    gen.denoiser.calls.clear()
    gen.predict_x0(x_t, t, fm, cond, neg, s)
    assert [c[0] for c in gen.denoiser.calls] == [4]

    # sample(): with a negative prompt, the second half of the batch carries the negative tokens
    gen.denoiser.calls.clear()
    gen.sample(emb, tm, 6, steps=3, guidance=s, negative=(neg_emb, neg_tm), generator=torch.Generator().manual_seed(0))
    assert [c[0] for c in gen.denoiser.calls] == [4, 4, 4]
    n_neg = gen.denoiser.calls[0][1][2:]
    torch.testing.assert_close(n_neg[:, :3][neg_tm], neg_emb[neg_tm])
    gen.denoiser.calls.clear()
    gen.sample(emb, tm, 6, steps=2, guidance=1.0)  # s = 1: conditional only
    assert [c[0] for c in gen.denoiser.calls] == [2, 2]


# --- sampling -------------------------------------------------------------------------------------
def test_prefix_and_target_clamping_ddim(gen: Generator) -> None:
    emb, tm = tokens(2, 5, [3, 5])
    g = torch.Generator().manual_seed(0)
    prefix = torch.randn(2, 5, FEAT, generator=g)
    target = torch.randn(2, FEAT, generator=g)
    lengths = [12, 9]
    out = gen.sample(
        emb, tm, lengths, steps=5, prefix=prefix, prefix_len=[3, 5], target_frame=target,
        generator=torch.Generator().manual_seed(1),
    )  # fmt: skip
    assert out.shape == (2, 12, FEAT) and bool(torch.isfinite(out).all())
    assert torch.equal(out[0, :3], prefix[0, :3]) and torch.equal(out[1, :5], prefix[1, :5])
    assert torch.equal(out[0, 11], target[0]) and torch.equal(out[1, 8], target[1])
    assert bool((out[1, 9:] == 0).all())
    assert not torch.allclose(out[0, 3:5], prefix[0, 3:5])  # beyond prefix_len: generated
    again = gen.sample(
        emb, tm, lengths, steps=5, prefix=prefix, prefix_len=[3, 5], target_frame=target,
        generator=torch.Generator().manual_seed(1),
    )  # fmt: skip
    assert torch.equal(out, again)  # deterministic given the generator
    with pytest.raises(ValueError):
        gen.sample(emb, tm, [4, 9], steps=2, prefix=prefix)  # prefix longer than a sequence


def test_ddpm_sampling_runs_all_steps() -> None:
    torch.manual_seed(0)
    gen = randomize(Generator(tiny_cfg(diffusion_steps=8)))
    gen.denoiser.calls = 0
    hook = gen.denoiser.register_forward_hook(lambda *a: setattr(gen.denoiser, "calls", gen.denoiser.calls + 1))
    emb, tm = tokens(2, 4, [2, 4])
    prefix = torch.randn(2, 2, FEAT)
    out = gen.sample(emb, tm, torch.tensor([7, 5]), steps=None, guidance=2.0, prefix=prefix)
    hook.remove()
    assert gen.denoiser.calls == 8 and gen.training  # mode restored
    assert out.shape == (2, 7, FEAT) and torch.equal(out[:, :2], prefix)


# --- training -------------------------------------------------------------------------------------
def test_training_loss_and_overfit_smoke() -> None:
    torch.manual_seed(0)
    gen = Generator(tiny_cfg(dropout=0.0, cond_drop=0.0, diffusion_steps=100))
    g = torch.Generator().manual_seed(0)
    B, T = 4, 16
    x0 = torch.randn(B, T, FEAT, generator=g) * 0.5 + torch.linspace(-1, 1, T)[None, :, None]
    fm = torch.arange(T)[None] < torch.tensor([16, 12, 16, 10])[:, None]
    emb, tm = tokens(B, 5, [3, 5, 4, 2])

    loss, logs = gen.training_loss(x0, fm, emb, tm, drop=torch.Generator().manual_seed(5))
    assert loss.ndim == 0 and set(logs) == {"loss", "x0_mse", "vel_mse", "lb_loss", "drop_frac"}
    loss.backward()
    assert all(p.grad is not None for p in gen.parameters() if p.requires_grad)
    gen.zero_grad()

    opt = torch.optim.Adam(gen.parameters(), lr=3e-3)
    losses = []
    for _ in range(50):  # fixed batch, fixed t / noise (same generator seed every step)
        loss, logs = gen.training_loss(x0, fm, emb, tm, drop=torch.Generator().manual_seed(7))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(logs["x0_mse"])
    assert losses[-1] < 0.5 * losses[0], losses[::10]


# --- mutation-testing follow-ups (issue #18) ---------------------------------------------------------------
def test_timestep_embedding_values() -> None:
    """[cos(t ω_j), sin(t ω_j)], ω_j = 10000^(−j/half), by hand; an odd width is zero-padded."""
    t = torch.tensor([7, 250])
    omega = [10000.0 ** (-j / 5) for j in range(5)]
    expect = [[math.cos(tt * w) for w in omega] + [math.sin(tt * w) for w in omega] for tt in (7, 250)]
    torch.testing.assert_close(timestep_embedding(t, 10), torch.tensor(expect), atol=1e-4, rtol=1e-5)
    odd = timestep_embedding(t, 11)
    assert odd.shape == (2, 11) and torch.equal(odd[:, 10], torch.zeros(2))
    torch.testing.assert_close(odd[:, :10], timestep_embedding(t, 10))


def test_ddim_with_eta_one_is_the_ddpm_posterior() -> None:
    """DDIM with η = 1 over one step t → t−1 is DDPM (Song et al. 2021, §4.1): σ² = β̃_t and the same mean
    μ̃ = c₀ m̂_0 + c_t m_t, so with the same noise draw both steps agree."""
    s = CosineSchedule(100)
    g = torch.Generator().manual_seed(3)
    x_t, x0 = torch.randn(4, 6, 5, generator=g), torch.randn(4, 6, 5, generator=g)
    t = torch.tensor([99, 60, 20, 1])
    ddpm = s.ddpm_step(x_t, t, x0, torch.Generator().manual_seed(9))
    ddim = s.ddim_step(x_t, t, t - 1, x0, eta=1.0, generator=torch.Generator().manual_seed(9))
    torch.testing.assert_close(ddim, ddpm, atol=2e-4, rtol=1e-4)
    # and the posterior variance by hand at one t: β̃ = β (1 − ᾱ_{t−1}) / (1 − ᾱ_t)
    ab = s.alphas_cumprod.double()
    beta = 1 - ab[60] / ab[59]
    assert float(s.post_std[60]) ** 2 == pytest.approx(float(beta * (1 - ab[59]) / (1 - ab[60])), rel=1e-4)


def test_vel_loss_sees_jitter_the_x0_loss_weighs_like_an_offset() -> None:
    """MDM's velocity term: a constant offset costs nothing, an alternating (frame-to-frame) error of the same
    size costs (2a)²; a pair with a padded frame is left out."""
    x0 = torch.zeros(1, 4, 2)
    offset, jitter = torch.full((1, 4, 2), 0.5), torch.tensor([0.5, -0.5, 0.5, -0.5])[None, :, None].expand(1, 4, 2)
    assert float(CosineSchedule.x0_loss(x0, offset)) == float(CosineSchedule.x0_loss(x0, jitter)) == 0.25
    assert float(CosineSchedule.vel_loss(x0, offset)) == 0.0
    assert float(CosineSchedule.vel_loss(x0, jitter)) == pytest.approx(1.0)
    bad = jitter.clone()
    bad[0, 3] = 100.0  # only frame 3 is off, and it is padded: pairs (0,1), (1,2) remain
    assert float(CosineSchedule.vel_loss(x0, bad, torch.tensor([[True, True, True, False]]))) == pytest.approx(1.0)


def test_vel_weight_enters_the_training_loss_and_zero_is_the_paper_loss() -> None:
    torch.manual_seed(0)
    B, T = 2, 8
    x0 = torch.randn(B, T, FEAT, generator=torch.Generator().manual_seed(0))
    fm = torch.ones(B, T, dtype=torch.bool)
    emb, tm = tokens(B, 4, [4, 3])
    base = randomize(Generator(tiny_cfg(dropout=0.0, diffusion_steps=50)))
    heavy = Generator(tiny_cfg(dropout=0.0, diffusion_steps=50, vel_weight=3.0))
    heavy.load_state_dict(base.state_dict())
    l0, logs0 = base.training_loss(x0, fm, emb, tm, drop=torch.Generator().manual_seed(2))
    l3, logs3 = heavy.training_loss(x0, fm, emb, tm, drop=torch.Generator().manual_seed(2))
    assert logs0["vel_mse"] == pytest.approx(logs3["vel_mse"]) and logs0["vel_mse"] > 0
    assert float(l0) == pytest.approx(logs0["x0_mse"] + 0.01 * logs0["lb_loss"], rel=1e-6)
    assert float(l3) == pytest.approx(float(l0) + 3.0 * logs0["vel_mse"], rel=1e-6)
    with pytest.raises(ValueError, match="vel_weight"):
        tiny_cfg(vel_weight=-1.0)


def test_x0_loss_one_valid_frame_and_sample_t() -> None:
    x0, hat = torch.zeros(1, 3, 4), torch.zeros(1, 3, 4)
    hat[0, 0] = 3.0  # the only valid frame is off by 3 on every dim: loss 9
    hat[0, 1:] = 100.0
    assert float(CosineSchedule.x0_loss(x0, hat, torch.tensor([[True, False, False]]))) == pytest.approx(9.0)
    s = CosineSchedule(50)
    a = s.sample_t(500, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a, s.sample_t(500, generator=torch.Generator().manual_seed(1)))
    assert not torch.equal(a, s.sample_t(500, generator=torch.Generator().manual_seed(2)))
    assert int(a.min()) == 0 and int(a.max()) == 49


def test_tpmoe_init_and_implementation_choice() -> None:
    """Expert weights start uniform in ±1/√fan_in (both signs); "auto" picks the cheaper contraction by the cost
    model mixed = N·K·d + T·N·d vs basis = T·K·d + T·N·K (K experts, d model width)."""
    torch.manual_seed(0)
    moe = TPMoE(16, 7, num_experts=4, hidden=64)
    for param, bound in ((moe.w1, 1 / 4), (moe.b1, 1 / 4), (moe.w2, 1 / 8), (moe.b2, 1 / 8)):
        p = param.detach()
        assert float(p.abs().max()) <= bound and float(p.min()) < -bound / 2 and float(p.max()) > bound / 2
    # K = 4, d = 16: T = 100, N = 2 → mixed 2·4·16 + 100·2·16 = 3328 < basis 100·4·16 + 100·2·4 = 7200
    assert moe.choose_impl(100, 2) == "mixed"
    # T = 10, N = 20 → mixed 20·64 + 10·20·16 = 4480 > basis 10·64 + 10·20·4 = 1440
    assert moe.choose_impl(10, 20) == "basis"
    # T = 4, N = 4 → mixed 4·64 + 4·4·16 = 512 > basis 4·64 + 4·4·4 = 320
    assert moe.choose_impl(4, 4) == "basis"
    # T = 10, N = 3 → mixed 3·64 + 10·3·16 = 672 < basis 10·64 + 10·3·4 = 760 (the T·N·K term decides)
    assert moe.choose_impl(10, 3) == "mixed"
    assert TPMoE(16, 7, num_experts=4, hidden=8, impl="mixed").choose_impl(10, 20) == "mixed"


def test_tpmoe_padding_in_the_middle_and_p_bar() -> None:
    torch.manual_seed(0)
    moe = TPMoE(8, 7, num_experts=3, hidden=6).double()
    x, c, _, attn, fmask = _moe_inputs()
    tmask = torch.tensor([[1, 0, 1, 1], [1, 1, 0, 1]], dtype=torch.bool)  # padded tokens before valid ones
    dx, aux = moe(x, c, tmask, attn, fmask)
    torch.testing.assert_close(dx, naive_reference(moe, x, c, tmask, attn, fmask), rtol=1e-5, atol=1e-10)
    # p̄ = mean routing probability over the 6 valid tokens
    _, probs = route(moe.gate(c), moe.top_k)
    torch.testing.assert_close(aux["p_bar"], probs[tmask].mean(0).detach())
    assert float(aux["p_bar"].sum()) == pytest.approx(1.0)


def test_spatial_mask_defaults_are_the_papers() -> None:
    """γ = 24, β = 0.25 by default (paper, TP-MoE): same as the explicit call."""
    A = torch.tensor([[[0.8, 0.1], [0.2, 0.1], [0.05, 0.4]]])
    torch.testing.assert_close(spatial_mask(A), spatial_mask(A, gamma=24.0, beta=0.25))
    assert float(spatial_mask(A)[0, 1, 0]) == pytest.approx(0.5)  # A = 0.2 = β · max 0.8: on the threshold


# --- dropout (phygile.gen.dropout) ----------------------------------------------------------------
def test_dropout_keep_rate_scale_and_independence() -> None:
    from phygile.gen.dropout import LANES, Dropout, dropout, keep_mask

    torch.manual_seed(0)
    n = 1 << 20
    for p in (0.1, 0.5, 0.9):
        keep = keep_mask((n,), p, torch.device("cpu"))
        q = round(p * LANES) / LANES
        assert abs(float(keep.float().mean()) - (1 - q)) < 5 * math.sqrt(q * (1 - q) / n)
        # the four lanes of one 64-bit draw are independent: neighbours agree as often as chance says
        k = keep.view(-1, 4).float()
        for a, b in ((0, 1), (1, 2), (2, 3), (0, 3)):
            both = float((k[:, a] * k[:, b]).mean())
            assert abs(both - (1 - q) ** 2) < 0.01
    x = torch.full((1 << 18,), 3.0)
    y = dropout(x, 0.1)
    values = torch.unique(y).tolist()
    assert len(values) == 2 and values[0] == 0.0
    assert values[1] == pytest.approx(3.0 / (1 - round(0.1 * LANES) / LANES), rel=1e-6)
    assert float(y.mean()) == pytest.approx(3.0, rel=0.01)  # the expectation is the identity
    # odd sizes, not a multiple of the four lanes
    assert dropout(torch.ones(3, 5, 7), 0.3).shape == (3, 5, 7)
    # identity in eval mode / at p = 0, zeros at p = 1
    m = Dropout(0.1).eval()
    assert m(x) is x and dropout(x, 0.0) is x and bool((dropout(x, 1.0) == 0).all())
    with pytest.raises(ValueError, match="dropout probability"):
        Dropout(1.5)


def test_dropout_repeatable_and_gradient_is_the_mask() -> None:
    from phygile.gen.dropout import LANES, dropout

    torch.manual_seed(3)
    a = dropout(torch.ones(1000), 0.25)
    torch.manual_seed(3)
    b = dropout(torch.ones(1000), 0.25)
    assert torch.equal(a, b)
    assert not torch.equal(a, dropout(torch.ones(1000), 0.25))  # the next draw differs
    x = torch.randn(500, requires_grad=True)
    y = dropout(x, 0.25)
    y.sum().backward()
    scale = 1.0 / (1.0 - round(0.25 * LANES) / LANES)
    torch.testing.assert_close(x.grad, (y != 0).float() * scale)
    torch.testing.assert_close(y, x.detach() * (y != 0) * scale)


def test_training_self_attention_matches_sdpa_when_nothing_is_dropped() -> None:
    """The explicit attention of the training path is the eval path's SDPA (p below 2^-17 drops nothing)."""
    torch.manual_seed(0)
    layer = randomize(Denoiser(tiny_cfg(dropout=1e-6))).layers[0]
    x = torch.randn(2, 9, 32)
    fm = torch.arange(9)[None] < torch.tensor([9, 5])[:, None]
    layer.train()
    y_train = layer.self_attn(x, fm)
    layer.eval()
    y_eval = layer.self_attn(x, fm)
    torch.testing.assert_close(y_train, y_eval, rtol=1e-5, atol=1e-6)
