"""The ``label`` and ``tags`` params sections (validated once by their stages; see :mod:`phygile.core.params`).

The stage functions (:func:`phygile.label.stage.run_label`, :func:`phygile.asfo.stage.run_tags`) take the
section as a mapping; these dataclasses are its schema: keys, types, choices and ranges, with the nested
``llm`` mapping checked against :class:`~phygile.label.llm.ChatConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from phygile.core.params import bounded, from_params, validate
from phygile.label.llm import ChatConfig

BACKENDS = ("offline", "llm")


@dataclass
class LabelParams:
    """``params.yaml: label`` (paper appendix "Neuro-Control Difficulty Taxonomy")."""

    backend: str = bounded("offline", choices=BACKENDS)
    encoder: str | None = None  # null: the bundled MiniLM; or a local HF encoder folder
    exclude_levels: tuple[int, ...] = (11, 12)
    human_eval: dict[str, str] = field(default_factory=dict)  # name -> captions CSV with levels
    llm: dict[str, Any] = field(default_factory=dict)  # ChatConfig keys

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> LabelParams:
        cfg = from_params(cls, p, "label")
        validate(ChatConfig, dict(cfg.llm), "label.llm")
        return cfg


@dataclass
class TagsParams:
    """``params.yaml: tags`` (paper, ASFO: ρ_m capped at ``rho_max``, p_mir = min(α (r_j − 1), 1))."""

    backend: str = bounded("offline", choices=BACKENDS)
    encoder: str | None = None
    rho_max: int = bounded(5, ge=1)
    alpha: float = bounded(0.25, ge=0)
    llm: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> TagsParams:
        cfg = from_params(cls, p, "tags")
        validate(ChatConfig, dict(cfg.llm), "tags.llm")
        return cfg
