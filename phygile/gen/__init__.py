"""Text-to-motion diffusion generator with TP-MoE (paper appendix "Motion Generation Module")."""

from phygile.gen.config import PAPER, GenConfig
from phygile.gen.denoiser import DecoderLayer, Denoiser
from phygile.gen.sampler import Generator, cfg_combine, lengths_to_mask
from phygile.gen.schedule import CosineSchedule, cosine_alpha_bar, timestep_embedding
from phygile.gen.text import TextCond, TextConditioner, pad_tokens
from phygile.gen.tpmoe import TPMoE, load_balance_loss, naive_reference, route, spatial_mask

__all__ = [
    "PAPER",
    "CosineSchedule",
    "DecoderLayer",
    "Denoiser",
    "GenConfig",
    "Generator",
    "TPMoE",
    "TextCond",
    "TextConditioner",
    "cfg_combine",
    "cosine_alpha_bar",
    "lengths_to_mask",
    "load_balance_loss",
    "naive_reference",
    "pad_tokens",
    "route",
    "spatial_mask",
    "timestep_embedding",
]
