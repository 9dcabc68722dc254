"""ONNX export of the GMT actor for 50 Hz deployment, observation normalization baked into the graph.

Tested against rsl-rl-lib 5.5.1: :class:`rsl_rl.models.MLPModel` (``obs_normalization=True``, a
``GaussianDistribution`` head, deterministic output = mean) with its
:class:`rsl_rl.modules.EmpiricalNormalization`, and a plain ``nn.Sequential`` + ``EmpiricalNormalization``.
An ``MLPModel`` is exported through its own ``as_onnx()`` wrapper (normalizer + MLP + deterministic head),
exactly what ``OnPolicyRunner.export_policy_to_onnx`` traces. The mixture-of-experts actor
(:class:`phygile.gmt.moe.MoEModel`) is exported through its :class:`~phygile.gmt.moe.OnnxMoE` (several named
inputs and outputs: the routing state is explicit, :func:`export_moe_onnx`). Recurrent / CNN models are not
supported.

Exporter: torch 2.13's default ``torch.export``-based exporter (``dynamo=True``, onnxscript) works offline; it
emits opset 18 natively and down-converts to ``opset`` (17 by default). ``dynamo=False`` selects the legacy
TorchScript exporter (still present, deprecated).
"""

from __future__ import annotations

import copy
import os
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from phygile.core.io import atomic_path
from phygile.gmt.moe import MoEModel, OnnxMoE

INPUT_NAME = "obs"
OUTPUT_NAME = "actions"


class DeployPolicy(nn.Module):
    """``obs -> actions``: normalizer (if any) then the actor's deterministic (mean) action. CPU, eval mode."""

    def __init__(self, actor: nn.Module, obs_normalizer: nn.Module | None, obs_dim: int) -> None:
        super().__init__()
        self.obs_dim = int(obs_dim)
        net = _actor_net(actor, self.obs_dim)
        if obs_normalizer is not None and _has_own_normalizer(actor):
            raise ValueError("actor already normalizes its observations; pass obs_normalizer=None")
        self.obs_normalizer = copy.deepcopy(obs_normalizer) if obs_normalizer is not None else nn.Identity()
        self.actor = net
        self.cpu().eval()
        for p in self.parameters():
            p.requires_grad_(False)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(self.obs_normalizer(obs))


def _is_rsl_model(actor: nn.Module) -> bool:
    try:
        from rsl_rl.models import MLPModel
    except ImportError:  # pragma: no cover - rsl-rl is a hard dependency
        return False
    return isinstance(actor, MLPModel)


def _has_own_normalizer(actor: nn.Module) -> bool:
    return _is_rsl_model(actor) and bool(getattr(actor, "obs_normalization", False))


def _actor_net(actor: nn.Module, obs_dim: int) -> nn.Module:
    """A deep copy of the actor as a plain ``Tensor -> Tensor`` module (rsl-rl models via ``as_onnx``)."""
    if _is_rsl_model(actor):
        from rsl_rl.models import CNNModel

        if getattr(actor, "is_recurrent", False) or isinstance(actor, CNNModel):
            raise TypeError(f"{type(actor).__name__}: only non-recurrent MLP actors are supported")
        if int(actor.obs_dim) != obs_dim:
            raise ValueError(f"actor expects obs_dim={actor.obs_dim}, got {obs_dim}")
        return actor.as_onnx(verbose=False)  # deep-copies normalizer + MLP, mean-action head
    return copy.deepcopy(actor)


def export_policy_onnx(
    actor: nn.Module,
    obs_normalizer: nn.Module | None,
    obs_dim: int,
    path: str | os.PathLike[str],
    opset: int = 17,
    dynamo: bool = True,
) -> DeployPolicy:
    """Export ``normalizer + actor`` as one ONNX graph (input ``obs`` (N, obs_dim), output ``actions``).

    The batch axis is dynamic. The file is written atomically. Returns the wrapped (CPU, eval) module
    that was exported, i.e. the torch reference for :func:`check_parity`.
    """
    if isinstance(actor, MoEModel):
        if obs_normalizer is not None:
            raise ValueError("actor already normalizes its observations; pass obs_normalizer=None")
        if int(actor.obs_dim) != int(obs_dim):
            raise ValueError(f"actor expects obs_dim={actor.obs_dim}, got {obs_dim}")
        return export_moe_onnx(actor, path, opset, dynamo)
    module = DeployPolicy(actor, obs_normalizer, obs_dim)
    dummy = (torch.zeros(2, module.obs_dim),)  # batch 2: avoids 0/1 specialisation
    with atomic_path(path) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore", category=DeprecationWarning)
        warnings.simplefilter("ignore", category=FutureWarning)
        if dynamo:
            shape_args = {"dynamic_shapes": {"obs": {0: torch.export.Dim("batch")}}, "external_data": False,
                          "verbose": False}
        else:
            shape_args = {"dynamic_axes": {INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}}}
        torch.onnx.export(module, dummy, str(tmp), input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
                          opset_version=opset, dynamo=dynamo, **shape_args)
    return module


def export_moe_onnx(actor: MoEModel, path: str | os.PathLike[str], opset: int = 17,
                    dynamo: bool = True) -> OnnxMoE:
    """Export a :class:`MoEModel` as one ONNX graph with the inputs / outputs of :class:`OnnxMoE` (dynamic batch
    axis on every one), written atomically; returns the CPU, eval-mode torch module that was exported."""
    module = OnnxMoE(actor).cpu().eval()
    for p in module.parameters():
        p.requires_grad_(False)
    dummy = module.dummy_inputs(2)
    with atomic_path(path) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore", category=DeprecationWarning)
        warnings.simplefilter("ignore", category=FutureWarning)
        if dynamo:
            batch = torch.export.Dim("batch")
            shape_args = {"dynamic_shapes": {n: {0: batch} for n in module.input_names}, "external_data": False,
                          "verbose": False}
        else:
            shape_args = {"dynamic_axes": {n: {0: "batch"} for n in (*module.input_names, *module.output_names)}}
        torch.onnx.export(module, dummy, str(tmp), input_names=list(module.input_names),
                          output_names=list(module.output_names), opset_version=opset, dynamo=dynamo, **shape_args)
    return module


def moe_parity_inputs(module: OnnxMoE, obs: np.ndarray, seed: int = 0) -> dict[str, np.ndarray]:
    """Inputs for :class:`OnnxMoE` around the observations ``obs``: random look-ahead frames, candidate sets and
    smoothed logits, and ages that hit both refresh and carry-over steps."""
    rng = np.random.default_rng(seed + 1)
    n, k = obs.shape[0], module.num_experts
    future = rng.standard_normal((n, *module.future_shape))
    norm = module.future_normalizer
    if hasattr(norm, "mean"):
        mean = norm.mean.detach().cpu().double().numpy().reshape(module.future_shape)
        std = norm.std.detach().cpu().double().numpy().reshape(module.future_shape)
        future = mean + 3.0 * std * future
    cand = np.zeros((n, k))
    for i in range(n):
        cand[i, rng.choice(max(1, min(module.active, k)), size=min(module.top_k, module.active), replace=False)] = 1.0
    f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)  # noqa: E731
    return {"obs": f32(obs), "future": f32(future), "candidates": f32(cand),
            "ema": f32(rng.standard_normal((n, k))), "age": f32(rng.integers(0, 3 * module.refresh_steps, (n, 1)))}


def onnx_session(path: str | os.PathLike[str], threads: int = 1):  # -> onnxruntime.InferenceSession
    """A CPU onnxruntime session (``threads`` intra-op threads; 1 is the deployment setting)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(Path(path)), sess_options=opts, providers=["CPUExecutionProvider"])


def check_parity(module: nn.Module, path: str | os.PathLike[str], n: int = 256, seed: int = 0,
                 obs: np.ndarray | None = None) -> float:
    """Max |torch - onnxruntime| over ``obs`` (default: ``n`` random observations, N(0, 1) scaled by 3, float32)."""
    sess = onnx_session(path)
    obs_dim = int(sess.get_inputs()[0].shape[1])
    if obs is None:
        obs = 3.0 * np.random.default_rng(seed).standard_normal((n, obs_dim))
    obs = np.ascontiguousarray(obs, dtype=np.float32)
    if isinstance(module, OnnxMoE):  # every output: the actions and the routing state fed back
        feeds = moe_parity_inputs(module, obs, seed)
        outs = sess.run(list(module.output_names), feeds)
        with torch.no_grad():
            refs = module.eval()(*(torch.from_numpy(feeds[k]) for k in module.input_names))
        return max(float(np.max(np.abs(r.numpy() - o))) for r, o in zip(refs, outs, strict=True))
    (onnx_out,) = sess.run([OUTPUT_NAME], {INPUT_NAME: obs})
    with torch.no_grad():
        ref = module.eval()(torch.from_numpy(obs)).numpy()
    return float(np.max(np.abs(ref - onnx_out)))


def random_observations(actor: nn.Module, obs_dim: int, n: int = 256, seed: int = 0, scale: float = 3.0) -> np.ndarray:
    """(n, obs_dim) random observations in the range the policy sees: mean + scale · std · N(0, 1) of the actor's
    empirical normalizer (rsl-rl ``obs_normalizer``), or ``scale`` · N(0, 1) when it has none.

    A trained normalizer divides by the observed std (+ 0.01), so raw N(0, 1) inputs on near-constant dimensions
    would be blown up ~100× into values the policy never meets."""
    z = np.random.default_rng(seed).standard_normal((n, obs_dim))
    norm = getattr(actor, "obs_normalizer", None)
    if norm is None or not hasattr(norm, "mean") or not bool(getattr(actor, "obs_normalization", False)):
        return (scale * z).astype(np.float32)
    mean = norm.mean.detach().cpu().double().numpy().reshape(-1)
    std = norm.std.detach().cpu().double().numpy().reshape(-1)
    return (mean + scale * std * z).astype(np.float32)


def export_policy_file(policy_path: str | os.PathLike[str], out: str | os.PathLike[str],
                       max_parity: float = 1e-5) -> dict[str, float | int]:
    """``policy.pt`` → ONNX at ``out``, only if its outputs match torch within ``max_parity`` on observations in
    the trained normalizer's range (:func:`random_observations`); returns the export metrics."""
    from phygile.gmt.policy import load_policy

    actor, meta = load_policy(policy_path)
    obs_dim = int(sum(meta["obs_shapes"][g][0] for g in meta["obs_groups"]["actor"]))
    with atomic_path(out) as tmp:  # a policy that fails the parity check never reaches ``out``
        module = export_policy_onnx(actor, None, obs_dim, tmp)
        n = 64 if isinstance(module, OnnxMoE) else 256  # the MoE graph gathers k expert matrices per sample
        parity = check_parity(module, tmp, obs=random_observations(actor, obs_dim, n=n))
        if parity >= max_parity:
            raise ValueError(f"{out}: the ONNX graph differs from the torch policy by {parity:.2e} (>= {max_parity:g})")
    return {"obs_dim": obs_dim, "num_actions": int(meta["num_actions"]), "iteration": int(meta["iteration"]),
            "parity_max_abs": float(parity)}
