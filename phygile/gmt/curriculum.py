"""Stage I level-wise curriculum of the GMT (paper, Methods "Stage I: level-wise curriculum with hard-biased
routing"; GMT appendix "Curriculum Learning Hyperparameters").

Training unlocks difficulty levels one at a time, ``l_max = first_level → last_level`` (levels without training
clips are skipped):

* **Pool.** Files of the levels ``< l_max`` are all drawn; those of ``l_max`` are *introduced gradually*: the first
  ``⌈r(t) · N_l⌉`` of them in a fixed seeded order, ``r(t) = r_start + min(t − t_unlock, T_intro) / T_intro ·
  (1 − r_start)`` with ``T_intro`` + an extra ``T_extra`` from level ``extra_from_level`` on (appendix, Table
  "Gradual file introduction"). Unlabeled files and levels above ``l_max`` are not drawn in Stage I.
* **Shares.** Inside the pool files are drawn as the sampler draws (∝ duration); the earlier levels together keep
  at least ``replay_share`` of the draws (the paper's "minimum replay quota"; its value is not given there).
* **Promotion** (appendix, "Metric convergence detection"): every ``check_interval`` iterations the mean MPJPE of
  the training episodes of level ``l_max`` that ended since the last check is one evaluation; an evaluation that
  improves on the previous one by less than ``min_improvement`` (relative) is a stall. After ``min_iterations`` on
  the level, ``patience`` consecutive stalls promote it; ``max_iterations`` (not in the paper; a CPU budget needs
  it) promotes regardless.

:class:`LevelCurriculum` is pure bookkeeping: the env reports ended episodes (:meth:`LevelCurriculum.observe`,
one of its episode hooks), :func:`phygile.gmt.train.train_gmt` calls :meth:`LevelCurriculum.step` between
``learn`` calls and applies :meth:`LevelCurriculum.weights` to the sampler and a promotion to the actor
(:meth:`phygile.gmt.moe.MoEModel.unlock`). Its state is saved with the checkpoints (exact resume).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch

from phygile.core.params import bounded, from_params
from phygile.gmt.expansion import ExpertAdditionConfig

Tensor = torch.Tensor


@dataclass(frozen=True)
class CurriculumConfig:
    """``train_gmt.curriculum``; defaults are the paper's values (GMT appendix) where it gives them."""

    enabled: bool = False
    first_level: int = bounded(1, ge=1)
    last_level: int = bounded(10, ge=1)
    check_interval: int = bounded(500, ge=1)         # iterations between convergence evaluations
    min_iterations: int = bounded(3000, ge=0)        # on a level before an early promotion
    max_iterations: int | None = bounded(None, ge=1)  # on a level before a forced promotion (None: never)
    min_improvement: float = bounded(0.03, ge=0)     # relative MPJPE improvement below which a check stalls
    patience: int = bounded(3, ge=1)                 # consecutive stalls that promote
    intro_start: float = bounded(0.2, gt=0, le=1)    # r_start
    intro_iterations: int = bounded(3000, ge=1)      # T_intro
    intro_extra_iterations: int = bounded(2000, ge=0)  # + T_extra from ``intro_extra_from_level`` on
    intro_extra_from_level: int = bounded(4, ge=1)
    replay_share: float = bounded(0.3, ge=0, lt=1)   # minimum share of the earlier levels' files

    def __post_init__(self) -> None:
        if self.last_level < self.first_level:
            raise ValueError("train_gmt.curriculum.last_level must be >= first_level")

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> CurriculumConfig:
        return from_params(cls, p, "train_gmt.curriculum")


@dataclass(frozen=True)
class PostTrainingConfig:
    """``train_gmt.post_training``: Stage II, global soft post-training (paper, Methods "Stage II"): from iteration
    ``start_iteration`` on the run trains on every clip (unlabeled ones included), masks and hard routing off, with
    the load-balancing loss ``λ_bal · L_bal`` and a low-weight CE kept. The paper gives no weights: ours."""

    start_iteration: int | None = bounded(None, ge=0)  # None: no Stage II
    balance_weight: float = bounded(0.01, ge=0)      # λ_bal
    ce_weight: float = bounded(0.01, ge=0)           # λ_CE in Stage II
    # dynamic expert addition (gmt/expansion.py)
    expert_addition: ExpertAdditionConfig = field(default_factory=ExpertAdditionConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.expert_addition, ExpertAdditionConfig):
            object.__setattr__(self, "expert_addition", ExpertAdditionConfig.from_params(self.expert_addition))

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> PostTrainingConfig:
        return from_params(cls, p, "train_gmt.post_training")


def intro_ratio(iterations_on_level: int, level: int, cfg: CurriculumConfig) -> float:
    """``r(t)``: the share of level ``level``'s files in the pool ``iterations_on_level`` after its unlock."""
    t_intro = cfg.intro_iterations + (cfg.intro_extra_iterations if level >= cfg.intro_extra_from_level else 0)
    return cfg.intro_start + min(max(iterations_on_level, 0), t_intro) / t_intro * (1.0 - cfg.intro_start)


def pool_weights(levels: Tensor, rank: Tensor, base: Tensor, max_level: int, ratio: float,
                 replay_share: float) -> Tensor:
    """(n,) float64 per-file weights of the Stage-I pool, ``Σ base · w = 1`` (0 outside the pool).

    ``levels`` (n,) per file (0 = unlabeled), ``rank`` (n,) the file's introduction order inside its level,
    ``base`` the sampler's per-file base weight (duration or 1). The newest level ``max_level`` contributes its
    first ``⌈ratio · N⌉`` files; the earlier levels together get ``max(their natural share, replay_share)``.
    """
    levels, rank, base = levels.long(), rank.long(), base.to(torch.float64)
    newest = levels == int(max_level)
    n_new = int(newest.sum())
    newest &= rank < math.ceil(ratio * n_new - 1e-9)
    earlier = (levels >= 1) & (levels < int(max_level))
    w = torch.zeros_like(base)
    b_new, b_old = float(base[newest].sum()), float(base[earlier].sum())
    if b_new == 0.0 and b_old == 0.0:
        raise ValueError(f"the curriculum pool at level {max_level} is empty")
    if b_new == 0.0 or b_old == 0.0:  # one part only: the sampler's own weighting
        part = newest | earlier
        w[part] = 1.0 / (b_new + b_old)
        return w
    old_share = max(b_old / (b_old + b_new), float(replay_share))
    w[earlier] = old_share / b_old
    w[newest] = (1.0 - old_share) / b_new
    return w


class LevelCurriculum:
    """The Stage-I schedule over the files of one library (see the module docstring)."""

    def __init__(self, levels: Tensor, cfg: CurriculumConfig, seed: int = 0) -> None:
        self.cfg = cfg
        self.levels = torch.as_tensor(levels).long().cpu().reshape(-1)
        in_range = (self.levels >= cfg.first_level) & (self.levels <= cfg.last_level)
        self.schedule = sorted({int(v) for v in self.levels[in_range].tolist()})
        if not self.schedule:
            raise ValueError(f"train_gmt.curriculum: no training clip of levels {cfg.first_level}-{cfg.last_level}")
        g = torch.Generator().manual_seed(int(seed) + 7)
        self.rank = torch.zeros_like(self.levels)
        for lv in self.schedule:  # a seeded introduction order inside each level
            ids = torch.nonzero(self.levels == lv).reshape(-1)
            self.rank[ids[torch.randperm(ids.numel(), generator=g)]] = torch.arange(ids.numel())
        self.stage = 0           # index into ``schedule``
        self.unlocked_at = 0     # iteration of the last promotion
        self.last_check = 0
        self.previous: float | None = None  # the last evaluation (mean MPJPE, m)
        self.stalls = 0
        self.promotions: list[dict[str, Any]] = []
        self._err_sum = 0.0
        self._count = 0

    @property
    def level(self) -> int:
        """``l_max``: the newest unlocked level."""
        return self.schedule[self.stage]

    @property
    def done(self) -> bool:
        return self.stage == len(self.schedule) - 1

    def observe(self, clip: Tensor, error: Tensor, success: Tensor) -> None:
        """Ended episodes (env episode hook): those of level ``l_max`` feed the convergence check."""
        clip = clip.reshape(-1).long().cpu()
        if clip.numel():
            mine = self.levels[clip] == self.level
            self._err_sum += float(error.reshape(-1).cpu().double()[mine].sum())
            self._count += int(mine.sum())

    def step(self, iteration: int) -> bool:
        """Called before training iteration ``iteration``: evaluate if a check is due, promote if the criterion
        holds. Returns whether ``l_max`` was promoted."""
        cfg = self.cfg
        if self.done:
            return False
        on_level = iteration - self.unlocked_at
        if iteration - self.last_check >= cfg.check_interval and self._count > 0:
            current = self._err_sum / self._count
            if self.previous is not None:
                gain = (self.previous - current) / max(self.previous, 1e-9)
                self.stalls = self.stalls + 1 if gain < cfg.min_improvement else 0
            self.previous = current
            self.last_check = iteration
            self._err_sum, self._count = 0.0, 0
        converged = on_level >= cfg.min_iterations and self.stalls >= cfg.patience
        forced = cfg.max_iterations is not None and on_level >= cfg.max_iterations
        if not (converged or forced):
            return False
        self.promotions.append({"iteration": int(iteration), "from_level": self.level, "forced": not converged,
                                "last_mpjpe_m": None if self.previous is None else round(self.previous, 6)})
        self.stage += 1
        self.unlocked_at = self.last_check = iteration
        self.previous, self.stalls = None, 0
        self._err_sum, self._count = 0.0, 0
        return True

    def weights(self, iteration: int, base: Tensor) -> Tensor:
        """(n,) per-file pool weights at ``iteration`` (:func:`pool_weights`)."""
        ratio = intro_ratio(iteration - self.unlocked_at, self.level, self.cfg)
        return pool_weights(self.levels, self.rank, base.cpu(), self.level, ratio, self.cfg.replay_share)

    def state_dict(self) -> dict[str, Any]:
        return {"stage": self.stage, "unlocked_at": self.unlocked_at, "last_check": self.last_check,
                "previous": -1.0 if self.previous is None else self.previous, "stalls": self.stalls,
                "err_sum": self._err_sum, "count": self._count,
                "promotions": [[p["iteration"], p["from_level"], int(p["forced"]),
                                -1.0 if p["last_mpjpe_m"] is None else p["last_mpjpe_m"]] for p in self.promotions]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.stage, self.unlocked_at = int(state["stage"]), int(state["unlocked_at"])
        self.last_check, self.stalls = int(state["last_check"]), int(state["stalls"])
        self.previous = None if float(state["previous"]) < 0 else float(state["previous"])
        self._err_sum, self._count = float(state["err_sum"]), int(state["count"])
        self.promotions = [{"iteration": int(it), "from_level": int(lv), "forced": bool(forced),
                            "last_mpjpe_m": None if float(err) < 0 else float(err)}
                           for it, lv, forced, err in state["promotions"]]
        if not 0 <= self.stage < len(self.schedule):
            raise ValueError(f"curriculum state: stage {self.stage} outside the schedule {self.schedule}")
