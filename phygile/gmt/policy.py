"""The trained tracker as a file: ``policy.pt`` (actor state dict + how to rebuild it), ``weights_only=True``.

The file is data: it names its actor class, but only classes in :data:`ACTOR_CLASSES` are ever built from it
(a crafted file cannot make ``load_policy`` import arbitrary code): rsl-rl's MLP and the paper's
mixture-of-experts (:class:`phygile.gmt.moe.MoEModel`); :func:`register_actor_class` adds a plug-in explicitly.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from rsl_rl.utils import resolve_class
from tensordict import TensorDict

from phygile.core.checkpoint import save_checkpoint

FORMAT = "phygile.gmt.policy/1"

#: actor classes a ``policy.pt`` may name
ACTOR_CLASSES: set[str] = {"rsl_rl.models:MLPModel", "rsl_rl.models.MLPModel", "MLPModel",
                           "phygile.gmt.moe:MoEModel"}


def register_actor_class(name: str) -> None:
    """Allow ``policy.pt`` files to name the actor class ``name`` (``module:Class``)."""
    ACTOR_CLASSES.add(name)


def write_policy(path: str | Path, actor: torch.nn.Module, actor_cfg: dict[str, Any], obs_groups: dict[str, Any],
                 obs: TensorDict, num_actions: int, iteration: int, action_scale: float | torch.Tensor,
                 extra: dict[str, Any] | None = None) -> None:
    """Write the actor (state dict + rsl-rl class config + observation shapes) atomically."""
    state = {
        "format": FORMAT,
        "actor_cfg": actor_cfg,
        "obs_groups": obs_groups,
        "obs_shapes": {k: list(obs[k].shape[1:]) for k in obs.keys()},
        "num_actions": int(num_actions),
        "action_scale": action_scale.tolist() if isinstance(action_scale, torch.Tensor) else float(action_scale),
        "iteration": int(iteration),
        "actor_state_dict": {k: v.detach().cpu() for k, v in actor.state_dict().items()},
        **(extra or {}),
    }
    save_checkpoint(path, state)


def env_action_kwargs(meta: dict[str, Any]) -> dict[str, Any]:
    """The :class:`~phygile.gmt.env.TrackingEnv` arguments that turn a policy file's actions into PD targets
    (action scale, origin, feedforward; a file without a key was written before it existed: the old default)."""
    return {"action_scale": meta["action_scale"], "action_origin": meta.get("action_origin", "default"),
            "feedforward": meta.get("feedforward", "none")}


def load_policy(path: str | Path, device: str | torch.device = "cpu") -> tuple[torch.nn.Module, dict[str, Any]]:
    """(actor in eval mode, the file's metadata) from :func:`write_policy`'s file.

    The actor class named in the file must be one of :data:`ACTOR_CLASSES`; an unreadable or cut-short file
    raises ``ValueError`` naming the path.
    """
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as e:  # truncated / not a torch file / holds non-tensor objects
        raise ValueError(f"{path}: cannot read the policy file ({type(e).__name__}: {e})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        fmt = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise ValueError(f"{path}: not a phygile GMT policy file (format {fmt!r})")
    name = (state.get("actor_cfg") or {}).get("class_name")
    if name not in ACTOR_CLASSES:
        raise ValueError(f"{path}: actor class {name!r} is not an allowed actor class {sorted(ACTOR_CLASSES)} "
                         "(register_actor_class() adds a plug-in)")
    cls, kw = resolve_class(state["actor_cfg"])
    dummy = TensorDict({k: torch.zeros(1, *s) for k, s in state["obs_shapes"].items()}, batch_size=[1])
    actor = cls(dummy, state["obs_groups"], "actor", state["num_actions"], **kw).to(device)
    actor.load_state_dict(state.pop("actor_state_dict"))
    actor.eval()
    return actor, state
