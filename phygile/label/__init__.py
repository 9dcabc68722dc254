"""Motor-difficulty labeling (paper appendix "Neuro-Control Difficulty Taxonomy"), offline or by an LLM."""
