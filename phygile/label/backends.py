"""Labeling backends behind one interface: ``offline`` (deterministic, no network) and ``llm``.

The LLM backend asks any OpenAI-compatible chat-completions server (DeepSeek, vLLM, Ollama, llama.cpp)
with the versioned prompts in ``phygile/label/prompts/``; replies are JSON validated against a schema.
A reply that stays malformed or invalid after the client's retries falls back to the offline labeler,
with ``fallback_reason`` set. When more than ``llm.max_fallback_fraction`` of a batch falls back, the
failure is systemic (no key, bad key, server down or hanging) and :class:`LLMFallbackError` fails the stage
(:meth:`LLMBackend.check_fallbacks`; ``label`` checks each labeled set, ``tags_many`` checks itself).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

from phygile.data.motion import Caption
from phygile.label.lexicon import LEXICON
from phygile.label.llm import ChatClient, ChatConfig, LLMError
from phygile.label.offline import OfflineLabeler
from phygile.label.prompts import load_prompt
from phygile.label.taxonomy import LABEL_SCHEMA, SUBDIMENSIONS, DifficultyLabel

Item = tuple[str, Sequence[Caption | str]]


def captioned(items: Sequence[Item]) -> list[Item]:
    """The items that have a caption. A captionless clip (real mocap) gets no label and no tags at all —
    never a silent level-1 fallback; the tracker can still use it as *unlabeled* motion."""
    return [(cid, caps) for cid, caps in items if any(str(getattr(c, "text", c)).strip() for c in caps)]

TAGS_SCHEMA: dict[str, Any] = {
    "type": "object",
    "required": ["tags"],
    "properties": {"tags": {"type": "array", "items": {"type": "string", "minLength": 1}}},
}


class LLMFallbackError(LLMError):
    """Too many items fell back to the offline labeler: the LLM backend is failing as a whole."""


class Labeler(Protocol):
    name: str

    def label_many(self, items: Sequence[Item]) -> list[DifficultyLabel]: ...

    def tags_many(self, items: Sequence[Item]) -> list[list[str]]: ...


def _texts(captions: Sequence[Caption | str]) -> list[str]:
    return [c.text if isinstance(c, Caption) else str(c) for c in captions]


class OfflineBackend:
    name = "offline"

    def __init__(self, encoder_path: str | None = None) -> None:
        self.labeler = OfflineLabeler(encoder_path=encoder_path)

    def label_many(self, items: Sequence[Item]) -> list[DifficultyLabel]:
        return [self.labeler.label(cid, list(caps)) for cid, caps in items]

    def tags_many(self, items: Sequence[Item]) -> list[list[str]]:
        return [self.labeler.tags(list(caps)) for _, caps in items]


def _messages(prompt: str, captions: Sequence[Caption | str], **extra: str) -> list[dict[str, str]]:
    system, user, _ = load_prompt(prompt)
    listing = "\n".join(f"- {t}" for t in _texts(captions)) or "- (no description)"
    fill = {"captions": listing, **extra}

    def sub(text: str) -> str:  # plain substitution: the prompts contain literal JSON braces
        for key, value in fill.items():
            text = text.replace("{" + key + "}", value)
        return text

    return [{"role": "system", "content": sub(system)}, {"role": "user", "content": sub(user)}]


def tag_vocabulary() -> list[str]:
    return sorted({entry.tag for entry in LEXICON})


class LLMBackend:
    name = "llm"

    def __init__(self, cfg: ChatConfig, fallback: OfflineBackend) -> None:
        self.client = ChatClient(cfg)
        self.model = cfg.model
        self.fallback = fallback
        self.max_fallback_fraction = cfg.max_fallback_fraction

    def check_fallbacks(self, reasons: Sequence[str | None], what: str) -> None:
        """Raise :class:`LLMFallbackError` when more than ``max_fallback_fraction`` of ``reasons`` are set.

        ``reasons`` holds one fallback reason per item (None: the LLM answered); ``what`` names the stage.
        """
        failed = [r for r in reasons if r is not None]
        n = len(reasons)
        if not n or len(failed) <= self.max_fallback_fraction * n:
            return
        raise LLMFallbackError(
            f"{what}: {len(failed)} of {n} items ({len(failed) / n:.0%}) fell back to the offline labeler, more than "
            f"llm.max_fallback_fraction = {self.max_fallback_fraction}: the LLM backend is failing as a whole (check "
            f"the server at {self.client.cfg.base_url}, the model and the {self.client.cfg.api_key_env or 'API key'} "
            f"variable). First failure: {failed[0]}"
        )

    def label_many(self, items: Sequence[Item]) -> list[DifficultyLabel]:
        replies = self.client.map_json([_messages("difficulty_v2", caps) for _, caps in items], LABEL_SCHEMA)
        out = []
        for (cid, caps), rep in zip(items, replies, strict=True):
            if isinstance(rep, Exception):
                lab = self.fallback.labeler.label(cid, list(caps))
                offline = f" [offline {lab.fallback_reason}]" if lab.fallback_reason else ""
                lab.fallback_reason = f"{type(rep).__name__}: {rep}"[:300] + offline[:200]
                out.append(lab)
                continue
            sub = rep.get("subdimensions") or {}
            out.append(DifficultyLabel(
                clip_id=cid, level=int(rep["level"]), primary_action=str(rep["primary_action"]),
                components=[str(c) for c in rep["components"]], rationale=str(rep["rationale"]),
                backend=f"llm:{self.model}", subdimensions={k: float(sub[k]) for k in SUBDIMENSIONS if k in sub},
            ))
        return out

    def tags_many(self, items: Sequence[Item]) -> list[list[str]]:
        """Tags per item; raises :class:`LLMFallbackError` when too many requests failed (see ``check_fallbacks``)."""
        vocab = tag_vocabulary()
        allowed = set(vocab)
        msgs = [_messages("tags_v1", caps, vocabulary=", ".join(vocab)) for _, caps in items]
        replies = self.client.map_json(msgs, TAGS_SCHEMA)
        self.check_fallbacks([f"{type(r).__name__}: {r}"[:300] if isinstance(r, Exception) else None for r in replies],
                             "tags")
        out = []
        for (_, caps), rep in zip(items, replies, strict=True):
            tags = None if isinstance(rep, Exception) else sorted(
                {t for t in rep["tags"] if t.removesuffix("_left").removesuffix("_right") in allowed})
            out.append(tags if tags else self.fallback.labeler.tags(list(caps)))
        return out


def make_backend(p: dict[str, Any]) -> Labeler:
    """From ``params: label`` / ``tags``: ``backend: offline|llm``, ``llm: {...ChatConfig}``, ``encoder``."""
    offline = OfflineBackend(p.get("encoder"))
    backend = p.get("backend", "offline")
    if backend == "offline":
        return offline
    if backend == "llm":
        return LLMBackend(ChatConfig.from_params(p.get("llm") or {}), offline)
    raise KeyError(f"params: backend must be 'offline' or 'llm', got {backend!r}")
