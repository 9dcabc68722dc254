"""Deterministic offline difficulty labeler (paper appendix "Neuro-Control Difficulty Taxonomy").

Reads all captions of a clip together:

1. each caption → ordered primitives with the lexicon (:func:`phygile.label.lexicon.caption_primitives`);
   a clause the lexicon misses falls back to MiniLM nearest neighbour against :data:`EXEMPLARS`
   (cosine ≥ ``nn_threshold``), else it is ignored;
2. an action counts if it appears in ≥ 1 caption; the primary action is the most difficult one
   (ties: more captions, then first mention);
3. the number of primitives is the *median* (upper median for an even count) of the per-caption
   counts over whole-clip captions — robust to one terse caption ("dances") and to one verbose
   caption that splits a gesture in two ("raises a hand and waves"), unlike the max. When the clip
   also carries time-span captions (HumanML3D sub-spans, the synthetic library's segments), each
   distinct span that names an action is one primitive and that count wins when it is ≥ 2;
4. level = :func:`phygile.label.taxonomy.compose_level` (primary level, number of primitives).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from phygile.data.motion import Caption
from phygile.label.exemplars import EXEMPLARS
from phygile.label.lexicon import (
    ACTION_TABLE,
    ActionHit,
    caption_primitives,
    clause_ids,
    clause_texts,
    find_actions,
    lemma,
    normalize,
)
from phygile.label.taxonomy import SUBDIMENSIONS, DifficultyLabel, compose_level

#: Words that carry no action (subjects, determiners, manner / direction modifiers); a clause made
#: only of these is never sent to the nearest-neighbour fallback.
FILLER = frozenset(lemma(w) for w in (
    "a an the this that some person man woman someone somebody guy girl boy lady figure robot character "
    "individual human he she they it his her their its them him one both each slowly quickly fast slow quick "
    "briskly carefully gently forward backward left right side to the of in on at with for from up down "
    "around again once twice three time times step steps is are be was were being do does did begin start "
    "continue then while and while as if like very little bit small few several also just still all way "
    "back front place spot same other direction position pace normal speed motion movement"
).split())

NN_MIN_CONTENT = 1  # content words a missed clause needs before it is embedded


@dataclass(frozen=True)
class Primitive:
    """A recognised action of one caption (lexicon or nearest-neighbour)."""

    tag: str
    side: str | None
    words: str
    source: str  # "lexicon" | "nn:<cosine>"

    @property
    def qualified(self) -> str:
        return f"{self.tag}_{self.side}" if self.side else self.tag

    @property
    def level(self) -> int:
        return ACTION_TABLE[self.tag].level


@lru_cache(maxsize=4)
def _exemplar_bank(encoder_path: str | None) -> tuple[tuple[str, ...], np.ndarray]:
    """(tag per exemplar, (N, dim) embeddings) — embedded once per process and encoder."""
    from phygile.core.text_encoder import cached_encoder

    tags = tuple(t for t, exs in EXEMPLARS.items() for _ in exs)
    texts = [e for exs in EXEMPLARS.values() for e in exs]
    return tags, cached_encoder(encoder_path).sentences(texts)


@lru_cache(maxsize=8192)
def _nearest(encoder_path: str | None, clause: str) -> tuple[str, float]:
    from phygile.core.text_encoder import cached_encoder

    tags, bank = _exemplar_bank(encoder_path)
    v = cached_encoder(encoder_path).sentences([clause])[0]
    sims = bank @ v
    i = int(np.argmax(sims))
    return tags[i], float(sims[i])


def _content_words(clause: str) -> list[str]:
    return [w for w in clause.split() if lemma(w) not in FILLER and w.isalpha()]


class OfflineLabeler:
    """Lexicon + MiniLM-fallback labeler; ``backend="offline"``, deterministic."""

    def __init__(self, encoder_path: str | os.PathLike[str] | None = None, nn_threshold: float = 0.5,
                 use_nn: bool = True) -> None:
        self.encoder_path = str(encoder_path) if encoder_path else None
        self.nn_threshold = nn_threshold
        self.use_nn = use_nn

    # -- per caption ------------------------------------------------------------------------------
    def caption_actions(self, text: str) -> list[Primitive]:
        """Ordered primitives of one caption (lexicon first, NN for the clauses it misses)."""
        hits: list[ActionHit] = caption_primitives(text)
        cids = clause_ids(normalize(text))
        covered = {cids[j] for h in find_actions(text, include_negated=True) for j in range(h.start, h.end)}
        items: list[tuple[int, int, Primitive]] = [
            (h.clause, h.start, Primitive(h.tag, h.side, h.words, "lexicon")) for h in hits]
        if self.use_nn:
            for cid, clause in clause_texts(text):
                if cid in covered or len(_content_words(clause)) < NN_MIN_CONTENT:
                    continue
                tag, sim = _nearest(self.encoder_path, clause)
                if sim >= self.nn_threshold:
                    items.append((cid, -1, Primitive(tag, None, clause, f"nn:{sim:.2f}")))
        items.sort(key=lambda x: (x[0], x[1]))
        return [p for _, _, p in items]

    # -- per clip ---------------------------------------------------------------------------------
    def tags(self, captions: Sequence[Caption | str]) -> list[str]:
        """Sorted, deduplicated canonical tags (with side qualifiers) over all captions."""
        return sorted({p.qualified for c in captions for p in self.caption_actions(_text(c))})

    def label(self, clip_id: str, captions: Sequence[Caption | str]) -> DifficultyLabel:
        caps = [c if isinstance(c, Caption) else Caption(str(c)) for c in captions]
        per_cap = [self.caption_actions(c.text) for c in caps]
        support: dict[str, int] = {}
        first: dict[str, int] = {}
        order = 0
        for prims in per_cap:
            for tag in dict.fromkeys(p.tag for p in prims):
                support[tag] = support.get(tag, 0) + 1
            for p in prims:
                if p.tag not in first:
                    first[p.tag] = order
                    order += 1
        if not support:
            return DifficultyLabel(
                clip_id, 1, "stand", ["stand"],
                rationale="no recognised action in any caption → default level 1 (stand)",
                backend="offline", subdimensions=_loads(["stand"]))
        primary = max(support, key=lambda t: (ACTION_TABLE[t].level, support[t], -first[t]))
        n, how = _num_primitives(caps, per_cap)
        level = compose_level(ACTION_TABLE[primary].level, n)
        components = _components(caps, per_cap, primary, n)
        trig = "; ".join(dict.fromkeys(
            f"{p.tag}←'{p.words}'{'' if p.source == 'lexicon' else ' (' + p.source + ')'}"
            for prims in per_cap for p in prims))
        rationale = (f"{trig}. Primary {primary} (level {ACTION_TABLE[primary].level}, in {support[primary]}/"
                     f"{len(caps)} captions); {n} primitive(s) ({how}) → compose_level = {level}")
        return DifficultyLabel(clip_id, level, primary, components, rationale=rationale, backend="offline",
                               subdimensions=_loads(list(support)))


def _text(c: Caption | str) -> str:
    return c.text if isinstance(c, Caption) else str(c)


def _loads(tags: list[str]) -> dict[str, float]:
    """Per-sub-dimension max load over the clip's actions."""
    return {d: float(max(ACTION_TABLE[t].loads[i] for t in tags)) for i, d in enumerate(SUBDIMENSIONS)}


def _num_primitives(caps: list[Caption], per_cap: list[list[Primitive]]) -> tuple[int, str]:
    spans = {(c.start, c.end) for c, p in zip(caps, per_cap, strict=True) if not c.whole_clip and p}
    if len(spans) >= 2:
        return len(spans), f"{len(spans)} captioned time spans"
    counts = sorted(len(p) for c, p in zip(caps, per_cap, strict=True) if c.whole_clip and p)
    if not counts:
        counts = sorted(len(p) for p in per_cap if p)
    n = counts[len(counts) // 2]
    return n, f"median of per-caption counts {counts}"


def _components(caps: list[Caption], per_cap: list[list[Primitive]], primary: str, n: int) -> list[str]:
    """Ordered primitive tags: the segment sequence when spans define the count, else the first
    whole-clip caption with ``n`` primitives that names the primary (or the first naming it)."""
    segs = sorted(((c.start, c.end), p) for c, p in zip(caps, per_cap, strict=True) if not c.whole_clip and p)
    if len({s for s, _ in segs}) == n and n >= 2:
        seen: dict[tuple[float, float], str] = {}
        for s, prims in segs:
            seen.setdefault(s, max(prims, key=lambda p: p.level).tag)
        return list(seen.values())
    candidates = [p for p in per_cap if p and any(x.tag == primary for x in p)]
    exact = [p for p in candidates if len(p) == n]
    best = (exact or candidates)[0]
    return [p.tag for p in best]
