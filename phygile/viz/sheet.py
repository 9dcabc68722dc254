"""Captions drawn into frames and contact sheets (a captioned strip of frames), with Pillow.

Text uses Pillow's bundled font (``ImageFont.load_default(size)``), so the pixels depend on no system font and the
same frames give the same bytes on every machine with the pinned Pillow.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from phygile.core.io import atomic_path

BAR_RGB = (24, 28, 36)
TEXT_RGB = (245, 246, 248)
MUTED_RGB = (190, 196, 206)


def _font(size: int):
    from PIL import ImageFont

    return ImageFont.load_default(size=max(8, int(size)))


def fit_text(text: str, width: float, size: int) -> str:
    """``text`` cut with an ellipsis so that it fits ``width`` pixels at font ``size``."""
    font = _font(size)
    if font.getlength(text) <= width:
        return text
    while text and font.getlength(text + "…") > width:
        text = text[:-1]
    return text + "…"


def draw_caption(frame: np.ndarray, left: str, right: str = "", bar: int | None = None) -> np.ndarray:
    """A copy of ``frame`` (H, W, 3) uint8 with a dark translucent bar across its top: ``left`` text on the left,
    ``right`` (e.g. time and error) on the right. The frame keeps its size (videos need fixed dimensions)."""
    from PIL import Image, ImageDraw

    h, w = frame.shape[:2]
    bar = bar or max(16, round(h * 0.075))
    size = round(bar * 0.62)
    img = Image.fromarray(np.ascontiguousarray(frame, dtype=np.uint8)).convert("RGBA")
    overlay = Image.new("RGBA", img.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(overlay)
    draw.rectangle((0, 0, w, bar), fill=(*BAR_RGB, 200))
    font = _font(size)
    pad = max(4, bar // 3)
    right_w = font.getlength(right) if right else 0.0
    y = (bar - size) // 2 - 1
    if right:
        draw.text((w - pad - right_w, y), right, font=font, fill=(*TEXT_RGB, 255))
    draw.text((pad, y), fit_text(left, w - 3 * pad - right_w, size), font=font, fill=(*TEXT_RGB, 255))
    return np.asarray(Image.alpha_composite(img, overlay).convert("RGB"))


def frame_indices(num_frames: int, k: int) -> list[int]:
    """``k`` frame indices spread evenly over ``num_frames`` frames, first and last included (fewer when the
    clip is shorter)."""
    if num_frames < 1:
        raise ValueError("a clip needs at least one frame")
    return sorted({int(i) for i in np.linspace(0, num_frames - 1, max(1, k)).round()})


def contact_sheet(frames: Sequence[np.ndarray], captions: Sequence[str], title: str, subtitle: str = "",
                  gap: int = 4) -> np.ndarray:
    """One strip (H', W', 3) uint8: a title bar (``title``, ``subtitle`` muted below it), then ``frames`` side by
    side, each with its caption drawn into its top."""
    from PIL import Image, ImageDraw

    if not frames or len(frames) != len(captions):
        raise ValueError(f"contact sheet needs one caption per frame, got {len(frames)} frames, {len(captions)} captions")
    h, w = frames[0].shape[:2]
    if any(f.shape[:2] != (h, w) for f in frames):
        raise ValueError("contact sheet frames differ in size")
    size = max(11, round(h * 0.065))
    head = round(size * (3.1 if subtitle else 1.8))
    width = len(frames) * w + (len(frames) + 1) * gap
    sheet = Image.new("RGB", (width, head + h + gap), BAR_RGB)
    draw = ImageDraw.Draw(sheet)
    draw.text((gap * 2, round(size * 0.35)), fit_text(title, width - 4 * gap, size), font=_font(size), fill=TEXT_RGB)
    if subtitle:
        small = round(size * 0.85)
        draw.text((gap * 2, round(size * 1.75)), fit_text(subtitle, width - 4 * gap, small), font=_font(small),
                  fill=MUTED_RGB)
    for k, (f, cap) in enumerate(zip(frames, captions, strict=True)):
        sheet.paste(Image.fromarray(draw_caption(f, cap)), (gap + k * (w + gap), head))
    return np.asarray(sheet)


def save_png(path: str | Path, image: np.ndarray) -> None:
    """Write ``image`` as a PNG atomically; no metadata, so the same pixels give the same bytes."""
    from PIL import Image

    with atomic_path(path) as tmp:
        Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(tmp, format="PNG", optimize=False,
                                                                          compress_level=9)
