"""Caption grammar of the built-in corpus: templates whose every word carries its lemma and POS.

Verb slots are written `<lemma>` and rendered as third person ("walks") or gerund
("walking", for layered actions: "walks forward while waving the right hand"). Every other
word is looked up in `LEXICON`, so the word/POS field comes from the grammar itself, never
from a guess; an unknown word is a bug and raises.
"""

from __future__ import annotations

import re

import numpy as np

VERBS = {  # lemma -> (third person, gerund)
    "walk": ("walks", "walking"), "jog": ("jogs", "jogging"), "run": ("runs", "running"),
    "step": ("steps", "stepping"), "take": ("takes", "taking"), "move": ("moves", "moving"),
    "turn": ("turns", "turning"), "spin": ("spins", "spinning"), "march": ("marches",
                                                                           "marching"),
    "stand": ("stands", "standing"), "jump": ("jumps", "jumping"), "hop": ("hops", "hopping"),
    "leap": ("leaps", "leaping"), "squat": ("squats", "squatting"), "sit": ("sits", "sitting"),
    "kneel": ("kneels", "kneeling"), "bow": ("bows", "bowing"), "wave": ("waves", "waving"),
    "raise": ("raises", "raising"), "lift": ("lifts", "lifting"), "clap": ("claps", "clapping"),
    "punch": ("punches", "punching"), "kick": ("kicks", "kicking"), "stretch": ("stretches",
                                                                                "stretching"),
    "pick": ("picks", "picking"), "throw": ("throws", "throwing"), "bend": ("bends", "bending"),
    "go": ("goes", "going"), "get": ("gets", "getting"), "rotate": ("rotates", "rotating"),
    "shuffle": ("shuffles", "shuffling"), "crouch": ("crouches", "crouching"),
    "remain": ("remains", "remaining"), "wait": ("waits", "waiting"), "stay": ("stays",
                                                                               "staying"),
    "do": ("does", "doing"), "make": ("makes", "making"), "hold": ("holds", "holding"),
    "reach": ("reaches", "reaching"), "toss": ("tosses", "tossing"),
    "stroll": ("strolls", "strolling"), "sprint": ("sprints", "sprinting"),
    "twirl": ("twirls", "twirling"), "back": ("backs", "backing"), "drop": ("drops",
                                                                          "dropping"),
}

LEXICON = {  # word -> (lemma, POS)
    **{w: (w, "DET") for w in "a an the his her their".split()},
    **{w: (w, "NOUN") for w in ("person man woman figure someone step circle hand arm leg foot "
                                "knee head floor ground object ball place spot time meter "
                                "degree air turn kick punch jump hop squat bow wave clap "
                                "stretch side body chair way waist direction pace guy lady "
                                "individual")
                               .split()},
    "steps": ("step", "NOUN"), "hands": ("hand", "NOUN"), "arms": ("arm", "NOUN"),
    "feet": ("foot", "NOUN"), "knees": ("knee", "NOUN"), "times": ("time", "NOUN"),
    "meters": ("meter", "NOUN"), "degrees": ("degree", "NOUN"), "punches": ("punch", "NOUN"),
    "kicks": ("kick", "NOUN"), "jumps": ("jump", "NOUN"), "hops": ("hop", "NOUN"),
    "squats": ("squat", "NOUN"), "claps": ("clap", "NOUN"),
    **{w: (w, "PRON") for w in "he she they someone something it".split()},
    **{w: (w, "ADP") for w in "in on to from with up down around over toward of at by for"
                              .split()},
    **{w: (w, "ADV") for w in ("forward backward backwards back slowly quickly fast briefly "
                               "then finally again clockwise counterclockwise sideways "
                               "twice once still overhead high normally steadily "
                               "deeply slightly briskly afterwards straight about ahead")
                              .split()},
    **{w: (w, "ADJ") for w in ("left right both high full half quick slow big deep small "
                               "steady short upright easy").split()},
    **{w: (w, "NUM") for w in "one two three four five six seven eight 45 90 135 180".split()},
    **{w: (w, "OTHER") for w in "and while before hello".split()},
    "is": ("be", "AUX"),
}

NUMBER_WORDS = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 6: "six", 7: "seven",
                8: "eight"}
SUBJECTS = ("a person", "a man", "a woman", "someone", "the person", "a figure", "a guy",
            "a lady", "the man", "the woman", "an individual")
SWAPS = {"left": "right", "right": "left", "clockwise": "counterclockwise",
         "counterclockwise": "clockwise"}


_SIDE_WORDS = re.compile(r"\b(" + "|".join(SWAPS) + r")\b", re.IGNORECASE)


def swap_sides(text: str) -> str:
    """Swap left/right and clockwise/counterclockwise words (the mirror of a caption line,
    in its text and its word/POS field alike)."""
    def swap(match: re.Match) -> str:
        word = match.group(0)
        new = SWAPS[word.lower()]
        return new.capitalize() if word[0].isupper() else new
    return _SIDE_WORDS.sub(swap, text)


def _words(template: str, form: int) -> list[tuple[str, str, str]]:
    """Template -> [(surface, lemma, POS)], verb slots in form 0 (third person) or 1 (gerund)."""
    tokens = []
    for word in template.split():
        if word.startswith("<") and word.endswith(">"):
            lemma = word[1:-1]
            if lemma not in VERBS:
                raise KeyError(f"verb {lemma!r} is not in the caption grammar's VERBS")
            tokens.append((VERBS[lemma][form], lemma, "VERB"))
            continue
        if word not in LEXICON:
            raise KeyError(f"word {word!r} is not in the caption grammar's LEXICON")
        lemma, pos = LEXICON[word]
        tokens.append((word, lemma, pos))
    return tokens


def render(tokens: list[tuple[str, str, str]]) -> tuple[str, str]:
    """Tokens -> (caption text with a full stop, HumanML3D word/POS field)."""
    text = " ".join(t[0] for t in tokens).replace(" ,", ",")
    text = text[0].upper() + text[1:] + "."
    return text, " ".join(f"{t[1]}/{t[2]}" for t in tokens if t[2] != "PUNCT")


def times_phrase(n: int) -> str:
    return {1: "once", 2: "twice"}.get(n, f"{NUMBER_WORDS[n]} times")


def _speed_adverb(speed: str, rng: np.random.Generator) -> str:
    return {"slowly": ["slowly"], "normally": ["", "steadily"],
            "quickly": ["quickly", "fast", "briskly"]}[speed][int(rng.integers(
                {"slowly": 1, "normally": 2, "quickly": 3}[speed]))]


def verb_phrases(action: str, p: dict, rng: np.random.Generator) -> list[str]:
    """Paraphrase templates (verb slots as <lemma>) of one segment with its parameters."""
    side = p.get("side", "")
    n = p.get("reps", p.get("steps", 1))
    num = NUMBER_WORDS.get(n, "")
    if action in ("walk", "jog", "run"):
        adv = _speed_adverb(p["speed"], rng)
        go = {"walk": "<walk>", "jog": "<jog>", "run": "<run>"}[action]
        out = [f"{go} forward {adv}", f"{go} {adv} forward", f"{go} straight forward {adv}"]
        out += {("walk", "slowly"): ["<stroll> forward", "<stroll> slowly forward"],
                ("run", "quickly"): ["<sprint> forward", "<sprint> straight ahead"],
                ("jog", "slowly"): ["<jog> forward at an easy pace"],
                }.get((action, p["speed"]), [])
        if n <= 4:
            noun = "step" if n == 1 else "steps"
            out += [f"<take> {num} {noun} forward" if action == "walk" else
                    f"{go} forward for {num} {noun}", f"{go} {num} {noun} forward {adv}"]
        if p.get("meters", 0) >= 1:
            m = p["meters"]
            unit = "meter" if m == 1 else "meters"
            out.append(f"{go} {adv} forward about {NUMBER_WORDS.get(m, 'eight')} {unit}")
        return [" ".join(o.split()) for o in out]
    if action == "walk_backward":
        adv = _speed_adverb(p["speed"], rng)
        out = [f"<walk> backward {adv}", f"<step> back {adv}", f"<move> backwards {adv}",
               f"<back> up {adv}"]
        if n <= 4:
            out.append(f"<take> {num} {'step' if n == 1 else 'steps'} backward")
        return [" ".join(o.split()) for o in out]
    if action == "side_step":
        d = p["direction"]
        out = [f"<step> sideways to the {d}", f"<shuffle> to the {d}", f"<move> {d} sideways"]
        if n <= 4:
            out.append(f"<take> {num} {'step' if n == 1 else 'steps'} to the {d}")
        return out
    if action == "turn":
        deg = p["angle"]
        out = [f"<turn> {side}", f"<turn> {deg} degrees to the {side}", f"<turn> to the {side}"]
        if deg == 180:
            out += [f"<turn> around to the {side}", f"<make> a half turn to the {side}"]
        elif deg == 45:
            out += [f"<turn> slightly to the {side}"]
        return out
    if action == "walk_circle":
        d = p["direction"]
        size = "full" if p["fraction"] == 1.0 else "half"
        return [f"<walk> in a {size} circle {d}", f"<walk> {d} in a {size} circle",
                f"<walk> around in a {size} circle {d}"]
    if action == "spin":
        return [f"<spin> around to the {side}", f"<turn> around quickly to the {side}",
                f"<twirl> around to the {side}",
                f"<spin> to the {side} in place", f"<make> a full turn to the {side}"]
    if action == "march":
        return ["<march> in place and <lift> the knees high", "<march> with high knees",
                "<march> in place with the knees high", "<march> in place"]
    if action == "stand":
        return ["<stand> still", "<stand> in place", "<wait> in place", "<stay> still"]
    if action == "jump":
        t = times_phrase(n)
        return [f"<jump> up {t}", f"<jump> in place {t}", f"<jump> up and down {t}"] + (
            ["<do> a jump in place", "<jump> straight up"] if n == 1 else [])
    if action == "jump_forward":
        t = times_phrase(n)
        return [f"<jump> forward {t}", f"<leap> forward {t}"] + (
            ["<do> a big jump forward", "<jump> forward with both feet"] if n == 1 else [])
    if action == "hop":
        t = times_phrase(n)
        return [f"<hop> on the {side} foot {t}", f"<hop> on the {side} leg {t}",
                f"<hop> {t} on the {side} foot", f"<stand> on the {side} leg and <hop> {t}"]
    if action == "squat":
        t = times_phrase(n)
        noun = "squat" if n == 1 else "squats"
        return [f"<squat> down {t}", f"<squat> {t}", f"<do> {num} {noun}",
                f"<crouch> down and up {t}"]
    if action == "sit_stand":
        return ["<sit> down and <stand> back up", "<sit> down then <get> back up",
                "<sit> down briefly and <stand> up again"]
    if action == "kneel":
        return [f"<kneel> down on the {side} knee", f"<kneel> on the {side} knee and <stand> up",
                f"<go> down on the {side} knee then <get> up",
                f"<drop> to the {side} knee and <get> back up"]
    if action == "bow":
        depth = "deeply" if p["deep"] else "slightly"
        t = times_phrase(n)
        return [f"<bow> {depth}", f"<bow> {t}", f"<bow> forward {depth} {t}",
                f"<bend> forward at the waist {t}"]
    if action == "wave":
        hand = "both hands" if side == "both" else f"the {side} hand"
        return [f"<wave> {hand}", f"<wave> with {hand}", f"<raise> {hand} and <wave>",
                f"<wave> {hand} in the air", f"<wave> hello with {hand}"]
    if action == "raise_arms":
        arms = "both arms" if side == "both" else f"the {side} arm"
        return [f"<raise> {arms} up", f"<lift> {arms} overhead", f"<raise> {arms} over the head"
                ] + (["<raise> the arms up high"] if side == "both" else [])
    if action == "clap":
        t = f"{num} times" if n > 2 else "twice"
        return [f"<clap> the hands {t}", f"<clap> {t}", f"<clap> with both hands {t}"]
    if action == "punch":
        noun = "punch" if n == 1 else "punches"
        return [f"<punch> with the {side} hand {times_phrase(n)}",
                f"<throw> {num} {noun} with the {side} arm",
                f"<punch> forward with the {side} hand {times_phrase(n)}"]
    if action == "kick":
        noun = "kick" if n == 1 else "kicks"
        return [f"<kick> with the {side} leg {times_phrase(n)}",
                f"<kick> forward with the {side} foot {times_phrase(n)}",
                f"<do> {num} {noun} with the {side} leg"]
    if action == "stretch":
        return ["<stretch> both arms overhead", "<stretch> the arms up high",
                "<reach> up and <stretch>"]
    if action == "pick_up":
        return ["<pick> something up from the floor", "<bend> down and <pick> up an object",
                "<reach> down to the floor and <pick> something up"]
    if action == "throw":
        return [f"<throw> a ball with the {side} hand", f"<throw> something with the {side} arm",
                f"<toss> a ball with the {side} hand"]
    raise KeyError(f"no caption templates for action {action!r}")


def _gerund(template: str) -> str:
    """Mark the verb slots of a template for the gerund form ("<walk>" -> "<<walk>>")."""
    return " ".join(f"<{w}>" if w.startswith("<") and not w.startswith("<<") else w
                    for w in template.split())


def clip_captions(segments: list[dict], rng: np.random.Generator, count: int = 3,
                  ) -> list[tuple[str, str]]:
    """`count` different captions (text, word/POS field) describing the segments in order."""
    captions: list[tuple[str, str]] = []
    for _ in range(40):
        parts = []
        for seg in segments:
            choices = verb_phrases(seg["action"], seg["params"] | seg.get("measured", {}), rng)
            vp = choices[int(rng.integers(len(choices)))]
            if seg.get("upper"):
                up = seg["upper"]
                up_choices = verb_phrases(up["action"], up["params"], rng)
                vp = f"{vp} while {_gerund(up_choices[int(rng.integers(len(up_choices)))])}"
            parts.append(vp)
        subject = SUBJECTS[int(rng.integers(len(SUBJECTS)))]
        joiners = ([" and then ", ", then ", " before "] if len(parts) == 2 else
                   [", then ", " and then "])
        sentence = parts[0]
        for i, vp in enumerate(parts[1:]):
            last = i == len(parts) - 2
            join = " and finally " if (last and len(parts) == 3) else joiners[
                int(rng.integers(len(joiners)))]
            # "before" takes a gerund: "waves before walking forward".
            sentence += join + (_gerund(vp) if join == " before " else vp)
        tokens = _render_words(f"{subject} {sentence}")
        caption = render(tokens)
        if caption not in captions:
            captions.append(caption)
        if len(captions) == count:
            break
    return captions


def _render_words(template: str) -> list[tuple[str, str, str]]:
    """Sentence template -> tokens; "<<v>>" is a gerund slot, "<v>" a third-person one, and a
    comma stays in the text only (HumanML3D's word/POS field drops punctuation)."""
    tokens = []
    for word in template.replace(",", " ,").split():
        if word == ",":
            tokens.append((",", "", "PUNCT"))
        elif word.startswith("<<"):
            tokens.extend(_words(word[1:-1], 1))
        else:
            tokens.extend(_words(word, 0))
    return tokens
