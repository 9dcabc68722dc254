"""Configuration of the text-to-motion diffusion generator (paper appendix "Motion Generation Module").

The dataclass defaults are a small model that trains on a 2-core CPU; :data:`PAPER` holds the paper's
values (8 layers, d_model 512, FFN 1024, 4 heads, dropout 0.1, GELU, K = 12 experts of hidden 1024).
Params live under ``train_diffusion.model`` in ``params.yaml``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from phygile.core.params import from_params
from phygile.features.layout import DIM

#: The paper's generator (appendix "Motion Generation Module"). The paper's text encoder is
#: DistilBERT (enc_dim 768); the encoder is chosen elsewhere, so ``enc_dim`` must match it.
PAPER: dict[str, Any] = {
    "n_layers": 8,
    "d_model": 512,
    "ffn_dim": 1024,
    "n_heads": 4,
    "dropout": 0.1,
    "moe_enabled": True,
    "moe_experts": 12,
    "moe_hidden": 1024,
    "moe_gamma": 24.0,
    "moe_beta": 0.25,
    "diffusion_steps": 1000,
}


@dataclass
class GenConfig:
    """Denoiser + text conditioner + diffusion hyper-parameters."""

    feat_dim: int = DIM  # 262-D robot features (phygile.features.layout)
    d_model: int = 128
    n_layers: int = 4
    n_heads: int = 4
    ffn_dim: int = 256
    dropout: float = 0.1
    enc_dim: int = 384  # MiniLM hidden size (DistilBERT: 768)
    text_max_tokens: int = 32  # encoder tokens kept (incl. [CLS]/[SEP]); longer prompts are truncated
    pool_heads: int = 4  # heads of the summary-token attention pooling
    pos_encoding: str = "learned"  # "learned" (max_frames table) | "sinusoidal"
    max_frames: int = 300  # longest sequence (10 s at 30 fps)
    temporal_kernel: int = 1  # frames seen by the input projection and each FFN's first layer (1 = per frame, the paper)
    # TP-MoE
    moe_enabled: bool = True
    moe_experts: int = 12  # K
    moe_hidden: int = 256
    moe_top_k: int | None = None  # None = dense softmax routing; k = keep top-k weights, renormalise
    moe_gamma: float = 24.0  # γ of the spatial mask
    moe_beta: float = 0.25  # β of the spatial mask
    moe_impl: str = "auto"  # "auto" | "basis" | "mixed" (see phygile.gen.tpmoe)
    lb_weight: float = 0.01  # λ_lb
    vel_weight: float = 0.0  # λ_vel of the frame-difference loss (MDM's L_vel; not in the paper: 0 = paper)
    # diffusion / classifier-free guidance
    cond_drop: float = 0.1  # probability of zeroing the text during training
    diffusion_steps: int = 1000  # T

    def __post_init__(self) -> None:
        if self.d_model % self.n_heads or self.d_model % self.pool_heads:
            raise ValueError(
                f"d_model {self.d_model} not divisible by n_heads {self.n_heads} / pool_heads {self.pool_heads}"
            )
        if self.pos_encoding not in ("learned", "sinusoidal"):
            raise ValueError(f"pos_encoding must be 'learned' or 'sinusoidal', got {self.pos_encoding!r}")
        if self.temporal_kernel < 1 or self.temporal_kernel % 2 == 0:
            raise ValueError(f"temporal_kernel must be odd and >= 1, got {self.temporal_kernel}")
        if self.moe_impl not in ("auto", "basis", "mixed"):
            raise ValueError(f"moe_impl must be auto|basis|mixed, got {self.moe_impl!r}")
        if self.moe_top_k is not None and not 1 <= self.moe_top_k <= self.moe_experts:
            raise ValueError(f"moe_top_k must be None or in [1, {self.moe_experts}], got {self.moe_top_k}")
        if not 0.0 <= self.cond_drop <= 1.0:
            raise ValueError(f"cond_drop must be in [0, 1], got {self.cond_drop}")
        if self.vel_weight < 0:
            raise ValueError(f"vel_weight must be >= 0, got {self.vel_weight}")
        if self.diffusion_steps < 2:
            raise ValueError("diffusion_steps must be >= 2")

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> GenConfig:
        return from_params(cls, p, "train_diffusion.model")

    @classmethod
    def paper(cls, **overrides: Any) -> GenConfig:
        """The paper's configuration, with optional overrides (e.g. ``enc_dim=768``)."""
        return cls(**{**PAPER, **overrides})
