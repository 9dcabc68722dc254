"""DVC stage ``previews``: contact sheets ``metrics/previews/*.png`` (+ ``index.md``) of a few generated clips
(fixed prompts through ``models/gen/ours``) and a few tracked clips (the ``eval_tracking`` rollouts, reference as a
ghost), lit and captioned (docs/previews.md).

Params: ``previews``, ``robot``, ``gmt`` (its tracked bodies define the live MPJPE).
Needs headless GL (EGL or OSMesa): without it the stage exits with code 3 and says what to install; nothing is
written, so the rest of the pipeline's outputs stay as they are.
"""

from __future__ import annotations

import argparse
import sys
import time

from phygile.core.gl import gl_unavailable, select_gl_backend


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params file (default: $PHYGILE_PARAMS or ./params.yaml)")
    ap.add_argument("--model", default="models/gen/ours", help="a train_diffusion output folder")
    ap.add_argument("--rollouts", default="rollouts", help="eval_tracking's rollout folder (<policy>.mcap)")
    ap.add_argument("--clips", default="metrics/tracking_clips.json", help="eval_tracking's per-clip results")
    ap.add_argument("--out", default="metrics/previews")
    a = ap.parse_args(argv)
    select_gl_backend()  # before mujoco is imported
    if why := gl_unavailable():
        print(f"previews: cannot render: {why}", file=sys.stderr)
        return 3

    from pathlib import Path

    from phygile.core.params import load_params, section
    from phygile.gmt.config import GMTConfig
    from phygile.robot import G1, G1Config
    from phygile.robot.render import MotionRenderer, RenderUnavailable
    from phygile.viz.previews import PreviewsConfig, generated_sheets, tracked_sheets, write_previews

    params = load_params(a.params)
    cfg = PreviewsConfig.from_params(section(params, "previews"))
    tracked_bodies = GMTConfig.from_params(section(params, "gmt")).tracked_bodies
    robot = G1(G1Config.from_params(params.get("robot")))
    t0 = time.perf_counter()
    try:  # first: without a renderer nothing else matters (exit 3 whatever the inputs)
        renderer = MotionRenderer(robot, cfg.render_config())
    except RenderUnavailable as e:
        print(f"previews: cannot render: {e}", file=sys.stderr)
        return 3
    with renderer:
        rollout = Path(a.rollouts) / f"{cfg.policy}.mcap"
        if cfg.tracked_clips and not rollout.is_file():
            raise FileNotFoundError(f"rollout file not found: {rollout} (eval_tracking writes "
                                    f"<rollouts>/<policy>.mcap; params previews.policy is {cfg.policy!r})")
        sheets = generated_sheets(cfg, robot, a.model, renderer)
        sheets += tracked_sheets(cfg, robot, rollout, a.clips, tracked_bodies, renderer)
    paths = write_previews(a.out, sheets)
    print(f"previews: {len(paths)} contact sheets -> {a.out}/ ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
