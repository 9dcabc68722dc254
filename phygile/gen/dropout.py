"""Dropout whose keep mask costs a quarter of the random draws of ``torch.nn.Dropout``.

On the CPU, ``nn.Dropout`` draws one Mersenne-Twister number per element, and that draw is the cost: at the
generator's default size it was 35 % of a training step without TP-MoE and 17 % with it (torch profiler,
``aten::bernoulli_``, 2 cores). Here every 64-bit draw of ``torch.randint`` gives four 16-bit lanes, and an
element is kept when its lane is at or above ``round(p · 65536)``: the drop probability is p rounded to a
multiple of 2⁻¹⁶ (0.1 → 0.100006), kept elements are scaled by 1 / (1 − that probability), so the expectation
is the identity as with ``nn.Dropout``. The draws come from torch's global generator (or the tensor's device
generator), so ``torch.manual_seed`` makes a training run repeatable as before.
"""

from __future__ import annotations

import math

import torch
from torch import nn

LANES = 65536  # 16-bit lanes of a 64-bit draw


def keep_mask(shape: torch.Size | tuple[int, ...], p: float, device: torch.device) -> torch.Tensor:
    """Bool tensor of ``shape``: True with probability 1 − round(p·2¹⁶)/2¹⁶, independently per element."""
    n = math.prod(int(s) for s in shape)
    bits = torch.randint(-(2**63), 2**63 - 1, ((n + 3) // 4,), dtype=torch.int64, device=device)
    lanes = bits.view(torch.int16)[:n].view(shape)  # signed: -32768 .. 32767
    return lanes >= round(p * LANES) - LANES // 2


def dropout(x: torch.Tensor, p: float, training: bool = True) -> torch.Tensor:
    """Inverted dropout of ``x`` (identity when not training or p = 0)."""
    if not training or p <= 0.0:
        return x
    if p >= 1.0:
        return torch.zeros_like(x)
    drop_p = round(p * LANES) / LANES
    return torch.where(keep_mask(x.shape, p, x.device), x * (1.0 / (1.0 - drop_p)), x.new_zeros(()))


class Dropout(nn.Module):
    """``nn.Dropout`` with the cheaper mask of :func:`keep_mask`."""

    def __init__(self, p: float = 0.5) -> None:
        super().__init__()
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"dropout probability must be in [0, 1], got {p}")
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return dropout(x, self.p, self.training)

    def extra_repr(self) -> str:
        return f"p={self.p}"
