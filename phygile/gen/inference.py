"""Text → robot motion with a trained generator: prompts in, 262-D features and G1 commands out.

Sampling uses DDIM with ``steps`` steps (or DDPM over all T when ``steps`` is None), classifier-free
guidance with scale ``guidance`` and an optional negative prompt (paper appendix, eqs. for CFG). The
features are denormalized with the model's own stats and turned into a root trajectory + 29 joint
angles by :func:`phygile.features.inverse.features_to_motion`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from phygile.core.text_encoder import cached_encoder
from phygile.data.motion import Caption, MotionClip
from phygile.features.inverse import features_to_motion
from phygile.gen.train import load_generator
from phygile.robot.g1 import G1


class TextToMotion:
    def __init__(self, model_dir: str | Path, encoder: str | None = None, threads: int | None = None) -> None:
        if threads:
            torch.set_num_threads(threads)
        self.model, self.stats, self.meta = load_generator(model_dir)
        self.encoder = cached_encoder(encoder if encoder is not None else self.meta["train"].get("encoder"))
        self.fps = float(self.meta["fps"])

    def encode(self, texts: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        emb, mask = self.encoder.tokens(list(texts))
        n = self.model.cfg.text_max_tokens
        return emb[:, :n], mask[:, :n]

    @torch.no_grad()
    def generate(self, texts: Sequence[str], lengths: int | Sequence[int], negative: str | None = None,
                 guidance: float = 2.5, steps: int | None = 10, seed: int = 0, batch_size: int = 64,
                 prefix: np.ndarray | None = None, target_frame: np.ndarray | None = None) -> list[np.ndarray]:
        """Raw (denormalized) features (T_i, 262) for each prompt. ``prefix``/``target_frame``: raw features."""
        texts = list(texts)
        lens = [int(lengths)] * len(texts) if isinstance(lengths, int) else [int(v) for v in lengths]
        limit = self.model.cfg.max_frames if self.model.cfg.pos_encoding == "learned" else None
        if limit is not None and max(lens) > limit:
            raise ValueError(f"length {max(lens)} frames exceeds the model's max_frames {limit}")
        out: list[np.ndarray] = []
        gen = torch.Generator().manual_seed(seed)
        for i in range(0, len(texts), batch_size):
            chunk, lchunk = texts[i : i + batch_size], lens[i : i + batch_size]
            emb, mask = self.encode(chunk)
            neg = None
            if negative:
                ne, nm = self.encode([negative] * len(chunk))
                neg = (ne, nm)
            kw = {}
            if prefix is not None:
                p = torch.as_tensor(self.stats.normalize(np.asarray(prefix, np.float32)))
                kw["prefix"] = p.unsqueeze(0).expand(len(chunk), -1, -1)
            if target_frame is not None:
                tf = torch.as_tensor(self.stats.normalize(np.asarray(target_frame, np.float32)))
                kw["target_frame"] = tf.unsqueeze(0).expand(len(chunk), -1)
            x = self.model.sample(emb, mask, lchunk, steps=steps, guidance=guidance, negative=neg, generator=gen, **kw)
            x = self.stats.denormalize(x.numpy())
            out.extend(x[j, :n] for j, n in enumerate(lchunk))
        return out

    def to_clip(self, robot: G1, feats: np.ndarray, clip_id: str, text: str = "") -> MotionClip:
        """Recover the robot motion (canonical frame) from generated features."""
        root_pos, root_quat, dof = features_to_motion(robot, feats, self.fps, clamp=True)
        return MotionClip(clip_id, self.fps, root_pos, root_quat, dof, source="phygile generate",
                          captions=[Caption(text)] if text else [])
