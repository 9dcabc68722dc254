"""Text → robot motion with a trained generator: prompts in, 262-D features and G1 commands out.

Sampling uses DDIM with ``steps`` steps (or DDPM over all T when ``steps`` is None), classifier-free
guidance with scale ``guidance`` and an optional negative prompt (paper appendix, eqs. for CFG). The
features are denormalized with the model's own stats and turned into a root trajectory + 29 joint
angles by :func:`phygile.features.inverse.features_to_motion`. A model trained with side canonicalization
(:mod:`phygile.gen.sides`) gets right-only prompts mirrored to the left and its output mirrored back.
:meth:`TextToMotion.to_clip` makes the motion contact-consistent (:mod:`phygile.gen.contact`) unless asked
for the raw inverse.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from phygile.asfo.mirror import mirror_text
from phygile.core.text_encoder import cached_encoder
from phygile.data.motion import Caption, MotionClip
from phygile.features.inverse import features_to_motion
from phygile.features.mirror import mirror_features
from phygile.gen.contact import make_contact_consistent
from phygile.gen.sides import canonical
from phygile.gen.train import load_generator
from phygile.robot.g1 import G1


class TextToMotion:
    def __init__(self, model_dir: str | Path, encoder: str | None = None, threads: int | None = None) -> None:
        if threads:
            torch.set_num_threads(threads)
        self.model, self.stats, self.meta = load_generator(model_dir)
        self.encoder = cached_encoder(encoder if encoder is not None else self.meta["train"].get("encoder"))
        self.fps = float(self.meta["fps"])
        self.side_canonical = bool(self.meta["train"].get("side_canonical", False))

    def encode(self, texts: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        emb, mask = self.encoder.tokens(list(texts))
        n = self.model.cfg.text_max_tokens
        return emb[:, :n], mask[:, :n]

    @torch.no_grad()
    def generate(self, texts: Sequence[str], lengths: int | Sequence[int], negative: str | None = None,
                 guidance: float = 2.5, steps: int | None = 10, seed: int = 0, batch_size: int = 64,
                 prefix: np.ndarray | None = None, target_frame: np.ndarray | None = None,
                 side_canonical: bool | None = None) -> list[np.ndarray]:
        """Raw (denormalized) features (T_i, 262) for each prompt. ``prefix``/``target_frame``: raw features,
        shared by every prompt ((P, 262) / (262,)) or one per prompt ((N, P, 262) / (N, 262)).

        ``side_canonical`` (default: as the model was trained) mirrors right-only prompts, and with them the
        negative prompt, prefix and target frame, then mirrors the generated features back.
        """
        use_canon = self.side_canonical if side_canonical is None else side_canonical
        canon = [canonical(t) if use_canon else (t, False) for t in texts]
        texts = [t for t, _ in canon]
        flips = [f for _, f in canon]
        lens = [int(lengths)] * len(texts) if isinstance(lengths, int) else [int(v) for v in lengths]
        limit = self.model.cfg.max_frames if self.model.cfg.pos_encoding == "learned" else None
        if limit is not None and max(lens) > limit:
            raise ValueError(f"length {max(lens)} frames exceeds the model's max_frames {limit}")
        n_texts = len(texts)
        prefixes = None if prefix is None else self._per_prompt(prefix, 2, n_texts, "prefix")
        targets = None if target_frame is None else self._per_prompt(target_frame, 1, n_texts, "target_frame")
        out: list[np.ndarray] = []
        gen = torch.Generator().manual_seed(seed)
        for i in range(0, len(texts), batch_size):
            chunk, lchunk, fchunk = texts[i : i + batch_size], lens[i : i + batch_size], flips[i : i + batch_size]
            emb, mask = self.encode(chunk)
            neg = None
            if negative:
                ne, nm = self.encode([mirror_text(negative) if f else negative for f in fchunk])
                neg = (ne, nm)
            kw = {}
            if prefixes is not None:
                kw["prefix"] = self._known(prefixes[i : i + batch_size], fchunk)
            if targets is not None:
                kw["target_frame"] = self._known(targets[i : i + batch_size, None], fchunk)[:, 0]
            x = self.model.sample(emb, mask, lchunk, steps=steps, guidance=guidance, negative=neg, generator=gen, **kw)
            x = self.stats.denormalize(x.numpy())
            out.extend(mirror_features(x[j, :n]) if f else x[j, :n] for j, (n, f) in enumerate(zip(lchunk, fchunk, strict=True)))
        return out

    @staticmethod
    def _per_prompt(x: np.ndarray, ndim: int, n: int, name: str) -> np.ndarray:
        """(N, ...) per-prompt known frames from a shared (...) or per-prompt (N, ...) array."""
        a = np.asarray(x, np.float32)
        if a.ndim == ndim:
            return np.broadcast_to(a, (n, *a.shape))
        if a.ndim != ndim + 1 or a.shape[0] != n:
            raise ValueError(f"{name}: shape {a.shape}; want {ndim}-D shared or ({n}, ...) per prompt")
        return a

    def _known(self, frames: np.ndarray, flips: list[bool]) -> torch.Tensor:
        """Known raw frames (B, P, 262), one row per prompt → normalized, mirrored in the rows whose prompt was."""
        rows = [mirror_features(r) if f else r for r, f in zip(np.asarray(frames, np.float32), flips, strict=True)]
        return torch.as_tensor(np.stack([self.stats.normalize(r) for r in rows]).astype(np.float32))

    def to_clip(self, robot: G1, feats: np.ndarray, clip_id: str, text: str = "", contact: bool = True
                ) -> MotionClip:
        """Recover the robot motion (canonical frame) from generated features; with ``contact`` aligned to
        the floor and with stance-foot sliding removed (:func:`phygile.gen.contact.make_contact_consistent`)."""
        root_pos, root_quat, dof = features_to_motion(robot, feats, self.fps, clamp=True)
        if contact:
            q = make_contact_consistent(robot, np.concatenate([root_pos, root_quat, dof], axis=1), feats).qpos
            root_pos = q[:, :3]
        return MotionClip(clip_id, self.fps, root_pos, root_quat, dof, source="phygile generate",
                          captions=[Caption(text)] if text else [])
