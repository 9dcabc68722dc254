"""Device check (issue #13): the paper-scale figures of one GPU, in one prepared run of ≤ 8 minutes.

Prints, for each env count (default 4096 and 8192):

* ``raw``: bare MuJoCo Warp — ``mujoco_warp.step`` × decimation on the G1, captured in a CUDA graph — the
  physics floor of the GPU backend;
* ``sim``: :class:`phygile.sim.warp_backend.MujocoWarpSim.step` (PD targets, substeps, contact forces,
  divergence check, the torch ``SimState``) and its ratio to ``raw``;
* ``env``: the whole tracking env step (``TrackingEnv.step``: pushes, reference, rewards, terminations, resets,
  observations) with zero actions, and its ratio to ``raw``;
* ``loop``: the whole PPO loop (rsl-rl, ``params.paper.yaml``'s ``train_gmt`` PPO and networks except the env
  count) and its ratio to ``raw``;

then the generator at the paper's size (``params.paper.yaml: train_diffusion.model``, expert hidden 1024):
training steps/s at the paper's batch and window and the peak GPU memory, and DDIM sampling time per motion
(the paper file's ``perform`` DDIM steps and guidance, as in generate-simulate-select) at batch 1 and 32.

Run on the GPU machine: ``bash bench/device_check.sh`` (installs carried wheels, then runs this). Also runs on the
CPU at toy sizes (``--device cpu --envs 4 --steps 2 --iterations 1 --rollout 4 --gen-steps 1 --gen-batch 2``;
its test).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from env_throughput import WARMUP, _bench_clips
from train_throughput import _sync, loop_rate

from phygile.core.params import load_params, section
from phygile.gen.config import GenConfig
from phygile.gen.sampler import Generator
from phygile.gmt import GMTConfig, MotionLibrary
from phygile.gmt.env import TrackingEnv
from phygile.gmt.train import GMTTrainConfig
from phygile.robot import G1, G1Config
from phygile.sim.randomization import DomainRandConfig
from phygile.sim.warp_backend import MujocoWarpSim


def _rate(fn: Any, n: int, steps: int, device: str, warmup: int = WARMUP) -> float:
    for _ in range(warmup):
        fn()
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        fn()
    _sync(device)
    return n * steps / (time.perf_counter() - t0)


def raw_rate(sim: MujocoWarpSim, steps: int) -> float:
    """Env-steps/s of bare ``mujoco_warp.step`` × decimation (a CUDA graph on the GPU), no state read back."""
    wp, mjw = sim._wp, sim._mjw

    def substeps() -> None:
        for _ in range(sim.decimation):
            mjw.step(sim.mw, sim.dw)

    if sim.device.type == "cuda":
        with wp.ScopedCapture(device=sim.wp_device) as cap:
            substeps()
        graph = cap.graph
        return _rate(lambda: wp.capture_launch(graph), sim.num_envs, steps, str(sim.device))
    return _rate(substeps, sim.num_envs, steps, "cpu")


def physics_rows(robot: G1, envs: int, device: str, steps: int) -> dict[str, float]:
    """raw / sim / env env-steps/s at ``envs`` envs."""
    sim = MujocoWarpSim(robot, envs, device=device)
    rows = {"raw": raw_rate(sim, steps)}
    rng = np.random.default_rng(0)
    targets = torch.as_tensor(robot.default_dof + rng.normal(0, 0.1, (envs, 29)), dtype=torch.float32,
                              device=device)
    rows["sim"] = _rate(lambda: sim.step(targets), envs, steps, device)
    lib = MotionLibrary(robot, _bench_clips(robot), device=device)
    env = TrackingEnv(robot, lib, GMTConfig(), envs, DomainRandConfig(), seed=0, device=device,
                      backend="mujoco_warp", action_origin="reference")
    zero = torch.zeros(envs, 29, device=device)
    rows["env"] = _rate(lambda: env.step(zero), envs, steps, device)
    return rows


def generator_rows(params: dict[str, Any], device: str, steps: int, batch: int | None,
                   frames: int | None) -> dict[str, float]:
    """Training steps/s and peak memory at the paper's generator size; DDIM time per motion at batch 1 and 32."""
    td = section(params, "train_diffusion")
    gcfg = GenConfig.from_params(td.get("model"))
    batch = batch or int(td["batch_size"])
    frames = frames or int(td["max_frames"])
    perform = section(params, "perform")  # the receding-horizon loop's DDIM sampling (generate-simulate-select)
    ddim, guidance = int(perform["steps"]), float(perform["guidance"])
    torch.manual_seed(0)
    model = Generator(gcfg).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-4)
    tokens = min(gcfg.text_max_tokens, 16)
    x0 = torch.randn(batch, frames, gcfg.feat_dim, device=device)
    mask = torch.ones(batch, frames, dtype=torch.bool, device=device)
    emb = torch.randn(batch, tokens, gcfg.enc_dim, device=device)
    tmask = torch.ones(batch, tokens, dtype=torch.bool, device=device)

    def train_step() -> None:
        loss, _ = model.training_loss(x0, mask, emb, tmask)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    if torch.device(device).type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    out = {"train_steps_per_s": _rate(train_step, 1, steps, device),
           "params_m": sum(p.numel() for p in model.parameters()) / 1e6, "batch": batch, "frames": frames}
    out["peak_gib"] = (torch.cuda.max_memory_allocated(device) / 2**30 if torch.device(device).type == "cuda"
                       else float("nan"))
    model.eval()
    for b in (1, 32):
        e, m = emb[:1].expand(b, -1, -1).contiguous(), tmask[:1].expand(b, -1).contiguous()
        # one call warms up: it is itself `ddim` denoiser passes
        t = 1.0 / _rate(lambda e=e, m=m: model.sample(e, m, frames, steps=int(ddim), guidance=guidance), 1, 1, device,
                        warmup=1)
        out[f"ddim_s_per_motion_b{b}"] = t / b
    out["ddim_steps"] = int(ddim)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default="params.paper.yaml")
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--envs", type=int, nargs="+", default=[4096, 8192])
    ap.add_argument("--steps", type=int, default=50, help="timed control steps per physics row")
    ap.add_argument("--iterations", type=int, default=2, help="timed PPO iterations per loop row")
    ap.add_argument("--rollout", type=int, default=None,
                    help="control steps per env per PPO iteration (default: train_gmt.num_steps_per_env)")
    ap.add_argument("--gen-steps", type=int, default=20, help="timed generator training steps")
    ap.add_argument("--gen-batch", type=int, default=None, help="default: train_diffusion.batch_size")
    ap.add_argument("--gen-frames", type=int, default=None, help="default: train_diffusion.max_frames")
    ap.add_argument("--skip-generator", action="store_true")
    ap.add_argument("--mjcf", default=None, help="G1 MJCF (default: robot.mjcf of the params, else Menagerie's)")
    args = ap.parse_args(argv)
    params = load_params(args.params)
    robot_params = dict(params.get("robot") or {})
    if args.mjcf:
        robot_params["mjcf"] = args.mjcf
    robot = G1(G1Config.from_params(robot_params))
    name = torch.cuda.get_device_name(args.device) if torch.device(args.device).type == "cuda" else "cpu"
    print(f"device {name}, torch {torch.__version__}, params {args.params}")
    base = GMTTrainConfig.from_params(section(params, "train_gmt"))
    base = replace(base, device=args.device, backend="mujoco_warp", eval_steps=0,
                   num_steps_per_env=args.rollout or base.num_steps_per_env)
    print(f"{'envs':>6} {'raw':>10} {'sim':>10} {'sim/raw':>8} {'env':>10} {'env/raw':>8} {'loop':>10} {'loop/raw':>8}")
    for e in args.envs:
        t0 = time.perf_counter()
        rows = physics_rows(robot, e, args.device, args.steps)
        with contextlib.redirect_stdout(io.StringIO()):
            loop = loop_rate(robot, replace(base, num_envs=e), args.iterations)["env_steps_per_s"]
        raw = rows["raw"]
        print(f"{e:>6} {raw:10.0f} {rows['sim']:10.0f} {rows['sim'] / raw:8.2f} {rows['env']:10.0f} "
              f"{rows['env'] / raw:8.2f} {loop:10.0f} {loop / raw:8.2f}   ({time.perf_counter() - t0:.0f} s)",
              flush=True)
    if not args.skip_generator:
        g = generator_rows(params, args.device, args.gen_steps, args.gen_batch, args.gen_frames)
        print(f"generator {g['params_m']:.1f} M params, batch {g['batch']} x {g['frames']} frames: "
              f"{g['train_steps_per_s']:.2f} train steps/s, peak {g['peak_gib']:.2f} GiB; DDIM {g['ddim_steps']} "
              f"steps: {g['ddim_s_per_motion_b1']:.3f} s/motion (batch 1), {g['ddim_s_per_motion_b32']:.4f} s/motion "
              f"(batch 32)")


if __name__ == "__main__":
    main()
