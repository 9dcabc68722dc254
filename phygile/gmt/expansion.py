"""Stage II dynamic expert addition of the MoE tracker (paper, Methods "Stage II: global soft post-training").

During post-training the actor reports the routing weights of every rollout sample with its clip
(:attr:`phygile.gmt.moe.MoEModel.monitor` → :meth:`RoutingMonitor.observe`). Per file ``i`` the monitor keeps, over
each check interval, the mean routing entropy ``H = −Σ_j p_j log p_j`` (normalized by ``log k``, k the candidates
per step, so 1 = the weight spread evenly over them) and the mean top-1 / top-2 gap ``Δ = p_(1) − p_(2)``, and their
EMAs (``stats_ema``) across checks. A file is *uncertain* at a check when ``H ≥ entropy_threshold`` and
``Δ ≤ gap_threshold``; *persistently difficult* after ``patience`` consecutive uncertain checks. When at least
``difficult_fraction`` of the files seen are persistently difficult and a spare slot is left (and no addition
happened within the last ``cooldown`` iterations), a new expert is spawned (:meth:`MoEModel.add_expert`): a copy of
the expert that carries most of the difficult files' weight.

**Cold start**: its routing mass is capped at ``cold_start_mass`` (:func:`phygile.gmt.moe.cap_mass`), the cap
rising linearly to 1 over ``cold_start_iterations``; meanwhile the new expert's optimizer steps are
``new_lr_scale`` × and the older experts' ``old_lr_scale`` × the PPO learning rate
(:func:`phygile.gmt.moe.scale_expert_steps`). The paper names the mechanism and these statistics but gives no
thresholds: every value here is ours. The monitor's state is saved with the checkpoints (exact resume).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from phygile.core.params import bounded, from_params

Tensor = torch.Tensor


@dataclass(frozen=True)
class ExpertAdditionConfig:
    """``train_gmt.post_training.expert_addition`` (values ours: the paper gives none)."""

    enabled: bool = False
    check_interval: int = bounded(500, ge=1)            # iterations between checks
    stats_ema: float = bounded(0.5, gt=0, le=1)         # weight of a check's mean in the EMAs
    entropy_threshold: float = bounded(0.8, ge=0, le=1)  # normalized entropy at or above: uncertain ...
    gap_threshold: float = bounded(0.2, ge=0, le=1)     # ... with a top-1/top-2 gap at or below this
    patience: int = bounded(2, ge=1)                    # consecutive uncertain checks: persistently difficult
    difficult_fraction: float = bounded(0.2, gt=0, le=1)  # share of the seen files that triggers an addition
    cooldown: int = bounded(1000, ge=0)                 # iterations between two additions
    cold_start_mass: float = bounded(0.3, gt=0, le=1)   # the new expert's routing-mass cap at its start
    cold_start_iterations: int = bounded(1000, ge=1)    # ... rising linearly to 1 over this
    new_lr_scale: float = bounded(2.0, gt=0)            # the new expert's step size × this during the cold start
    old_lr_scale: float = bounded(0.5, gt=0)            # the older experts' × this during it

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> ExpertAdditionConfig:
        return from_params(cls, p, "train_gmt.post_training.expert_addition")


def routing_entropy(weights: Tensor, k: int) -> Tensor:
    """(N,) ``−Σ_j p_j log p_j / log k`` (0 when k = 1)."""
    p = weights.clamp_min(0)
    h = -(p * torch.log(p.clamp_min(1e-12))).sum(-1)
    return h / math.log(k) if k > 1 else torch.zeros_like(h)


def top_gap(weights: Tensor) -> Tensor:
    """(N,) ``p_(1) − p_(2)``: the routing margin between the two largest weights."""
    top = weights.topk(min(2, weights.shape[-1]), dim=-1).values
    return top[:, 0] - (top[:, 1] if top.shape[-1] > 1 else 0.0)


class RoutingMonitor:
    """Per-file routing statistics and the addition trigger (see the module docstring)."""

    def __init__(self, num_clips: int, num_slots: int, top_k: int, cfg: ExpertAdditionConfig) -> None:
        self.cfg, self.top_k = cfg, int(top_k)
        f64 = {"dtype": torch.float64}
        self.entropy = torch.zeros(num_clips, **f64)
        self.gap = torch.zeros(num_clips, **f64)
        self.seen = torch.zeros(num_clips, dtype=torch.bool)
        self.streak = torch.zeros(num_clips, dtype=torch.long)
        self.additions: list[dict[str, Any]] = []  # {"iteration", "expert", "source", "difficult"}
        self.last_check = -1
        self._sum_h = torch.zeros(num_clips, **f64)
        self._sum_gap = torch.zeros(num_clips, **f64)
        self._count = torch.zeros(num_clips, **f64)
        self._usage = torch.zeros(num_clips, num_slots, **f64)

    def observe(self, clip: Tensor, weights: Tensor) -> None:
        """One rollout batch: the clip index (N,) and routing weights (N, slots) of each sample."""
        clip, w = clip.reshape(-1).long().cpu(), weights.cpu().double()
        self._sum_h.index_add_(0, clip, routing_entropy(w, self.top_k))
        self._sum_gap.index_add_(0, clip, top_gap(w))
        self._count.index_add_(0, clip, torch.ones_like(clip, dtype=torch.float64))
        self._usage.index_add_(0, clip, w)

    def check(self, iteration: int) -> bool:
        """Close a check interval: EMAs and streaks of the files observed in it; whether to add an expert now."""
        c = self.cfg
        hit = self._count > 0
        mean_h = self._sum_h / self._count.clamp_min(1)
        mean_gap = self._sum_gap / self._count.clamp_min(1)
        a = c.stats_ema
        self.entropy = torch.where(hit & self.seen, (1 - a) * self.entropy + a * mean_h,
                                   torch.where(hit, mean_h, self.entropy))
        self.gap = torch.where(hit & self.seen, (1 - a) * self.gap + a * mean_gap, torch.where(hit, mean_gap, self.gap))
        self.seen |= hit
        uncertain = (self.entropy >= c.entropy_threshold) & (self.gap <= c.gap_threshold)
        self.streak = torch.where(hit, torch.where(uncertain, self.streak + 1, torch.zeros_like(self.streak)),
                                  self.streak)
        self.last_check = int(iteration)
        self._sum_h.zero_()
        self._sum_gap.zero_()
        self._count.zero_()
        recent = self.additions and iteration - self.additions[-1]["iteration"] < c.cooldown
        return bool(self.seen.any()) and not recent and self.difficult_share() >= c.difficult_fraction

    @property
    def difficult(self) -> Tensor:
        """(n_clips,) bool: the persistently difficult files."""
        return self.seen & (self.streak >= self.cfg.patience)

    def difficult_share(self) -> float:
        return float(self.difficult.sum()) / max(int(self.seen.sum()), 1)

    def source_expert(self, active: int) -> int:
        """The unlocked expert that carries most of the difficult files' routing weight (their record so far)."""
        usage = self._usage[self.difficult].sum(0)[:active]
        return int(usage.argmax()) if float(usage.sum()) > 0 else 0

    def record(self, iteration: int, expert: int, source: int) -> None:
        self.additions.append({"iteration": int(iteration), "expert": int(expert), "source": int(source),
                               "difficult": int(self.difficult.sum())})
        self.streak.zero_()  # the files get a fresh judgement with the new expert
        self._usage.zero_()

    def state_dict(self) -> dict[str, Any]:
        names = ("entropy", "gap", "seen", "streak", "_sum_h", "_sum_gap", "_count", "_usage")
        return {**{k: getattr(self, k).clone() for k in names}, "last_check": self.last_check,
                "additions": [[a["iteration"], a["expert"], a["source"], a["difficult"]] for a in self.additions]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for k, v in state.items():
            if k == "last_check":
                self.last_check = int(v)
            elif k == "additions":
                self.additions = [{"iteration": int(i), "expert": int(e), "source": int(s), "difficult": int(d)}
                                  for i, e, s, d in v]
            else:
                cur = getattr(self, k)
                if not isinstance(v, Tensor) or v.shape != cur.shape:
                    raise ValueError(f"routing monitor state {k!r}: expected a tensor of shape {tuple(cur.shape)}")
                setattr(self, k, v.to(cur.dtype).clone())


def cold_start(cfg: ExpertAdditionConfig, additions: list[dict[str, Any]], iteration: int,
               num_slots: int) -> tuple[Tensor, Tensor]:
    """(mass cap (slots,), step-size scale (slots,)) at ``iteration`` after ``additions``: each added expert's cap
    rises linearly from ``cold_start_mass`` to 1 over ``cold_start_iterations``; while the newest is in its cold
    start it steps ``new_lr_scale`` ×, the others ``old_lr_scale`` ×; otherwise every scale is 1."""
    cap, scale = torch.ones(num_slots), torch.ones(num_slots)
    for a in additions:
        t = (iteration - a["iteration"]) / cfg.cold_start_iterations
        cap[a["expert"]] = min(1.0, cfg.cold_start_mass + (1.0 - cfg.cold_start_mass) * max(t, 0.0))
    if additions and iteration - additions[-1]["iteration"] < cfg.cold_start_iterations:
        scale.fill_(cfg.old_lr_scale)
        scale[additions[-1]["expert"]] = cfg.new_lr_scale
    return cap, scale
