"""Training data for the generator: normalized 262-D windows + caption token embeddings, ASFO-weighted.

Per draw (paper, Sec. "Motion Generation", ASFO paragraph): a clip is drawn with probability ∝ its
ASFO multiplier r_j; one of its captions is drawn uniformly; a random window of at most ``max_frames``
frames is cropped; with probability p_mir the whole sample is mirrored (features via
:func:`phygile.features.mirror.mirror_features`, caption via :func:`phygile.asfo.mirror.mirror_text`).
Features are mirrored *before* block-wise normalization (the stats are not mirror-symmetric).
Levels excluded by the ``label`` stage (11–12 by default) are left out. With ``side_canonical`` the drawn
caption is then put in its canonical side form (:mod:`phygile.gen.sides`: a right-only caption and its
motion are both mirrored to the left). Caption token embeddings of the frozen encoder are computed once
for every distinct (mirrored, canonical) caption.

``extra`` clips (raw 262-D features with one caption each, e.g. the executed motions of generator fine-tuning,
:mod:`phygile.finetune.generator`) join the split's clips without ASFO weight or mirroring; ``extra_share`` is
their total draw probability, uniform over them (the split's clips keep their ASFO proportions in the rest).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch

from phygile.asfo.mirror import mirror_text
from phygile.core.text_encoder import TextEncoder
from phygile.data.motion import read_captions_only
from phygile.features.dataset import load_split
from phygile.features.mirror import mirror_features
from phygile.features.stats import FeatureStats
from phygile.gen.sides import canonical


@dataclass
class ClipEntry:
    clip_id: str
    offset: int
    length: int
    captions: list[tuple[int, bool]]  # (index into the text table, motion mirrored by side canonicalization)
    mirrored_captions: list[tuple[int, bool]]  # the same for the ASFO-mirrored sample
    weight: float  # r_j
    p_mir: float


class TextTable:
    """Distinct caption strings → padded encoder token embeddings (computed once, frozen encoder)."""

    def __init__(self, encoder: TextEncoder, texts: list[str], batch: int = 128) -> None:
        self.texts = texts
        self.index = {t: i for i, t in enumerate(texts)}
        embs, masks = [], []
        for i in range(0, len(texts), batch):
            e, m = encoder.tokens(texts[i : i + batch])
            embs.append(e)
            masks.append(m)
        n = max((e.shape[1] for e in embs), default=1)
        pad = lambda x, v: torch.nn.functional.pad(x, (0, 0, 0, n - x.shape[1]), value=v) if x.dim() == 3 else \
            torch.nn.functional.pad(x, (0, n - x.shape[1]), value=v)  # noqa: E731
        self.emb = torch.cat([pad(e, 0.0) for e in embs]) if embs else torch.zeros(0, n, encoder.dim)
        self.mask = torch.cat([pad(m, False) for m in masks]) if masks else torch.zeros(0, n, dtype=torch.bool)

    def batch(self, ids: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, enc_dim), (B, N) trimmed to the longest caption in the batch."""
        mask = self.mask[ids]
        n = int(mask.sum(1).max()) if len(ids) else 1
        return self.emb[ids, :n], mask[:, :n]


def _asfo_table(path: Path | None) -> dict[str, tuple[float, float]]:
    if path is None or not Path(path).exists():
        return {}
    t = pq.read_table(path, columns=["clip_id", "r", "p_mir"]).to_pydict()
    return {c: (float(r), float(p)) for c, r, p in zip(t["clip_id"], t["r"], t["p_mir"], strict=True)}


def excluded_clips(path: Path | None) -> set[str]:
    """Clip ids the ``label`` stage marked ``excluded`` (none without a difficulty table)."""
    if path is None or not Path(path).exists():
        return set()
    t = pq.read_table(path, columns=["clip_id", "excluded"]).to_pydict()
    return {c for c, e in zip(t["clip_id"], t["excluded"], strict=True) if e}


def caption_pools(captions: list[str], mirrored_too: bool, side_canonical: bool
                  ) -> tuple[list[tuple[str, bool]], list[tuple[str, bool]]]:
    """(caption, flip) pools of a clip: as recorded, and (if ``mirrored_too``) of its ASFO mirror.

    ``flip`` says the drawn caption's canonical side form (:func:`phygile.gen.sides.canonical`) needs the
    motion mirrored once more; without ``side_canonical`` every flip is False.
    """
    def canon(text: str) -> tuple[str, bool]:
        return canonical(text) if side_canonical else (text, False)

    mirrored = [canon(mirror_text(c)) for c in captions] if mirrored_too else []
    return [canon(c) for c in captions], mirrored


class MotionTextData:
    """One split of the feature dataset joined with captions, ASFO weights and exclusions."""

    def __init__(self, features_dir: Path, split: str, motions: Path, stats: FeatureStats, encoder: TextEncoder,
                 asfo: Path | None = None, difficulty: Path | None = None, min_frames: int = 16,
                 mirror: bool = True, side_canonical: bool = False,
                 extra: Sequence[tuple[np.ndarray, str]] = (), extra_share: float = 0.0) -> None:
        if not 0.0 <= extra_share < 1.0 or (extra_share > 0) != bool(extra):
            raise ValueError(f"extra_share {extra_share} with {len(extra)} extra clips: want 0 with none, "
                             "0 < share < 1 with some")
        self.frames, index = load_split(features_dir, split)
        self.stats = stats
        caps = dict(read_captions_only(motions))
        weights = _asfo_table(asfo)
        excluded = excluded_clips(difficulty)
        texts: dict[str, None] = {}
        rows = []
        for r in index.itertuples():
            cs = [c.text for c in caps.get(r.clip_id, []) if c.whole_clip]
            if not cs or r.clip_id in excluded or r.num_frames < min_frames:
                continue
            w, p = weights.get(r.clip_id, (1.0, 0.0))
            p = p if mirror else 0.0
            cs, mcs = caption_pools(cs, p > 0, side_canonical)
            for t, _ in cs + mcs:
                texts.setdefault(t, None)
            rows.append((r.clip_id, int(r.offset), int(r.num_frames), cs, mcs, w, p))
        if not rows:
            raise ValueError(f"{features_dir}/{split}: no usable clip (captions, length ≥ {min_frames}, not excluded)")
        n_split, offset, added = len(rows), len(self.frames), []
        for k, (x, text) in enumerate(extra):
            if x.ndim != 2 or x.shape[1] != self.frames.shape[1] or len(x) < min_frames:
                raise ValueError(f"extra clip {k} ({text!r}): shape {x.shape}; want (≥ {min_frames}, "
                                 f"{self.frames.shape[1]})")
            cs, _ = caption_pools([text], False, side_canonical)
            texts.setdefault(cs[0][0], None)
            rows.append((f"extra/{k}", offset, len(x), cs, [], 1.0, 0.0))
            offset += len(x)
            added.append(np.asarray(x, self.frames.dtype))
        if added:
            self.frames = np.concatenate([self.frames, *added])
        self.text = TextTable(encoder, list(texts))
        ix = self.text.index
        self.clips = [ClipEntry(c, o, n, [(ix[t], f) for t, f in cs], [(ix[t], f) for t, f in mcs], w, p)
                      for c, o, n, cs, mcs, w, p in rows]
        w = np.array([c.weight for c in self.clips[:n_split]])
        self.prob = np.concatenate([(1.0 - extra_share) * w / w.sum(),
                                    np.full(len(added), extra_share / max(len(added), 1))])

    def __len__(self) -> int:
        return len(self.clips)

    def window(self, clip: ClipEntry, start: int, length: int, mirrored: bool) -> np.ndarray:
        x = self.frames[clip.offset + start : clip.offset + start + length]
        return mirror_features(x) if mirrored else x

    def sample_batch(self, rng: np.random.Generator, batch_size: int, max_frames: int
                     ) -> dict[str, torch.Tensor]:
        """x0 (B,T,262) normalized, frame_mask (B,T), token_emb (B,N,E), token_mask (B,N), clip index (B,)."""
        picks = rng.choice(len(self.clips), size=batch_size, p=self.prob)
        xs, text_ids, lengths = [], [], []
        for k in picks:
            c = self.clips[k]
            length = min(c.length, max_frames)
            start = int(rng.integers(0, c.length - length + 1))
            mirrored = bool(c.p_mir > 0 and rng.random() < c.p_mir)
            pool = c.mirrored_captions if mirrored else c.captions
            text_id, flip = pool[int(rng.integers(len(pool)))]
            mirrored ^= flip
            text_ids.append(text_id)
            xs.append(self.window(c, start, length, mirrored))
            lengths.append(length)
        t = max(lengths)
        x0 = np.zeros((batch_size, t, xs[0].shape[1]), np.float32)
        mask = np.zeros((batch_size, t), bool)
        for i, x in enumerate(xs):
            x0[i, : len(x)] = self.stats.normalize(x)
            mask[i, : len(x)] = True
        emb, tmask = self.text.batch(text_ids)
        return {"x0": torch.from_numpy(x0), "frame_mask": torch.from_numpy(mask), "token_emb": emb,
                "token_mask": tmask, "clip": torch.from_numpy(picks)}
