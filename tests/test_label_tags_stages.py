"""Stages `label` and `tags` end to end on a tiny motions.parquet; the LLM backend against a local fake server."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from fake_llm import Reply, serve

from phygile.asfo.stage import run_tags
from phygile.data.motion import Caption, MotionClip, write_motions
from phygile.label.backends import make_backend
from phygile.label.stage import accuracy, run_label

KEY_ENV = "PHYGILE_TEST_STAGE_KEY"

CAPTIONS = {
    "c0": ["a person waves with the right hand", "someone waves hello using the right hand"],
    "c1": ["a person walks forward", "someone strolls ahead"],
    "c2": ["a man runs quickly", "someone sprints"],
    "c3": ["a person climbs up a flight of stairs"],
    "c4": ["a person swims in the air"],
    "c5": ["a person walks forward", "a man walks"],
}
TRUTH = {"c0": 1, "c1": 3, "c2": 7, "c3": 11, "c4": 12, "c5": 3}


@pytest.fixture
def motions(tmp_path):
    clips = []
    for cid, caps in CAPTIONS.items():
        t = 31
        clips.append(MotionClip(cid, 30.0, np.tile([0, 0, 0.79], (t, 1)), np.tile([1.0, 0, 0, 0], (t, 1)),
                                np.zeros((t, 29)), "test", [Caption(c) for c in caps]))
    path = tmp_path / "motions.parquet"
    write_motions(path, clips)
    (tmp_path / "manifest.json").write_text(json.dumps({k: {"level": v} for k, v in TRUTH.items()}))
    return path


def test_accuracy_metric():
    acc = accuracy([1, 2, 6, 11], [1, 3, 8, 11])
    assert acc["exact"] == 0.5 and acc["within_1"] == 0.75 and acc["n"] == 4
    assert acc["group_confusion"]["Medium"]["Hard"] == 1


def test_label_stage_offline(motions, tmp_path):
    out = tmp_path / "difficulty.parquet"
    m = run_label({"backend": "offline", "exclude_levels": [11, 12]}, motions, tmp_path / "manifest.json", out)
    t = pq.read_table(out).to_pylist()
    by_id = {r["clip_id"]: r for r in t}
    assert by_id["c3"]["excluded"] and by_id["c4"]["excluded"] and not by_id["c1"]["excluded"]
    assert by_id["c3"]["group"] == "Incompatible" and by_id["c4"]["group"] == "Infeasible"
    assert by_id["c0"]["backend"] == "offline" and by_id["c0"]["fallback_reason"] is None
    assert m["library"]["exact"] >= 5 / 6 and m["excluded"] == 2


def test_tags_stage(motions, tmp_path):
    out, stats, plot = tmp_path / "asfo.parquet", tmp_path / "tag_stats.json", tmp_path / "freq.csv"
    run_tags({"backend": "offline", "rho_max": 3, "alpha": 0.5}, motions, out, stats, plot)
    rows = {r["clip_id"]: r for r in pq.read_table(out).to_pylist()}
    assert "wave_right" in rows["c0"]["tags"] and "walk" in rows["c1"]["tags"]
    s = json.loads(stats.read_text())
    assert s["tag_freq"]["walk"] == 2
    # walk (2 clips) is the most frequent tag: r = 1; the rare tags are oversampled and may be mirrored
    assert rows["c1"]["r"] == 1 and rows["c1"]["p_mir"] == 0.0
    assert all(r["r"] >= 1 for r in rows.values())
    assert plot.read_text().splitlines()[0] == "tag,before,after"


def _llm_params(url: str, tmp_path, **kw) -> dict:
    return {"backend": "llm", "llm": {"base_url": url, "model": "fake-model", "api_key_env": KEY_ENV,
                                      "timeout_s": 2, "max_retries": 1, "backoff_s": 0.01, "max_concurrency": 2,
                                      "cache_dir": str(tmp_path / "cache"), **kw}}


def test_llm_backend_labels_and_falls_back(monkeypatch, tmp_path):
    monkeypatch.setenv(KEY_ENV, "sk-stage-secret")
    for name in ("http_proxy", "HTTP_PROXY", "https_proxy", "HTTPS_PROXY"):
        monkeypatch.delenv(name, raising=False)

    def reply(request):
        user = request["messages"][1]["content"]  # re-asks append messages after it
        if "swims" in user:
            return "I cannot answer that."  # never valid JSON -> offline fallback
        level = 6 if "runs" in user else 2
        return json.dumps({"level": level, "primary_action": "run" if level == 6 else "walk",
                           "components": [], "rationale": "from the fake server",
                           "subdimensions": {"balance": 0.5}})

    with serve() as fake:
        fake.default = Reply(content=reply)
        backend = make_backend(_llm_params(fake.url, tmp_path))
        labs = backend.label_many([("a", ["a man runs quickly"]), ("b", ["a person swims"])])
        assert labs[0].level == 6 and labs[0].backend == "llm:fake-model" and labs[0].subdimensions == {"balance": 0.5}
        assert labs[1].backend == "offline" and labs[1].level == 12 and "LLMReplyError" in labs[1].fallback_reason
        n = len(fake.requests)
        again = make_backend(_llm_params(fake.url, tmp_path)).label_many([("a", ["a man runs quickly"])])
        assert again[0].level == 6 and len(fake.requests) == n  # cache hit: no request
        fake.default = Reply(content=json.dumps({"tags": ["run", "not_a_tag", "kick_left"]}))
        assert backend.tags_many([("a", ["a man runs"])]) == [["kick_left", "run"]]
    assert "sk-stage-secret" not in "".join(p.read_text() for p in (tmp_path / "cache").rglob("*.json"))


def test_label_stage_reports_each_human_set_and_fallbacks(motions, tmp_path):
    """Each ``label.human_eval`` entry is its own metrics entry (exact, ±1, n, fallbacks with reasons), as the
    independent held-out set ``human_holdout_v2`` is in params.yaml; a fixture stands in for the real file."""
    v2 = tmp_path / "holdout_v2.csv"
    v2.write_text("text,level,primary_action\na person jumps three times,6,jump\nsomeone hops along the path,6,"
                  "jump\nthe man ponders the meaning of life,1,stand\n")
    dev = tmp_path / "dev.csv"
    dev.write_text("text,level\na person walks forward,2\n")
    params = {"backend": "offline", "human_eval": {"human_dev": str(dev), "human_holdout_v2": str(v2)}}
    m = run_label(params, motions, tmp_path / "manifest.json", tmp_path / "d.parquet")
    assert m["human_dev"]["n"] == 1 and m["human_dev"]["fallbacks"] == 0
    got = m["human_holdout_v2"]
    assert got["n"] == 3 and got["exact"] == 1.0 and got["within_1"] == 1.0
    assert got["fallbacks"] == 1 and got["fallback_rate"] == 1 / 3
    assert sum(got["fallback_reasons"].values()) == 1 and set(got["fallback_reasons"]) <= {"nn_nearest", "nn_weak"}
    assert m["fallbacks"] == 0 and m["fallback_rate"] == 0.0 and m["fallback_reasons"] == {}


def test_label_stage_fails_on_a_missing_human_set(motions, tmp_path):
    out = tmp_path / "d.parquet"
    missing = tmp_path / "human_captions_holdout_v2.csv"
    with pytest.raises(FileNotFoundError, match=r"label\.human_eval\.human_holdout_v2: .*human_captions_holdout_v2\.csv"):
        run_label({"backend": "offline", "human_eval": {"human_holdout_v2": str(missing)}}, motions, None, out)
    assert not out.exists()


def test_label_stage_is_byte_deterministic(motions, tmp_path):
    a, b = tmp_path / "a.parquet", tmp_path / "b.parquet"
    ma = run_label({"backend": "offline"}, motions, tmp_path / "manifest.json", a)
    mb = run_label({"backend": "offline"}, motions, tmp_path / "manifest.json", b)
    assert a.read_bytes() == b.read_bytes() and ma == mb


def test_params_wire_the_independent_holdout():
    """Both params files name the v2 held-out set and dvc.yaml makes it a ``label`` dep."""
    from pathlib import Path

    import yaml

    root = Path(__file__).resolve().parent.parent
    for name in ("params.yaml", "params.paper.yaml"):
        human = yaml.safe_load((root / name).read_text())["label"]["human_eval"]
        assert human["human_holdout_v2"] == "tests/data/human_captions_holdout_v2.csv", name
    deps = yaml.safe_load((root / "dvc.yaml").read_text())["stages"]["label"]["deps"]
    assert "tests/data/human_captions_holdout_v2.csv" in deps
