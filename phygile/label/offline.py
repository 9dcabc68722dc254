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
   also carries time-span captions (HumanML3D sub-spans, the synthetic library's segments), the number of
   *different* counted actions over the spans (each span's most difficult one) wins when it is ≥ 2;
   a caption's count is its number of different actions (rulebook R13 / R14 / R22, :func:`_count`);
4. level = :func:`phygile.label.taxonomy.compose_level` (primary level, number of primitives).

No label is a silent default: one that rests on the encoder, or on no recognised action at all, carries a
``fallback_reason`` whose kind (before the ":") is ``nn_primary``, ``nn_nearest``, ``nn_weak``,
``no_action_words`` or ``no_action`` (:meth:`OfflineLabeler._unrecognised`; docs/labels.md).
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
    NOT_COUNTED,
    ActionHit,
    caption_primitives,
    clause_ids,
    clause_texts,
    find_actions,
    lemma,
    modified_level,
    normalize,
    tokenize,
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
    "back front place spot same other direction position pace normal speed motion movement backandforth upanddown "
    "repeatedly"
).split())

NN_MIN_CONTENT = 1  # content words a missed clause needs before it is embedded
#: A nearest exemplar of an excluded level (11 structure, 12 infeasible) must be at least this similar:
#: a weak match never excludes a clip from training ("reaches for the sky" is not flying).
NN_EXCLUDED_THRESHOLD = 0.6
#: Leftover clauses of a caption with lexicon actions need this cosine (they are mostly manner or elliptic
#: continuations: "... and then on his right leg").
NN_THRESHOLD_WITH_LEXICON = 0.6
#: A leftover clause opening with one of these continues the previous clause's verb and is never embedded.
ELLIPTIC_OPENERS = frozenset(lemma(w) for w in (
    "on in to with at from into onto by for toward towards over under again back forth once twice the a his her "
    "their its one both each left right slightly").split())
NN_VOTE_K = 5  # neighbours voting on an unrecognised caption's level (:func:`nn_vote`)
#: Below this cosine even the nearest exemplar says nothing: the conservative default (level 1, flagged).
NN_FLOOR = 0.35


@dataclass(frozen=True)
class Primitive:
    """A recognised action of one caption (lexicon or nearest-neighbour)."""

    tag: str
    side: str | None
    words: str
    source: str  # "lexicon" | "nn:<cosine>"
    count: int = 1  # stated repetitions ("three times"), :func:`phygile.label.lexicon.repetitions`
    bonus: int = 0  # gait path / direction modifier (rule R16), :func:`phygile.label.lexicon.modified_level`

    @property
    def qualified(self) -> str:
        return f"{self.tag}_{self.side}" if self.side else self.tag

    @property
    def level(self) -> int:
        return modified_level(self.tag, self.bonus)


@lru_cache(maxsize=4096)
def _nearest_k(encoder_path: str | None, text: str, k: int = NN_VOTE_K) -> tuple[tuple[str, float], ...]:
    """The ``k`` most similar exemplars of trainable actions (level ≤ 10) as (tag, cosine), best first."""
    from phygile.core.text_encoder import cached_encoder

    tags, bank = _exemplar_bank(encoder_path)
    v = cached_encoder(encoder_path).sentences([text])[0]
    sims = np.where([ACTION_TABLE[t].level <= 10 for t in tags], bank @ v, -np.inf)
    order = sorted(range(len(tags)), key=lambda i: (-sims[i], i))[:k]
    return tuple((tags[i], float(sims[i])) for i in order)


def nn_vote(neighbours: Sequence[tuple[str, float]]) -> str:
    """Action of an unrecognised caption from its nearest exemplars: the median level of the ``k``
    neighbours (lower median; robust to one far-off exemplar), then the best-ranked neighbour of that level."""
    levels = sorted(ACTION_TABLE[t].level for t, _ in neighbours)
    level = levels[(len(levels) - 1) // 2]
    return next(t for t, _ in neighbours if ACTION_TABLE[t].level == level)


@lru_cache(maxsize=4)
def _exemplar_bank(encoder_path: str | None) -> tuple[tuple[str, ...], np.ndarray]:
    """(tag per exemplar, (N, dim) embeddings) — embedded once per process and encoder."""
    from phygile.core.text_encoder import cached_encoder

    tags = tuple(t for t, exs in EXEMPLARS.items() for _ in exs)
    texts = [e for exs in EXEMPLARS.values() for e in exs]
    return tags, cached_encoder(encoder_path).sentences(texts)


@lru_cache(maxsize=8192)
def _nearest(encoder_path: str | None, clause: str, max_level: int = 12) -> tuple[str, float]:
    """(tag, cosine) of the exemplar most similar to ``clause`` among actions of level ≤ ``max_level``."""
    from phygile.core.text_encoder import cached_encoder

    tags, bank = _exemplar_bank(encoder_path)
    v = cached_encoder(encoder_path).sentences([clause])[0]
    sims = np.where([ACTION_TABLE[t].level <= max_level for t in tags], bank @ v, -np.inf)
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
            (h.clause, h.start, Primitive(h.tag, h.side, h.words, "lexicon", h.count, h.bonus)) for h in hits]
        if self.use_nn:
            # a caption the lexicon already explains needs a closer neighbour for its leftover clauses
            threshold = max(self.nn_threshold, NN_THRESHOLD_WITH_LEXICON) if hits else self.nn_threshold
            for cid, clause in clause_texts(text):
                words = clause.split()
                if (cid in covered or len(_content_words(clause)) < NN_MIN_CONTENT
                        or (hits and words and lemma(words[0]) in ELLIPTIC_OPENERS)):
                    continue
                tag, sim = _nearest(self.encoder_path, clause)
                if ACTION_TABLE[tag].level >= 11 and sim < max(threshold, NN_EXCLUDED_THRESHOLD):
                    tag, sim = _nearest(self.encoder_path, clause, 10)
                if sim >= threshold:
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
        lv: dict[str, int] = {}  # level per tag: the highest of its hits (a gait with a path modifier, R16)
        order = 0
        for prims in per_cap:
            for tag in dict.fromkeys(p.tag for p in prims):
                support[tag] = support.get(tag, 0) + 1
            for p in prims:
                lv[p.tag] = max(lv.get(p.tag, 0), p.level)
                if p.tag not in first:
                    first[p.tag] = order
                    order += 1
        if not support:
            return self._unrecognised(clip_id, caps)
        primary = max(support, key=lambda t: (lv[t], support[t], -first[t]))
        n, how = _num_primitives(caps, per_cap)
        level = compose_level(lv[primary], n)
        components = _components(caps, per_cap, primary, n)
        trig = "; ".join(dict.fromkeys(
            f"{p.tag}←'{p.words}'{'' if p.source == 'lexicon' else ' (' + p.source + ')'}"
            for prims in per_cap for p in prims))
        rationale = (f"{trig}. Primary {primary} (level {lv[primary]}, in {support[primary]}/"
                     f"{len(caps)} captions); {n} primitive(s) ({how}) → compose_level = {level}")
        fallback = None
        if not any(p.tag == primary and p.source == "lexicon" for prims in per_cap for p in prims):
            nn = next(p for prims in per_cap for p in prims if p.tag == primary)
            fallback = (f"nn_primary: the lexicon does not name the primary action; MiniLM nearest exemplar "
                        f"{primary} ({nn.source}) for '{nn.words}'")
        return DifficultyLabel(clip_id, level, primary, components, rationale=rationale, backend="offline",
                               fallback_reason=fallback, subdimensions=_loads(list(support)))

    def _unrecognised(self, clip_id: str, caps: list[Caption]) -> DifficultyLabel:
        """No action recognised (lexicon, or nearest exemplar above ``nn_threshold``): never a silent level 1.

        With content words, the :data:`NN_VOTE_K` nearest exemplars of trainable levels (≤ 10: a weak match
        never excludes a clip) vote (:func:`nn_vote`), ``fallback_reason`` "nn_nearest"; without content words, or
        with the encoder disabled, the conservative default is level 1 (stand), flagged "no_action_words" /
        "no_action".
        """
        texts = [c.text for c in caps if _content_words(" ".join(tokenize(c.text)))]
        if texts and self.use_nn:
            neighbours = [nb for t in texts for nb in _nearest_k(self.encoder_path, " ".join(tokenize(t)))]
            neighbours.sort(key=lambda x: -x[1])
            top = neighbours[:NN_VOTE_K]
            near = ", ".join(f"{t} {s:.2f}" for t, s in top)
            if top[0][1] < NN_FLOOR:
                return DifficultyLabel(
                    clip_id, 1, "stand", ["stand"],
                    rationale=f"no recognised action; nearest exemplars too far ({near}) → conservative level 1",
                    backend="offline", subdimensions=_loads(["stand"]),
                    fallback_reason=f"nn_weak: no action recognised and no exemplar within cos {NN_FLOOR} ({near}); "
                                    "conservative default level 1 (stand)")
            tag = nn_vote(top)
            reason = (f"nn_nearest: no action recognised; median level of the {len(top)} nearest MiniLM exemplars "
                      f"({near}) → {tag}")
            return DifficultyLabel(
                clip_id, ACTION_TABLE[tag].level, tag, [tag],
                rationale=f"no recognised action in any caption → nearest exemplars ({near}): median level "
                          f"{ACTION_TABLE[tag].level} ({tag})",
                backend="offline", fallback_reason=reason, subdimensions=_loads([tag]))
        kind = "no_action_words" if not texts else "no_action"
        return DifficultyLabel(
            clip_id, 1, "stand", ["stand"],
            rationale="no recognised action in any caption → conservative default level 1 (stand), flagged",
            backend="offline", fallback_reason=f"{kind}: no recognised action and no nearest-exemplar fallback "
                                               f"({'no content words' if not texts else 'encoder disabled'}); "
                                               "default level 1 (stand)",
            subdimensions=_loads(["stand"]))


def _text(c: Caption | str) -> str:
    return c.text if isinstance(c, Caption) else str(c)


def _loads(tags: list[str]) -> dict[str, float]:
    """Per-sub-dimension max load over the clip's actions."""
    return {d: float(max(ACTION_TABLE[t].loads[i] for t in tags)) for i, d in enumerate(SUBDIMENSIONS)}


def _span_actions(caps: list[Caption], per_cap: list[list[Primitive]]) -> dict[tuple[float, float], str]:
    """Time span → its most difficult counted action, over the clip's time-span captions (first caption per span)."""
    spans: dict[tuple[float, float], str] = {}
    for c, prims in sorted(((c, p) for c, p in zip(caps, per_cap, strict=True) if not c.whole_clip),
                           key=lambda cp: (cp[0].start, cp[0].end)):
        counted = [p for p in prims if p.tag not in NOT_COUNTED]
        if counted:
            spans.setdefault((c.start, c.end), max(counted, key=lambda p: p.level).tag)
    return spans


def _num_primitives(caps: list[Caption], per_cap: list[list[Primitive]]) -> tuple[int, str]:
    spans = _span_actions(caps, per_cap)
    distinct = len(set(spans.values()))  # R14: a span repeating an earlier action adds no primitive
    if distinct >= 2:
        return distinct, f"{distinct} different actions over {len(spans)} captioned time spans"
    counts = sorted(_count(p) for c, p in zip(caps, per_cap, strict=True) if c.whole_clip and p)
    if not counts:
        counts = sorted(_count(p) for p in per_cap if p)
    n = counts[len(counts) // 2]
    return n, f"median of per-caption counts {counts}"


def _count(prims: list[Primitive]) -> int:
    """Primitives of one caption for the composition rule (rulebook R13 / R14 / R22): the number of
    *different* actions. Repetition never adds a primitive ("jumps twice, then waves": 2; "walks, then jumps,
    then walks": 2), and static states or returning to the previous posture (:data:`NOT_COUNTED`: standing
    still, pauses, standing back up) are not counted."""
    return max(1, len({p.tag for p in prims if p.tag not in NOT_COUNTED}))


def _components(caps: list[Caption], per_cap: list[list[Primitive]], primary: str, n: int) -> list[str]:
    """Ordered primitive tags: the segment sequence when spans define the count, else the first
    whole-clip caption with ``n`` primitives that names the primary (or the first naming it)."""
    seen = _span_actions(caps, per_cap)
    if len(set(seen.values())) == n and n >= 2:
        return list(dict.fromkeys(seen.values()))
    candidates = [p for p in per_cap if p and any(x.tag == primary for x in p)]
    exact = [p for p in candidates if _count(p) == n]
    best = (exact or candidates)[0]
    return [p.tag for p in best]
