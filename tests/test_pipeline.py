"""End to end through the CLI on a small library: synthesize → ingest → features → label → tags.

Also the features inverse on real-format clips (written as mjlab CSV, read back by ingest).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from phygile.cli import main
from phygile.core.params import load_params
from phygile.data.motion import read_motions
from phygile.features.dataset import load_clips, load_split
from phygile.features.inverse import features_to_motion
from phygile.features.stats import FeatureStats


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("pipeline")
    params = load_params("params.yaml")
    params["synthesize"].update(num_clips=10, min_seconds=2.0, max_seconds=3.0, seed=7)
    params["ingest"]["sources"] = [{"path": str(d / "synth/motions/*.csv"), "format": "mjlab_csv", "fps": 50,
                                    "captions": str(d / "synth/texts")}]
    params["label"]["human_eval"] = {}
    (d / "params.yaml").write_text(yaml.safe_dump(params))
    p = ["--params", str(d / "params.yaml")]
    assert main([*p, "synthesize", "--out", str(d / "synth"), "--metrics", str(d / "synth.json")]) == 0
    assert main([*p, "ingest", "--out", str(d / "motions.parquet"), "--report", str(d / "report.json")]) == 0
    assert main([*p, "features", "--motions", str(d / "motions.parquet"), "--out", str(d / "features"),
                 "--stats", str(d / "stats.json")]) == 0
    assert main([*p, "label", "--motions", str(d / "motions.parquet"), "--manifest", str(d / "synth/manifest.json"),
                 "--out", str(d / "difficulty.parquet"), "--metrics", str(d / "label.json")]) == 0
    assert main([*p, "tags", "--motions", str(d / "motions.parquet"), "--out", str(d / "asfo.parquet"),
                 "--stats", str(d / "tag_stats.json"), "--plot", str(d / "freq.csv")]) == 0
    return d


def test_stage_outputs(run_dir):
    report = json.loads((run_dir / "report.json").read_text())
    assert report["accepted_files"] == 10 and report["rejected"] == []
    clips = load_clips(run_dir / "features")
    assert len(clips) == report["clips"]
    x, index = load_split(run_dir / "features", "train")
    assert x.dtype == np.float32 and x.shape[1] == 262 and len(x) == index["num_frames"].sum()
    stats = FeatureStats.load(run_dir / "stats.json")
    z = stats.normalize(x)
    assert np.abs(z[:, :7].mean(0)).max() < 1e-3  # train-split stats: z-scored blocks are centred
    lab = json.loads((run_dir / "label.json").read_text())
    assert lab["library"]["n"] == 10 and lab["library"]["exact"] >= 0.8
    synth = json.loads((run_dir / "synth.json").read_text())
    assert synth["penetration_mm"] < 1.0 and synth["skating_ratio"] < 0.05


def test_inverse_on_real_format_clips(run_dir, robot):
    """features → (root, joints) reproduces the ingested CSV clips (canonical frame)."""
    from phygile.features.extract import canonicalize, extract_features

    for clip in read_motions(run_dir / "motions.parquet")[:4]:
        feats = extract_features(robot, clip)
        root_pos, _, dof = features_to_motion(robot, feats, clip.fps)
        np.testing.assert_allclose(dof, clip.dof_pos, atol=1e-3)
        can_pos, _ = canonicalize(clip.root_pos, clip.root_quat)
        drift = np.linalg.norm(root_pos - can_pos, axis=1).max()
        assert drift < 0.01 * max(clip.duration / 10.0, 1.0)


def test_rerun_is_byte_identical(run_dir, tmp_path):
    """Same params + seed → same bytes (what keeps dvc.lock stable)."""
    p = ["--params", str(run_dir / "params.yaml")]
    assert main([*p, "features", "--motions", str(run_dir / "motions.parquet"), "--out", str(tmp_path / "f"),
                 "--stats", str(tmp_path / "s.json")]) == 0
    for name in ("train.parquet", "clips.parquet"):
        assert (tmp_path / "f" / name).read_bytes() == (run_dir / "features" / name).read_bytes()
    assert (tmp_path / "s.json").read_bytes() == (run_dir / "stats.json").read_bytes()
