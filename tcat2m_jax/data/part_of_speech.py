"""A small rule-based English lemmatiser and a FALLBACK part-of-speech tagger for captions.

HumanML3D caption files carry spaCy `lemma/POS` tokens, and those tags are always preferred. This
module is only the fallback for captions that have none (KIT-ML annotations, the caption-only
JSON files, users' own captions), so that action categories (`categories.py`) can still be
derived without a statistical tagger. It is deliberately simple and knows its limits:

- Tokens are lower-cased runs of letters (apostrophes kept inside words).
- Closed-class words (determiners, pronouns, prepositions, conjunctions, auxiliaries, a few
  adverbs and adjectives such as left/right/forward) come from fixed lists.
- A word is a VERB when its lemma is in `VERBS` (motion verbs plus common general verbs) and the
  context does not make it a noun: after a determiner/possessive/number, an adjective after one
  of those ("a quick walk"), or a preposition ("in place") it is a NOUN, except for `-ing` forms
  after a preposition ("before going"), base forms after infinitival "to" ("to walk"), and
  inflected forms after a particle or a bare adjective ("sits down, stands up", "turns right,
  walks away").
- Everything else: `-ly` words are ADV, the rest NOUN.
It produces tokens in the HumanML3D form `lemma/POS` (verbs and nouns lemmatised).
"""

from __future__ import annotations

import re

# Irregular verb forms -> lemma (past, participle, and a few -ing forms the suffix rules miss).
IRREGULAR_VERBS: dict[str, str] = {
    "ran": "run", "threw": "throw", "thrown": "throw", "sat": "sit", "stood": "stand",
    "fell": "fall", "fallen": "fall", "lay": "lie", "lain": "lie", "lying": "lie",
    "laid": "lay", "leapt": "leap", "swung": "swing", "spun": "spin", "caught": "catch",
    "took": "take", "taken": "take", "went": "go", "gone": "go", "did": "do", "done": "do",
    "does": "do", "got": "get", "gotten": "get", "made": "make", "held": "hold", "bent": "bend",
    "knelt": "kneel", "rose": "rise", "risen": "rise", "struck": "strike", "flung": "fling",
    "crept": "creep", "swam": "swim", "drew": "draw", "drawn": "draw", "drank": "drink",
    "drunk": "drink", "ate": "eat", "eaten": "eat", "came": "come", "shook": "shake",
    "shaken": "shake", "hit": "hit", "put": "put", "beat": "beat", "beaten": "beat",
    "fought": "fight", "strode": "stride", "stridden": "stride", "hung": "hang",
    "began": "begin", "begun": "begin", "flew": "fly", "flown": "fly", "slid": "slide",
    "dove": "dive", "kept": "keep", "brought": "bring", "sought": "seek", "saw": "see",
    "seen": "see", "gave": "give", "given": "give", "wrote": "write", "written": "write",
    "blew": "blow", "blown": "blow", "tore": "tear", "torn": "tear", "wore": "wear",
    "worn": "wear", "bore": "bear", "woke": "wake", "sped": "speed", "led": "lead",
    "felt": "feel", "found": "find", "lost": "lose", "met": "meet", "sent": "send",
    "spent": "spend", "stuck": "stick", "swept": "sweep", "taught": "teach",
    "thought": "think", "told": "tell", "understood": "understand", "wound": "wind",
    "is": "be", "are": "be", "was": "be", "were": "be", "been": "be", "being": "be",
    "am": "be", "has": "have", "had": "have", "having": "have", "dying": "die",
    "tying": "tie", "skipping": "skip", "hopping": "hop", "stepping": "step",
}

# Verbs the fallback tagger recognises (lemmas). Motion verbs first, then general ones.
VERBS: frozenset[str] = frozenset("""
    walk stroll stride march pace wander saunter amble trudge tiptoe limp shuffle step sidestep
    strut stomp stamp run jog sprint dash race jump hop leap bounce skip kick punt punch jab box
    strike hit slap throw toss pitch hurl fling lob catch wave dance waltz twirl sit seat squat
    crouch kneel lie lay recline crawl creep climb ascend descend turn rotate spin pivot twist
    bend lean bow stretch lift raise hoist lower drop pick grab grasp grip take hold carry push
    pull drag swing clap balance stumble trip stagger fall wipe wash clean scrub sweep drink eat
    play shake wiggle swim golf stir lunge cartwheel salute flap fold point reach stand rise get
    move roll fight spar tap put place set look glance peer search stop start begin continue
    keep go come return leave cross circle bend dodge duck evade block guard defend
    flex rub scratch touch pat hug embrace sway rock tilt nod gesture signal beckon mimic
    imitate pretend act perform do make use try seem appear be have give cover wave shrug
    shoot aim fire hammer chop saw dig shovel paint write draw brush comb wash pour open close
    shove tug yank slide glide skate ski surf ride row paddle pedal cycle dribble bat serve
    volley juggle lasso fish cast reel spray drive steer knock bang pound slam smash stab
    slash swipe swat spread extend straighten curl arch hunch slouch shift swap switch alternate
    repeat hesitate pause rest relax wait breathe cough sneeze stagger wobble fly flail
    flutter tremble shiver jitter warm exercise train practice stretch celebrate cheer bow
    greet talk call shout yell sing laugh cry wipe sniff smell listen watch observe check
    inspect examine count mark tie untie button zip dress undress wear remove lay flip vault
    skid fend hurdle tumble somersault land bring proceed recover clasp strum resume face
    pose dry end follow lead curve veer
    """.split())

DETERMINERS = frozenset(
    "a an the this that these those his her their its my your our one two three four five six "
    "seven eight nine ten another some each every both any several few many no".split()
)
PRONOUNS = frozenset(
    "he she it they him them we us i you me someone somebody something anyone anything "
    "everyone everything himself herself itself themselves".split()
)
PREPOSITIONS = frozenset(
    "in on at to from with without into onto over under above below across along around "
    "through toward towards behind beside between before after during by of off up down "
    "out about against upon near like while until".split()
)
CONJUNCTIONS = frozenset("and or but then so as if than when whilst".split())
AUXILIARIES = frozenset("is are was were be been being am has have had will would can could "
                        "should may might must".split())
ADJECTIVES = frozenset(
    "left right both other same small big large slow quick fast slowly forward backward "
    "backwards forwards sideways diagonal upward downward straight front back high low "
    "half full few several".split()
)
ADVERBS = frozenset("then again forward backward backwards forwards sideways back away "
                    "together around repeatedly still also just very there here once twice "
                    "quickly slowly".split())
_NOUN_CONTEXT = DETERMINERS | {"'s"}
# Prepositions that often end a phrasal verb ("sits down", "turns around").
PARTICLES = frozenset("up down around out over off away back".split())
_VOWELS = set("aeiou")


def _candidates(word: str) -> list[str]:
    """Possible lemmas of a verb form, most likely first."""
    out: list[str] = []
    if word.endswith("ies") and len(word) > 4:
        out.append(word[:-3] + "y")
    if word.endswith("ied") and len(word) > 4:
        out.append(word[:-3] + "y")
    for suffix in ("ing", "ed"):
        if word.endswith(suffix) and len(word) > len(suffix) + 1:
            stem = word[: -len(suffix)]
            out.append(stem)
            if len(stem) > 2 and stem[-1] == stem[-2] and stem[-1] not in "lsz":
                out.append(stem[:-1])  # running -> run, stepped -> step
            out.append(stem + "e")  # dancing -> dance, danced -> dance
            if len(stem) > 2 and stem[-1] == stem[-2]:
                out.append(stem[:-1])  # falling (fall is first), kneeling
    if word.endswith("es") and len(word) > 3:
        out.append(word[:-2])  # punches -> punch
    if word.endswith("s") and not word.endswith("ss") and len(word) > 2:
        out.append(word[:-1])  # walks -> walk, dances -> dance
    return out


def lemmatize_verb(word: str) -> str:
    """Lemma of an English verb form: irregulars, then suffix rules checked against `VERBS`.

    Words the rules cannot resolve to a known verb are returned unchanged (so that lemmas that
    are already lemmas, as in HumanML3D tokens, are never mangled):
    `"walks" -> "walk"`, `"ran" -> "run"`, `"jogging" -> "jog"`, `"bring" -> "bring"`.
    """
    word = word.lower()
    if word in IRREGULAR_VERBS:
        return IRREGULAR_VERBS[word]
    if word in VERBS:
        return word
    for candidate in _candidates(word):
        if candidate in VERBS:
            return candidate
    return word


# Plurals the suffix rules cannot undo (spaCy's lemmas, as HumanML3D's tokens have them).
IRREGULAR_NOUNS: dict[str, str] = {"feet": "foot", "teeth": "tooth", "men": "man",
                                   "women": "woman", "people": "person", "children": "child"}


def lemmatize_noun(word: str) -> str:
    """Singular of a plural noun: irregulars, then suffix rules (`"arms" -> "arm"`, `"boxes" ->
    "box"`, `"feet" -> "foot"`)."""
    word = word.lower()
    if word in IRREGULAR_NOUNS:
        return IRREGULAR_NOUNS[word]
    if len(word) > 4 and word.endswith("ies"):
        return word[:-3] + "y"
    if len(word) > 3 and word.endswith(("ches", "shes", "xes", "sses")):
        return word[:-2]
    if len(word) > 3 and word.endswith("s") and not word.endswith(("ss", "us", "is")):
        return word[:-1]
    return word


def is_verb_form(word: str) -> bool:
    """Whether `word` is a form of a verb the tagger knows."""
    word = word.lower()
    return word in IRREGULAR_VERBS or lemmatize_verb(word) in VERBS


_WORD = re.compile(r"[a-z]+(?:'[a-z]+)?")


def tokenize(text: str) -> list[str]:
    """Lower-cased words of a caption (punctuation and digits dropped)."""
    return _WORD.findall(text.lower())


def tag_caption(text: str) -> tuple[str, ...]:
    """FALLBACK tagger: `lemma/POS` tokens for a caption that has no POS tags.

    `tag_caption("A person walks forward.") == ("a/DET", "person/NOUN", "walk/VERB",
    "forward/ADV")`. See the module docstring for the rules and their limits.
    """
    words = tokenize(text)
    tags: list[str] = []
    prev_word = ""
    prev_tag = ""
    in_noun_phrase = False  # after a determiner, until a noun or verb ends the phrase
    for i, word in enumerate(words):
        if word in DETERMINERS:
            tag, lemma = "DET", word
        elif word in PRONOUNS or word.endswith("'s") and word[:-2] in PRONOUNS:
            tag, lemma = "PRON", word
        elif word == "to" and i + 1 < len(words) and words[i + 1] in VERBS:
            tag, lemma = "PART", word
        elif word in PREPOSITIONS:
            tag, lemma = "ADP", word
        elif word in CONJUNCTIONS:
            tag, lemma = "CCONJ", word
        elif word in AUXILIARIES:
            tag, lemma = "AUX", lemmatize_verb(word)
        elif word in ADVERBS and prev_tag not in ("DET", "ADJ"):
            tag, lemma = "ADV", word
        elif word in ADJECTIVES:
            tag, lemma = "ADJ", word
        elif is_verb_form(word) and _verb_context(word, prev_word, prev_tag, in_noun_phrase):
            tag, lemma = "VERB", lemmatize_verb(word)
        elif word.endswith("ly") and len(word) > 4:
            tag, lemma = "ADV", word
        else:
            tag, lemma = "NOUN", lemmatize_noun(word)
        tags.append(f"{lemma}/{tag}")
        if tag == "DET":
            in_noun_phrase = True
        elif tag not in ("ADJ", "ADV"):
            in_noun_phrase = False
        prev_word, prev_tag = word, tag
    return tuple(tags)


def _is_inflected(word: str) -> bool:
    """A finite-looking verb form (-s, -ed, irregular past), as in "sits down, stands up"."""
    return word in IRREGULAR_VERBS or (lemmatize_verb(word) != word
                                       and not word.endswith("ing"))


def _verb_context(word: str, prev_word: str, prev_tag: str, in_noun_phrase: bool) -> bool:
    """False where the previous words make `word` a noun ("a kick", "in place")."""
    if prev_tag == "PART":
        return True  # "to walk"
    if prev_tag == "AUX":
        return True  # "is walking", "has jumped"
    if prev_tag == "DET" or prev_word in _NOUN_CONTEXT:
        return False  # "a walk", "his kick"
    if prev_tag == "ADJ":
        # "a quick jump", "makes a left turn" vs "turns right, walks on"
        return not in_noun_phrase and _is_inflected(word)
    if prev_tag == "ADP":
        if prev_word in PARTICLES:
            return word.endswith("ing") or _is_inflected(word)  # "sits down, stands up"
        return word.endswith("ing")  # "before going" vs "in place", "a series of jumps"
    return True
