"""Error-driven adaptive sampling and freeze-and-drop self-purification of motion files (paper, GMT appendix
"Error-Driven Adaptive Sampling" and Table "Freeze-and-drop hyperparameters"; Methods, "Freeze-and-drop").

Per motion file ``i`` (a clip of the library) the sampler keeps, from the episodes that ended on it:

* the tracking-error EMA ``E_i ← (1 − α) E_i + α ẽ_i`` (``ẽ_i``: mean MPJPE, m, of the file's episodes that ended
  in the current iteration; the first observation sets ``E_i``),
* success / failure EMAs ``S_i ← (1 − β) S_i + β s_i``, ``F_i ← (1 − β) F_i + β f_i`` (episode counts of the
  iteration; success = the episode ended without a failure termination) and ``p̂_i = S_i / (S_i + F_i + ϵ)``,
* ``n_i``, the episodes started since the file was last judged.

Score ``r_i = (1 − w) · min(E_i / c, 1) + w · (1 − p̂_i)`` (``w`` = 0 during the warm-up) and sampling
probability ``p_i = (1 − ε) · softmax(log(r_i + ϵ) / T) + ε / N`` over the active files. Files never seen yet get the
highest score seen so far (every file is visited early). With duration weighting (``by_duration``) both parts are
weighted by the file's length as :class:`~phygile.gmt.motion_lib.UniformSampler` does, so a history of equal
scores samples exactly as it; without it the formula is the paper's.

Freeze-and-drop: every ``check_interval`` iterations a file with ``n_i ≥ n_min`` and (``E_i ≥ τ_err`` or
``p̂_i ≤ τ_succ``) is frozen (never sampled) for ``freeze_iterations``; its ``n_i`` restarts, so after thawing it
is judged on new attempts; the ``freezes_to_drop``-th freeze drops it for the rest of the run. A check never
freezes the last active file of a stratum (with the curriculum: of a difficulty level). Other groups of clips (the standing reference) keep their exact sampling share and
are neither scored nor frozen.

The env reports ended episodes through :meth:`AdaptiveSampler.observe`, called once per control step (with the
episodes that ended in it, possibly none); ``steps_per_iteration`` calls make one iteration (PPO's rollout
length), at whose end the EMAs, freezes and probabilities are updated. The state is a dict of tensors
(:meth:`state_dict`), saved with the training checkpoints for an exact resume.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch

from phygile.core.params import bounded, from_params
from phygile.gmt.motion_lib import MotionLibrary, UniformSampler, check_weights

Tensor = torch.Tensor
_EPS = 1e-6  # the paper's ϵ (in p̂ and in log(r + ϵ))


@dataclass(frozen=True)
class AdaptiveSamplingConfig:
    """``train_gmt.adaptive_sampling``; defaults are the paper's values (GMT appendix)."""

    enabled: bool = False
    error_alpha: float = bounded(0.25, gt=0, le=1)       # α
    success_beta: float = bounded(0.4, gt=0, le=1)       # β
    error_scale: float = bounded(0.3, gt=0)              # c (m)
    success_weight: float = bounded(0.15, ge=0, le=1)    # w
    success_warmup_iterations: int = bounded(6000, ge=0)  # w = 0 before
    temperature: float = bounded(1.05, gt=0)             # T
    uniform_mix: float = bounded(0.2, ge=0, le=1)        # ε (minimum coverage)
    freeze: bool = False                                 # freeze-and-drop on/off
    freeze_error: float = bounded(0.1, gt=0)             # τ_err (m)
    freeze_success: float = bounded(0.15, ge=0, le=1)    # τ_succ
    freeze_min_attempts: int = bounded(20000, ge=1)      # n_min
    freeze_iterations: int = bounded(4000, ge=1)
    freezes_to_drop: int = bounded(2, ge=1)
    freeze_check_interval: int = bounded(500, ge=1)

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> AdaptiveSamplingConfig:
        return from_params(cls, p, "train_gmt.adaptive_sampling")


def sampling_scores(error: Tensor, p_succ: Tensor, seen: Tensor, cfg: AdaptiveSamplingConfig,
                    iteration: int) -> Tensor:
    """``r_i = (1 − w) · min(E_i / c, 1) + w · (1 − p̂_i)`` (paper, GMT appendix); unseen files get the highest
    score of the seen ones (1 when none is seen)."""
    w = cfg.success_weight if iteration >= cfg.success_warmup_iterations else 0.0
    r = (1.0 - w) * (error / cfg.error_scale).clamp(max=1.0) + w * (1.0 - p_succ)
    top = r[seen].max() if bool(seen.any()) else torch.ones((), dtype=r.dtype)
    return torch.where(seen, r, top)


def sampling_probs(score: Tensor, base: Tensor, active: Tensor, cfg: AdaptiveSamplingConfig) -> Tensor:
    """``p_i = (1 − ε) · softmax(log(r_i + ϵ) / T) + ε / N`` over the ``active`` files, each part × ``base``
    (1: the paper's formula; clip lengths: duration weighting); inactive files get 0."""
    b = base * active
    logits = torch.log(score + _EPS) / cfg.temperature + torch.log(b)
    soft = torch.softmax(torch.where(active, logits, torch.full_like(logits, -torch.inf)), dim=0)
    return (1.0 - cfg.uniform_mix) * soft + cfg.uniform_mix * b / b.sum()


class AdaptiveSampler(UniformSampler):
    """:class:`UniformSampler` whose clips of group ``adaptive_group`` are drawn by their tracking record (module
    docstring); the other groups keep their exact shares (:meth:`UniformSampler.set_group_shares`)."""

    def __init__(self, lib: MotionLibrary, cfg: AdaptiveSamplingConfig, steps_per_iteration: int,
                 by_duration: bool = True, groups: Sequence[int] | None = None,
                 shares: Sequence[float] = (1.0,), adaptive_group: int = 0,
                 strata: Sequence[int] | None = None) -> None:
        n = lib.num_clips
        groups = [0] * n if groups is None else list(groups)
        super().__init__(lib, by_duration, groups=groups, shares=shares)  # validates groups / shares
        if steps_per_iteration < 1:
            raise ValueError(f"steps_per_iteration must be >= 1, got {steps_per_iteration}")
        self.cfg = cfg
        self.steps_per_iteration = int(steps_per_iteration)
        self._plain = self.weights.clone()  # exact group shares, ∝ base inside each group (the empty history)
        self.adaptive = torch.as_tensor(groups, dtype=torch.long) == adaptive_group
        # strata (the difficulty levels): the adaptive formula runs inside each, whose share stays as the plain
        # weights give it (paper: "file-level adaptive sampling within each difficulty level")
        self.strata = torch.zeros(n, dtype=torch.long) if strata is None else torch.as_tensor(strata).long()
        if self.strata.shape != (n,):
            raise ValueError(f"strata: one per clip ({n}), got {tuple(self.strata.shape)}")
        f64 = {"dtype": torch.float64}
        self.error = torch.zeros(n, **f64)
        self.success = torch.zeros(n, **f64)
        self.failure = torch.zeros(n, **f64)
        self.seen = torch.zeros(n, dtype=torch.bool)
        self.attempts = torch.zeros(n, dtype=torch.long)       # n_i: since the file was last judged
        self.episodes = torch.zeros(n, dtype=torch.long)       # all ended episodes (report)
        self.freezes = torch.zeros(n, dtype=torch.long)
        self.frozen_until = torch.full((n,), -1, dtype=torch.long)  # iteration; -1: not frozen
        self.dropped = torch.zeros(n, dtype=torch.bool)
        self.iteration = 0
        self._step = 0
        self._clear_batch()
        self._reweight()

    # -- statistics ---------------------------------------------------------------------------------------
    def _clear_batch(self) -> None:
        n = self.error.numel()
        self._err_sum = torch.zeros(n, dtype=torch.float64)
        self._succ = torch.zeros(n, dtype=torch.float64)
        self._fail = torch.zeros(n, dtype=torch.float64)

    def observe(self, clip: Tensor, error: Tensor, success: Tensor) -> None:
        """Episodes that ended in this control step: their clip (k,), mean MPJPE (k,, m) and success (k,, bool).
        Called once per step, also with k = 0; every ``steps_per_iteration``-th call closes an iteration."""
        clip = clip.reshape(-1).long().cpu()
        if clip.numel():
            ok = success.reshape(-1).cpu().bool()
            self._err_sum.index_add_(0, clip, error.reshape(-1).cpu().to(torch.float64))
            self._succ.index_add_(0, clip, ok.to(torch.float64))
            self._fail.index_add_(0, clip, (~ok).to(torch.float64))
            self.attempts.index_add_(0, clip, torch.ones_like(clip))
            self.episodes.index_add_(0, clip, torch.ones_like(clip))
        self._step += 1
        if self._step % self.steps_per_iteration == 0:
            self.end_iteration()

    def end_iteration(self) -> None:
        """EMA update from this iteration's episodes, then freeze-and-drop checks and new probabilities."""
        a, b = self.cfg.error_alpha, self.cfg.success_beta
        count = self._succ + self._fail
        hit = (count > 0) & self.adaptive
        mean = self._err_sum / count.clamp_min(1.0)
        self.error = torch.where(hit & self.seen, (1 - a) * self.error + a * mean, torch.where(hit, mean, self.error))
        self.success = torch.where(hit, (1 - b) * self.success + b * self._succ, self.success)
        self.failure = torch.where(hit, (1 - b) * self.failure + b * self._fail, self.failure)
        self.seen |= hit
        self._clear_batch()
        self.iteration += 1
        if self.cfg.freeze:
            self._thaw()
            if self.iteration % self.cfg.freeze_check_interval == 0:
                self._freeze_check()
        self._reweight()

    @property
    def p_success(self) -> Tensor:
        """p̂_i = S_i / (S_i + F_i + ϵ)."""
        return self.success / (self.success + self.failure + _EPS)

    @property
    def frozen(self) -> Tensor:
        return self.frozen_until >= 0

    @property
    def active(self) -> Tensor:
        """Files of the adaptive group that may be drawn now (in the plain pool, not frozen, not dropped)."""
        return self.adaptive & (self._plain > 0) & ~self.frozen & ~self.dropped

    def set_plain(self, weights: Tensor) -> None:
        """New plain per-clip weights (e.g. a curriculum's pool and level shares; 0 = not drawn), then the
        adaptive weights on top of them."""
        self._plain = check_weights(weights, self._plain.numel(), self._plain.device)
        self._reweight()

    # -- freeze-and-drop ------------------------------------------------------------------------------------
    def _thaw(self) -> None:
        done = self.frozen & (self.frozen_until <= self.iteration)
        self.frozen_until[done] = -1

    def _freeze_check(self) -> None:
        c = self.cfg
        bad = self.active & self.seen & (self.attempts >= c.freeze_min_attempts) & (
            (self.error >= c.freeze_error) | (self.p_success <= c.freeze_success))
        for s in torch.unique(self.strata[self.active]).tolist():  # never freeze a stratum's last active file
            part = self.active & (self.strata == s)
            if bool((bad & part).any()) and not bool((part & ~bad).any()):
                bad[int(torch.nonzero(bad & part)[0])] = False
        if not bool(bad.any()):
            return
        self.freezes[bad] += 1
        self.attempts[bad] = 0
        drop = bad & (self.freezes >= c.freezes_to_drop)
        self.dropped |= drop
        self.frozen_until[bad & ~drop] = self.iteration + c.freeze_iterations

    # -- probabilities --------------------------------------------------------------------------------------
    def _reweight(self) -> None:
        """Per-clip weights of the adaptive group from the scores; the group shares stay exact."""
        base = self.base
        active = self.active
        if not bool(active.any()):  # (cannot happen: a check keeps one file) nothing adaptive to draw
            return
        score = sampling_scores(self.error, self.p_success, self.seen, self.cfg, self.iteration)
        w = self._plain.clone()
        for s in torch.unique(self.strata[self.adaptive]).tolist():
            part = self.adaptive & (self.strata == s)
            if not bool((active & part).any()):  # a stratum with nothing to draw loses its share
                w[part] = 0.0
                continue
            inner = sampling_probs(score, base, active & part, self.cfg)  # sums to 1 over the stratum
            share = float((base * self._plain)[part].sum())  # the stratum's plain share of the total
            w[part] = inner[part] * share / base[part]  # inactive files: inner = 0
        self.set_weights(w)

    # -- report / resume ------------------------------------------------------------------------------------
    def report(self, clip_ids: Sequence[str]) -> dict[str, Any]:
        """Frozen and dropped files (the "physically incompatible references") and per-file statistics."""
        if len(clip_ids) != self.error.numel():
            raise ValueError(f"clip_ids: one per clip ({self.error.numel()}), got {len(clip_ids)}")
        p = self.probs
        rows = [{"clip_id": str(clip_ids[i]), "episodes": int(self.episodes[i]),
                 "error_ema_m": round(float(self.error[i]), 5), "success_ema": round(float(self.p_success[i]), 4),
                 "prob": float(p[i]), "freezes": int(self.freezes[i]), "frozen": bool(self.frozen[i]),
                 "dropped": bool(self.dropped[i])}
                for i in torch.nonzero(self.adaptive).reshape(-1).tolist()]
        return {"iteration": self.iteration,
                "dropped": [r["clip_id"] for r in rows if r["dropped"]],
                "frozen": [r["clip_id"] for r in rows if r["frozen"]],
                "clips": sorted(rows, key=lambda r: -r["error_ema_m"])}

    def state_dict(self) -> dict[str, Any]:
        names = ("error", "success", "failure", "seen", "attempts", "episodes", "freezes", "frozen_until",
                 "dropped", "_err_sum", "_succ", "_fail")
        return {**{k: getattr(self, k).clone() for k in names}, "iteration": self.iteration, "step": self._step}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for k, v in state.items():
            if k == "iteration":
                self.iteration = int(v)
            elif k == "step":
                self._step = int(v)
            else:
                cur = getattr(self, k)
                if not isinstance(v, Tensor) or v.shape != cur.shape:
                    raise ValueError(f"adaptive sampler state {k!r}: expected a tensor of shape {tuple(cur.shape)}")
                setattr(self, k, v.to(cur.dtype).clone())
        self._reweight()
