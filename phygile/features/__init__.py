"""The 262-D robot feature: layout, extraction, inverse, block-wise normalization, on-disk dataset."""

from phygile.features.extract import FeatureConfig, canonicalize, extract_features, extract_features_batch
from phygile.features.inverse import features_to_clip, features_to_motion
from phygile.features.layout import BLOCKS, DIM, DIM_MAP, LAYOUT_VERSION, NORMALIZED_BLOCKS, SLICES

__all__ = [
    "BLOCKS",
    "DIM",
    "DIM_MAP",
    "LAYOUT_VERSION",
    "NORMALIZED_BLOCKS",
    "SLICES",
    "FeatureConfig",
    "canonicalize",
    "extract_features",
    "extract_features_batch",
    "features_to_clip",
    "features_to_motion",
]
