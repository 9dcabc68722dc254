"""The paper's mixture-of-experts GMT actor (Methods "General Motion Tracking"; GMT appendix "Network Architecture").

An rsl-rl 5.x actor class (``train_gmt.actor_class: phygile.gmt.moe:MoEModel``) in the shape of
:class:`rsl_rl.models.MLPModel`, whose normalizer, distribution head and PPO interface it inherits:

* **Look-ahead encoder** (:class:`LookaheadEncoder`): the long-horizon command frames (the env's ``future``
  group, (N, 5, 65): 2 s at stride 20), normalized by their own empirical normalizer → two temporal
  convolutions → mean pooling over time → linear → latent ``z_t``. ``z_t`` is the **only** input of the gate.
* **Experts and gate**: K expert MLPs on the full (normalized) policy observation; the gate ``G`` (an MLP) maps
  ``z_t`` to routing logits ``ℓ = G(z_t)`` (K,). Experts ``≥ active`` are *locked* (logit −∞: the Stage-I
  curriculum unlocks one per level).
* **Low-frequency soft top-k routing**: every ``refresh_steps`` (M) steps, and at every episode reset, the
  candidate set ``𝒦 = top-k(ℓ̃)`` is refreshed (ℓ̃: the logits, or their EMA with ``logit_ema`` > 0); in between
  the candidates stay and only the weights ``p = softmax(ℓ_𝒦 / τ)`` follow the current logits. The action mean
  is the convex mixture ``Σ_{j∈𝒦} p_j E_j(õ_t)``: only the k candidate experts run (paper, Eq. "MoE action").
* **Hard-biased routing** (Stage I): a sample of a clip at the curriculum's newest level ``l_max`` bypasses the
  gate with probability ``ρ_hard`` and is routed to expert ``E_{l_max}`` alone (paper, Eq. "hard routing").
* **Auxiliary losses**, added to PPO's loss through the gradient of the action mean (:func:`with_aux_loss`, so
  rsl-rl's PPO runs unchanged): ``λ_CE · CE(G(z_t), l_i − 1)`` over labeled samples (Stage I; paper
  ``L_route``) and ``λ_bal · K Σ_j f_j p̄_j`` (Stage II load balancing; paper ``L_bal``).

Routing context travels with each sample (the env's ``route`` group, :func:`phygile.gmt.config.route_width`): the clip's difficulty
level (0: unlabeled / unknown) and index, then slots the actor fills *during the rollout* with the
candidate mask it routed through and the hard-routed expert, so that PPO's update recomputes the very mixture the
action was sampled from (the ratio π_new / π_old is exact) while the weights stay differentiable. Without a
``route`` group (evaluation, deployment) the actor routes from its own per-env state.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP, EmpiricalNormalization
from tensordict import TensorDict
from torch import nn

from phygile.core.params import bounded, from_params
from phygile.gmt.config import ROUTE_CLIP, ROUTE_LEVEL, ROUTE_SLOTS

Tensor = torch.Tensor
#: the name ``train_gmt.actor_class`` uses for this actor
CLASS_NAME = "phygile.gmt.moe:MoEModel"
#: the logit of a locked expert: finite (an EMA of it stays put), far below any gate output
LOCKED = -1.0e4


@dataclass(frozen=True)
class MoEConfig:
    """``train_gmt.moe``: the :class:`MoEModel` constructor settings (used when ``train_gmt.actor_class`` is it)."""

    num_experts: int = bounded(10, ge=1)           # K
    top_k: int = bounded(2, ge=1)                  # k
    refresh_steps: int = bounded(10, ge=1)         # M
    temperature: float = bounded(1.0, gt=0)        # τ
    logit_ema: float = bounded(0.0, ge=0, lt=1)
    latent_dim: int = bounded(128, ge=1)           # z_t
    encoder_channels: int = bounded(64, ge=1)
    gate_hidden_dims: tuple[int, ...] = (128,)
    hard_route_prob: float = bounded(0.8, ge=0, le=1)  # ρ_hard
    ce_weight: float = bounded(0.1, ge=0)          # λ_CE (Stage I)
    balance_weight: float = bounded(0.0, ge=0)     # λ_bal (Stage I; Stage II sets its own)
    spare_experts: int = bounded(0, ge=0)          # slots Stage II's expert addition may unlock

    def __post_init__(self) -> None:
        object.__setattr__(self, "gate_hidden_dims", tuple(int(v) for v in self.gate_hidden_dims))
        if self.top_k > self.num_experts:
            raise ValueError("train_gmt.moe.top_k must be <= train_gmt.moe.num_experts")

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> MoEConfig:
        return from_params(cls, p, "train_gmt.moe")

    def kwargs(self) -> dict[str, Any]:
        """The constructor keyword arguments (JSON-friendly)."""
        d = asdict(self)
        d["gate_hidden_dims"] = list(self.gate_hidden_dims)
        return d


# -- routing: small pure functions over a batch -------------------------------------------------------------------
def mask_locked(logits: Tensor, active: int) -> Tensor:
    """Logits with the experts ``>= active`` (locked by the curriculum) set to :data:`LOCKED`."""
    locked = torch.arange(logits.shape[-1], device=logits.device) >= int(active)
    return logits.masked_fill(locked, LOCKED)


def topk_mask(logits: Tensor, k: int) -> Tensor:
    """(N, K) bool: the ``k`` largest logits of each row; locked experts are never chosen (fewer than k then)."""
    k = min(int(k), logits.shape[-1])
    idx = logits.topk(k, dim=-1).indices
    mask = torch.zeros_like(logits, dtype=torch.bool).scatter(-1, idx, True)
    return mask & (logits > 0.5 * LOCKED)


def candidate_weights(logits: Tensor, candidates: Tensor, temperature: float) -> Tensor:
    """(N, K) mixture weights ``p = softmax(ℓ_𝒦 / τ)`` over each row's candidate set, 0 elsewhere."""
    z = (logits / float(temperature)).masked_fill(~candidates, float("-inf"))
    return torch.softmax(z, dim=-1).nan_to_num(0.0)


def cap_mass(weights: Tensor, cap: Tensor) -> Tensor:
    """Weights with expert ``j``'s share at most ``cap[j]`` (K,), the excess spread over the row's other experts in
    proportion to their weights (a newly added expert's cold start; paper, Stage II). Rows where no other expert has
    weight keep theirs."""
    capped = torch.minimum(weights, cap.to(weights))
    limited = weights > cap.to(weights)
    rest = torch.where(limited, torch.zeros_like(weights), capped)
    free = rest.sum(-1, keepdim=True)
    room = 1.0 - torch.where(limited, capped, torch.zeros_like(weights)).sum(-1, keepdim=True)
    scaled = torch.where(limited, capped, rest * room / free.clamp_min(1e-12))
    any_limited = limited.to(weights.dtype).sum(-1, keepdim=True) > 0  # (ReduceSum: the graph keeps opset 17)
    return torch.where(any_limited & (free > 0), scaled, weights)


def hard_route(weights: Tensor, expert: Tensor) -> Tensor:
    """``weights`` with each row whose ``expert`` (N,) is ≥ 0 replaced by the one-hot route to that expert
    (paper, hard routing); rows with −1 keep the gate's weights."""
    hard = expert >= 0
    one_hot = F.one_hot(expert.clamp_min(0).long(), weights.shape[-1]).to(weights)
    return torch.where(hard.reshape(-1, 1), one_hot, weights)


def hard_route_draw(levels: Tensor, max_level: int, prob: float, u: Tensor) -> Tensor:
    """(N,) bool: samples of the newest level ``l_max`` that bypass the gate (``u < ρ_hard``, u ~ U(0, 1))."""
    return (levels == int(max_level)) & (int(max_level) > 0) & (u < float(prob))


def expert_labels(levels: Tensor, num_experts: int) -> Tensor:
    """(N,) long: the level-to-expert label ``l_i − 1`` (levels above K go to the last expert; 0 = unlabeled → −1)."""
    lab = levels.long() - 1
    return torch.where(lab < 0, torch.full_like(lab, -1), lab.clamp(max=int(num_experts) - 1))


def routing_ce(logits: Tensor, levels: Tensor, active: int, num_experts: int | None = None) -> Tensor:
    """Mean ``CE(G(z_t), l_i − 1)`` over the labeled samples whose expert is unlocked (0 when there are none);
    levels above ``num_experts`` (K, the curriculum's experts, not the spare slots; default all) go to expert K."""
    labels = expert_labels(levels, logits.shape[-1] if num_experts is None else num_experts)
    keep = (labels >= 0) & (labels < int(active))
    if not bool(keep.any()):
        return logits.sum() * 0.0
    return F.cross_entropy(mask_locked(logits, active)[keep], labels[keep])


def load_balance(weights: Tensor) -> Tensor:
    """``L_bal = K Σ_j f_j p̄_j``: ``f_j`` the share of samples whose top-1 route is ``j``, ``p̄_j`` the mean weight
    of ``j`` (paper, Stage II). 1 for a uniform router, K when every sample goes to one expert."""
    k = weights.shape[-1]
    f = F.one_hot(weights.argmax(-1), k).to(weights).mean(0)
    return k * (f * weights.mean(0)).sum()


class _AuxLoss(torch.autograd.Function):
    """Identity on ``x`` whose backward also sends gradient 1 into the scalar ``aux``."""

    @staticmethod
    def forward(ctx, x: Tensor, aux: Tensor) -> Tensor:  # type: ignore[override]
        ctx.aux_shape, ctx.aux_dtype = aux.shape, aux.dtype
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, Tensor]:  # type: ignore[override]
        return grad, torch.ones(ctx.aux_shape, dtype=ctx.aux_dtype, device=grad.device)


def with_aux_loss(x: Tensor, aux: Tensor) -> Tensor:
    """``x`` unchanged; any loss that back-propagates through it also minimizes ``aux`` (once per backward)."""
    return _AuxLoss.apply(x, aux)


# -- networks -----------------------------------------------------------------------------------------------------
class LookaheadEncoder(nn.Module):
    """(N, F, D) long-horizon command frames → (N, latent) ``z_t``: Conv1d(D→C, 3) · ELU · Conv1d(C→C, 3) · ELU,
    mean over the F frames, Linear(C→latent) (paper, "Look-ahead motion encoding")."""

    def __init__(self, frame_dim: int, latent_dim: int = 128, channels: int = 64) -> None:
        super().__init__()
        self.conv = nn.Sequential(nn.Conv1d(frame_dim, channels, 3, padding=1), nn.ELU(),
                                  nn.Conv1d(channels, channels, 3, padding=1), nn.ELU())
        self.out = nn.Linear(channels, latent_dim)

    def forward(self, frames: Tensor) -> Tensor:
        h = self.conv(frames.transpose(1, 2))
        return self.out(h.sum(-1) / h.shape[-1])  # mean pooling (ReduceSum: the graph down-converts to opset 17)


class MoEModel(MLPModel):
    """Mixture-of-experts actor (see the module docstring). Constructor arguments beyond ``MLPModel``'s:

    ``num_experts`` K, ``top_k`` k, ``refresh_steps`` M, ``temperature`` τ, ``logit_ema`` (0: off; the EMA weight
    of the old value), ``latent_dim`` / ``encoder_channels`` (encoder), ``gate_hidden_dims``, ``active_experts``
    (unlocked at construction), ``max_level`` (the Stage-I curriculum level ``l_max``; 0: no hard routing),
    ``hard_route_prob`` ρ_hard, ``ce_weight`` λ_CE, ``balance_weight`` λ_bal, ``spare_experts`` (locked slots
    Stage II's expert addition may unlock: :meth:`add_expert`), and the observation groups ``future_group`` /
    ``route_group``.
    """

    def __init__(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str, output_dim: int,
                 hidden_dims: tuple[int, ...] | list[int] = (256, 128), activation: str = "elu",
                 obs_normalization: bool = False, distribution_cfg: dict | None = None, *,
                 num_experts: int = 4, top_k: int = 2, refresh_steps: int = 10, temperature: float = 1.0,
                 logit_ema: float = 0.0, latent_dim: int = 128, encoder_channels: int = 64,
                 gate_hidden_dims: tuple[int, ...] | list[int] = (128,), active_experts: int | None = None,
                 max_level: int = 0, hard_route_prob: float = 0.8, ce_weight: float = 0.0,
                 balance_weight: float = 0.0, spare_experts: int = 0, future_group: str = "future",
                 route_group: str = "route") -> None:
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization,
                         distribution_cfg)
        if not 1 <= top_k <= num_experts or spare_experts < 0:
            raise ValueError(f"MoEModel: top_k must be in [1, num_experts={num_experts}], got {top_k}; "
                             f"spare_experts >= 0, got {spare_experts}")
        if refresh_steps < 1 or temperature <= 0 or not 0 <= logit_ema < 1 or not 0 <= hard_route_prob <= 1:
            raise ValueError("MoEModel: refresh_steps >= 1, temperature > 0, logit_ema in [0, 1), "
                             "hard_route_prob in [0, 1]")
        if future_group not in obs.keys() or obs[future_group].dim() != 3:
            raise ValueError(f"MoEModel: the observations have no (N, frames, dim) group {future_group!r}")
        # K experts for the curriculum / Stage II, + spare slots that Stage II's expert addition unlocks
        self.base_experts = int(num_experts)
        self.num_experts = int(num_experts) + int(spare_experts)
        self.top_k, self.refresh_steps = int(top_k), int(refresh_steps)
        self.temperature, self.logit_ema = float(temperature), float(logit_ema)
        self.hard_route_prob, self.ce_weight, self.balance_weight = (float(hard_route_prob), float(ce_weight),
                                                                     float(balance_weight))
        self.future_group, self.route_group = future_group, route_group
        frames, frame_dim = obs[future_group].shape[1:]
        self.future_shape = (int(frames), int(frame_dim))
        self.future_normalizer = (EmpiricalNormalization(frames * frame_dim) if obs_normalization
                                  else nn.Identity())
        self.encoder = LookaheadEncoder(int(frame_dim), latent_dim, encoder_channels)
        self.gate = MLP(latent_dim, self.num_experts, tuple(gate_hidden_dims), activation)
        first = self.mlp  # MLPModel's MLP (distribution-initialized) is expert 1; the others start as fresh MLPs
        del self.mlp
        self.experts = nn.ModuleList([first] + [MLP(self._get_latent_dim(), first[-1].out_features, hidden_dims,
                                                    activation) for _ in range(self.num_experts - 1)])
        if self.distribution is not None:
            for e in self.experts[1:]:
                self.distribution.init_mlp_weights(e)
        # curriculum state (saved with the weights): unlocked experts and the newest level l_max
        self.register_buffer("active", torch.tensor(self.base_experts if active_experts is None else active_experts))
        self.register_buffer("max_level", torch.tensor(int(max_level)))
        # Stage II expert addition: a new expert's routing-mass cap (cold start) and per-expert step-size scale
        self.register_buffer("mass_cap", torch.ones(self.num_experts))
        self.register_buffer("lr_scale", torch.ones(self.num_experts))
        self.monitor: Any = None  # called with (clip index, weights) of every rollout batch (Stage II record)
        # per-env routing state of rollouts / evaluation (not saved: it restarts with every episode)
        self._cand: Tensor | None = None
        self._ema: Tensor | None = None
        self._age: Tensor | None = None
        self.last_routing: dict[str, Tensor] = {}

    # -- curriculum -----------------------------------------------------------------------------------------------
    def start_curriculum(self, level: int) -> None:
        """Stage I begins at ``level``: experts ``1..level`` unlocked (capped at K) as initialized, ``l_max = level``."""
        self.active.fill_(max(1, min(int(level), self.base_experts)))
        self.max_level.fill_(int(level))

    def unlock(self, level: int) -> None:
        """Stage-I promotion to ``level``: experts up to ``level`` are unlocked (capped at K), each newly unlocked
        expert starts as a copy of the previous one (``θ_{E_l} ← θ_{E_{l−1}}``), and ``l_max = level``. Idempotent
        (a resumed run calls it again)."""
        new = min(int(level), self.base_experts)
        with torch.no_grad():
            for j in range(max(1, int(self.active)), new):
                self.experts[j].load_state_dict(self.experts[j - 1].state_dict())
        self.active.fill_(max(new, int(self.active)))
        self.max_level.fill_(int(level))

    def release(self) -> None:
        """Stage II: the K experts unlocked (those Stage I did not reach start as copies, as on a promotion; any
        added since stay), no hard routing. Idempotent."""
        self.unlock(self.base_experts)
        self.max_level.fill_(0)

    def add_expert(self, source: int, mass_cap: float) -> int:
        """Stage II expert addition: the next spare slot starts as a copy of expert ``source`` (its MLP and its gate
        row), routing mass capped at ``mass_cap``; returns its index. Raises when no spare slot is left."""
        j = int(self.active)
        if j >= self.num_experts:
            raise ValueError(f"MoEModel: no spare expert slot left ({self.num_experts} in use)")
        last = [m for m in self.gate.modules() if isinstance(m, nn.Linear)][-1]
        with torch.no_grad():
            self.experts[j].load_state_dict(self.experts[source].state_dict())
            last.weight[j] = last.weight[source]
            last.bias[j] = last.bias[source]
        self.mass_cap[j] = float(mass_cap)
        self.active.fill_(j + 1)
        return j

    # -- routing --------------------------------------------------------------------------------------------------
    def routing_logits(self, obs: TensorDict) -> Tensor:
        """(N, K) gate logits ``G(z_t)`` from the (normalized) long-horizon frames; locked experts at :data:`LOCKED`."""
        fut = obs[self.future_group].flatten(1)
        z = self.encoder(self.future_normalizer(fut).reshape(-1, *self.future_shape))
        return mask_locked(self.gate(z), int(self.active))

    def reset(self, dones: Tensor | None = None, hidden_state=None) -> None:
        """Episodes that ended (``dones``; None: all) start their routing afresh at the next step."""
        if dones is None:
            self._cand = self._ema = self._age = None
        elif self._age is not None and dones.shape[0] == self._age.shape[0]:
            self._age[dones.reshape(-1).bool()] = 0

    def _stateful_candidates(self, logits: Tensor) -> Tensor:
        """Candidates from the per-env state: refreshed at age 0, every M steps, or when the batch changes."""
        n = logits.shape[0]
        if self._cand is None or self._cand.shape != logits.shape:
            self._cand = torch.zeros_like(logits, dtype=torch.bool)
            self._ema = logits.detach().clone()
            self._age = torch.zeros(n, dtype=torch.long, device=logits.device)
        assert self._ema is not None and self._age is not None
        lg = logits.detach()
        fresh = self._age == 0
        if self.logit_ema > 0:
            self._ema = torch.where(fresh.reshape(-1, 1), lg, self.logit_ema * self._ema + (1 - self.logit_ema) * lg)
        else:
            self._ema = lg
        refresh = (self._age % self.refresh_steps == 0).reshape(-1, 1)
        self._cand = torch.where(refresh, topk_mask(self._ema, self.top_k), self._cand)
        self._age = self._age + 1
        return self._cand

    def route(self, obs: TensorDict, logits: Tensor) -> tuple[Tensor, Tensor]:
        """(weights (N, K), levels (N,)) of a batch. Samples that carry their routing (PPO's update) reuse it;
        the others (rollout, evaluation) take it from the per-env state and, with a ``route`` group, write it."""
        n, k = logits.shape
        route = obs.get(self.route_group, None)
        c0, c1 = ROUTE_SLOTS, ROUTE_SLOTS + k
        levels = route[:, ROUTE_LEVEL] if route is not None else torch.zeros(n, device=logits.device)
        carried = route is not None and bool(route[:, c0:c1].any(-1).all())
        if carried:  # the update path
            assert route is not None
            cand, hard = route[:, c0:c1] > 0.5, torch.round(route[:, c1]).long() - 1
        else:
            cand = self._stateful_candidates(logits)
            hard = torch.full((n,), -1, dtype=torch.long, device=logits.device)
            if route is not None and int(self.max_level) > 0:
                bypass = hard_route_draw(levels, int(self.max_level), self.hard_route_prob,
                                         torch.rand(n, device=logits.device))
                hard[bypass] = min(int(self.max_level), self.base_experts) - 1  # never a spare slot
            if route is not None:
                route[:, c0:c1] = cand.to(route.dtype)
                route[:, c1] = (hard + 1).to(route.dtype)  # the hard-routed expert + 1 (0: the gate's mixture)
        weights = cap_mass(candidate_weights(logits, cand, self.temperature), self.mass_cap)
        weights = hard_route(weights, hard)
        if route is not None and not carried and self.monitor is not None:  # Stage II's per-file routing record
            self.monitor(route[:, ROUTE_CLIP].long(), weights.detach())
        return weights, levels

    def mix(self, x: Tensor, weights: Tensor) -> Tensor:
        """``Σ_j w_j E_j(x)``, running each expert only on the rows that route to it."""
        out = None
        for j, expert in enumerate(self.experts):
            rows = (weights[:, j] > 0).nonzero().reshape(-1)
            if rows.numel() == 0:
                continue
            y = weights[rows, j:j + 1] * expert(x[rows])
            out = torch.zeros(x.shape[0], y.shape[-1], dtype=y.dtype, device=y.device) if out is None else out
            out = out.index_add(0, rows, y)
        assert out is not None, "every row routes to at least one expert"
        return out

    def forward(self, obs: TensorDict, masks: Tensor | None = None, hidden_state=None,
                stochastic_output: bool = False) -> Tensor:
        x = self.get_latent(obs, masks, hidden_state)
        logits = self.routing_logits(obs)
        weights, levels = self.route(obs, logits)
        mean = self.mix(x, weights)
        if torch.is_grad_enabled() and (self.ce_weight > 0 or self.balance_weight > 0):
            aux = logits.new_zeros(())
            if self.ce_weight > 0:
                aux = aux + self.ce_weight * routing_ce(logits, levels, int(self.active), self.base_experts)
            if self.balance_weight > 0:
                aux = aux + self.balance_weight * load_balance(weights)
            mean = with_aux_loss(mean, aux)
        self.last_routing = {"weights": weights.detach(), "levels": levels.detach()}
        if self.distribution is not None:
            if stochastic_output:
                self.distribution.update(mean)
                return self.distribution.sample()
            return self.distribution.deterministic_output(mean)
        return mean

    def update_normalization(self, obs: TensorDict) -> None:
        super().update_normalization(obs)
        if self.obs_normalization:
            self.future_normalizer.update(obs[self.future_group].flatten(1))  # type: ignore[operator]

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        return OnnxMoE(self)

    def as_jit(self) -> nn.Module:
        raise NotImplementedError("MoEModel: TorchScript export is not supported (use ONNX)")


def scale_expert_steps(optimizer: torch.optim.Optimizer, actor: MoEModel) -> None:
    """Make every optimizer step of expert ``j``'s parameters ``actor.lr_scale[j]`` times as large (separate
    learning rates for new and old experts, paper Stage II; exact for Adam, whose step is ∝ the learning rate,
    and kept by the adaptive-KL schedule, which sets one rate for all)."""
    params = [list(e.parameters()) for e in actor.experts]
    before: list[list[Tensor]] = []

    def pre(*_: Any) -> None:
        before.clear()
        before.extend([p.detach().clone() for p in ps] for ps in params)

    def post(*_: Any) -> None:
        with torch.no_grad():
            for j, (ps, old) in enumerate(zip(params, before, strict=True)):
                scale = float(actor.lr_scale[j])
                if scale != 1.0:
                    for p, q in zip(ps, old, strict=True):
                        p.copy_(q + scale * (p - q))

    optimizer.register_step_pre_hook(pre)
    optimizer.register_step_post_hook(post)


class StackedExperts(nn.Module):
    """The K expert MLPs as stacked parameters; ``forward(x (N, in), idx (N, k))`` → (N, k, out): each sample
    through the k experts it names (their weight matrices gathered per sample)."""

    def __init__(self, experts: nn.ModuleList) -> None:
        super().__init__()
        layers = [[m for m in e if isinstance(m, nn.Linear)] for e in experts]
        self.act = copy.deepcopy(next(m for m in experts[0] if not isinstance(m, nn.Linear)))
        self.depth = len(layers[0])
        for i in range(self.depth):
            self.register_buffer(f"w{i}", torch.stack([ls[i].weight.detach() for ls in layers]).clone())
            self.register_buffer(f"b{i}", torch.stack([ls[i].bias.detach() for ls in layers]).clone())

    def forward(self, x: Tensor, idx: Tensor) -> Tensor:
        h = x.unsqueeze(1).expand(-1, idx.shape[1], -1).unsqueeze(-1)  # (N, k, in, 1)
        for i in range(self.depth):
            h = torch.matmul(getattr(self, f"w{i}")[idx], h) + getattr(self, f"b{i}")[idx].unsqueeze(-1)
            if i < self.depth - 1:
                h = self.act(h)
        return h.squeeze(-1)


class OnnxMoE(nn.Module):
    """Deployable MoE: ``(obs, future, candidates, ema, age) → (actions, candidates_out, ema_out, age_out)``.

    The routing state is explicit and fed back step to step: ``candidates`` (N, K; 1 = in the set), ``ema``
    (N, K; the smoothed logits) and ``age`` (N, 1; steps since the episode started: set it to 0 at a reset, when
    ``candidates`` and ``ema`` are ignored). The candidates are refreshed when ``age % M == 0``, exactly as the
    training rollout does. Only the k candidate experts run: their weights are gathered from the stacked expert
    parameters per sample (:class:`StackedExperts`; no data-dependent shapes, the cost of k MLPs at batch 1, the
    deployment case). Deterministic action (the mean), no hard routing.
    """

    input_names = ("obs", "future", "candidates", "ema", "age")
    output_names = ("actions", "candidates_out", "ema_out", "age_out")

    def __init__(self, model: MoEModel) -> None:
        super().__init__()
        self.obs_normalizer = copy.deepcopy(model.obs_normalizer)
        self.future_normalizer = copy.deepcopy(model.future_normalizer)
        self.encoder, self.gate = copy.deepcopy(model.encoder), copy.deepcopy(model.gate)
        self.experts = StackedExperts(model.experts)
        self.deterministic_output = (model.distribution.as_deterministic_output_module()
                                     if model.distribution is not None else nn.Identity())
        self.active, self.top_k, self.refresh_steps = int(model.active), model.top_k, model.refresh_steps
        self.register_buffer("mass_cap", model.mass_cap.detach().clone())
        self.temperature, self.logit_ema = model.temperature, model.logit_ema
        self.obs_dim, self.future_shape, self.num_experts = model.obs_dim, model.future_shape, model.num_experts

    def forward(self, obs: Tensor, future: Tensor, candidates: Tensor, ema: Tensor,
                age: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        x = self.obs_normalizer(obs)
        z = self.encoder(self.future_normalizer(future.flatten(1)).reshape(-1, *self.future_shape))
        logits = mask_locked(self.gate(z), self.active)
        step = torch.round(age)
        ema = torch.where(step < 0.5, logits, self.logit_ema * ema + (1 - self.logit_ema) * logits)
        refresh = torch.remainder(step, float(self.refresh_steps)) < 0.5
        cand = torch.where(refresh, topk_mask(ema, self.top_k).to(obs.dtype), candidates)  # float: ORT's Where
        w = cap_mass(candidate_weights(logits, cand > 0.5, self.temperature), self.mass_cap)
        idx = (w + cand).topk(self.top_k, dim=-1).indices  # the candidates first (fewer than k: weight-0 fillers)
        mean = (w.gather(1, idx).unsqueeze(-1) * self.experts(x, idx)).sum(1)
        return self.deterministic_output(mean), cand, ema, step + 1

    def dummy_inputs(self, n: int = 2) -> tuple[Tensor, ...]:
        """Zero observations at the first step of an episode (batch ``n``)."""
        k = self.num_experts
        return (torch.zeros(n, self.obs_dim), torch.zeros(n, *self.future_shape), torch.zeros(n, k),
                torch.zeros(n, k), torch.zeros(n, 1))
