"""The GMT MDP as pure functions of SimState + reference: observations, rewards, terminations."""

from phygile.gmt.mdp.metrics import TRACKING_ERRORS, tracking_errors
from phygile.gmt.mdp.observations import compute_observations, critic_terms, policy_terms
from phygile.gmt.mdp.rewards import compute_rewards
from phygile.gmt.mdp.terminations import compute_terminations, height_offsets

__all__ = [
    "TRACKING_ERRORS",
    "compute_observations", "compute_rewards", "compute_terminations", "critic_terms", "height_offsets",
    "policy_terms", "tracking_errors",
]
