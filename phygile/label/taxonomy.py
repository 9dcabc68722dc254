"""The 12-level neuro-control difficulty taxonomy (paper, Table "Neuro-control difficulty taxonomy").

| level | group        | representative actions                                  |
|-------|--------------|---------------------------------------------------------|
| 1     | Easy         | stand, raise arms, wave, clap (near-static, upper body) |
| 2–4   | Easy         | walk, step, turn, bend (basic locomotion)               |
| 5–7   | Medium       | run, jump, walk backwards, jog, kick                    |
| 8     | Hard         | crawl, kneel, crawl on knees (low posture)              |
| 9–10  | Hard         | cartwheel, backflip, spinning, dance, rolling           |
| 11    | Incompatible | stairs, platforms, obstacles (external structure)       |
| 12    | Infeasible   | swimming, flying (impossible under gravity on flat ground) |

Four sub-dimensions: motor planning, predictive control, balance / multisensory integration,
contextual / environmental constraint.

Composition rule (paper appendix "Description aggregation"): the primary action (the most
essential or most difficult primitive) sets the base level; each clip with ≥ 3 primitives gains
+1, capped at the top of the base level's group (Easy 4, Medium 7, Hard 10). 11 and 12 are never
adjusted. The procedural library's ground truth uses the same rule. The written labeling specification is the
rulebook R1–R23 (docs/labels.md): primitives are *different* actions (R13); repetition ("twice", "three times",
"again") never adds one (R14); standing still, pauses, returning to the previous posture and a mime that only
accompanies a body motion are not counted (R20 / R22).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

LEVELS = tuple(range(1, 13))
GROUPS = ("Easy", "Medium", "Hard", "Incompatible", "Infeasible")
SUBDIMENSIONS = ("motor_planning", "predictive_control", "balance", "contextual")
GROUP_TOP = {"Easy": 4, "Medium": 7, "Hard": 10, "Incompatible": 11, "Infeasible": 12}


def group_of(level: int) -> str:
    """Easy 1–4, Medium 5–7, Hard 8–10, Incompatible 11, Infeasible 12."""
    if not 1 <= level <= 12:
        raise ValueError(f"difficulty level must be 1..12, got {level}")
    if level <= 4:
        return "Easy"
    if level <= 7:
        return "Medium"
    if level <= 10:
        return "Hard"
    return "Incompatible" if level == 11 else "Infeasible"


def compose_level(primary_level: int, num_primitives: int) -> int:
    """Base level of the primary action, +1 for ≥ 3 primitives, capped at the group's top."""
    if primary_level >= 11:
        return primary_level
    bonus = 1 if num_primitives >= 3 else 0
    return min(primary_level + bonus, GROUP_TOP[group_of(primary_level)])


@dataclass
class DifficultyLabel:
    """One row of ``difficulty.parquet``."""

    clip_id: str
    level: int
    primary_action: str
    components: list[str] = field(default_factory=list)
    rationale: str = ""
    backend: str = "offline"
    fallback_reason: str | None = None
    subdimensions: dict[str, float] = field(default_factory=dict)

    @property
    def group(self) -> str:
        return group_of(self.level)

    def as_row(self) -> dict[str, Any]:
        row = asdict(self)
        row["group"] = self.group
        return row


#: JSON schema of the label an LLM must return (validated by phygile.label.schema).
LABEL_SCHEMA: dict[str, Any] = {
    "type": "object",
    "required": ["level", "primary_action", "components", "rationale"],
    "properties": {
        "level": {"type": "integer", "minimum": 1, "maximum": 12},
        "primary_action": {"type": "string", "minLength": 1},
        "components": {"type": "array", "items": {"type": "string"}},
        "rationale": {"type": "string"},
        "subdimensions": {
            "type": "object",
            "properties": {k: {"type": "number", "minimum": 0, "maximum": 1} for k in SUBDIMENSIONS},
        },
    },
}
