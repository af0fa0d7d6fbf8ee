"""Caption lines in the HumanML3D `texts/NAME.txt` format, with a small rule-based POS tagger.

A HumanML3D caption line is ``caption#word/POS word/POS ...#start#end``. The official files
were tagged with spaCy; the evaluator only reads the word (for its GloVe vector) and the POS
class (one of 15, see `reference_facts` section 2, where the five ``*_VIP`` classes are chosen
by the evaluator from the word itself). So a tagger that emits the ten base classes

    VERB NOUN DET ADP NUM AUX PRON ADJ ADV OTHER

covers everything the evaluator consumes. As in the official files, punctuation is dropped,
words are lower-cased, and nouns and verbs are lemmatised ("walks" -> "walk", "feet" -> "foot").
Conjunctions, particles and anything unknown to the lexicon that is not obviously a noun are
tagged OTHER (the class the evaluator gives to spaCy's CCONJ/SCONJ/PART).

The lexicon is sized for motion captions ("a person walks forward and waves the left hand");
it is not a general-purpose English tagger.
"""

from __future__ import annotations

import re

POS_CLASSES = ("VERB", "NOUN", "DET", "ADP", "NUM", "AUX", "PRON", "ADJ", "ADV", "OTHER")

_DET = frozenset("a an the this that these those his her their its my your our each every some "
                 "any another no either neither".split())
_PRON = frozenset("he she it they him them someone somebody something anyone anything "
                  "everyone everything nothing himself herself themselves itself who which what "
                  "one's i you we me us".split())
_AUX = frozenset("is are was were be been being am has have had does do did can could will "
                 "would should may might must".split())
_ADP = frozenset("in on at with to from into onto over under of by for around across through "
                 "toward towards behind above below beneath between after before along against "
                 "like upon off about near beside inside outside past within without via".split())
_NUM = frozenset("zero one two three four five six seven eight nine ten eleven twelve thirteen "
                 "fourteen fifteen sixteen seventeen eighteen nineteen twenty thirty forty fifty "
                 "hundred".split())
_ADV = frozenset("forward forwards backward backwards back slowly quickly fast then again up down "
                 "away together very slightly repeatedly twice once thrice clockwise "
                 "counterclockwise anticlockwise straight sideways quite also still overhead "
                 "upward upwards downward downwards forth aside briefly gently carefully happily "
                 "angrily sadly rapidly steadily suddenly quietly normally gradually continuously "
                 "there here around out in-place abruptly energetically vigorously lightly "
                 "firmly far ahead afterwards finally next".split())
_ADJ = frozenset("left right big small large little long short quick slow other several few many "
                 "happy angry sad careful entire full whole same both high low wide narrow "
                 "hard soft light heavy tall front rear upper lower circular half "
                 "single double multiple normal steady".split())
_OTHER = frozenset("and or but while as if so because not nor than whether until though "
                   "although yet".split())
_VERBS = frozenset("""
walk run jog jump hop kick punch throw wave raise lift lower turn spin squat sit stand kneel bow
clap stretch march pick bend crawl roll dance flip get do perform move step take put swing shuffle
lean rotate stroll stumble stop start begin go come reach hold push pull shake look lie fall rise
climb balance circle sidestep strut sprint dash leap twist extend flap cross touch grab place bring
return pause continue keep repeat make rub wash tilt nod stomp skip trot wander pace face
backflip cartwheel somersault tumble slide glide sway bounce swim box fight spar block dodge duck
catch toss pivot lunge crouch straighten drop swap alternate pump shift travel head veer curve
complete end finish land launch cover wipe scratch point gesture salute applaud
""".split())
_NOUNS = frozenset("""
person man woman figure human body hand arm leg foot knee head shoulder circle step time floor
ground ball kick punch jump backflip cartwheel flip spin direction side way place object box hip
elbow wrist ankle toe waist chest back torso motion movement pose position air front rest stance
dance round lap turn degree meter metre second minute stair chair window car handrail baseball
basketball dumbbell thigh chin mouth face eye finger fist knee-high roll crawl walk run jog hop
squat bow wave clap stretch march lunge crouch somersault routine pattern path line distance
pace spot stomach platform ledge series curve speed rhythm
""".split())
_IRREGULAR_NOUNS = {"feet": "foot", "men": "man", "women": "woman", "people": "person",
                    "knees": "knee", "times": "time", "steps": "step"}
_IRREGULAR_VERBS = {
    "ran": "run", "running": "run", "sat": "sit", "sitting": "sit", "stood": "stand",
    "threw": "throw", "thrown": "throw", "took": "take", "taken": "take", "got": "get",
    "went": "go", "gone": "go", "came": "come", "did": "do", "done": "do", "held": "hold",
    "fell": "fall", "fallen": "fall", "rose": "rise", "risen": "rise", "lay": "lie",
    "lying": "lie", "made": "make", "kept": "keep", "began": "begin", "begun": "begin",
    "swung": "swing", "leapt": "leap", "knelt": "kneel", "bent": "bend", "spun": "spin",
    "caught": "catch", "brought": "bring", "does": "do", "goes": "go",
}
_MAIN_VERB_AUX = {"do": "do", "does": "do", "did": "do", "has": "have", "have": "have",
                  "had": "have"}
_WORD = re.compile(r"[a-z0-9]+(?:[-'][a-z0-9]+)*")


def _verb_lemma(word: str) -> str | None:
    """The lexicon verb that `word` inflects, or None."""
    if word in _VERBS:
        return word
    if word in _IRREGULAR_VERBS:
        return _IRREGULAR_VERBS[word]
    candidates = []
    for suffix in ("ing", "ed", "es", "s"):
        if word.endswith(suffix) and len(word) > len(suffix) + 1:
            stem = word[: -len(suffix)]
            candidates += [stem, stem + "e"]
            if len(stem) > 2 and stem[-1] == stem[-2]:
                candidates.append(stem[:-1])  # hopping -> hop, stepped -> step
            if stem.endswith("i"):
                candidates.append(stem[:-1] + "y")  # carries -> carry
    return next((c for c in candidates if c in _VERBS), None)


def _noun_lemma(word: str) -> str | None:
    """The lexicon noun that `word` is (or is a plural of), or None."""
    if word in _NOUNS:
        return word
    if word in _IRREGULAR_NOUNS:
        return _IRREGULAR_NOUNS[word]
    for suffix, repl in (("ies", "y"), ("es", ""), ("s", "")):
        if word.endswith(suffix) and word[: -len(suffix)] + repl in _NOUNS:
            return word[: -len(suffix)] + repl
    return None


def tokenize_caption(text: str) -> list[str]:
    """Lower-cased word tokens of a caption, punctuation dropped."""
    return _WORD.findall(text.lower())


def _tag_word(word: str, prev: str | None, next_word: str | None) -> tuple[str, str]:
    """(lemma, POS) of one token given the previous token's POS and the next token."""
    if word.isdigit():
        return word, "NUM"
    # "does a kick", "has a rest": a do/have form before a noun phrase is the main verb.
    if word in _MAIN_VERB_AUX and next_word in _DET:
        return _MAIN_VERB_AUX[word], "VERB"
    for lexicon, pos in ((_DET, "DET"), (_PRON, "PRON"), (_AUX, "AUX"), (_NUM, "NUM"),
                         (_OTHER, "OTHER")):
        if word in lexicon:
            return word, pos
    # "left"/"right" modify a following noun ("left hand") but are adverbs alone ("turns left").
    if word in ("left", "right"):
        if next_word is not None and _noun_lemma(next_word) is not None:
            return word, "ADJ"
        return word, "NOUN" if prev == "DET" else "ADV"
    after_det = prev in ("DET", "ADJ", "NUM")
    if word in _ADV and not after_det:
        return word, "ADV"
    verb = _verb_lemma(word)
    noun = _noun_lemma(word)
    # After a determiner, adjective, preposition or verb a word that could be either is a
    # noun ("a kick", "in place", "takes steps").
    if noun is not None and (verb is None or after_det or prev in ("ADP", "VERB")):
        return noun, "NOUN"
    if verb is not None:
        return verb, "VERB"
    if word in _ADP:
        return word, "ADP"
    if word in _ADV:
        return word, "ADV"
    if word in _ADJ:
        return word, "ADJ"
    if word.endswith("ly") and len(word) > 4:
        return word, "ADV"
    if after_det:
        return word, "NOUN"
    return word, "OTHER"


def tag_caption(text: str) -> str:
    """Tag a caption as HumanML3D's second field: ``"word/POS word/POS ..."``.

    Args:
        text: a caption in plain English, e.g. ``"A person walks forward."``.

    Returns:
        Space-separated ``lemma/POS`` pairs, POS from `POS_CLASSES`, e.g.
        ``"a/DET person/NOUN walk/VERB forward/ADV"``.

    Raises:
        ValueError: the caption holds no words.
    """
    words = tokenize_caption(text)
    if not words:
        raise ValueError(f"caption {text!r} holds no words to tag")
    pairs = []
    prev = None
    for i, word in enumerate(words):
        lemma, pos = _tag_word(word, prev, words[i + 1] if i + 1 < len(words) else None)
        pairs.append(f"{lemma}/{pos}")
        prev = pos
    return " ".join(pairs)


def caption_line(text: str, start: float = 0.0, end: float = 0.0) -> str:
    """One `texts/NAME.txt` line: ``caption#tags#start#end`` (0.0#0.0 = the whole clip).

    Raises:
        ValueError: the caption is empty or holds a '#', which would break the line's fields.
    """
    caption = " ".join(text.split())
    if "#" in caption:
        raise ValueError(f"caption {text!r} contains '#', the field separator of texts/*.txt")
    return f"{caption}#{tag_caption(caption)}#{float(start)}#{float(end)}"


_MIRROR_WORDS = {"left": "right", "right": "left", "clockwise": "counterclockwise",
                 "counterclockwise": "clockwise", "anticlockwise": "clockwise",
                 "counter-clockwise": "clockwise"}
_MIRROR_PATTERN = re.compile(r"\b(" + "|".join(sorted(_MIRROR_WORDS, key=len, reverse=True))
                             + r")\b", re.IGNORECASE)


def mirror_caption(text: str) -> str:
    """The caption of the left/right mirrored motion: swaps left/right and the turning sense,
    keeping each word's capitalisation."""
    def swap(match: re.Match) -> str:
        word = match.group(0)
        new = _MIRROR_WORDS[word.lower()]
        return new.capitalize() if word[0].isupper() else new
    return _MIRROR_PATTERN.sub(swap, text)


_COUNT_WORDS = {1: "once", 2: "twice", 3: "three times", 4: "four times", 5: "five times"}

# Three paraphrases per action label of the real mocap clips. "{n}" is the number of
# repetitions written as a count phrase; labels without it describe ongoing motion, where
# tiling a looping clip does not change what is said.
ACTION_CAPTIONS: dict[str, tuple[str, str, str]] = {
    "walk": ("a person walks forward.", "someone walks straight ahead at a normal pace.",
             "a man takes steps forward."),
    "walk forward": ("a person walks forward.", "someone walks straight ahead.",
                     "a figure walks forward at a steady pace."),
    "run": ("a person runs forward.", "someone jogs quickly straight ahead.",
            "a man runs forward fast."),
    "turn left": ("a person walks forward while turning left.",
                  "someone walks and turns to the left.",
                  "a man walks in a curve to his left."),
    "turn right": ("a person walks forward while turning right.",
                   "someone walks and turns to the right.",
                   "a man walks in a curve to his right."),
    "jump": ("a person jumps forward {n}.", "someone crouches and jumps forward {n}.",
             "a man leaps forward with both feet {n}."),
    "backflip": ("a person does a backflip {n}.", "someone jumps and flips backward {n}.",
                 "a man performs a back flip {n}."),
    "cartwheel": ("a person does a cartwheel {n}.", "someone performs a cartwheel {n}.",
                  "a man turns a cartwheel to the side {n}."),
    "crawl": ("a person crawls forward on hands and knees.",
              "someone crawls forward on the floor.",
              "a man moves forward on his hands and knees."),
    "dance": ("a person dances.", "someone dances in place, swinging the arms.",
              "a man performs a dance."),
    "get up face down": ("a person lying face down gets up.",
                         "someone pushes up from the floor and stands up.",
                         "a man lying on his stomach rises to his feet."),
    "get up face up": ("a person lying on the back gets up.",
                       "someone lying on the floor sits up and stands up.",
                       "a man gets up from lying on his back."),
    "kick": ("a person kicks.", "someone kicks forward with one leg.",
             "a man performs a kick."),
    "punch": ("a person punches.", "someone throws punches forward.",
              "a man punches with his fists."),
    "roll": ("a person does a forward roll {n}.", "someone rolls forward on the floor {n}.",
             "a man tumbles forward and stands back up {n}."),
    "spin": ("a person spins around.", "someone turns around in place.",
             "a man spins on the spot."),
    "spin kick": ("a person does a spinning kick {n}.", "someone spins and kicks {n}.",
                  "a man turns around and kicks {n}."),
    "jump forward and turn around": (
        "a person jumps forward several times and turns around.",
        "someone does a series of forward jumps and then turns around.",
        "a man hops forward with both feet repeatedly, then turns back."),
    "jump forward": ("a person jumps forward several times.",
                     "someone does a series of forward jumps.",
                     "a man hops forward with both feet repeatedly."),
    "climb up and down": ("a person climbs up onto a platform and climbs back down.",
                          "someone climbs up onto something high and then gets down.",
                          "a man steps up onto a high ledge, stands on it, and climbs down."),
}


def action_captions(action: str, repetitions: int = 1) -> list[str]:
    """Three captions for an action label of a real mocap clip.

    Args:
        action: a key of `ACTION_CAPTIONS` (e.g. "walk", "backflip").
        repetitions: how many times the action happens (a looping clip tiled n times);
            counted actions say it ("twice"), ongoing ones do not need to.

    Raises:
        KeyError: unknown action label (the message lists the known ones).
    """
    if action not in ACTION_CAPTIONS:
        raise KeyError(f"no captions for action {action!r}; known: {sorted(ACTION_CAPTIONS)}")
    if repetitions < 1:
        raise ValueError(f"repetitions must be >= 1, got {repetitions}")
    count = _COUNT_WORDS.get(repetitions, f"{repetitions} times")
    texts = []
    for template in ACTION_CAPTIONS[action]:
        text = template.replace(" {n}", "" if repetitions == 1 else f" {count}")
        texts.append(text)
    return texts
