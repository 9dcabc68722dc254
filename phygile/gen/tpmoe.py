"""TP-MoE: token-specific experts mixed in parameter space, applied under a spatial mask.

Paper (appendix "Motion Generation Module"), for text tokens c_i (raw encoder embeddings) and frame
features x_t ∈ R^d:

    ω_i   = softmax(G(c_i)) ∈ Δ^K              G: 3-layer MLP enc_dim → d → d → K (SiLU)      (gate)
    ê(i)  = Σ_k ω_ik e_k                         parameters mixed: W1(i) = Σ_k ω_ik W1_k, b1(i), W2(i), b2(i)
    ê(i)(x) = W2(i) · GELU(W1(i) x + b1(i)) + b2(i)
    M_ti  = σ(γ (A_ti − β max_t' A_t'i))         A: cross-attention weights, frame t → token i      (spatial mask)
    Δx_t  = Σ_i M_ti ⊙ ê(i)(x_t)                 added residually by the denoiser
    L_lb  = K Σ_j (p̄_j − 1/K)²                   p̄_j: mean routing probability over valid tokens

Optional top-k routing keeps the k largest ω_ik and renormalises them. Because of the GELU, token
experts cannot be obtained by mixing expert *outputs*; the mixing must be in parameter space. Two exact
implementations (B batch, T frames, N tokens, K experts, d model width, h expert hidden):

* ``mixed``: materialise W1(i), W2(i) per token — memory O(B·N·d·h) for the mixed weights plus
  O(B·T·N·h) hidden; FLOPs ≈ 2·B·h·(N·K·d [mixing] + T·N·d [applying]) per matrix.
* ``basis`` (default for realistic sizes): by linearity W1(i) x = Σ_k ω_ik (W1_k x), so project every
  frame onto all K experts once, P = x W1_k (B, T, K, h), mix P per token, GELU → H (B, T, N, h), and fold
  the mask and the second-layer mixing into Z_tk = Σ_i M_ti ω_ik H_ti (B, T, K, h) before one matmul with
  the stacked W2. Memory O(B·T·N·h) (the unavoidable per-(frame, token) hidden), no (B, N, d, h) tensor;
  FLOPs ≈ 2·B·h·(T·K·d + T·N·K) per matrix.

``impl="auto"`` picks the cheaper by those counts. mixed − basis ∝ N·K·d + T·(d(N − K) − N·K), so
``basis`` wins whenever d(N − K) > N·K (e.g. per B·h, T=120, N=32, K=12, d=128: mixed 540k vs basis
230k); ``mixed`` only wins for prompts shorter than K tokens with long sequences. Either way the
per-(frame, token) hidden dominates training memory: pre-activation and GELU output, 2·B·T·N·h floats
per layer are kept for backward (small config, B=32, T=120, N=32: ≈250 MB per layer).

The load-balance loss uses the dense softmax probabilities (before any top-k truncation).
:func:`naive_reference` is the explicit per-token loop used by the tests.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def route(logits: torch.Tensor, top_k: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Gate logits (..., K) → (routing weights ω used for mixing, dense softmax probabilities p)."""
    probs = logits.softmax(dim=-1)
    if top_k is None or top_k >= probs.shape[-1]:
        return probs, probs
    vals, idx = probs.topk(top_k, dim=-1)
    w = torch.zeros_like(probs).scatter(-1, idx, vals)
    return w / w.sum(dim=-1, keepdim=True), probs


def spatial_mask(
    attn: torch.Tensor,
    token_mask: torch.Tensor | None = None,
    frame_mask: torch.Tensor | None = None,
    gamma: float = 24.0,
    beta: float = 0.25,
) -> torch.Tensor:
    """M_ti = σ(γ (A_ti − β max_t' A_t'i)) for A (B, T, N); max over *valid* frames; 0 at padded tokens/frames."""
    a_max_src = attn if frame_mask is None else attn.masked_fill(~frame_mask[:, :, None], float("-inf"))
    a_max = a_max_src.amax(dim=1, keepdim=True).clamp(min=0.0)  # (B, 1, N); clamp: an all-padded batch row
    m = torch.sigmoid(gamma * (attn - beta * a_max))
    if token_mask is not None:
        m = m * token_mask[:, None, :].to(m.dtype)
    if frame_mask is not None:
        m = m * frame_mask[:, :, None].to(m.dtype)
    return m


def load_balance_loss(probs: torch.Tensor, token_mask: torch.Tensor | None = None) -> torch.Tensor:
    """K Σ_j (p̄_j − 1/K)² with p̄ the mean of ``probs`` (B, N, K) over valid tokens (0 if none valid)."""
    K = probs.shape[-1]
    if token_mask is None:
        token_mask = torch.ones(probs.shape[:-1], dtype=torch.bool, device=probs.device)
    m = token_mask.to(probs.dtype)[..., None]
    n = m.sum()
    p_bar = (probs * m).sum(dim=(0, 1)) / n.clamp(min=1.0)
    loss = K * (p_bar - 1.0 / K).pow(2).sum()
    return torch.where(n > 0, loss, torch.zeros_like(loss))


class TPMoE(nn.Module):
    """Text-token-specific mixture of experts (see module docstring for the equations and cost)."""

    def __init__(
        self,
        d_model: int,
        enc_dim: int,
        num_experts: int = 12,
        hidden: int = 1024,
        top_k: int | None = None,
        gamma: float = 24.0,
        beta: float = 0.25,
        impl: str = "auto",
    ) -> None:
        super().__init__()
        if impl not in ("auto", "basis", "mixed"):
            raise ValueError(f"impl must be auto|basis|mixed, got {impl!r}")
        self.d, self.h, self.K = d_model, hidden, num_experts
        self.top_k, self.gamma, self.beta, self.impl = top_k, gamma, beta, impl
        self.gate = nn.Sequential(
            nn.Linear(enc_dim, d_model),
            nn.SiLU(),
            nn.Linear(d_model, d_model),
            nn.SiLU(),
            nn.Linear(d_model, num_experts),
        )
        # Expert k: x ↦ W2_k GELU(W1_k x + b1_k) + b2_k, stored stacked (x is a row vector: x @ W1_k).
        b1, b2 = 1.0 / math.sqrt(d_model), 1.0 / math.sqrt(hidden)
        self.w1 = nn.Parameter(torch.empty(num_experts, d_model, hidden).uniform_(-b1, b1))
        self.b1 = nn.Parameter(torch.empty(num_experts, hidden).uniform_(-b1, b1))
        self.w2 = nn.Parameter(torch.empty(num_experts, hidden, d_model).uniform_(-b2, b2))
        self.b2 = nn.Parameter(torch.empty(num_experts, d_model).uniform_(-b2, b2))

    def choose_impl(self, T: int, N: int) -> str:
        if self.impl != "auto":
            return self.impl
        mixed = N * self.K * self.d + T * N * self.d
        basis = T * self.K * self.d + T * N * self.K
        return "mixed" if mixed < basis else "basis"

    def forward(
        self,
        x: torch.Tensor,
        token_emb: torch.Tensor,
        token_mask: torch.Tensor,
        attn: torch.Tensor,
        frame_mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """x (B, T, d), token_emb (B, N, enc_dim), token_mask (B, N), attn (B, T, N) → Δx (B, T, d), aux.

        aux: ``lb_loss`` (unweighted), ``p_bar`` (K,) mean routing probability (detached),
        ``mask_mean`` mean spatial-mask value over valid (frame, token) pairs (detached).
        """
        w, probs = route(self.gate(token_emb), self.top_k)  # (B, N, K)
        m = spatial_mask(attn, token_mask, frame_mask, self.gamma, self.beta)  # (B, T, N), 0 at padded tokens
        if self.choose_impl(x.shape[1], token_emb.shape[1]) == "mixed":
            dx = self._mixed(x, w, m)
        else:
            dx = self._basis(x, w, m)
        tm = token_mask.to(probs.dtype)
        fm = torch.ones_like(x[..., 0]) if frame_mask is None else frame_mask.to(tm.dtype)
        n_valid, n_pairs = tm.sum().clamp(min=1.0), (fm[:, :, None] * tm[:, None, :]).sum().clamp(min=1.0)
        aux = {
            "lb_loss": load_balance_loss(probs, token_mask),
            "p_bar": ((probs * tm[..., None]).sum(dim=(0, 1)) / n_valid).detach(),
            "mask_mean": (m.sum() / n_pairs).detach(),
        }
        return dx, aux

    def _basis(self, x: torch.Tensor, w: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        B, T, _ = x.shape
        P = (x @ self.w1.permute(1, 0, 2).reshape(self.d, self.K * self.h)).view(B, T, self.K, self.h)  # x W1_k
        pre = w[:, None] @ P  # (B, T, N, h): Σ_k ω_ik (x_t W1_k) = x_t W1(i)
        pre += (w @ self.b1)[:, None]  # + b1(i)
        H = F.gelu(pre)
        mw = m[..., None] * w[:, None]  # (B, T, N, K): M_ti ω_ik
        Z = mw.transpose(-1, -2) @ H  # (B, T, K, h): Σ_i M_ti ω_ik H_ti
        out = Z.reshape(B, T, self.K * self.h) @ self.w2.reshape(self.K * self.h, self.d)
        return out + (m @ w) @ self.b2  # Σ_i M_ti b2(i)

    def _mixed(self, x: torch.Tensor, w: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        W1 = torch.einsum("bnk,kdh->bndh", w, self.w1)  # per-token mixed weights
        W2 = torch.einsum("bnk,khd->bnhd", w, self.w2)
        H = F.gelu(torch.einsum("btd,bndh->btnh", x, W1) + (w @ self.b1)[:, None])
        out = torch.einsum("btnh,bnhd->btd", H * m[..., None], W2)
        return out + m @ (w @ self.b2)


def naive_reference(
    moe: TPMoE,
    x: torch.Tensor,
    token_emb: torch.Tensor,
    token_mask: torch.Tensor,
    attn: torch.Tensor,
    frame_mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Per-token Python loop: build each valid token's mixed expert explicitly and sum M_ti ⊙ ê(i)(x_t). Tests only."""
    w, _ = route(moe.gate(token_emb), moe.top_k)
    m = spatial_mask(attn, token_mask, frame_mask, moe.gamma, moe.beta)
    dx = torch.zeros_like(x)
    for b in range(x.shape[0]):
        for i in range(token_emb.shape[1]):
            if not bool(token_mask[b, i]):
                continue
            W1 = sum(w[b, i, k] * moe.w1[k] for k in range(moe.K))
            b1 = sum(w[b, i, k] * moe.b1[k] for k in range(moe.K))
            W2 = sum(w[b, i, k] * moe.w2[k] for k in range(moe.K))
            b2 = sum(w[b, i, k] * moe.b2[k] for k in range(moe.K))
            e_i = F.gelu(x[b] @ W1 + b1) @ W2 + b2  # (T, d)
            dx[b] = dx[b] + m[b, :, i, None] * e_i
    return dx
