"""Data-parallel PPO under ``torchrun``: 2 CPU processes over gloo, 2 iterations (issue #13).

The ranks must end with identical actor weights (rsl-rl broadcasts rank 0's at the start and all-reduces the
gradients), simulate different envs (their own seeds), and only rank 0 may write checkpoints and the policy.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest
import torch
from stage_runner import torchrun

from phygile.core.distributed import Ranks

SCRIPT = textwrap.dedent("""
    import sys
    from pathlib import Path

    import numpy as np
    import pandas as pd
    import torch

    import phygile.gmt.train as T
    from phygile.core.distributed import Ranks
    from phygile.data.motion import write_motions
    from phygile.data.synth.library import generate_clip
    from phygile.gmt import GMTConfig
    from phygile.robot import G1
    from phygile.sim.randomization import DomainRandConfig

    d, runs = Path(sys.argv[1]), [int(n) for n in sys.argv[2:]]
    ranks = Ranks.from_env()
    robot = G1()
    data = d / f"data{ranks.rank}"  # each rank its own copy of the same clips
    data.mkdir(exist_ok=True)
    rng = np.random.default_rng(7)
    clips = [generate_clip(f, rng, robot, 30.0, 2.0, cid=f"{f}_0")[0] for f in ("stand", "wave")]
    write_motions(data / "motions.parquet", clips)
    pd.DataFrame({"clip_id": ["stand_0", "wave_0"], "level": [1, 1], "excluded": [False, False]}).to_parquet(
        data / "difficulty.parquet")
    seen = {}
    evaluate = T.evaluate_policy

    def capture(env, policy, steps):
        seen["actor"], seen["clip"] = policy.actor, env.clip.clone()
        return evaluate(env, policy, steps)

    T.evaluate_policy = capture
    first_reset = {}
    make = T.TrackingEnv.reset_envs

    def record_reset(self, ids):
        make(self, ids)
        first_reset.setdefault("start_frame", self.start_frame.clone())

    T.TrackingEnv.reset_envs = record_reset
    for iterations in runs:  # each run after the first resumes from the last one's checkpoints
        first_reset.clear()
        cfg = T.GMTTrainConfig(num_envs=4, iterations=iterations, save_interval=1, num_steps_per_env=8,
                               num_learning_epochs=1, num_mini_batches=2, actor_hidden_dims=(32,),
                               critic_hidden_dims=(32,), eval_steps=4, nthread=1, stand_share=0.0)
        T.train_gmt(cfg, GMTConfig(), DomainRandConfig(), robot, data / "motions.parquet",
                    data / "difficulty.parquet", d / "run")
        written = sorted(p.name for p in (d / "run").rglob("*") if p.is_file())
        torch.save({"actor": seen["actor"].state_dict(), "start_frame": first_reset["start_frame"],
                    "world": ranks.world_size, "written": written}, d / f"rank{ranks.rank}_{iterations}.pt")
        torch.distributed.barrier()  # the listing above is of this run only
""")


def test_ranks_from_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for k in ("WORLD_SIZE", "RANK", "LOCAL_RANK"):
        monkeypatch.delenv(k, raising=False)
    assert Ranks.from_env() == Ranks(0, 0, 1) and not Ranks().distributed and Ranks().device("cuda") == "cuda"
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("LOCAL_RANK", "1")
    r = Ranks.from_env()
    assert r.distributed and not r.is_main and r.device("cuda") == "cuda:1" and r.device("cpu") == "cpu"
    monkeypatch.setenv("RANK", "2")
    with pytest.raises(ValueError, match="WORLD_SIZE 2"):
        Ranks.from_env()


@pytest.mark.skipif(not torch.distributed.is_available(), reason="torch.distributed is not built in")
def test_two_gloo_ranks_agree_on_weights_and_only_rank0_writes(tmp_path: Path) -> None:
    """One ``torchrun`` of two runs: 2 iterations, then a third resumed by both ranks from model_1 (rank 1 reads
    rank 0's checkpoint)."""
    script = tmp_path / "ddp.py"
    script.write_text(SCRIPT)
    out = torchrun(script, str(tmp_path), "2", "3")
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]

    def ranks(iterations: int) -> tuple[dict, dict]:
        r0, r1 = (torch.load(tmp_path / f"rank{r}_{iterations}.pt", weights_only=True) for r in (0, 1))
        assert r0["world"] == r1["world"] == 2
        for name, w in r0["actor"].items():
            assert torch.equal(w, r1["actor"][name]), f"actor weight {name} differs between the ranks"
        return r0, r1

    r0, r1 = ranks(2)
    assert not torch.equal(r0["start_frame"], r1["start_frame"])  # each rank its own envs (seed + rank)
    ckpts = [n for n in r0["written"] if n.startswith("model_")]
    assert ckpts == ["model_0.pt", "model_1.pt"] and "policy.pt" in r0["written"]
    a0, _ = ranks(3)  # resumed: one more iteration, still in step
    assert [n for n in a0["written"] if n.startswith("model_")][-1] == "model_2.pt"
    assert any(not torch.equal(w, r0["actor"][k]) for k, w in a0["actor"].items())
