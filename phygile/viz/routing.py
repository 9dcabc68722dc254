"""Per-level expert utilization of the mixture-of-experts tracker as a heatmap (issue #10 item 7; paper, Methods
"Stage I": the hard-biased routing should send level l to expert l − 1).

Rows are difficulty levels ("unlabeled" for clips without a label), columns experts, each cell the mean routing
weight the level's clips gave the expert (a row sums to 1; :func:`phygile.gmt.train.routing_utilization`), white
(0) to dark blue (1), with the percentage written where it is ≥ 5 %. Pillow's bundled font: the same input gives
the same bytes on every machine with the pinned Pillow.
"""

from __future__ import annotations

import numpy as np

from phygile.viz.sheet import _font

LOW, HIGH = np.array([255, 255, 255], dtype=float), np.array([23, 64, 140], dtype=float)


def utilization_matrix(utilization: dict[str, list[float]]) -> tuple[list[str], np.ndarray]:
    """(row labels, (levels, experts) weights) with the levels in numeric order and level "0" last as "unlabeled"."""
    if not utilization:
        raise ValueError("routing heatmap: no levels")
    keys = sorted(utilization, key=lambda k: (k == "0", int(k) if k.isdigit() else 10**6, k))
    widths = {len(utilization[k]) for k in keys}
    if len(widths) != 1:
        raise ValueError(f"routing heatmap: levels have different expert counts {sorted(widths)}")
    labels = ["unlabeled" if k == "0" else f"L{k}" for k in keys]
    return labels, np.array([utilization[k] for k in keys], dtype=float)


def routing_heatmap(utilization: dict[str, list[float]], title: str, cell: int = 30) -> np.ndarray:
    """(H, W, 3) uint8 image of the per-level utilization (see the module docstring)."""
    from PIL import Image, ImageDraw

    labels, w = utilization_matrix(utilization)
    font, small = _font(13), _font(11)
    left, top = 84, 46
    width = max(left + cell * w.shape[1] + 10, int(font.getlength(title)) + 12)  # the title is never cut
    img = Image.new("RGB", (width, top + cell * w.shape[0] + 10), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    draw.text((6, 6), title, fill=(20, 20, 20), font=font)
    draw.text((left - 6, top - 8), "expert", fill=(60, 60, 60), font=small, anchor="rs")
    for j in range(w.shape[1]):
        draw.text((left + j * cell + cell // 2, top - 8), str(j), fill=(60, 60, 60), font=small, anchor="ms")
    for i, label in enumerate(labels):
        y = top + i * cell
        draw.text((left - 6, y + cell // 2), label, fill=(60, 60, 60), font=small, anchor="rm")
        for j, v in enumerate(np.clip(w[i], 0.0, 1.0)):
            rgb = tuple(int(c) for c in np.round(LOW + (HIGH - LOW) * v))
            x = left + j * cell
            draw.rectangle((x, y, x + cell - 1, y + cell - 1), fill=rgb, outline=(225, 225, 225))
            if v >= 0.05:
                draw.text((x + cell // 2, y + cell // 2), f"{100 * v:.0f}", font=small, anchor="mm",
                          fill=(255, 255, 255) if v > 0.5 else (20, 20, 20))
    return np.asarray(img)
