"""Exemplar phrases per canonical action (nearest-neighbour fallback of the offline labeler).

A clause the lexicon misses is embedded with MiniLM and assigned the action of its most similar
exemplar when the cosine similarity clears the labeler's threshold. Exemplars are short, subject-free
descriptions of each taxonomy action (paper appendix "Neuro-Control Difficulty Taxonomy").
"""

from __future__ import annotations

EXEMPLARS: dict[str, tuple[str, ...]] = {
    "stand": ("stands still without moving", "remains motionless in place", "stays completely still"),
    "stand_up": ("gets back up to standing", "returns to an upright position"),
    "raise_arm": ("raises both arms above the head", "lifts one hand up into the air", "holds the arms up high"),
    "wave": ("waves a hand in greeting", "waves goodbye", "greets someone by waving"),
    "clap": ("claps both hands together", "applauds enthusiastically"),
    "point": ("points a finger at something", "indicates a direction with the hand"),
    "gesture": ("makes a hand gesture while talking", "shrugs the shoulders", "drinks from a cup",
                "scratches the head", "mimes using a tool with both hands", "plays a musical instrument",
                "swings a bat or a racket", "talks on the phone", "brushes their teeth", "eats a snack",
                "cleans a window with one hand", "types on a keyboard"),
    "look": ("looks around the room", "glances over the shoulder"),
    "punch": ("punches the air with the fist", "throws jabs like a boxer"),
    "stretch": ("stretches the arms and shoulders", "warms up with arm circles"),
    "sway": ("sways gently from side to side", "rocks back and forth on the spot"),
    "bow": ("bends over at the waist", "bows politely", "leans the torso forward"),
    "pick_up": ("picks an object up from the floor", "reaches down to grab something"),
    "throw": ("throws a ball overhand", "tosses an object away"),
    "walk": ("walks forward at a normal pace", "takes a few steps ahead", "strolls along casually",
             "walks across the room"),
    "squat": ("squats down and comes back up", "does a deep knee bend"),
    "turn": ("turns around to face the other way", "rotates the body in place"),
    "sidestep": ("steps sideways to the side", "moves laterally with side steps"),
    "circle": ("walks around in a circle", "walks along a curved path"),
    "walk_backward": ("walks backwards", "steps back in reverse"),
    "lunge": ("does a forward lunge", "steps into a deep lunge"),
    "jog": ("jogs at an easy pace", "runs slowly"),
    "balance": ("balances on one leg", "stands on one foot"),
    "run": ("runs fast", "sprints ahead", "dashes across the field"),
    "jump": ("jumps up and down", "hops in place", "does jumping jacks"),
    "kick": ("kicks with one leg", "kicks a ball", "does a high kick"),
    "jump_forward": ("leaps forward", "does a long jump", "jumps ahead as far as possible"),
    "crouch": ("crouches down low", "ducks down"),
    "kneel": ("kneels on the floor", "goes down on one knee"),
    "crawl": ("crawls on hands and knees", "crawls on the floor"),
    "sit": ("sits down on the ground", "sits cross-legged on the floor"),
    "lie_down": ("lies down on the floor", "does push-ups on the ground", "falls to the ground"),
    "spin": ("spins around quickly", "twirls in place", "does a pirouette"),
    "dance": ("dances to music", "performs a dance routine", "grooves to the beat", "does a ballet routine"),
    "cartwheel": ("does a cartwheel", "performs a handstand"),
    "backflip": ("does a backflip", "performs a somersault in the air"),
    "roll": ("rolls on the ground", "does a forward roll"),
    "stairs": ("climbs up a staircase", "walks down the stairs", "climbs a ladder"),
    "platform": ("steps up onto a platform", "jumps onto a box"),
    "obstacle": ("steps over an obstacle", "jumps over a hurdle"),
    "beam": ("walks along a balance beam", "walks on a tightrope"),
    "prop": ("sits on a chair", "pushes a heavy cart", "rides a bicycle"),
    "swim": ("swims through the water", "does the breaststroke", "paddles in the water"),
    "fly": ("flies through the air like a bird", "soars in the sky"),
}
