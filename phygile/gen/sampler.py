"""``Generator``: text conditioner + denoiser + cosine schedule; training loss and guided sampling.

Training (paper): L = E_{t, ε} ‖m_0 − m̂_θ(m_t, t, l)‖² (masked over padded frames) + λ_lb L_lb, with
the text dropped (embedding zeroed) with probability ``cond_drop`` for classifier-free guidance; plus,
when ``vel_weight`` λ_vel > 0 (not in the paper), MDM's velocity term λ_vel ‖Δm_0 − Δm̂_0‖² on frame
differences, which penalises frame-to-frame jitter of the prediction (docs/generator.md).

Sampling: classifier-free guidance m̂ = m̂_∅ + s (m̂_l − m̂_∅); with a negative prompt l⁻ its prediction
replaces the unconditional one, m̂ = m̂_{l⁻} + s (m̂_l − m̂_{l⁻}). Both predictions come from one
forward pass over the batch concatenated with itself. ``steps=None`` runs ancestral DDPM over all T
steps; an int runs DDIM over that many evenly spaced steps.

Prefix conditioning (inpainting; used by physics-prefix-guided fine-tuning): known frames — the first
``prefix_len`` frames and optionally a terminal ``target_frame`` at the last valid index — are clamped at
every step: the x0 prediction takes the known values there and x_t takes q_sample(known, t). The returned
sample equals the known frames exactly.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import torch
from torch import nn

from phygile.gen.config import GenConfig
from phygile.gen.denoiser import Denoiser
from phygile.gen.schedule import CosineSchedule, randn
from phygile.gen.text import TextCond, TextConditioner, pad_tokens


def lengths_to_mask(lengths: torch.Tensor, max_len: int | None = None) -> torch.Tensor:
    """(B,) lengths → (B, max_len) bool mask, True on the first ``lengths[b]`` frames."""
    T = int(lengths.max()) if max_len is None else max_len
    return torch.arange(T, device=lengths.device)[None] < lengths[:, None]


def cfg_combine(pred_cond: torch.Tensor, pred_base: torch.Tensor, scale: float) -> torch.Tensor:
    """m̂ = m̂_base + s (m̂_cond − m̂_base); base = unconditional or negative-prompt prediction."""
    return pred_base + scale * (pred_cond - pred_base)


@contextmanager
def _eval_mode(module: nn.Module) -> Iterator[None]:
    """Temporarily switch off dropout; restores the previous train/eval mode."""
    was_training = module.training
    module.eval()
    try:
        yield
    finally:
        module.train(was_training)


def _cat_cond(a: TextCond, b: TextCond) -> TextCond:
    """Concatenate two conditionings along the batch, right-padding the shorter token axis."""
    n = max(a.token_emb.shape[1], b.token_emb.shape[1])
    parts = []
    for c in (a, b):
        mem, mem_mask = pad_tokens(c.memory, c.memory_mask, n + 1)
        tok, tok_mask = pad_tokens(c.token_emb, c.token_mask, n)
        parts.append(TextCond(mem, mem_mask, tok, tok_mask))
    return TextCond(
        *(torch.cat([getattr(p, f) for p in parts]) for f in ("memory", "memory_mask", "token_emb", "token_mask"))
    )


class Generator(nn.Module):
    """Text-to-motion diffusion model (x0 prediction) with CFG, negative prompts and prefix inpainting."""

    def __init__(self, cfg: GenConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or GenConfig()
        self.conditioner = TextConditioner(cfg.enc_dim, cfg.d_model, cfg.pool_heads, cfg.text_max_tokens, cfg.dropout)
        self.denoiser = Denoiser(cfg)
        self.schedule = CosineSchedule(cfg.diffusion_steps)

    def denoise(
        self, x_t: torch.Tensor, t: torch.Tensor, cond: TextCond, frame_mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        return self.denoiser(x_t, t, cond.memory, cond.memory_mask, cond.token_emb, cond.token_mask, frame_mask)

    # --- training -------------------------------------------------------------------------------
    def training_loss(
        self,
        x0: torch.Tensor,
        frame_mask: torch.Tensor,
        token_emb: torch.Tensor,
        token_mask: torch.Tensor,
        drop: torch.Tensor | torch.Generator | None = None,
        loss_mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """x0 (B, T, 262) normalised features, frame_mask (B, T), token_emb (B, N, enc_dim), token_mask (B, N).

        ``drop``: a (B,) bool tensor of rows whose text is zeroed; or a ``torch.Generator`` (or None =
        global RNG) used to draw the CFG drop with probability ``cond_drop``, the timesteps and the
        noise. ``loss_mask`` (B, T) restricts the x0 loss (default: ``frame_mask``), e.g. to exclude a
        clamped prefix. Returns (loss, logs with ``loss``, ``x0_mse``, ``lb_loss``, ``drop_frac``).
        """
        B = x0.shape[0]
        gen = drop if isinstance(drop, torch.Generator) else None
        if not isinstance(drop, torch.Tensor):
            u = torch.rand(B, generator=gen, device=gen.device if gen is not None else x0.device).to(x0.device)
            drop = u < self.cfg.cond_drop
        t = self.schedule.sample_t(B, x0.device, gen)
        x_t = self.schedule.q_sample(x0, t, randn(x0.shape, x0, gen))
        cond = self.conditioner(token_emb, token_mask, drop)
        x0_hat, aux = self.denoise(x_t, t, cond, frame_mask)
        lmask = frame_mask.bool() if loss_mask is None else loss_mask.bool() & frame_mask.bool()
        mse = self.schedule.x0_loss(x0, x0_hat, lmask)
        vel = self.schedule.vel_loss(x0, x0_hat, lmask)
        loss = mse + self.cfg.vel_weight * vel + self.cfg.lb_weight * aux["lb_loss"]
        logs = {
            "loss": float(loss.detach()),
            "x0_mse": float(mse.detach()),
            "vel_mse": float(vel.detach()),
            "lb_loss": float(aux["lb_loss"].detach()),
            "drop_frac": float(drop.float().mean()),
        }
        return loss, logs

    # --- sampling -------------------------------------------------------------------------------
    def predict_x0(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        frame_mask: torch.Tensor,
        cond: TextCond,
        base: TextCond | None,
        guidance: float,
    ) -> torch.Tensor:
        """Guided x0: cfg_combine(m̂(cond), m̂(base), s) from one batched forward; plain m̂(cond) if base is None."""
        if base is None:
            return self.denoise(x_t, t, cond, frame_mask)[0]
        B = x_t.shape[0]
        both = _cat_cond(cond, base)
        x0, _ = self.denoise(torch.cat([x_t, x_t]), torch.cat([t, t]), both, torch.cat([frame_mask, frame_mask]))
        return cfg_combine(x0[:B], x0[B:], guidance)

    @torch.no_grad()
    def sample(
        self,
        token_emb: torch.Tensor,
        token_mask: torch.Tensor,
        length: int | Sequence[int] | torch.Tensor,
        steps: int | None = None,
        guidance: float = 2.5,
        negative: tuple[torch.Tensor, torch.Tensor] | None = None,
        prefix: torch.Tensor | None = None,
        prefix_len: int | Sequence[int] | torch.Tensor | None = None,
        target_frame: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        eta: float = 0.0,
    ) -> torch.Tensor:
        """Generate (B, max(length), 262) normalised features; frames past each length are zero.

        token_emb/token_mask: the prompt (B, N, enc_dim) / (B, N). length: int or (B,) lengths.
        steps: None → DDPM over all T steps; int → DDIM (``eta``, default 0) over that many steps.
        guidance: CFG scale s (1.0 = conditional only, no second pass). negative: (token_emb, token_mask)
        of a negative prompt replacing the unconditional branch. prefix (B, P, 262) with prefix_len
        (int or (B,), default P) and target_frame (B, 262) at index length−1: clamped known frames.
        """
        with _eval_mode(self):
            B, dev = token_emb.shape[0], token_emb.device
            F_ = self.cfg.feat_dim
            lengths = torch.as_tensor(length, dtype=torch.long, device=dev).expand(B).clone()
            if int(lengths.min()) < 1:
                raise ValueError("every length must be >= 1")
            T = int(lengths.max())
            frame_mask = lengths_to_mask(lengths, T)

            cond = self.conditioner(token_emb, token_mask)
            base: TextCond | None = None
            if negative is not None:
                base = self.conditioner(negative[0].to(dev), negative[1].to(dev))
            elif guidance != 1.0:
                base = self.conditioner(token_emb, token_mask, drop=torch.ones(B, dtype=torch.bool, device=dev))

            # known frames (prefix and terminal target)
            known = torch.zeros(B, T, dtype=torch.bool, device=dev)
            vals = torch.zeros(B, T, F_, dtype=token_emb.dtype, device=dev)
            if prefix is not None:
                P = prefix.shape[1]
                plen = torch.as_tensor(P if prefix_len is None else prefix_len, dtype=torch.long, device=dev).expand(B)
                if bool((plen > lengths).any()) or bool((plen > P).any()):
                    raise ValueError("prefix_len must be <= length and <= prefix.shape[1]")
                known[:, :P] = torch.arange(P, device=dev)[None] < plen[:, None]
                vals[:, :P] = prefix.to(vals)[:, :T]
            if target_frame is not None:
                idx = torch.arange(B, device=dev)
                known[idx, lengths - 1] = True
                vals[idx, lengths - 1] = target_frame.to(vals)
            has_known = bool(known.any())
            kmask = known[..., None]

            S = self.schedule
            ts = torch.arange(S.T - 1, -1, -1) if steps is None else S.ddim_timesteps(steps)
            x = randn((B, T, F_), vals, generator)
            for i, t_int in enumerate(ts.tolist()):
                t = torch.full((B,), t_int, dtype=torch.long, device=dev)
                if has_known:  # x_t on known frames = q_sample(known, t)
                    x = torch.where(kmask, S.q_sample(vals, t, randn(x.shape, x, generator)), x)
                x0 = self.predict_x0(x, t, frame_mask, cond, base, guidance)
                if has_known:
                    x0 = torch.where(kmask, vals, x0)
                if steps is None:
                    x = S.ddpm_step(x, t, x0, generator)
                else:
                    t_prev = int(ts[i + 1]) if i + 1 < len(ts) else -1
                    x = S.ddim_step(x, t, torch.full_like(t, t_prev), x0, eta, generator)
            x = torch.where(kmask, vals, x)
            return x * frame_mask[..., None].to(x.dtype)
