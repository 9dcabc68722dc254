"""Evaluation: the 36-D robot representation, the contrastive text–motion evaluator and the HumanML3D metrics."""

from phygile.eval.evaluator import Evaluator, EvaluatorConfig
from phygile.eval.metrics import diversity, fid, mean_std, mm_dist, multimodality, physical_metrics, r_precision
from phygile.eval.representation import (
    REPR_DIM,
    canonicalize_representation,
    representation_from_clip,
    representation_from_features,
    representation_to_qpos,
    robot_representation,
)

__all__ = [
    "REPR_DIM",
    "Evaluator",
    "EvaluatorConfig",
    "canonicalize_representation",
    "diversity",
    "fid",
    "mean_std",
    "mm_dist",
    "multimodality",
    "physical_metrics",
    "r_precision",
    "representation_from_clip",
    "representation_from_features",
    "representation_to_qpos",
    "robot_representation",
]
