"""On-disk feature dataset for fast training loads, with a deterministic, leak-free split.

Layout of ``out_dir`` (the whole directory is built in :func:`atomic_path` and swapped in at once)::

    train.parquet, val.parquet, test.parquet   one row per frame, sorted by clip_id then frame
        clip_id   dictionary<int32, string>
        frame     int32                          0 … T−1 within the clip
        x         fixed_size_list<float32, 262>  the feature vector (layout: phygile.features.layout)
    clips.parquet                               one row per clip, sorted by clip_id
        clip_id string, split string, offset int64 (first row in its split file), num_frames int32,
        fps float64, then the meta columns (union of the keys of ``meta``; missing → null)

Files are uncompressed (fast, zero-copy-friendly reads) and carry no timestamps, so identical inputs
give identical bytes. :func:`load_split` returns the frames as one (N, 262) float32 array straight
from the fixed_size_list's flat child buffer (no per-row conversion).

Split (paper, "Datasets"): sha256(salt + parent_id) → uniform [0, 1) → bucket by the cumulative ratios;
sub-clips "<parent>#<k>" hash only the parent id so they always share the parent's split.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from phygile.core.io import atomic_path
from phygile.features import layout as L

SPLITS: tuple[str, ...] = ("train", "val", "test")
DEFAULT_RATIOS: dict[str, float] = {"train": 0.8, "val": 0.1, "test": 0.1}
FORMAT = "features/1"

FRAME_SCHEMA = pa.schema(
    [
        ("clip_id", pa.dictionary(pa.int32(), pa.string())),
        ("frame", pa.int32()),
        ("x", pa.list_(pa.float32(), L.DIM)),
    ],
    metadata={b"phygile.format": FORMAT.encode(), b"phygile.layout": L.LAYOUT_VERSION.encode()},
)


def parent_id(clip_id: str) -> str:
    """The part before the first '#' (the clip itself when it is not a sub-clip)."""
    return clip_id.split("#", 1)[0]


def hash_unit(key: str, salt: str = "phygile") -> float:
    """sha256(salt + key) mapped to [0, 1) (first 8 bytes as a big-endian integer / 2**64)."""
    digest = hashlib.sha256((salt + key).encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def assign_split(clip_id: str, ratios: Mapping[str, float] | None = None, salt: str = "phygile") -> str:
    """Deterministic split of a clip by the hash of its parent id.

    Buckets are laid out in a canonical order (train, val, test, then any other name alphabetically), so
    the assignment does not depend on the order of keys in params (YAML writers may sort them).
    """
    ratios = dict(DEFAULT_RATIOS if ratios is None else ratios)
    total = sum(ratios.values())
    if not ratios or any(v < 0 for v in ratios.values()) or abs(total - 1.0) > 1e-6:
        raise ValueError(f"split ratios must be >= 0 and sum to 1, got {ratios}")
    u = hash_unit(parent_id(clip_id), salt)
    acc = 0.0
    names = sorted(ratios, key=lambda n: (SPLITS.index(n) if n in SPLITS else len(SPLITS), n))
    for name in names:
        acc += ratios[name]
        if u < acc:
            return name
    return next(n for n in reversed(names) if ratios[n] > 0)


def _frame_table(ids: list[str], feats: Mapping[str, np.ndarray]) -> pa.Table:
    lengths = np.array([feats[c].shape[0] for c in ids], dtype=np.int64)
    n = int(lengths.sum())
    x = np.concatenate([feats[c] for c in ids]).astype(np.float32, copy=False) if ids else np.zeros((0, L.DIM), np.float32)
    codes = np.repeat(np.arange(len(ids), dtype=np.int32), lengths)
    frame = (np.arange(n, dtype=np.int64) - np.repeat(np.cumsum(lengths) - lengths, lengths)).astype(np.int32)
    clip_col = pa.DictionaryArray.from_arrays(pa.array(codes, pa.int32()), pa.array(ids, pa.string()))
    x_col = pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1), pa.float32()), L.DIM)
    return pa.Table.from_arrays([clip_col, pa.array(frame, pa.int32()), x_col], schema=FRAME_SCHEMA)


def _write(table: pa.Table, path: Path) -> None:
    pq.write_table(table, path, compression="none", row_group_size=1 << 20, write_statistics=False)


def write_feature_dataset(
    out_dir: str | os.PathLike[str],
    clips_features: Mapping[str, np.ndarray],
    meta: Mapping[str, Mapping[str, Any]] | None = None,
    fps: float = 30.0,
    ratios: Mapping[str, float] | None = None,
    salt: str = "phygile",
) -> dict[str, int]:
    """Write the split parquet files + ``clips.parquet`` atomically; returns frames per split.

    ``meta[clip_id]`` may hold any scalar columns (e.g. ``num_captions``); an ``fps`` key overrides ``fps``.
    """
    meta = meta or {}
    ratios = dict(DEFAULT_RATIOS if ratios is None else ratios)
    for cid, x in clips_features.items():
        if x.ndim != 2 or x.shape[1] != L.DIM:
            raise ValueError(f"clip {cid}: features must be (T, {L.DIM}), got {x.shape}")
    ids = sorted(clips_features)
    split_of = {c: assign_split(c, ratios, salt) for c in ids}
    split_names = list(dict.fromkeys([*SPLITS, *ratios]))
    meta_keys = sorted({k for c in ids for k in meta.get(c, {})} - {"clip_id", "split", "offset", "num_frames", "fps"})
    rows: dict[str, list[Any]] = {k: [] for k in ("clip_id", "split", "offset", "num_frames", "fps", *meta_keys)}
    counts: dict[str, int] = {}
    with atomic_path(out_dir) as tmp:
        tmp.mkdir(parents=True)
        for split in split_names:
            members = [c for c in ids if split_of[c] == split]
            offset = 0
            for c in members:
                m = meta.get(c, {})
                rows["clip_id"].append(c)
                rows["split"].append(split)
                rows["offset"].append(offset)
                rows["num_frames"].append(int(clips_features[c].shape[0]))
                rows["fps"].append(float(m.get("fps", fps)))
                for k in meta_keys:
                    rows[k].append(m.get(k))
                offset += int(clips_features[c].shape[0])
            _write(_frame_table(members, clips_features), tmp / f"{split}.parquet")
            counts[split] = offset
        order = np.argsort(rows["clip_id"], kind="stable")
        cols = {
            "clip_id": pa.array(rows["clip_id"], pa.string()),
            "split": pa.array(rows["split"], pa.string()),
            "offset": pa.array(rows["offset"], pa.int64()),
            "num_frames": pa.array(rows["num_frames"], pa.int32()),
            "fps": pa.array(rows["fps"], pa.float64()),
        } | {k: pa.array(rows[k]) for k in meta_keys}
        table = pa.table(cols).take(pa.array(order))
        table = table.replace_schema_metadata({b"phygile.format": FORMAT.encode(), b"phygile.layout": L.LAYOUT_VERSION.encode()})
        _write(table, tmp / "clips.parquet")
    return counts


def load_clips(out_dir: str | os.PathLike[str]) -> pd.DataFrame:
    """``clips.parquet`` as a DataFrame (all splits)."""
    return pq.read_table(Path(out_dir) / "clips.parquet").to_pandas()


def load_split(out_dir: str | os.PathLike[str], split: str) -> tuple[np.ndarray, pd.DataFrame]:
    """(frames (N, 262) float32, index DataFrame of the split's clips ordered by offset)."""
    out_dir = Path(out_dir)
    table = pq.read_table(out_dir / f"{split}.parquet", columns=["x"], memory_map=True)
    layout = (table.schema.metadata or {}).get(b"phygile.layout", b"").decode()
    if layout != L.LAYOUT_VERSION:
        raise ValueError(f"{out_dir}/{split}.parquet: layout {layout!r} != {L.LAYOUT_VERSION!r}")
    col = table.column("x").combine_chunks()
    frames = col.flatten().to_numpy(zero_copy_only=True).reshape(-1, L.DIM) if len(col) else np.zeros((0, L.DIM), np.float32)
    index = load_clips(out_dir)
    index = index[index["split"] == split].sort_values("offset").reset_index(drop=True)
    if int(index["num_frames"].sum()) != frames.shape[0]:
        raise ValueError(f"{out_dir}: clips.parquet does not match {split}.parquet ({frames.shape[0]} frames)")
    return frames, index
