"""Procedural motion library: labeled G1 motions across the paper's 12-level difficulty taxonomy."""

from phygile.data.synth.families import FAMILIES, chain_level, composite_level, group_top
from phygile.data.synth.library import SynthConfig, clip_csv, generate_clip, read_csv_clip, synthesize

__all__ = ["FAMILIES", "SynthConfig", "chain_level", "clip_csv", "composite_level", "generate_clip", "group_top",
           "read_csv_clip", "synthesize"]
