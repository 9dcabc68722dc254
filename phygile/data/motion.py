"""The canonical motion record — one definition used by every stage.

A :class:`MotionClip` is a retargeted G1 motion: root (pelvis) position in metres, root orientation
as a **wxyz** unit quaternion (world frame, z up), 29 joint angles in radians in Unitree order
(:data:`phygile.robot.JOINT_NAMES`), at a fixed frame rate, with zero or more captions.

On disk, ``motions.parquet`` holds one row per clip with this Arrow schema (:data:`MOTION_SCHEMA`)::

    clip_id    string                      unique id (sub-clips: "<parent>#<k>")
    source     string                      file the clip came from (or "synth:<family>")
    fps        float64                     frames per second
    num_frames int32                       T
    root_pos   list<fixed_size_list<float64, 3>>    (T, 3)  m, world
    root_quat  list<fixed_size_list<float64, 4>>    (T, 4)  wxyz
    dof_pos    list<fixed_size_list<float64, 29>>   (T, 29) rad, Unitree order
    captions   list<struct<text: string, start: float64, end: float64>>  seconds; 0/0 = whole clip

float64 end to end, so a write/read round trip is exact.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from phygile.core.io import atomic_path
from phygile.robot.g1 import NUM_DOF


@dataclass(frozen=True)
class Caption:
    """A text annotation; ``start == end == 0`` means the whole clip (HumanML3D convention)."""

    text: str
    start: float = 0.0
    end: float = 0.0

    @property
    def whole_clip(self) -> bool:
        return self.start == 0.0 and self.end == 0.0


@dataclass
class MotionClip:
    clip_id: str
    fps: float
    root_pos: np.ndarray  # (T, 3)
    root_quat: np.ndarray  # (T, 4) wxyz
    dof_pos: np.ndarray  # (T, 29)
    source: str = ""
    captions: list[Caption] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.root_pos = np.asarray(self.root_pos, dtype=np.float64)
        self.root_quat = np.asarray(self.root_quat, dtype=np.float64)
        self.dof_pos = np.asarray(self.dof_pos, dtype=np.float64)
        t = self.root_pos.shape[0]
        if self.root_pos.shape != (t, 3) or self.root_quat.shape != (t, 4) or self.dof_pos.shape != (t, NUM_DOF):
            raise ValueError(
                f"clip {self.clip_id}: inconsistent shapes root_pos {self.root_pos.shape}, "
                f"root_quat {self.root_quat.shape}, dof_pos {self.dof_pos.shape} (want (T,3),(T,4),(T,{NUM_DOF}))"
            )
        if not self.fps > 0:
            raise ValueError(f"clip {self.clip_id}: fps must be > 0, got {self.fps}")

    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def duration(self) -> float:
        return (self.num_frames - 1) / self.fps

    @property
    def qpos(self) -> np.ndarray:
        """MuJoCo qpos (T, 36)."""
        return np.concatenate([self.root_pos, self.root_quat, self.dof_pos], axis=1)

    def slice_frames(self, start: int, stop: int, clip_id: str, captions: list[Caption]) -> MotionClip:
        return MotionClip(clip_id, self.fps, self.root_pos[start:stop], self.root_quat[start:stop],
                          self.dof_pos[start:stop], self.source, captions)


def _vec_list(n: int) -> pa.DataType:
    return pa.list_(pa.list_(pa.float64(), n))


CAPTION_TYPE = pa.struct([("text", pa.string()), ("start", pa.float64()), ("end", pa.float64())])
MOTION_SCHEMA = pa.schema(
    [
        ("clip_id", pa.string()),
        ("source", pa.string()),
        ("fps", pa.float64()),
        ("num_frames", pa.int32()),
        ("root_pos", _vec_list(3)),
        ("root_quat", _vec_list(4)),
        ("dof_pos", _vec_list(NUM_DOF)),
        ("captions", pa.list_(CAPTION_TYPE)),
    ],
    metadata={b"phygile.format": b"motions/1", b"phygile.quat": b"wxyz"},
)


def _nested(arrays: list[np.ndarray], n: int) -> pa.Array:
    flat = pa.array(np.concatenate([a.reshape(-1) for a in arrays]) if arrays else np.zeros(0), pa.float64())
    inner = pa.FixedSizeListArray.from_arrays(flat, n)
    offsets = np.concatenate([[0], np.cumsum([a.shape[0] for a in arrays])]).astype(np.int32)
    return pa.ListArray.from_arrays(pa.array(offsets), inner)


def clips_to_table(clips: list[MotionClip]) -> pa.Table:
    ids = [c.clip_id for c in clips]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"duplicate clip ids: {dup[:5]}")
    cols = {
        "clip_id": pa.array(ids, pa.string()),
        "source": pa.array([c.source for c in clips], pa.string()),
        "fps": pa.array([c.fps for c in clips], pa.float64()),
        "num_frames": pa.array([c.num_frames for c in clips], pa.int32()),
        "root_pos": _nested([c.root_pos for c in clips], 3),
        "root_quat": _nested([c.root_quat for c in clips], 4),
        "dof_pos": _nested([c.dof_pos for c in clips], NUM_DOF),
        "captions": pa.array(
            [[{"text": k.text, "start": k.start, "end": k.end} for k in c.captions] for c in clips],
            pa.list_(CAPTION_TYPE),
        ),
    }
    cols = {k: (v.cast(MOTION_SCHEMA.field(k).type) if k in ("root_pos", "root_quat", "dof_pos") else v)
            for k, v in cols.items()}
    return pa.Table.from_pydict(cols, schema=MOTION_SCHEMA)


def write_motions(path: str | os.PathLike[str], clips: list[MotionClip]) -> None:
    """Write clips to ``motions.parquet`` atomically."""
    table = clips_to_table(clips)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def _unnest(col: pa.ChunkedArray | pa.Array, row: int, n: int) -> np.ndarray:
    values = col[row].values  # list<float64> of the row's frames
    flat = values.flatten().to_numpy(zero_copy_only=False)
    return flat.reshape(-1, n)


def table_to_clips(table: pa.Table) -> Iterator[MotionClip]:
    t = table.combine_chunks()
    cols = {name: t.column(name).chunk(0) if t.column(name).num_chunks else t.column(name) for name in t.column_names}
    for i in range(t.num_rows):
        caps = [Caption(c["text"], c["start"], c["end"]) for c in cols["captions"][i].as_py()]
        yield MotionClip(
            clip_id=cols["clip_id"][i].as_py(),
            fps=cols["fps"][i].as_py(),
            root_pos=_unnest(cols["root_pos"], i, 3),
            root_quat=_unnest(cols["root_quat"], i, 4),
            dof_pos=_unnest(cols["dof_pos"], i, NUM_DOF),
            source=cols["source"][i].as_py(),
            captions=caps,
        )


def read_motions(path: str | os.PathLike[str], clip_ids: Iterable[str] | None = None) -> list[MotionClip]:
    """Read ``motions.parquet`` (optionally only some clip ids)."""
    table = pq.read_table(path)
    if clip_ids is not None:
        import pyarrow.compute as pc

        table = table.filter(pc.is_in(table.column("clip_id"), value_set=pa.array(list(clip_ids), pa.string())))
    return list(table_to_clips(table))


def read_captions_only(path: str | os.PathLike[str]) -> list[tuple[str, list[Caption]]]:
    """(clip_id, captions) per clip of ``motions.parquet`` without loading the motion arrays."""
    t = pq.read_table(path, columns=["clip_id", "captions"])
    ids = t.column("clip_id").to_pylist()
    caps = t.column("captions").to_pylist()
    return [(cid, [Caption(c["text"], c["start"], c["end"]) for c in cs]) for cid, cs in zip(ids, caps, strict=True)]
