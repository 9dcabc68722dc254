"""Stage ``tags``: action-tag mining → ASFO multipliers r_j and mirror probabilities p_mir per clip."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from phygile.asfo.oversampling import asfo, oversampled_frequencies
from phygile.core.io import atomic_path, write_json, write_text
from phygile.data.motion import read_captions_only
from phygile.label.backends import captioned, make_backend


def run_tags(p: dict[str, Any], motions: Path, out: Path, stats_path: Path, plot_path: Path) -> dict[str, Any]:
    items = captioned(read_captions_only(motions))  # captionless clips have no tags and no ASFO weight
    tags = dict(zip([cid for cid, _ in items], make_backend(p).tags_many(items), strict=True))
    res = asfo(tags, rho_max=int(p.get("rho_max", 5)), alpha=float(p.get("alpha", 0.25)))
    ids = list(tags)
    table = pa.table({
        "clip_id": ids,
        "tags": pa.array([tags[c] for c in ids], pa.list_(pa.string())),
        "r": pa.array([res.r[c] for c in ids], pa.int16()),
        "p_mir": pa.array([res.p_mir[c] for c in ids], pa.float32()),
    })
    with atomic_path(out) as tmp:
        pq.write_table(table, tmp, compression="zstd")
    after = oversampled_frequencies(tags, res.r)
    write_json(stats_path, {"tau": res.tau, "rho_max": int(p.get("rho_max", 5)), "alpha": float(p.get("alpha", 0.25)),
                            "tag_freq": res.tag_freq, "rho": res.rho, "tag_freq_oversampled": after,
                            "clips_without_tags": sum(not t for t in tags.values())})
    lines = ["tag,before,after"] + [f"{m},{f},{after[m]}" for m, f in sorted(res.tag_freq.items(), key=lambda x: -x[1])]
    write_text(plot_path, "\n".join(lines) + "\n")
    return {"clips": len(ids), "tags": len(res.tag_freq), "tau": res.tau,
            "mirrored_expected": round(sum(res.p_mir.values()), 3)}
