"""params.yaml and params.paper.yaml stay in step, and every section parses into its config dataclass."""

from __future__ import annotations

import pytest

from phygile.core.params import load_params


def _keys(d: dict, prefix: str = "") -> set[str]:
    out = set()
    for k, v in d.items():
        out.add(prefix + k)
        if isinstance(v, dict):
            out |= _keys(v, f"{prefix}{k}.")
    return out


def test_paper_params_have_the_same_keys():
    assert _keys(load_params("params.yaml")) == _keys(load_params("params.paper.yaml"))


@pytest.mark.parametrize("path", ["params.yaml", "params.paper.yaml"])
def test_sections_parse(path):
    from phygile.data.ingest import IngestConfig
    from phygile.data.synth import SynthConfig
    from phygile.eval.generation import EvalGenConfig
    from phygile.eval.train_evaluator import TrainEvaluatorConfig
    from phygile.features.extract import FeatureConfig
    from phygile.gen.config import GenConfig
    from phygile.gen.train import TrainConfig
    from phygile.label.llm import ChatConfig
    from phygile.robot import G1Config

    p = load_params(path)
    G1Config.from_params(p["robot"])
    SynthConfig.from_params(p["synthesize"])
    IngestConfig.from_params(p["ingest"], fps=p["features"]["fps"])
    FeatureConfig.from_params({k: v for k, v in p["features"].items() if k not in ("split", "split_salt")})
    ChatConfig.from_params(p["label"]["llm"])
    ChatConfig.from_params(p["tags"]["llm"])
    td = dict(p["train_diffusion"])
    GenConfig.from_params(td.pop("model"))
    TrainConfig.from_params(td)
    ev = dict(p["evaluator"])
    ev.pop("seed")
    TrainEvaluatorConfig.from_params(ev)
    EvalGenConfig.from_params(p["eval_generation"])


@pytest.mark.parametrize("path", ["params.yaml", "params.paper.yaml"])
def test_gmt_sections_parse(path):
    from phygile.gmt import GMTConfig
    from phygile.gmt.evaluate import TrackingEvalConfig
    from phygile.gmt.train import GMTTrainConfig
    from phygile.robot import G1
    from phygile.sim.randomization import DomainRandConfig

    p = load_params(path)
    g = GMTConfig.from_params(p["gmt"])
    assert g.obs.policy_dim == 616 and g.obs.critic_dim == 748
    assert g.default_dof(G1()).shape == (29,)
    DomainRandConfig.from_params(p["domain_rand"])
    t = GMTTrainConfig.from_params(p["train_gmt"])
    assert t.levels and set(t.levels) <= set(range(1, 13)) and t.num_steps_per_env == 24
    TrackingEvalConfig.from_params(p["eval_tracking"])


def test_paper_gmt_values():
    p = load_params("params.paper.yaml")["train_gmt"]
    assert (p["num_envs"], p["iterations"], p["num_mini_batches"], p["init_noise_std"]) == (8192, 200000, 4, 1.0)
    assert p["actor_hidden_dims"] == [2048, 1024, 512] and p["learning_rate"] == 1e-3 and p["desired_kl"] == 0.01
