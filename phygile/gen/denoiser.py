"""Transformer denoiser m̂_θ(m_t, t, l) predicting clean motion (paper appendix "Motion Generation Module").

    h⁰ = W_in ∗ m_t + PE                         (262 → d, learned or sinusoidal frame positions)
    c  = MLP(sinusoidal(t))                      (timestep conditioning vector)
    per layer (DiT adaLN-Zero: LayerNorm without affine, (shift, scale, gate) = Linear(SiLU(c)), zero-init):
        h += g₁ · SelfAttn(mod₁(h))              masked over padded frames (key padding mask)
        h += g₂ · CrossAttn(mod₂(h), memory)     explicit softmax(QKᵀ/√d_h) → weights A (B, T, 1+N)
        h += g₃ · W₂ GELU(W₁ ∗ mod₃(h))          FFN
        h += g₄ · TPMoE(mod₄(h), c_i, A[..., 1:]) text-token-specific experts (if enabled)
    m̂_0 = W_out mod_out(h)                       (d → 262, zero-init)

``∗`` is a 1-D convolution over frames of ``temporal_kernel`` taps (zero padding at the sequence ends and at
padded frames; 1 = the paper's per-frame linear layer): a temporal inductive bias that a transformer of this
size does not learn in a CPU budget of steps: with 3 taps the sampled motion's joint acceleration fell about
eightfold, from 23× ground truth's to 2.9× (docs/generator.md "Temporal convolutions"; 2.5× in the pipeline's
current table, ``metrics/generation.md``).

The TP-MoE spatial mask uses the head-averaged cross-attention weights of the N *token* slots; the
summary slot (index 0 of the memory) is excluded, so A_ti over tokens sums to ≤ 1 (the rest went to the
summary). The TP-MoE branch is adaLN-modulated like the others (a choice of this implementation: it makes
the expert branch start at zero, as adaLN-Zero does for every sublayer). Every operation is per frame
except the self-attention (keys masked), the spatial mask's max (over valid frames only) and the frame
convolutions (their inputs zeroed at padded frames), so values at padded frames never influence valid frames;
outputs at padded frames are set to zero.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from phygile.gen.config import GenConfig
from phygile.gen.dropout import Dropout, dropout
from phygile.gen.schedule import timestep_embedding
from phygile.gen.tpmoe import TPMoE


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale[:, None]) + shift[:, None]


class FrameConv(nn.Module):
    """(B, T, C_in) → (B, T, C_out): a 1-D convolution over frames, ``kernel`` taps (odd), zero padding."""

    def __init__(self, c_in: int, c_out: int, kernel: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x.transpose(1, 2)).transpose(1, 2)


def frame_layer(c_in: int, c_out: int, kernel: int) -> nn.Module:
    """The per-frame ``nn.Linear`` at ``kernel`` 1 (the paper's, and its checkpoints' keys), else :class:`FrameConv`."""
    return nn.Linear(c_in, c_out) if kernel == 1 else FrameConv(c_in, c_out, kernel)


def masked(x: torch.Tensor, frame_mask: torch.Tensor, kernel: int) -> torch.Tensor:
    """``x`` zeroed at padded frames before a frame convolution (a per-frame layer needs no mask)."""
    return x if kernel == 1 else x * frame_mask[..., None].to(x.dtype)


class DecoderLayer(nn.Module):
    """adaLN-Zero decoder block: self-attention, cross-attention, FFN and (optionally) TP-MoE."""

    def __init__(self, cfg: GenConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.d, self.heads, self.dropout_p, self.kernel = d, cfg.n_heads, cfg.dropout, cfg.temporal_kernel
        self.n_sub = 4 if cfg.moe_enabled else 3
        self.norm = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.ada = nn.Linear(d, 3 * self.n_sub * d)
        nn.init.zeros_(self.ada.weight)
        nn.init.zeros_(self.ada.bias)
        self.qkv = nn.Linear(d, 3 * d)
        self.sa_out = nn.Linear(d, d)
        self.ca_q = nn.Linear(d, d)
        self.ca_kv = nn.Linear(d, 2 * d)
        self.ca_out = nn.Linear(d, d)
        self.ffn = nn.Sequential(
            frame_layer(d, cfg.ffn_dim, cfg.temporal_kernel), nn.GELU(), Dropout(cfg.dropout), nn.Linear(cfg.ffn_dim, d)
        )
        self.moe = (
            TPMoE(
                d,
                cfg.enc_dim,
                cfg.moe_experts,
                cfg.moe_hidden,
                cfg.moe_top_k,
                cfg.moe_gamma,
                cfg.moe_beta,
                cfg.moe_impl,
            )
            if cfg.moe_enabled
            else None
        )
        self.drop = Dropout(cfg.dropout)

    def _heads(self, x: torch.Tensor) -> torch.Tensor:  # (B, L, d) → (B, H, L, d_h)
        B, L, _ = x.shape
        return x.view(B, L, self.heads, self.d // self.heads).transpose(1, 2)

    def _merge(self, x: torch.Tensor) -> torch.Tensor:  # (B, H, L, d_h) → (B, L, d)
        B, _, L, _ = x.shape
        return x.transpose(1, 2).reshape(B, L, self.d)

    def self_attn(self, x: torch.Tensor, frame_mask: torch.Tensor) -> torch.Tensor:
        q, k, v = (self._heads(z) for z in self.qkv(x).chunk(3, dim=-1))
        key_mask = frame_mask[:, None, None, :]
        if self.training and self.dropout_p > 0:  # explicit, for the cheaper dropout of the weights
            scores = (q @ k.transpose(-2, -1)) / math.sqrt(self.d // self.heads)
            probs = scores.masked_fill(~key_mask, float("-inf")).softmax(dim=-1)
            y = dropout(probs, self.dropout_p) @ v
        else:
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=key_mask)
        return self.sa_out(self._merge(y))

    def cross_attn(
        self, x: torch.Tensor, memory: torch.Tensor, memory_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Explicit attention; returns (output (B, T, d), head-averaged weights A (B, T, 1+N))."""
        q = self._heads(self.ca_q(x))
        k, v = (self._heads(z) for z in self.ca_kv(memory).chunk(2, dim=-1))
        scores = (q @ k.transpose(-2, -1)) / math.sqrt(self.d // self.heads)
        probs = scores.masked_fill(~memory_mask[:, None, None, :], float("-inf")).softmax(dim=-1)  # (B, H, T, 1+N)
        y = dropout(probs, self.dropout_p, self.training) @ v
        return self.ca_out(self._merge(y)), probs.mean(dim=1)

    def forward(
        self,
        h: torch.Tensor,
        c: torch.Tensor,
        memory: torch.Tensor,
        memory_mask: torch.Tensor,
        token_emb: torch.Tensor,
        token_mask: torch.Tensor,
        frame_mask: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        mods = self.ada(F.silu(c)).chunk(3 * self.n_sub, dim=-1)
        shift, scale, gate = mods[0::3], mods[1::3], mods[2::3]

        h = h + gate[0][:, None] * self.drop(self.self_attn(modulate(self.norm(h), shift[0], scale[0]), frame_mask))
        y, attn = self.cross_attn(modulate(self.norm(h), shift[1], scale[1]), memory, memory_mask)
        h = h + gate[1][:, None] * self.drop(y)
        x = masked(modulate(self.norm(h), shift[2], scale[2]), frame_mask, self.kernel)
        h = h + gate[2][:, None] * self.drop(self.ffn(x))
        aux: dict[str, torch.Tensor] = {}
        if self.moe is not None:
            x = modulate(self.norm(h), shift[3], scale[3])
            dx, aux = self.moe(x, token_emb, token_mask, attn[:, :, 1:], frame_mask)  # token slots only
            h = h + gate[3][:, None] * self.drop(dx)
        return h, aux


class Denoiser(nn.Module):
    """x0-predicting transformer; see the module docstring."""

    def __init__(self, cfg: GenConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.in_proj = frame_layer(cfg.feat_dim, d, cfg.temporal_kernel)
        self.pos = nn.Parameter(torch.randn(cfg.max_frames, d) * 0.02) if cfg.pos_encoding == "learned" else None
        self.t_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.in_drop = Dropout(cfg.dropout)
        self.layers = nn.ModuleList(DecoderLayer(cfg) for _ in range(cfg.n_layers))
        self.norm_out = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.ada_out = nn.Linear(d, 2 * d)
        self.out = nn.Linear(d, cfg.feat_dim)
        for lin in (self.ada_out, self.out):
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)

    def positions(self, T: int, device: torch.device) -> torch.Tensor:
        if self.pos is None:
            return timestep_embedding(torch.arange(T, device=device), self.cfg.d_model)
        if T > self.pos.shape[0]:
            raise ValueError(f"sequence of {T} frames exceeds max_frames={self.pos.shape[0]}")
        return self.pos[:T]

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        memory: torch.Tensor,
        memory_mask: torch.Tensor,
        token_emb: torch.Tensor,
        token_mask: torch.Tensor,
        frame_mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """x_t (B, T, 262), t (B,) long, memory (B, 1+N, d), memory_mask (B, 1+N) bool, token_emb (B, N, enc_dim),
        token_mask (B, N) bool, frame_mask (B, T) bool (None = all valid) → (x0_hat (B, T, 262), aux).

        aux: ``lb_loss`` (scalar, mean over layers, unweighted; 0 without TP-MoE), and with TP-MoE
        ``p_bar`` (n_layers, K) mean routing probabilities and ``mask_mean`` (n_layers,) — both detached.
        """
        B, T, _ = x_t.shape
        if frame_mask is None:
            frame_mask = torch.ones(B, T, dtype=torch.bool, device=x_t.device)
        frame_mask, memory_mask, token_mask = frame_mask.bool(), memory_mask.bool(), token_mask.bool()
        h = self.in_drop(self.in_proj(masked(x_t, frame_mask, self.cfg.temporal_kernel))
                         + self.positions(T, x_t.device)[None])
        c = self.t_mlp(timestep_embedding(t, self.cfg.d_model))
        layer_aux = []
        for layer in self.layers:
            h, a = layer(h, c, memory, memory_mask, token_emb, token_mask, frame_mask)
            layer_aux.append(a)
        shift, scale = self.ada_out(F.silu(c)).chunk(2, dim=-1)
        x0_hat = self.out(modulate(self.norm_out(h), shift, scale)) * frame_mask[..., None].to(h.dtype)

        if self.cfg.moe_enabled and layer_aux:
            aux = {
                "lb_loss": torch.stack([a["lb_loss"] for a in layer_aux]).mean(),
                "p_bar": torch.stack([a["p_bar"] for a in layer_aux]),
                "mask_mean": torch.stack([a["mask_mean"] for a in layer_aux]),
            }
        else:
            aux = {"lb_loss": x_t.new_zeros(())}
        return x0_hat, aux
