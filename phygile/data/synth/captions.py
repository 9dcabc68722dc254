"""HumanML3D-style captions for synthetic clips and the ``texts/<id>.txt`` line format.

A line is ``caption#tok/POS tok/POS ...#start#end`` (``0.0#0.0`` = whole clip). Tokens are
lower-case lemmas tagged with coarse Universal POS from a small lexicon (default NOUN).
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

SUBJECTS = ("a person", "someone", "a man", "a woman", "the robot", "a figure")

# family -> templates; {s} subject, {side} left/right, {adv} speed adverb (may be empty)
TEMPLATES: dict[str, tuple[str, ...]] = {
    "stand": ("{s} stands still", "{s} stands in place without moving", "{s} is standing idle"),
    "raise_arms": ("{s} raises {arms} {mode}", "{s} lifts {arms} {mode}", "{s} puts {arms} {mode}"),
    "wave": ("{s} waves {poss} {side} hand", "{s} waves hello with the {side} hand", "{s} raises {poss} {side} hand and waves"),
    "clap": ("{s} claps hands", "{s} claps", "{s} claps both hands together"),
    "knee_raise": ("{s} raises {poss} {side} knee {count}", "{s} lifts the {side} knee up to the waist",
                   "{s} stands on one leg and brings the {side} knee up", "{s} balances with the {side} knee raised"),
    "bow": ("{s} bows forward", "{s} bends forward at the waist", "{s} leans forward in a bow"),
    "walk": ("{s} walks forward {adv}", "{s} strolls forward {adv}", "{s} moves forward {adv}",
             "{s} walks {adv} in a straight line"),
    "squat": ("{s} squats down and stands up", "{s} does {reps}", "{s} bends the knees into a squat"),
    "turn": ("{s} turns {side} in place", "{s} turns around to the {side}", "{s} rotates {deg} degrees to the {side}"),
    "walk_sideways": ("{s} walks sideways to the {side}", "{s} side steps to the {side}",
                      "{s} shuffles to the {side}"),
    "walk_circle": ("{s} walks in a circle to the {side}", "{s} walks forward while turning {side}",
                    "{s} walks {adv} along a curve to the {side}"),
    "walk_backward": ("{s} walks backward {adv}", "{s} steps backwards {adv}", "{s} moves backward {adv}"),
    "lunge": ("{s} lunges forward with the {side} leg", "{s} does a lunge with the {side} leg",
              "{s} steps forward with the {side} foot into a lunge"),
    "jog": ("{s} jogs forward {adv}", "{s} jogs {adv}", "{s} runs at a light jog"),
    "run": ("{s} runs forward {adv}", "{s} runs ahead", "{s} runs {adv} in a straight line"),
    "jump": ("{s} jumps in place {count}", "{s} hops up and down {count}", "{s} jumps up {count}"),
    "kick": ("{s} kicks with {poss} {side} leg", "{s} kicks forward with the {side} foot", "{s} does a {side} kick"),
    "jump_forward": ("{s} jumps forward", "{s} jumps forward with both feet", "{s} hops forward on both feet"),
    "crouch": ("{s} crouches down low", "{s} squats deep and stays low", "{s} crouches and stands back up"),
    "kneel": ("{s} kneels down on {side} knee", "{s} goes down on one knee", "{s} kneels on the {side} knee"),
    "spin": ("{s} spins around quickly", "{s} spins {turns} to the {side}", "{s} does a fast spin in place"),
    "dance": ("{s} dances", "{s} dances with side steps and arm waves", "{s} dances energetically"),
    "stairs": ("{s} climbs up a flight of stairs", "{s} walks up the stairs", "{s} goes up some steps"),
    "step_over": ("{s} steps over an obstacle", "{s} walks and steps over something",
                  "{s} lifts the legs high to step over an obstacle"),
    "swim": ("{s} swims", "{s} swims breaststroke", "{s} swims freestyle"),
    "fly": ("{s} flies", "{s} flies like a bird", "{s} flies through the air flapping both arms"),
}

ADVERBS = {"slow": ("slowly", "leisurely", "at a slow pace"), "fast": ("quickly", "briskly", "fast"),
           "normal": ("", "", "at a normal pace")}

POS: dict[str, str] = {w: t for t, ws in {
    "DET": "a an the some both each one",
    "PRON": "someone he she it they something",
    "ADP": "in to with at on into along over up down of like as forward backward backwards around through",
    "CCONJ": "and then while",
    "PART": "not",
    "ADJ": "left right straight fast slow normal light long deep small quick full idle low high energetic",
    "ADV": "slowly quickly briskly leisurely still sideways together back up down twice once again ahead "
           "energetically hello",
    "NUM": "two three 90 135 180 360 1 2 3",
    "VERB": "walk stroll move stand raise lift put wave clap bow bend lean squat do turn rotate shuffle "
            "step lunge jog run sprint jump hop kick leap crouch stay kneel go spin dance climb swim flap "
            "pretend make fly is be bring balance",
}.items() for w in ws.split()}
LEMMA = {"walks": "walk", "strolls": "stroll", "moves": "move", "stands": "stand", "raises": "raise",
         "lifts": "lift", "puts": "put", "waves": "wave", "claps": "clap", "bows": "bow", "bends": "bend",
         "leans": "lean", "squats": "squat", "does": "do", "turns": "turn", "rotates": "rotate",
         "shuffles": "shuffle", "steps": "step", "lunges": "lunge", "jogs": "jog", "runs": "run",
         "sprints": "sprint", "jumps": "jump", "hops": "hop", "kicks": "kick", "leaps": "leap",
         "crouches": "crouch", "stays": "stay", "kneels": "kneel", "goes": "go", "spins": "spin",
         "dances": "dance", "climbs": "climb", "swims": "swim", "flaps": "flap", "pretends": "pretend",
         "makes": "make", "flying": "fly", "flies": "fly", "standing": "stand", "hands": "hand", "arms": "arm",
         "legs": "leg", "knees": "knee", "feet": "foot", "stairs": "stair", "degrees": "degree",
         "strokes": "stroke", "times": "time", "squats.": "squat", "swimming": "swim",
         "his": "his", "their": "their", "brings": "bring", "balances": "balance",
         "raised": "raise"}
POS.update({"his": "PRON", "their": "PRON", "its": "PRON", "her": "PRON"})


def tokenize(text: str) -> str:
    """``word/POS`` tokens (lemmas from :data:`LEMMA`, tags from :data:`POS`, default NOUN)."""
    words = re.findall(r"[a-z0-9]+", text.lower())
    out = []
    for w in words:
        lem = LEMMA.get(w, w)
        out.append(f"{lem}/{POS.get(lem, POS.get(w, 'NOUN'))}")
    return " ".join(out)


def format_line(caption: str, start: float = 0.0, end: float = 0.0) -> str:
    return f"{caption}#{tokenize(caption)}#{start:.1f}#{end:.1f}" if start == end == 0.0 else \
        f"{caption}#{tokenize(caption)}#{start:.3f}#{end:.3f}"


def parse_line(line: str) -> tuple[str, list[tuple[str, str]], float, float]:
    """Inverse of :func:`format_line`: (caption, [(token, POS)], start, end)."""
    cap, toks, start, end = line.rstrip("\n").split("#")
    pairs = [tuple(t.rsplit("/", 1)) for t in toks.split()]
    return cap, pairs, float(start), float(end)  # type: ignore[return-value]


def _fill(family: str, params: dict[str, Any], rng: np.random.Generator, subject: str | None) -> str:
    tpl = str(rng.choice(TEMPLATES[family]))
    side = params.get("side", "left")
    poss = "his" if subject == "a man" else "her" if subject == "a woman" else "its" if subject == "the robot" \
        else "their"
    arms = "both arms" if params.get("both") else f"{poss} {side} arm"
    count = {1: "once", 2: "twice"}.get(params.get("count", 0), "three times" if params.get("count") else "")
    reps = {1: "a squat", 2: "two squats", 3: "three squats"}.get(params.get("reps", 1), "squats")
    adv = str(rng.choice(ADVERBS[params.get("speed", "normal")]))
    text = tpl.format(
        s=subject or "", poss=poss, side=side, adv=adv, arms=arms, count=count, reps=reps,
        mode={"up": "up over the head", "forward": "forward", "sideways": "out to the sides"}.get(
            params.get("mode", "up"), "up"),
        deg=params.get("degrees", 90),
        turns={1.0: "one full turn", 1.5: "one and a half turns", 2.0: "two full turns"}.get(
            params.get("turns", 1.0), "around"),
    )
    return re.sub(r"\s+", " ", text).strip()


def captions_for(family: str, params: dict[str, Any], rng: np.random.Generator, k: int) -> list[str]:
    """``k`` distinct-ish captions of a single-family clip."""
    return [_fill(family, params, rng, str(rng.choice(SUBJECTS))) for _ in range(k)]


def composite_captions(parts: list[tuple[str, dict[str, Any]]], rng: np.random.Generator, k: int) -> list[str]:
    """Whole-clip captions chaining the parts with "then" (and occasionally "and then" / "after that")."""
    out = []
    for _ in range(k):
        subj = str(rng.choice(SUBJECTS))
        phrases = [_fill(f, p, rng, subj) for f, p in parts]
        verbs = [phrases[0]] + [ph[len(subj):].strip() for ph in phrases[1:]]
        joiner = str(rng.choice([" then ", " and then ", ", then "]))
        out.append(joiner.join(verbs))
    return out


def segment_caption(family: str, params: dict[str, Any], rng: np.random.Generator) -> str:
    return _fill(family, params, rng, str(rng.choice(SUBJECTS)))


def while_caption(base: str, extra: str) -> str:
    """"A while B" composition used for locomotion with an arm gesture."""
    return f"{base} while {extra}"
