"""Text conditioning: frozen-encoder token embeddings → cross-attention memory (paper "Motion Generation Module").

The frozen encoder runs *outside* this module (training precomputes token embeddings once). Here:

    h_i = W_p c_i + b_p                                  (enc_dim → d_model, per token)
    s   = MHA(q, {h_i}, {h_i})                            (learnable query q, ``pool_heads``-head pooling)
    memory = [s; h_1 … h_N]  ∈ R^{(1+N)×d},   memory_mask = [1; token_mask]

Classifier-free guidance ("text embedding zeroed"): for rows with ``drop`` the encoder embeddings c_i
are zeroed *before* projection and the token slots are masked out, so the memory holds only the summary
slot. The pooled summary of identical zero-tokens is the constant out_proj(W_v b_p): the unconditional
memory is one well-defined learned vector, independent of the prompt and of its length. Rows without any
valid token (empty text) are treated as dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from phygile.gen.dropout import Dropout


@dataclass
class TextCond:
    """Conditioning handed to the denoiser (all batch-first)."""

    memory: torch.Tensor  # (B, 1+N, d) — [summary; projected tokens]
    memory_mask: torch.Tensor  # (B, 1+N) bool — summary always valid
    token_emb: torch.Tensor  # (B, N, enc_dim) raw encoder embeddings (zeroed where dropped), for the TP-MoE gate
    token_mask: torch.Tensor  # (B, N) bool (all False where dropped)

    def __getitem__(self, idx: slice | torch.Tensor) -> TextCond:
        return TextCond(self.memory[idx], self.memory_mask[idx], self.token_emb[idx], self.token_mask[idx])


def pad_tokens(token_emb: torch.Tensor, token_mask: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Right-pad (B, N, E) embeddings and (B, N) mask with zeros / False to N = n."""
    extra = n - token_emb.shape[1]
    if extra < 0:
        raise ValueError(f"cannot pad {token_emb.shape[1]} tokens down to {n}")
    if extra == 0:
        return token_emb, token_mask
    return F.pad(token_emb, (0, 0, 0, extra)), F.pad(token_mask, (0, extra), value=False)


class TextConditioner(nn.Module):
    """Token projection + attention-pooled summary token; builds the cross-attention memory."""

    def __init__(
        self, enc_dim: int, d_model: int, pool_heads: int = 4, max_tokens: int = 32, dropout: float = 0.0
    ) -> None:
        super().__init__()
        if d_model % pool_heads:
            raise ValueError("d_model must be divisible by pool_heads")
        self.enc_dim, self.d_model, self.heads, self.max_tokens = enc_dim, d_model, pool_heads, max_tokens
        self.proj = nn.Linear(enc_dim, d_model)
        self.query = nn.Parameter(torch.randn(1, 1, d_model) * 0.02)
        self.q = nn.Linear(d_model, d_model)
        self.kv = nn.Linear(d_model, 2 * d_model)
        self.out = nn.Linear(d_model, d_model)
        self.norm = nn.LayerNorm(d_model)
        self.drop = Dropout(dropout)

    def forward(self, token_emb: torch.Tensor, token_mask: torch.Tensor, drop: torch.Tensor | None = None) -> TextCond:
        """token_emb (B, N, enc_dim), token_mask (B, N) bool, drop (B,) bool or None → :class:`TextCond`."""
        token_emb, token_mask = token_emb[:, : self.max_tokens], token_mask[:, : self.max_tokens].bool()
        dropped = ~token_mask.any(dim=1)
        if drop is not None:
            dropped = dropped | drop.to(device=token_emb.device, dtype=torch.bool)
        keep = ~dropped
        token_mask = token_mask & keep[:, None]
        # Drop trailing columns that are padding in every row (exact: padded tokens have no effect —
        # the TP-MoE cost grows linearly with N). At least one column keeps the pooling defined.
        n_eff = int(torch.nonzero(token_mask.any(dim=0)).max()) + 1 if bool(token_mask.any()) else 1
        token_emb, token_mask = pad_tokens(token_emb[:, :n_eff], token_mask[:, :n_eff], n_eff)
        token_emb = token_emb * keep[:, None, None].to(token_emb.dtype)  # "text embedding zeroed"
        B, N, _ = token_emb.shape

        h = self.proj(token_emb)  # (B, N, d)
        # Attention pooling. Dropped rows attend over all (identical, zero-input) tokens, so the
        # summary is the constant null embedding whatever N and the original mask were.
        pool_mask = token_mask | dropped[:, None]
        dh = self.d_model // self.heads
        q = self.q(self.query).expand(B, 1, -1).reshape(B, 1, self.heads, dh).transpose(1, 2)
        k, v = self.kv(h).reshape(B, N, 2, self.heads, dh).permute(2, 0, 3, 1, 4)
        s = F.scaled_dot_product_attention(q, k, v, attn_mask=pool_mask[:, None, None, :])  # (B, H, 1, dh)
        s = self.out(s.transpose(1, 2).reshape(B, 1, self.d_model))

        memory = self.drop(self.norm(torch.cat([s, h], dim=1)))
        memory_mask = torch.cat([torch.ones(B, 1, dtype=torch.bool, device=h.device), token_mask], dim=1)
        return TextCond(memory, memory_mask, token_emb, token_mask)
