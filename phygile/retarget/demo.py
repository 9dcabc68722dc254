"""The embedded default retargeting input ``data/raw/bvh/``: synthetic human BVH, regenerated exactly.

Two procedural motions (the project's own generator, :func:`phygile.data.synth.library.generate_clip`,
seed 7: not clips of the procedural library, which uses seed 0) exported by
:func:`phygile.retarget.export.g1_to_bvh` onto human-proportioned skeletons — legs × 1.25, arms × 1.35,
torso × 1.2 of the G1's, in centimetres, y up — one with the generic names (Euler order ZXY, CMU style),
one with the LaFAN1 names (order ZYX, toes ``LeftToe``). They exercise units, up axis, channel orders,
proportions and both joint maps; they are not human motion capture (none with a licence allowing
redistribution is available offline) — drop real BVH files into the folder to retarget your own.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phygile.core.io import write_text
from phygile.data.synth.captions import format_line
from phygile.data.synth.library import generate_clip
from phygile.retarget.bvh import write_bvh
from phygile.retarget.export import GENERIC_NAMES, g1_to_bvh
from phygile.robot.g1 import G1

PROPORTIONS = {"legs": 1.25, "arms": 1.35, "torso": 1.2}
#: (clip id, families, seconds, Euler order, toe name): the generic and the LaFAN1 skeleton
DEMO = (("demo_walk_wave", ["walk", "wave"], 6.0, "ZXY", "ToeBase"),
        ("demo_squat_turn", ["squat", "turn"], 6.0, "ZYX", "Toe"))
SEED = 7
FPS = 30.0


def write_demo(out_dir: str | Path, robot: G1 | None = None) -> list[Path]:
    """Write the demo BVH files and their captions (``texts/<id>.txt``) into ``out_dir``."""
    robot = robot or G1()
    out = Path(out_dir)
    (out / "texts").mkdir(parents=True, exist_ok=True)
    written = []
    for k, (cid, families, seconds, order, toe) in enumerate(DEMO):
        clip, _ = generate_clip(families, np.random.default_rng([SEED, k]), robot, FPS, seconds, cid)
        bvh = g1_to_bvh(robot, clip.qpos, FPS, GENERIC_NAMES, unit=100.0, up="y", order=order,
                        proportions=PROPORTIONS, toe_name=toe)
        path = out / f"{cid}.bvh"
        write_bvh(path, bvh, precision=4)
        write_text(out / "texts" / f"{cid}.txt", "".join(format_line(c.text, c.start, c.end) + "\n" for c in clip.captions))
        written.append(path)
    return written
