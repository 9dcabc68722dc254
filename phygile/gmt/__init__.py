"""General motion tracker (GMT; paper "General Motion Tracking" + GMT appendix): motion library + MDP."""

from phygile.gmt.config import (
    END_EFFECTORS,
    FRAME_DIM,
    TRACKED_BODIES,
    GMTConfig,
    GMTIndices,
    MotionConfig,
    ObsConfig,
    RewardConfig,
    TerminationConfig,
)
from phygile.gmt.motion_lib import (
    MotionLibrary,
    MotionSampler,
    RefState,
    SequentialSampler,
    UniformSampler,
    ref_to_sim_state,
)

__all__ = [
    "END_EFFECTORS",
    "FRAME_DIM",
    "TRACKED_BODIES",
    "GMTConfig",
    "GMTIndices",
    "MotionConfig",
    "MotionLibrary",
    "MotionSampler",
    "ObsConfig",
    "RefState",
    "RewardConfig",
    "SequentialSampler",
    "TerminationConfig",
    "UniformSampler",
    "ref_to_sim_state",
]
