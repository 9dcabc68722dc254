"""The tracker ablation (paper, Table "Quantitative evaluation on General Motion Tracking": GMT / PhyGile-C /
-CF / -CFM / PhyGile) as variants of ``train_gmt``.

A variant is a label and a set of **dotted overrides** of the ``train_gmt`` params (``curriculum.enabled:
true``, ``actor_class: phygile.gmt.moe:MoEModel``, …), applied to the pipeline's own ``train_gmt`` section, so
every variant shares everything else — the PPO settings, the clips, the seed and, with ``iterations``, the
sample budget (the paper compares at equal samples). :func:`variant_train_params` builds a variant's params and
validates them once (an error names ``ablate_gmt.variants.<name>`` and the key). Each variant is trained and
evaluated on ``split`` (``val`` by default: the ablation is a design decision, and the test split stays for the
pipeline's own tracker) by the stage ``ablate_gmt@<name>``; :func:`ablation_table` writes the paper-shaped table
(MPJPE, MPJAE, MPJVE, success, plus survival and tracked share) and the per-level success table from their
metrics files (stage ``ablation_table``; docs/tracker.md "Mixture-of-experts ablation").
"""

from __future__ import annotations

import copy
import itertools
from dataclasses import dataclass, field
from typing import Any

from phygile.core.params import ParamsError, bounded, check_keys, from_params, section
from phygile.core.stats import percent_interval, wilson_interval
from phygile.gmt.config import GMTConfig
from phygile.gmt.train import GMTTrainConfig
from phygile.robot import G1, G1Config
from phygile.sim.randomization import DomainRandConfig

#: train_gmt's metrics kept in a variant's files (timings are printed: a resumed run gives the same file)
TRAIN_KEYS = ("baseline", "trained", "end_iteration", "num_clips", "curriculum", "post_training_from",
              "expert_addition", "routing", "sampling")


@dataclass
class AblationVariant:
    """One row of the ablation: its table label and the dotted ``train_gmt`` overrides that make it."""

    label: str
    train_gmt: dict[str, Any] = field(default_factory=dict)


@dataclass
class AblationConfig:
    """``params.yaml: ablate_gmt``."""

    split: str = bounded("val", choices=("train", "val", "test"))
    iterations: int | None = None  # every variant's budget (null: train_gmt.iterations)
    variants: dict[str, AblationVariant] = field(default_factory=dict)

    def __post_init__(self) -> None:
        variants = {}
        for name, v in self.variants.items():
            where = f"ablate_gmt.variants.{name}"
            if not str(name).replace("_", "").isalnum():
                raise ParamsError(f"params {where}: a variant name is a stage name: letters, digits and _ only")
            if isinstance(v, dict):
                check_keys(AblationVariant, v, where)
                if not isinstance(v.get("label"), str):
                    raise ParamsError(f"params {where}.label: expected a string, got {v.get('label')!r}")
                if not isinstance(v.get("train_gmt", {}), dict):
                    raise ParamsError(f"params {where}.train_gmt: expected a mapping of dotted keys")
                v = AblationVariant(**v)
            variants[str(name)] = v
        self.variants = variants
        if self.iterations is not None and self.iterations < 1:
            raise ParamsError(f"params ablate_gmt.iterations: must be >= 1, got {self.iterations}")

    @classmethod
    def from_params(cls, p: dict[str, Any] | None) -> AblationConfig:
        return from_params(cls, p, "ablate_gmt")


def apply_overrides(params: dict[str, Any], overrides: dict[str, Any], where: str) -> dict[str, Any]:
    """A deep copy of ``params`` with each dotted key of ``overrides`` set (intermediate mappings created);
    a key whose parent is not a mapping raises :class:`ParamsError` naming ``where.<dotted key>``."""
    out = copy.deepcopy(params)
    for key, value in overrides.items():
        *parents, last = str(key).split(".")
        node = out
        for i, k in enumerate(parents):
            node = node.setdefault(k, {})
            if not isinstance(node, dict):
                raise ParamsError(f"params {where}.{key}: {'.'.join(parents[:i + 1])} is not a mapping")
        node[last] = copy.deepcopy(value)
    return out


def variant_train_params(train_params: dict[str, Any], cfg: AblationConfig, name: str) -> GMTTrainConfig:
    """The ``train_gmt`` config of variant ``name``: the pipeline's ``train_gmt`` params with its overrides and
    the shared budget, validated (an error names the variant and the dotted key)."""
    if name not in cfg.variants:
        raise ParamsError(f"params ablate_gmt.variants: no variant {name!r} (have: {', '.join(cfg.variants)})")
    where = f"ablate_gmt.variants.{name}.train_gmt"
    p = apply_overrides(train_params, cfg.variants[name].train_gmt, where)
    if cfg.iterations is not None:
        p["iterations"] = cfg.iterations
    try:
        return GMTTrainConfig.from_params(p)
    except ParamsError as e:
        raise ParamsError(f"params {where}: {e}") from None


@dataclass
class VariantSetup:
    """What both stages of a variant build from ``params.yaml`` (``ablate_gmt_stage_one@`` / ``ablate_gmt@``)."""

    ablation: AblationConfig
    train: GMTTrainConfig  # the variant's full run (Stage I and II)
    gmt: GMTConfig
    domain_rand: DomainRandConfig
    robot: G1


def variant_setup(params: dict[str, Any], name: str) -> VariantSetup:
    """Validated configs of variant ``name`` (:func:`variant_train_params`) and the shared sections."""
    abl = AblationConfig.from_params(section(params, "ablate_gmt"))
    return VariantSetup(abl, variant_train_params(section(params, "train_gmt"), abl, name),
                        GMTConfig.from_params(section(params, "gmt")),
                        DomainRandConfig.from_params(section(params, "domain_rand")),
                        G1(G1Config.from_params(params.get("robot"))))


def _pct(a: dict[str, Any]) -> str:
    return f"{100 * a['success_rate']:.1f}"


def ablation_table(results: dict[str, dict[str, Any]], labels: dict[str, str]) -> str:
    """Markdown of the ablation: one row per variant (in ``labels``' order) and the zero action (from the first
    variant's evaluation: every variant runs the same clips and seeds), then per-level completed % / survival.

    ``results[name]`` is a variant's ``eval_tracking`` result (``trained`` / ``zero_action`` → ``overall``,
    ``per_level``). Columns: the paper's MPJPE, MPJAE, MPJVE and success (completed clips, with the Wilson 95 %
    interval over clips), with survival (s) and tracked share of the clip; errors are means over the steps each
    clip was tracked.
    """
    names = [n for n in labels if n in results]
    if not names:
        raise ValueError("ablation_table: no variant results")
    first = results[names[0]]
    rows = [(labels[n], results[n]["trained"]) for n in names] + [("Zero action", first["zero_action"])]
    split, clips = first.get("split", "?"), first["trained"]["overall"]["num_clips"]
    lines = [f"# Tracker ablation ({split} split, {clips} clips)", "",
             "| Variant | MPJPE (mm) ↓ | MPJAE (rad) ↓ | MPJVE (rad/s) ↓ | Success (%, 95 % CI) ↑ | Survival (s) ↑ "
             "| Tracked (%) ↑ |", "|" + "---|" * 7]
    for label, r in rows:
        a = r["overall"]
        lines.append(f"| {label} | {1000 * a['mpjpe']:.1f} | {a['mpjae']:.3f} | {a['mpjve']:.3f} | "
                     f"{percent_interval(a['completed'], a['num_clips'])} | "
                     f"{a['tracked_s']:.2f} | {100 * a['tracked_fraction']:.1f} |")
    levels = list(first["trained"]["per_level"])
    head = " | ".join(f"L{lv} ({first['trained']['per_level'][lv]['num_clips']})" if lv.isdigit()
                      else f"{lv} ({first['trained']['per_level'][lv]['num_clips']})" for lv in levels)
    lines += ["", "Per level: success (%) / survival (s).", "", f"| Variant | {head} |",
              "|" + "---|" * (len(levels) + 1)]
    for label, r in rows:
        cells = []
        for lv in levels:
            a = r["per_level"].get(lv)
            cells.append("—" if a is None else f"{_pct(a)} / {a['tracked_s']:.2f}")
        lines.append(f"| {label} | {' | '.join(cells)} |")
    return "\n".join(lines) + "\n"


def summary(results: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Each variant's overall figures (success rate with its Wilson 95 % interval over clips, survival, tracked
    share, MPJPE, MPJAE, MPJVE): the ``variants`` block of ``metrics/tracking_ablation.json``."""
    out = {}
    for name, r in results.items():
        a = r["trained"]["overall"]
        out[name] = {k: a[k] for k in ("success_rate", "tracked_s", "tracked_fraction", "mpjpe", "mpjae", "mpjve")}
        out[name]["success_ci95"] = list(wilson_interval(a["completed"], a["num_clips"]))
    return out


def ordering(results: dict[str, dict[str, Any]], names: list[str]) -> dict[str, Any]:
    """Whether success rises strictly along ``names`` (the paper's C < CF < CFM < PhyGile), with the values."""
    rates = [results[n]["trained"]["overall"]["success_rate"] for n in names if n in results]
    return {"variants": [n for n in names if n in results], "success_rate": rates,
            "holds": len(rates) == len(names) and all(a < b for a, b in itertools.pairwise(rates))}
