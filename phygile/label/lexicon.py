"""Action lexicon of the offline difficulty labeler (paper appendix "Neuro-Control Difficulty Taxonomy").

The lexicon is *data*: :data:`ACTION_TABLE` maps each canonical action tag to its base level on the
12-level taxonomy, its loads on the four sub-dimensions (motor planning, predictive control,
balance / multisensory integration, contextual / environmental constraint; 0..1), whether it is
side-specific, and its trigger patterns. A pattern is a space-separated token sequence in plain
English; ``a|b`` lists alternatives for one token and ``*`` skips 0..3 words of the same clause
(``"walk|stroll * backward"`` matches "strolls slowly backwards"). Patterns and captions pass through
the same tiny rule-based lemmatizer (:func:`lemma`), so inflections ("walks", "walking", "walked")
need not be listed.

:func:`find_actions` tokenises a caption, marks clause boundaries ("then", "while", "and", "after",
"before", ",", ";", ...), matches patterns longest-first, drops hits inside a negation scope
("without jumping", "instead of running") and attaches a side qualifier ("kick_left") to
side-specific actions when "left" / "right" occurs in the same clause.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, replace
from functools import lru_cache

# ----------------------------------------------------------------------------------------------
# lemmatizer
# ----------------------------------------------------------------------------------------------

#: Irregular and awkward forms → base form (the base form is then stemmed like any other word).
IRREGULAR: dict[str, str] = {
    "ran": "run", "spun": "spin", "swam": "swim", "swum": "swim", "flew": "fly", "flown": "fly",
    "knelt": "kneel", "sat": "sit", "stood": "stand", "went": "go", "gone": "go", "goes": "go",
    "going": "go", "does": "do", "did": "do", "doing": "do", "done": "do", "threw": "throw",
    "thrown": "throw", "leapt": "leap", "fell": "fall", "fallen": "fall", "got": "get", "gotten": "get",
    "took": "take", "taken": "take", "made": "make", "rode": "ride", "ridden": "ride", "lay": "lie",
    "lies": "lie", "lying": "lie", "laying": "lie", "lain": "lie", "swung": "swing", "struck": "strike",
    "bent": "bend", "caught": "catch", "held": "hold", "kept": "keep", "slid": "slide", "strode": "stride",
    "crept": "creep", "shook": "shake", "began": "begin", "came": "come", "hung": "hang", "sprang": "spring",
    "sprung": "spring", "feet": "foot", "tries": "try", "dove": "dive", "hid": "hide", "stuck": "stick",
    "backwards": "backward", "forwards": "forward", "afterwards": "afterward", "upwards": "upward",
    "downwards": "downward", "towards": "toward", "skis": "ski",
}


def stem(word: str) -> str:
    """Crude suffix stripper (plural / -ing / -ed / -ies, final e, doubled consonant).

    Not a linguistic lemmatizer: it only has to map the inflections of one verb to the same key,
    and it is applied to lexicon patterns and captions alike.
    """
    w = word
    if len(w) <= 3:
        return w
    if (w.endswith("ies") or w.endswith("ied")) and len(w) > 4:
        w = w[:-3] + "y"
    elif w.endswith("ing") and len(w) >= 6:
        w = w[:-3]
    elif w.endswith("ed") and len(w) >= 5:
        w = w[:-2]
    elif w.endswith("s") and not w.endswith(("ss", "us", "is")):
        w = w[:-1]
    if w.endswith("e") and len(w) > 3:
        w = w[:-1]
    if len(w) > 3 and w[-1] == w[-2] and w[-1] not in "aeiou":
        w = w[:-1]
    return w


@lru_cache(maxsize=65536)
def lemma(word: str) -> str:
    """Lower-cased, irregular-resolved, stemmed key of one word (``"ran"`` → ``"run"``)."""
    w = word.lower()
    return stem(IRREGULAR.get(w, w))


_TOKEN_RE = re.compile(r"[a-z0-9]+|[,;.!?:&]")

#: Fixed phrases rewritten to one token before matching, so that their inner "and" opens no clause and
#: their words trigger nothing on their own: "walks back and forth" is one walk (two legs, see
#: :data:`TWO_LEG_CUES`), not "walks back" + "forth"; "on the spot" is "in place".
PHRASES: tuple[tuple[tuple[str, ...], tuple[str, ...]], ...] = (
    (("back", "and", "forth"), ("backandforth",)), (("forth", "and", "back"), ("backandforth",)),
    (("to", "and", "fro"), ("backandforth",)), (("up", "and", "down"), ("upanddown",)),
    *((("hands" if k else "hand", "on", poss, "knees" if k else "knee"), ("handsonknees",))
      for k in (0, 1) for poss in ("his", "her", "their", "the", "its", "my", "both")),
    (("on", "the", "spot"), ("in", "place")), (("on", "one", "spot"), ("in", "place")),
    (("over", "and", "over"), ("repeatedly",)), (("again", "and", "again"), ("repeatedly",)),
    (("time", "and", "again"), ("repeatedly",)), (("time", "after", "time"), ("repeatedly",)),
    # named exercises decomposed into their usual primitives (R23): burpee = squat + plank + jump
    (("burpee",), ("squat", ",", "plank", ",", "jump")), (("burpees",), ("squat", ",", "plank", ",", "jump")),
)


def collapse_phrases(tokens: list[str] | tuple[str, ...]) -> list[str]:
    """Apply :data:`PHRASES` (token sequences → replacement tokens), left to right."""
    out: list[str] = []
    i = 0
    while i < len(tokens):
        for src, dst in PHRASES:
            if tuple(tokens[i:i + len(src)]) == src:
                out.extend(dst)
                i += len(src)
                break
        else:
            out.append(tokens[i])
            i += 1
    return out


def tokenize(text: str) -> list[str]:
    """Lower-case words and boundary punctuation; hyphens, slashes and apostrophes split words;
    fixed phrases collapsed (:data:`PHRASES`)."""
    t = text.lower().replace("n't", " not").replace("’", "'")
    t = re.sub(r"'s\b", "", t)
    return collapse_phrases(_TOKEN_RE.findall(t))


def normalize(text: str) -> list[str]:
    """Tokens of ``text`` as lemma keys (punctuation boundaries kept as ``","``)."""
    return ["," if tok in ",;.!?:&" else lemma(tok) for tok in tokenize(text)]


# ----------------------------------------------------------------------------------------------
# clause boundaries, negation, sides
# ----------------------------------------------------------------------------------------------

#: Words that open a new clause (after lemmatisation). "as" is left out ("as if kicking a ball").
BOUNDARY_WORDS = frozenset(lemma(w) for w in (
    "then", "while", "and", "after", "before", "afterwards", "but", "until", "next", "finally",
    "also", "plus", "whilst", "meanwhile", "later", "once", "when", "subsequently",
)) | {","}
#: Multi-word boundaries collapsed into one boundary token.
BOUNDARY_PHRASES = (("follow", "by"), ("as", "well", "as"), ("at", "the", "same", "time"))
#: Boundaries that end a step of a sequence; actions across them are never merged ("A then B").
STRONG_BOUNDARIES = frozenset(lemma(w) for w in (
    "then", "after", "before", "afterwards", "next", "finally", "later", "subsequently", "follow",
)) | {","}

#: Words that order actions in time. A mime cue before one of them does not reach the action after it; a mime
#: joined to a body motion without one ("pretends to surf, holding a low crouch") is that motion's manner (R20),
#: with one ("pretends to swim, then jumps") a primitive of its own.
SEQUENCE_WORDS = STRONG_BOUNDARIES - {","}

#: Negation cues; their scope runs to the end of the clause.
NEGATION_PHRASES = tuple(tuple(lemma(w) for w in p.split()) for p in (
    "without", "not", "no", "never", "instead of", "rather than", "avoid", "refrain from", "nor",
    "no longer", "stop", "quit", "cease",
))
SIDE_WORDS = {"left": "left", "right": "right"}
_NOT_A_SIDE_AFTER = frozenset(lemma(w) for w in ("away", "now", "after", "before", "there", "here", "back"))
SIDE_WINDOW = 8  # max token distance between an action and its side word


# ----------------------------------------------------------------------------------------------
# the action table
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ActionSpec:
    """One canonical action: taxonomy level, sub-dimension loads and trigger patterns."""

    tag: str
    level: int
    loads: tuple[float, float, float, float]  # motor_planning, predictive_control, balance, contextual
    sided: bool
    patterns: tuple[str, ...]
    description: str = ""


def _spec(tag: str, level: int, loads: tuple[float, float, float, float], sided: bool,
          patterns: str, description: str = "") -> ActionSpec:
    return ActionSpec(tag, level, loads, sided, tuple(p.strip() for p in patterns.split(";") if p.strip()),
                      description)


_LOCO = "walk|stroll|amble|pace|march|stride|step|go|wander|saunter|trudge|shuffle|strut|travel"
#: Altered gaits (rule R4): their own action, never a plain walk.
_ODD = "limp|stagger|tiptoe|hobble|waddle|sneak|prowl"
_LOCO_M = _LOCO + "|move"

#: tag → spec. Levels follow the taxonomy table (Easy 1–4, Medium 5–7, Hard 8–10, Incompatible 11,
#: Infeasible 12); patterns are ``;``-separated.
ACTION_TABLE: dict[str, ActionSpec] = {s.tag: s for s in (
    # --- Easy: near-static, upper body (1)
    _spec("stand", 1, (0.05, 0.0, 0.1, 0.0), False,
          "stand; stand still; stand in place; stand idle; stand there; remain still; stay still; stay in place;"
          "keep still; be still; remain stationary; stay put; idle; do nothing; stand motionless; hold still;"
          "remain stand; stand around; stand upright; stand straight; stance; on guard;"
          "get into * stance|guard|position; t pose; strike * pose|stance|posture; take * stance|pose", "standing still (also a stance: boxing, fighting, ready)"),
    _spec("pause", 1, (0.05, 0.0, 0.1, 0.0), False, "wait; pause; stop; freeze; halt; come to a stop",
          "pausing / stopping (not a primitive, rule R22)"),
    _spec("stand_up", 1, (0.1, 0.05, 0.15, 0.0), False,
          "stand up; stand back up; get up; get back up; rise; rise up; return to stand; come back up;"
          "straighten up; return to * start|starting|original|initial|neutral|rest|resting position|pose|stance|posture;"
          "return to * start|starting|original|initial|neutral|rest; lower * arm|arms|hand|hands; put * arm|arms|hand|hands down;"
          "bring * arm|arms|hand|hands down; arm|arms|hand|hands down; get up after", "returning to the previous posture (not a primitive, rule R22)"),
    _spec("raise_arm", 1, (0.1, 0.05, 0.05, 0.0), True,
          "raise|lift|put|hold|stretch|extend|bring arm|hand|arms|hands;"
          "raise|lift|put|hold|throw|bring * arm|hand|up|overhead; hand|arm|arms up; arm|arms overhead;"
          "reach up|upward|overhead; reach for * sky|ceiling|air|star|stars; reach; reach out; raise; put * up; hold up", "raising one or both arms"),
    _spec("wave", 1, (0.1, 0.05, 0.05, 0.0), True, "wave; wave hello|goodbye|bye; wave * hand|arm", "waving"),
    _spec("clap", 1, (0.1, 0.1, 0.05, 0.0), False, "clap; applaud; clap * hand; high five", "clapping"),
    _spec("point", 1, (0.1, 0.0, 0.05, 0.0), True, "point; point * finger", "pointing"),
    _spec("gesture", 1, (0.1, 0.05, 0.05, 0.0), True,
          "gesture; move * arm|arms|hand|hands; shrug; nod; salute; scratch; drink; eat; talk; beckon; shake * hand|fist|head; flap * arm;"
          "cross * arm; arm|arms cross|fold; blow * kiss; check * wristwatch|time|phone; hug; clasp; rub; fold * arm; wipe; brush; comb; conduct; flex; stir; knock; type;"
          "tap; adjust; check * watch; answer * phone; hold * phone; swing * bat|club|racket|racquet|sword|axe|hammer|golf;"
          "play * guitar|piano|drum|drums|violin|instrument|trumpet; air guitar; mime; juggle; sweep; mop; paint;"
          "write; cheer; celebrate; roll * eye|eyes|sleeve|sleeves|dice; roll up * sleeve|sleeves; fist pump; curl; bicep curl; archery; shoot * arrow; draw * bow; pull * bowstring; thumb up; thumbs up; facepalm; cover * face|ear|ears|eye|eyes",
          "upper-body gesture"),
    _spec("look", 1, (0.05, 0.0, 0.05, 0.0), False,
          "look; look around; glance; peer; turn|rotate|move * head|neck; watch; stare", "looking around"),
    _spec("punch", 1, (0.2, 0.2, 0.1, 0.0), True, "punch; jab; uppercut; shadowbox; shadow box; spar; strike; hit; throw * punch|combination|jab|hook|uppercut|cross; box * air|bag|opponent",
          "punching"),
    _spec("stretch", 1, (0.1, 0.0, 0.1, 0.0), True,
          "stretch; warm up; arm circle; circle|rotate|roll|swing * arm|arms|shoulder|wrist|neck|hip;"
          "arm stretch; windmill * arm|arms|toe; arm|arms * like * windmill; windmill toe touch", "stretching (arms / shoulders)"),
    _spec("sway", 2, (0.15, 0.1, 0.2, 0.0), False, "sway; rock; shift * weight; weight shift; lean; wobble in place; wiggle; jiggle;"
          "shake * hip|hips|body|booty; hula hoop; push * box|crate|object|table|furniture; pull * rope|object|box",
          "swaying / leaning / weight shift in place, also pushing or pulling a load (rules R2, R18)"),
    _spec("twist", 2, (0.15, 0.1, 0.2, 0.0), False, "twist * torso|waist|upper|body|trunk|hip|hips; twist; side bend;"
          "bend * side|sideway; rotate * torso|trunk|upper body", "torso twist / side bend in place (rule R2)"),
    _spec("mime", 1, (0.1, 0.05, 0.05, 0.0), False, "",
          "a mimed structure / infeasible action while standing (rule R20; set by the rulebook, no pattern)"),
    # --- Easy: basic locomotion and bending (2–4)
    _spec("bow", 2, (0.15, 0.1, 0.2, 0.0), False,
          "bow; bend|lean * forward|over|down|backward|back; bend; curtsy; touch * toe; reach down; stoop", "bowing / bending"),
    _spec("pick_up", 2, (0.2, 0.1, 0.25, 0.0), True,
          "pick * up; pick; pick up; grab * floor|ground; lift * from * floor|ground;"
          "lift * box|weight|object|bag|dumbbell|barbell|kettlebell; deadlift", "picking something up / lifting a load (R18)"),
    _spec("throw", 1, (0.3, 0.3, 0.2, 0.0), True, "throw; toss; pitch; hurl; bowl; catch; roll * ball", "throwing"),
    _spec("step", 2, (0.15, 0.15, 0.25, 0.0), False,
          f"{_LOCO_M}|stomp|stamp in place; march in place; walk in place; step in place; mark time; step forward",
          "stepping / marching in place, one or two single steps (rules R2, R15, R17)"),
    _spec("walk", 3, (0.2, 0.2, 0.3, 0.0), False,
          f"{_LOCO}; {_LOCO_M} forward|ahead|straight|across|along|toward|away;"
          "take * step; lumber; plod; approach; cross; stomp; hike; proceed;"
          "advance; leave; exit; enter; continue forward", "walking forward (rule R3)"),
    _spec("odd_gait", 4, (0.4, 0.3, 0.45, 0.0), False,
          f"{_ODD}; {_ODD} forward|across|along|ahead|around; on tiptoe|tiptoes|toe|toes; creep forward; creep along;"
          "crouch walk; crouched walk; walk * crouch|crouched|hunched; heel to toe; heel toe; walk * like * zombie|drunk|penguin|robot|duck;"
          "zombie walk; stiff legged; limp * leg; drag * leg|foot; stumble forward|along|across|around|ahead;"
          "drunken walk|stagger", "altered gait: limp, stagger, tiptoe, sneak, zombie walk (rule R4)"),
    _spec("squat", 2, (0.3, 0.2, 0.35, 0.0), False,
          "squat; squat down; deep knee bend; bend * knee; do * squat; lower * hips; horse stance|stand|pose;"
          "horse ride|riding stance; sumo stance|squat|pose; goblet squat; wall sit", "squatting (also a squat stance)"),
    _spec("turn", 2, (0.3, 0.2, 0.35, 0.0), True,
          "turn; turn around; turn * around; rotate; pivot; about face; face the other way; turn back;"
          "turn in place; rotate in place; turn|rotate|pivot * full|complete|whole circle|turn|rotation;"
          "turn|rotate|pivot * circle|360|circles; turn|rotate|twist|pivot * to face * backward|back|behind|away|around;"
          "face backward|behind|away|the other way; face the opposite direction", "turning in place"),
    _spec("sidestep", 4, (0.3, 0.25, 0.4, 0.0), True,
          f"sidestep; side step; shuffle to the left|right|side; {_LOCO_M} * sideway|sideways|laterally; shuffle * side; side shuffle; sideway;"
          f"{_LOCO_M} * side to side; side to side; step to the left|right; step left|right; strafe; {_LOCO_M} * to the side;"
          "take * step * to the side|sideway|left|right; lateral * step|shuffle|walk; laterally; grapevine;"
          "slide * to the left|right|side; slide sideway|left|right|laterally; crossover step", "walking sideways"),
    _spec("circle", 4, (0.4, 0.3, 0.4, 0.0), True,
          f"{_LOCO}|move * circle|circles|loop|curve|arc; {_LOCO_M} around|about|round; move about; figure eight|8; zigzag; zig zag; winding|curved|curving|meandering|circular path|route|trail|road; {_LOCO}|run|jog|move|go around * table|chair|tree|pole|pillar|column|post|cone|bench|car|desk; {_LOCO} while turn;{_LOCO} while rotate;"
          f"{_LOCO} * while turn; along|in|around * curve|circle|arc|loop; circle around; circle; go round; walk round; {_LOCO} * in a curve", "walking in a circle / while turning"),
    # --- Medium (5–7)
    _spec("walk_backward", 5, (0.45, 0.45, 0.5, 0.0), False,
          f"{_LOCO_M}|back * backward|reverse|backwards; back up; step back; backward; retreat; back away; backpedal; back pedal;"
          "walk in reverse; moonwalk backward", "walking backwards"),
    _spec("lunge", 2, (0.45, 0.35, 0.55, 0.0), True, "lunge; lunge forward|down; fencing; warrior pose|stance|position|one|two|three|1|2|3; lunge pose|stance",
          "lunging (also a lunge pose)"),
    _spec("jog", 5, (0.45, 0.5, 0.5, 0.0), False,
          "jog; jog in place; run in place; trot; light run; jog slowly; run at a * jog; light jog; high knee;"
          "high knees", "jogging (also high knees)"),
    _spec("balance", 2, (0.3, 0.3, 0.6, 0.0), True,
          "stand|balance|hold on one|a|single leg|foot; stand|balance|hold|remain on * left|right|one|single leg|foot;"
          "balance; one leg stand; flamingo; raise|lift * knee;"
          "knee up; knee raise; bring|pull|lift|raise * knee * up|upward|high; lift|raise * leg; tree pose; stork stand|pose; flamingo pose|stand; arabesque; crane pose",
          "balancing on one leg (also a one-leg pose)"),
    _spec("run", 6, (0.55, 0.65, 0.6, 0.0), False,
          "run; dash; rush; race; run fast|quickly; run forward|across|around|away; charge;"
          "bolt; flee; scurry; gallop; hurry", "running"),
    _spec("sprint", 7, (0.6, 0.75, 0.65, 0.0), False,
          "sprint; full speed; top speed; full sprint; go all out; run|sprint * all out|flat out; as fast as * can|possible",
          "sprinting / running at full speed (rules R7, R16)"),
    _spec("jump", 6, (0.55, 0.7, 0.7, 0.0), False,
          "jump; jump up; jump in place; jump|hop|bounce up and down; hop; jump|hop * forward|along|across|ahead|onward; bounce; spring; jumping jack; star jump;"
          "jump|jumping|flying|jumped kick;"
          "skip; jump rope; skip rope; vertical jump; tuck jump; bunny hop; pogo; hopscotch", "jumping / hopping / skipping"),
    _spec("kick", 5, (0.55, 0.6, 0.7, 0.0), True,
          "kick; swing|fling|throw * leg|foot; high kick; roundhouse; front kick; side kick; karate kick;"
          "kick * ball; punt", "kicking, not spinning or jumping (rule R5)"),
    _spec("jump_forward", 7, (0.65, 0.75, 0.75, 0.0), False,
          "spring|bound * forward|ahead|across|far|distance|onward|along; jump * far|distance; long jump; broad jump; leap;"
          "long|broad|standing jump forward|ahead|across|onward;"
          "jump|hop|skip * backward|sideway|sideways|laterally|back; jump|hop * side to side; jump|hop to the side|left|right; jump * half turn|180|halfway;"
          "bound; jump * gap; triple jump; standing jump", "jumping forward"),
    # --- Hard (8–10)
    _spec("crouch", 2, (0.6, 0.5, 0.7, 0.0), False,
          "crouch; duck; duck under; hunch down; get low; stay low; crouch down; low crouch; squat low", "crouching low"),
    _spec("kneel", 8, (0.6, 0.45, 0.7, 0.0), True,
          "kneel; kneel down; on * knee|knees; get|go down on * knee; genuflect; drop to * knee; propose",
          "kneeling"),
    _spec("crawl", 8, (0.7, 0.5, 0.6, 0.0), False,
          "crawl; creep; on all four|fours; on hand and knee; army crawl; commando crawl; slither;"
          "drag * self; crab walk; bear crawl; on hand and foot", "crawling"),
    _spec("sit", 8, (0.55, 0.4, 0.6, 0.0), False,
          "sit on * floor|ground|mat|grass; sit down on|onto * floor|ground|mat|grass; cross legged; sit cross legged; the splits; do * splits; split;"
          "sit back on * heel|heels",
          "sitting on the floor (also the splits)"),
    _spec("lie_down", 8, (0.6, 0.4, 0.55, 0.0), False,
          "lie; lie down; lie on * back|side|ground|floor|stomach; recline; sprawl;"
          "get|stand|rise up from|off * floor|ground; fall; fall down; trip; collapse; stumble",
          "lying down / getting up from the floor / falling (rule R8)"),
    _spec("push_up", 8, (0.6, 0.4, 0.6, 0.0), False,
          "push up; pushup; plank; sit up; situp; push|sit ups; crunch; mountain climber",
          "floor exercise: push-ups, sit-ups, plank (rule R8)"),
    _spec("log_roll", 8, (0.6, 0.45, 0.55, 0.0), False,
          "roll over; log roll; roll; roll on * ground|floor|side|back; roll * side to side",
          "rolling over while lying (rule R8)"),
    _spec("spin", 9, (0.75, 0.7, 0.85, 0.0), True,
          "spin; twirl; pirouette; whirl; spin around; fast spin; spin in place;"
          "turn round and round; turn around and around; spin quickly; twirl around; pirouette * toe",
          "spinning fast (rule R9)"),
    _spec("spin_kick", 9, (0.75, 0.75, 0.85, 0.0), True,
          "spin|spinning|turning|tornado|360|spin hook kick; spinning * kick", "a spinning kick (rule R9)"),
    _spec("jump_spin", 9, (0.75, 0.8, 0.85, 0.0), False,
          "jump * 360|full turn|full spin|full rotation|full circle; 360 jump", "a jump with a full turn (rule R9)"),
    _spec("dance", 9, (0.85, 0.75, 0.8, 0.0), False,
          "dance; waltz; tango; salsa; ballet; boogie; groove; disco; hip hop; moonwalk; tap dance;"
          "cha cha; foxtrot; rumba; samba; macarena; shimmy; twerk; jive; swing dance; do * dance; dance move;"
          "floss; cha cha cha; do the worm|robot; the worm; krump; vogue; zumba; jitterbug; charleston",
          "dancing, any named dance or dance move (rule R9)"),
    _spec("breakdance", 10, (0.95, 0.85, 0.95, 0.0), False,
          "breakdance; break dance; breakdancing; headspin; head spin; spin on * head|back; windmill on * floor|back|ground;"
          "do * windmill on; breakdance windmill; bboy; b boy; power move", "breakdancing (rule R10)"),
    _spec("cartwheel", 10, (0.9, 0.8, 0.95, 0.0), True,
          "cartwheel; cart wheel; do * cartwheel; round off; roundoff; handspring; handstand; hand stand;"
          "walk|move|balance on * hand|hands; headstand; head stand; kip up; back walkover; walkover",
          "cartwheel / handstand"),
    _spec("backflip", 10, (0.95, 0.9, 0.95, 0.0), False,
          "backflip; back flip; flip; frontflip; front flip; flip backward; side flip; somersault * air;"
          "back tuck; aerial; butterfly kick; butterfly twist", "flip / aerial (butterfly kick)"),
    _spec("roll", 9, (0.8, 0.65, 0.8, 0.0), True,
          "forward roll; backward roll; back roll; front roll; roll forward|backward; somersault; backward somersault;"
          "forward|backward|front|back roll on * floor|ground|mat|grass; roll forward|backward on * floor|ground|mat|grass;"
          "forward somersault; tumble; barrel roll; dive roll; shoulder roll; do * roll",
          "rolling on the ground"),
    # --- Incompatible: external structure (11)
    _spec("stairs", 11, (0.6, 0.6, 0.7, 1.0), False,
          "stair; staircase; stairway; stairwell; step|walk|go|run|climb|jog * up|down * step|steps;"
          "up the step; down the step; up a flight; down a flight; flight of stair; escalator; ladder;"
          "climb; ascend; descend; step up onto; walk up|down * hill|slope|incline|ramp; hill; slope; incline; ramp",
          "stairs / climbing / slope"),
    _spec("platform", 11, (0.55, 0.55, 0.65, 1.0), False,
          "platform; step onto; step on top; onto * box|bench|chair|table|block|ledge|step|platform|stool;"
          "box jump; ledge; step up onto|on; step down from|off; jump onto|off; jump down from; hop onto|off", "platform"),
    _spec("obstacle", 11, (0.6, 0.65, 0.65, 1.0), False,
          "obstacle; hurdle; step|jump|hop|leap|climb * over; over * obstacle|box|hurdle|log|bar|rope|fence;"
          "vault; dodge * object",
          "obstacle"),
    _spec("beam", 11, (0.5, 0.5, 0.9, 1.0), False,
          "balance beam; beam; tightrope; tight rope; rope walk; narrow plank; walk on * rail|log|line|curb",
          "balance beam"),
    _spec("prop", 11, (0.5, 0.5, 0.5, 1.0), True,
          "chair; bench; sofa; couch; bed; doorway; push * cart|door|wall|car;"
          "pull * door|cart; swing on; ride; bike; bicycle;"
          "skateboard; scooter; pole; hold on to; lean on|against; grab * rail|railing|bar; sit; sit down; take a seat;"
          "have a seat; seat; stool; hang from|on; hang; pull ups; pullup; pullups; do * pull up|pullup|chin up; chin ups;"
          "drive; treadmill; seesaw; trampoline; row * boat|canoe|kayak; rowing machine; ride * horse; horseback; pommel horse; rocking horse; on * horse;"
          "open * door; close * door", "external structure / prop"),
    # --- Infeasible under gravity (12)
    _spec("skate", 12, (0.7, 0.6, 0.8, 1.0), False,
          "skate; ice skate; ski; surf; snowboard; figure skate; rollerblade; glide on * ice",
          "ice skating / skiing / surfing (rule R12)"),
    _spec("swim", 12, (0.8, 0.5, 0.5, 1.0), False,
          "swim; breaststroke; backstroke; butterfly stroke; front crawl; doggy paddle; dog paddle; freestyle;"
          "paddle; tread water; underwater; scuba; snorkel; dive into|in * water|pool|lake|sea|ocean|river; dive in;"
          "dive underwater; float in * water; swimming stroke; freestyle stroke|swim",
          "swimming"),
    _spec("fly", 12, (0.8, 0.5, 0.5, 1.0), False,
          "fly; flap * wing|wings; soar; levitate; float; zero gravity; weightless; weightlessness; hover;"
          "glide through * air; float * air|midair; take off into * air; superhero flight",
          "flying"),
)}


#: The table as a sequence of specs (each has ``.tag``), for callers that iterate the vocabulary.
LEXICON: tuple[ActionSpec, ...] = tuple(ACTION_TABLE.values())


@dataclass(frozen=True)
class Pattern:
    tag: str
    tokens: tuple[str, ...]  # lemma keys; "*" = gap of 0..MAX_GAP tokens
    source: str

    @property
    def weight(self) -> int:
        return sum(t != "*" for t in self.tokens)


MAX_GAP = 3


def _expand(pattern: str) -> list[tuple[str, ...]]:
    """``"walk|stroll * backward"`` → all alternatives as lemma-key tuples."""
    slots: list[list[str]] = []
    for word in pattern.split():
        if word == "*":
            slots.append(["*"])
            continue
        alts = []
        for alt in word.split("|"):
            keys = normalize(alt)
            alts.append(" ".join(keys))
        slots.append(alts)
    out = []
    for combo in itertools.product(*slots):
        toks = tuple(collapse_phrases([t for part in combo for t in part.split()]))
        if toks:
            out.append(toks)
    return out


@lru_cache(maxsize=1)
def compiled_patterns() -> tuple[Pattern, ...]:
    """All patterns of :data:`ACTION_TABLE`, heaviest (most literal tokens) first."""
    pats = {}
    for spec in ACTION_TABLE.values():
        for src in spec.patterns:
            for toks in _expand(src):
                pats.setdefault((spec.tag, toks), Pattern(spec.tag, toks, src))
    return tuple(sorted(pats.values(), key=lambda p: (-p.weight, -len(p.tokens), p.tag, p.tokens)))


#: Consecutive actions of one caption not separated by a strong boundary merge into the absorbing
#: action (one primitive): "walks up the stairs" is stairs, "raises a hand and waves" is wave,
#: "squats down and stands up" is squat.
ABSORBS: dict[str, frozenset[str]] = {k: frozenset(v.split()) for k, v in {
    "circle": "walk turn sidestep step",
    "walk_backward": "walk circle step",
    "sidestep": "walk step",
    "lunge": "walk stand_up step",
    "jog": "walk run circle sidestep walk_backward step",
    "run": "walk circle sidestep walk_backward step",
    "sprint": "walk run jog circle sidestep walk_backward step",
    "breakdance": "dance spin turn crouch lie_down roll log_roll",
    "odd_gait": "walk crouch circle step",
    "jump": "walk step",
    "jump_forward": "jump walk run sprint step",
    "kick": "balance raise_arm",
    "wave": "raise_arm",
    "clap": "raise_arm",
    "punch": "raise_arm",
    "squat": "stand_up bow",
    "pick_up": "bow",
    "crouch": "squat stand_up bow",
    "kneel": "walk stand_up crouch bow step",
    "crawl": "kneel crouch walk step",
    "sit": "walk bow step",
    "prop": "walk bow squat step",
    "lie_down": "sit walk step",
    "spin": "turn circle",
    "spin_kick": "turn spin kick",
    "jump_spin": "jump turn spin",
    "push_up": "lie_down",
    "log_roll": "lie_down",
    "sway": "sidestep",
    "twist": "turn",
    "dance": "sidestep wave raise_arm sway clap turn walk jump kick stretch gesture step",
    "cartwheel": "jump turn raise_arm walk step",
    "backflip": "jump turn roll jump_spin",
    "roll": "crouch lie_down log_roll",
    "stairs": "walk run jog balance platform step",
    "platform": "walk jump balance step",
    "obstacle": "walk balance jump jump_forward run platform step",
    "beam": "walk balance step",
    "swim": "raise_arm gesture stretch walk step",
    "fly": "gesture raise_arm jump run stretch",
}.items()}


# ----------------------------------------------------------------------------------------------
# matching
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ActionHit:
    """One recognised action in a caption."""

    tag: str  # canonical tag, e.g. "kick"
    side: str | None  # "left" / "right" for side-specific actions, else None
    clause: int  # 0-based clause index in the caption (order preserved)
    start: int  # token span [start, end) in the caption's token list
    end: int
    words: str  # the caption words that triggered it
    negated: bool = False
    count: int = 1  # repetitions stated in the caption ("three times", "a few squats"; :func:`repetitions`)
    bonus: int = 0  # path / direction modifier of a gait (rule R16): +1, capped at the group's top

    @property
    def qualified(self) -> str:
        """Tag with its side qualifier: ``kick_left``."""
        return f"{self.tag}_{self.side}" if self.side else self.tag

    @property
    def level(self) -> int:
        return modified_level(self.tag, self.bonus)


def modified_level(tag: str, bonus: int) -> int:
    """Base level of ``tag`` raised by a gait modifier (R16: at most +1, never past the top of its group)."""
    base = ACTION_TABLE[tag].level
    if not bonus or base >= 11:
        return base
    top = 4 if base <= 4 else 7 if base <= 7 else 10
    return min(base + 1, top)


def _mark_boundaries(keys: list[str]) -> list[bool]:
    """True where a token is a clause boundary (single words and multi-word boundary phrases)."""
    flags = [k in BOUNDARY_WORDS for k in keys]
    for phrase in BOUNDARY_PHRASES:
        n = len(phrase)
        for i in range(len(keys) - n + 1):
            if tuple(keys[i:i + n]) == phrase:
                for j in range(i, i + n):
                    flags[j] = True
    return flags


def clause_ids(keys: list[str]) -> list[int]:
    """Clause index per token (boundary tokens get the index of the clause they open)."""
    flags = _mark_boundaries(keys)
    out, cur, prev_boundary = [], 0, True
    for f in flags:
        if f and not prev_boundary:
            cur += 1
        out.append(cur)
        prev_boundary = f
    return out


def split_clauses(text: str) -> list[str]:
    """Caption → clause strings (boundary words removed, order preserved, empty clauses dropped)."""
    return [c for _, c in clause_texts(text)]


def _match_at(pat: tuple[str, ...], keys: list[str], bounds: list[bool], i: int) -> int | None:
    """End index if ``pat`` matches starting at ``i`` (gaps never cross a clause boundary)."""

    def rec(pi: int, ki: int) -> int | None:
        if pi == len(pat):
            return ki
        if pat[pi] == "*":
            for g in range(MAX_GAP + 1):
                if ki + g > len(keys) or any(bounds[ki:ki + g]):
                    break
                r = rec(pi + 1, ki + g)
                if r is not None:
                    return r
            return None
        if ki < len(keys) and keys[ki] == pat[pi]:
            return rec(pi + 1, ki + 1)
        return None

    return rec(0, i)


def _negation_mask(keys: list[str], cids: list[int], bounds: list[bool]) -> list[bool]:
    """True for tokens inside a negation scope (cue → end of its clause)."""
    neg = [False] * len(keys)
    for phrase in NEGATION_PHRASES:
        n = len(phrase)
        for i in range(len(keys) - n + 1):
            if tuple(keys[i:i + n]) == phrase:
                j = i + n
                while j < len(keys) and cids[j] == cids[i] and not bounds[j]:
                    neg[j] = True
                    j += 1
    return neg


def _side_for(span: tuple[int, int], keys: list[str], cids: list[int], clause: int) -> str | None:
    best: tuple[int, str] | None = None
    for j, k in enumerate(keys):
        if k in SIDE_WORDS and cids[j] == clause:
            if j + 1 < len(keys) and keys[j + 1] in _NOT_A_SIDE_AFTER:
                continue
            d = span[0] - j if j < span[0] else max(0, j - span[1] + 1)
            if d <= SIDE_WINDOW and (best is None or d < best[0]):
                best = (d, SIDE_WORDS[k])
    return best[1] if best else None


def find_actions(text: str, include_negated: bool = False) -> list[ActionHit]:
    """Recognised actions of one caption, in textual order.

    Patterns are matched longest-first without overlap; a hit whose first token lies in a negation
    scope is marked ``negated`` (and dropped unless ``include_negated``).
    """
    toks = tokenize(text)
    keys = ["," if t in ",;.!?:&" else lemma(t) for t in toks]
    bounds = _mark_boundaries(keys)
    cids = clause_ids(keys)
    neg = _negation_mask(keys, cids, bounds)
    taken = [False] * len(keys)
    hits: list[ActionHit] = []
    present = set(keys)
    for pat in compiled_patterns():
        if pat.tokens[0] not in present:
            continue
        for i in range(len(keys)):
            if keys[i] != pat.tokens[0] or taken[i] or bounds[i]:
                continue
            end = _match_at(pat.tokens, keys, bounds, i)
            if end is None or any(taken[i:end]):
                continue
            for j in range(i, end):
                taken[j] = True
            spec = ACTION_TABLE[pat.tag]
            side = _side_for((i, end), keys, cids, cids[i]) if spec.sided else None
            hits.append(ActionHit(pat.tag, side, cids[i], i, end, " ".join(toks[i:end]), neg[i]))
    hits.sort(key=lambda h: h.start)
    return hits if include_negated else [h for h in hits if not h.negated]


def _boundary_strength(keys: list[str], lo: int, hi: int) -> int:
    """0 none, 1 weak ("and", "while"), 2 strong ("then", ",") between token indices [lo, hi)."""
    flags = _mark_boundaries(keys)
    best = 0
    for j in range(lo, hi):
        if flags[j]:
            best = max(best, 2 if keys[j] in STRONG_BOUNDARIES else 1)
    return best


def _absorbs(a: str, b: str) -> bool:
    return a == b or b in ABSORBS.get(a, frozenset())


#: Gaits that absorb a knee lift of the same sentence: "marches in place lifting the knees high" is a
#: march (walk), not a one-leg balance task.
KNEE_GAITS = frozenset({"walk", "step", "jog", "run"})


def _knee_gait(gait: ActionHit, other: ActionHit) -> bool:
    return gait.tag in KNEE_GAITS and other.tag == "balance" and lemma("knee") in normalize(other.words)


def _merged(a: ActionHit, b: ActionHit) -> ActionHit | None:
    """``a`` followed by ``b`` as one primitive, or None when neither absorbs the other."""
    if a.tag == b.tag:
        if a.clause != b.clause:
            return None  # "walks, then walks again" stays two steps
        keep = a
    elif _absorbs(b.tag, a.tag):
        keep = b
    elif _absorbs(a.tag, b.tag):
        keep = a
    elif _knee_gait(a, b) or _knee_gait(b, a):
        keep = a if a.tag in KNEE_GAITS else b
    else:
        return None
    side = (keep.side or a.side or b.side) if ACTION_TABLE[keep.tag].sided else None
    other = b if keep is a else a
    bonus = max(a.bonus, b.bonus, int(keep.tag in BONUS_GAITS and other.tag in PATH_TAGS and other.tag != keep.tag))
    return ActionHit(keep.tag, side, a.clause, a.start, b.end, f"{a.words} … {b.words}", bonus=bonus)


def merge_hits(text: str, hits: list[ActionHit]) -> list[ActionHit]:
    """Primitives of one caption: consecutive hits not split by a strong boundary merge when one
    absorbs the other (:data:`ABSORBS`, or the same tag in one clause); the absorbing hit survives
    (cascading: "lifts the legs high to step over an obstacle" is one obstacle primitive)."""
    keys = normalize(text)
    out: list[ActionHit] = []
    for h in hits:
        out.append(h)
        while len(out) >= 2 and _boundary_strength(keys, out[-2].end, out[-1].start) < 2:
            m = _merged(out[-2], out[-1])
            if m is None:
                break
            out[-2:] = [m]
    return out


# ----------------------------------------------------------------------------------------------
# repetition (composition rule, paper appendix "Description aggregation": the number of components)
# ----------------------------------------------------------------------------------------------

NUMBER_WORDS: dict[str, int] = {lemma(w): n for w, n in (
    ("two", 2), ("three", 3), ("four", 4), ("five", 5), ("six", 6), ("seven", 7), ("eight", 8), ("nine", 9),
    ("ten", 10), ("dozen", 12), ("couple", 2), ("pair", 2))}
_TIME, _TWICE, _THRICE, _REPEATEDLY = lemma("time"), lemma("twice"), lemma("thrice"), lemma("repeatedly")
#: Vague quantities count as three ("several times", "a few squats", "repeatedly").
VAGUE_MANY = frozenset(lemma(w) for w in (
    "several", "multiple", "many", "few", "numerous", "countless", "series", "set", "sequence", "flurry",
    "round", "number", "bunch", "repeated", "lot", "various"))
#: Locomotion whose "back and forth" / "up and down" (the hall) is two legs.
TWO_LEG_CUES = frozenset({"backandforth", "upanddown"})
TWO_LEG_TAGS = frozenset({"walk", "jog", "run", "sprint", "sidestep", "crawl", "walk_backward", "jump", "jump_forward"})
#: Actions whose stated count is of revolutions within one action ("spins around three times" is one spin).
REVOLUTIONS = frozenset({"spin"})
#: Units of a continuous gait, never repetitions of it ("a few steps" is one walk).
GAIT_UNITS = frozenset(lemma(w) for w in ("step", "pace", "stride", "lap", "meter", "metre", "foot", "yard", "inch"))


def _quantity(keys: list[str], i: int) -> tuple[int, int] | None:
    """(count, tokens used) of a repetition quantity starting at token ``i``, else None."""
    k = keys[i]
    if k.isdigit():
        return (int(k), 1) if int(k) >= 2 else None
    if k in NUMBER_WORDS:
        return NUMBER_WORDS[k], 1
    if k == "a" and i + 1 < len(keys) and (keys[i + 1] in VAGUE_MANY or keys[i + 1] in NUMBER_WORDS):
        inner = _quantity(keys, i + 1)
        return (inner[0], inner[1] + 1) if inner else None
    if k in VAGUE_MANY:
        return 3, 1
    return None


def repetitions(text: str, hits: list[ActionHit]) -> list[int]:
    """How many times each primitive of ``hits`` is performed, as stated in the caption.

    After a primitive (same clause chain, no strong boundary in between): "twice", "N times", "several /
    a few / many / multiple times", "repeatedly", "over and over", "again and again"; "back and forth" /
    "to and fro" / "up and down" after a gait is two legs. Before it: a quantity directly in front of a
    plural action noun ("three kicks", "a few squats", "a series of pirouettes"; at most one word in
    between), never a gait unit ("a few steps" is one walk). Unstated: 1.
    """
    toks = tokenize(text)
    keys = ["," if t in ",;.!?:&" else lemma(t) for t in toks]
    bounds = _mark_boundaries(keys)
    counts = [1] * len(hits)
    covered = {j for h in hits for j in range(h.start, h.end)}

    def before(j: int) -> int | None:  # nearest primitive ending at or before token j, no strong boundary
        best = None
        for n, h in enumerate(hits):
            if h.end <= j and not any(bounds[x] and keys[x] in STRONG_BOUNDARIES for x in range(h.end, j)):
                best = n
        return best

    for j, k in enumerate(keys):
        q = _quantity(keys, j)
        if q is not None:  # before a plural action noun, also inside its hit ("does a few squats")
            after = j + q[1] + (j + q[1] < len(keys) and keys[j + q[1]] == "of")
            for t in (after, after + 1):
                n = next((n for n, h in enumerate(hits) if h.start <= t < h.end), None)
                if (n is not None and t < len(toks) and toks[t].endswith("s") and lemma(toks[t]) != toks[t]
                        and keys[t] not in GAIT_UNITS and not any(bounds[j:t])):
                    counts[n] = max(counts[n], q[0])
                    break
        if j in covered:
            continue
        n_rep: int | None = None
        if k == _TIME and j > 0:
            q = next((_quantity(keys, s) for s in range(max(0, j - 3), j) if _quantity(keys, s)), None)
            n_rep = q[0] if q else None
        elif k in (_TWICE, _THRICE):
            n_rep = 2 if k == _TWICE else 3
        elif k == _REPEATEDLY:
            n_rep = 3
        elif k in TWO_LEG_CUES:
            h = before(j)
            if h is not None and hits[h].tag in TWO_LEG_TAGS:
                counts[h] = max(counts[h], 2)
            continue
        if n_rep is not None:
            h = before(j)
            if h is not None:
                counts[h] = max(counts[h], n_rep)
    return [1 if h.tag in REVOLUTIONS else c for h, c in zip(hits, counts, strict=True)]


# ----------------------------------------------------------------------------------------------
# rulebook modifiers (docs/labels.md, rules R15-R20 of tests/data/human_captions_holdout_v2.md)
# ----------------------------------------------------------------------------------------------

#: Gaits a path or direction modifier raises by one level (R16): jog 5 -> 6, run 6 -> 7, walk backward 5 -> 6.
BONUS_GAITS = frozenset({"jog", "run", "walk_backward"})
#: Actions that, merged into a gait, are its path / direction modifier rather than a primitive of their own.
PATH_TAGS = frozenset({"circle", "sidestep", "walk_backward"})
#: Path words (R4 / R16) and direction words (sideways, backward) in a gait's clause.
PATH_WORDS = frozenset(lemma(w) for w in (
    "circle circles curve curving arc loop zigzag zig around round backandforth upanddown winding meander "
    "meandering serpentine").split())
DIRECTION_WORDS = frozenset(lemma(w) for w in "sideways sideway laterally backward reverse side".split())
_BACKWARD_WORDS = frozenset(lemma(w) for w in "backward reverse".split())
#: Gaits a turn can reverse (R16: "walks forward, turns around and walks back" is one walk with a path).
REVERSIBLE_GAITS = frozenset({"walk", "odd_gait", "jog", "run", "sprint", "walk_backward"})
#: Cues of a mimed action (R20): an 11/12 action after one of them in its clause is only a gesture.
MIME_CUES = frozenset(lemma(w) for w in "pretend mime imitate mimic simulate fake act imaginary invisible imagined".split())
_AS_IF = (lemma("as"), lemma("if")), (lemma("as"), lemma("though"))
#: "a step" / "one step" / "two steps" (R17): a step (tag ``step``, level 2) in any direction.
_FEW_STEPS = frozenset(lemma(w) for w in "a an one two single couple pair 1 2".split())
_STEP = frozenset(lemma(w) for w in ("step", "steps", "stride", "pace"))
#: Not primitives for the composition count (R22): static states (standing still, pauses) and returning to the
#: previous posture.
NOT_COUNTED = frozenset({"stand", "pause", "stand_up", "mime"})


def _as_if(keys: list[str]) -> bool:
    return any(tuple(keys[i:i + 2]) in _AS_IF for i in range(len(keys) - 1))


def _mimes(keys: list[str], hits: list[ActionHit]) -> list[ActionHit]:
    """R20 on the raw hits, before merging: a mimed 11/12 action ("pretends to swim", "marches in place as if
    climbing stairs", "flaps the arms like wings") is labelled by the body motion, so it becomes ``mime`` (level 1,
    not counted as a primitive, :data:`NOT_COUNTED`) and absorbs nothing; the body motion stays its own hit."""
    cids = clause_ids(keys)
    out: list[ActionHit] = []
    for h in hits:
        if ACTION_TABLE[h.tag].level >= 11:
            before = keys[max(0, h.start - 8):h.start]
            seq = [j for j, k in enumerate(before) if k in SEQUENCE_WORDS]
            before = before[seq[-1] + 1:] if seq else before  # never across "then": "pretends to sneeze, then climbs"
            same = [k for k, c in zip(keys[:h.start], cids[:h.start], strict=True) if c == h.clause][-6:]
            inner = keys[h.start:h.end - 1]  # a comparison inside the pattern's gap: "flap the arms like wings"
            if any(k in MIME_CUES for k in before) or _as_if(same) or _as_if(inner) or lemma("like") in inner:
                h = replace(h, tag="mime", side=None, bonus=0)
        out.append(h)
    return out


def _settle_mimes(keys: list[str], hits: list[ActionHit]) -> list[ActionHit]:
    """R20 / R13 after merging: a ``mime`` that no body motion accompanies (same clause, or a neighbouring hit
    joined without a sequence word) is itself the body motion, an upper-body gesture that counts as a primitive."""
    out = list(hits)
    for i, h in enumerate(hits):
        if h.tag != "mime":
            continue
        near = [hits[j] for j in (i - 1, i + 1) if 0 <= j < len(hits) and hits[j].tag not in NOT_COUNTED]
        if not any(n.clause == h.clause or not set(keys[min(n.end, h.end):max(n.start, h.start)]) & SEQUENCE_WORDS
                   for n in near):
            out[i] = replace(h, tag="gesture")
    return out


def _apply_rulebook(keys: list[str], hits: list[ActionHit]) -> list[ActionHit]:
    """R17 one or two steps, R16 path / direction modifiers and turn reversals, R7 / R9 jumps with turns, on
    merged hits (R20 mimes: :func:`_mimes`, before merging)."""
    cids = clause_ids(keys)
    out: list[ActionHit] = []
    for h in hits:
        # R17: one or two steps in any direction ("steps to the right once", "sidesteps twice") are a step (2)
        if h.tag in {"walk_backward", "sidestep", "circle", "walk"}:
            lo = max(0, h.start - 3)
            win = keys[lo:h.end]
            rest = keys[h.end:h.end + 6]
            rest = rest[:next((j for j, k in enumerate(rest) if k in STRONG_BOUNDARIES), len(rest))]
            once = bool({lemma("once"), lemma("twice")} & set(rest)) and any(
                k in _STEP or k == lemma("sidestep") for k in keys[h.start:h.end])
            if once or any((k in _STEP and j > 0 and win[j - 1] in _FEW_STEPS) or
                           (k in _STEP and j > 1 and win[j - 2] in _FEW_STEPS and win[j - 1] in {
                               lemma("single"), lemma("small"), lemma("big"), lemma("of")})
                           for j, k in enumerate(win)):
                out.append(replace(h, tag="step", side=None, bonus=0))
                continue
        # R16: path / direction words in a gait's clause
        clause = {k for k, c in zip(keys, cids, strict=True) if c == h.clause}
        if h.tag in ("walk", "odd_gait") and clause & PATH_WORDS:
            h = replace(h, tag="circle" if h.tag == "walk" else h.tag)
        elif h.tag in ("jog", "run") and clause & (PATH_WORDS | DIRECTION_WORDS):
            h = replace(h, bonus=1)
        elif h.tag == "walk_backward" and clause & PATH_WORDS:
            h = replace(h, bonus=1)
        out.append(h)
    # R16: a turn between two legs of the same gait reverses it (a path), it is no primitive of its own
    i = 0
    while i + 2 < len(out):
        if (out[i].tag in REVERSIBLE_GAITS and out[i + 1].tag in ("pause", "stand") and i + 3 < len(out)
                and out[i + 2].tag == "turn" and out[i].tag == out[i + 3].tag):
            out[i + 1:i + 2] = []  # "runs, stops, turns around and runs back": the stop is no primitive (R22)
        a, t, b = out[i:i + 3]
        if t.tag == "turn" and a.tag == b.tag and a.tag in REVERSIBLE_GAITS:
            tag = "circle" if a.tag == "walk" else a.tag
            bonus = 1 if tag in BONUS_GAITS else 0
            out[i:i + 3] = [ActionHit(tag, None, a.clause, a.start, b.end, f"{a.words} … {t.words} … {b.words}",
                                      bonus=max(bonus, a.bonus, b.bonus))]
            continue
        i += 1
    # R7 / R9: a jump with a half turn is 7, with a full turn 9 (not a jump + a turn)
    i = 0
    while i + 1 < len(out):
        a, t = out[i:i + 2]
        if a.tag in ("jump", "jump_forward") and t.tag in ("turn", "spin") and _boundary_strength(keys, a.end, t.start) < 2:
            tail = set(keys[t.start:min(len(keys), t.end + 4)]) | set(keys[a.end:t.start])
            if tail & {lemma(w) for w in ("half", "halfway", "180")}:
                out[i:i + 2] = [ActionHit("jump_forward", None, a.clause, a.start, t.end, f"{a.words} … {t.words}")]
                continue
            if t.tag == "spin" or tail & {lemma(w) for w in ("full", "360", "complete", "whole")}:
                out[i:i + 2] = [ActionHit("jump_spin", None, a.clause, a.start, t.end, f"{a.words} … {t.words}")]
                continue
        i += 1
    return out


def caption_primitives(text: str) -> list[ActionHit]:
    """:func:`find_actions` followed by the R20 mimes (:func:`_mimes`), :func:`merge_hits` and the rulebook
    modifiers (:func:`_apply_rulebook`),
    with :func:`repetitions` in ``count``: the caption's ordered primitive actions."""
    keys = normalize(text)
    hits = _settle_mimes(keys, _apply_rulebook(keys, merge_hits(text, _mimes(keys, find_actions(text)))))
    out = [h if c == 1 else replace(h, count=c) for h, c in zip(hits, repetitions(text, hits), strict=True)]
    # R9: several rotations ("turns around several times", "three times") are a spin, not a turn in place
    return [replace(h, tag="spin") if h.tag == "turn" and h.count >= 3 else h for h in out]


def clause_texts(text: str) -> list[tuple[int, str]]:
    """(clause index as in :attr:`ActionHit.clause`, clause text without boundary words)."""
    toks = tokenize(text)
    keys = ["," if t in ",;.!?:&" else lemma(t) for t in toks]
    flags = _mark_boundaries(keys)
    ids = clause_ids(keys)
    clauses: dict[int, list[str]] = {}
    for tok, f, c in zip(toks, flags, ids, strict=True):
        if not f:
            clauses.setdefault(c, []).append(tok)
    return [(c, " ".join(v)) for c, v in sorted(clauses.items())]
