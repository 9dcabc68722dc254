"""Offscreen rendering of a G1 motion with MuJoCo (software GL via OSMesa, or EGL).

Needs a headless GL backend chosen before ``mujoco`` is imported (:func:`phygile.core.gl.select_gl_backend`);
when none works, :class:`RenderUnavailable` explains what to install.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phygile.core.gl import GL_HELP


class RenderUnavailable(RuntimeError):
    pass


def render_frames(robot, qpos: np.ndarray, width: int = 480, height: int = 360, every: int = 1) -> list[np.ndarray]:
    """RGB frames (H, W, 3) uint8 of the robot at each ``every``-th qpos row, camera tracking the pelvis."""
    import mujoco

    try:
        renderer = mujoco.Renderer(robot.model, height=height, width=width)
    except Exception as e:  # no display / no GL library
        raise RenderUnavailable(f"{GL_HELP} ({type(e).__name__}: {e})") from None
    d = mujoco.MjData(robot.model)
    cam = mujoco.MjvCamera()
    cam.distance, cam.elevation, cam.azimuth = 3.0, -15.0, 135.0
    frames = []
    try:
        for q in qpos[::every]:
            d.qpos[:] = q
            mujoco.mj_kinematics(robot.model, d)
            cam.lookat[:] = [q[0], q[1], 0.7]
            renderer.update_scene(d, camera=cam)
            frames.append(renderer.render().copy())
    finally:
        renderer.close()
    return frames


def write_animation(frames: list[np.ndarray], path: str | Path, fps: float) -> None:
    """Write a GIF (Pillow). MP4 needs imageio with ffmpeg; a clear error otherwise."""
    from phygile.core.io import atomic_path

    path = Path(path)
    if path.suffix.lower() == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        with atomic_path(path) as tmp:
            images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                           duration=round(1000 / fps), loop=0)
        return
    if path.suffix.lower() == ".mp4":
        try:
            import imageio.v3 as iio
        except ImportError:
            raise RenderUnavailable("writing .mp4 needs `pip install imageio imageio-ffmpeg`; use .gif") from None
        with atomic_path(path) as tmp:
            iio.imwrite(tmp, np.stack(frames), fps=fps, extension=".mp4")
        return
    raise ValueError(f"--render: unsupported extension {path.suffix!r} (use .gif or .mp4)")
