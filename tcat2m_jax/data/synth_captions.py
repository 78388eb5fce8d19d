"""Caption templates with POS tags for the synthetic clips, in the HumanML3D line format.

A HumanML3D caption line is `caption#word/POS word/POS ...#start#end`: the raw sentence, then its
tokens (lower case, punctuation dropped) tagged with spaCy's universal POS tags, where NOUN and
VERB tokens are written as their lemma and all other tokens as the word itself (HumanML3D's
`process_text`; e.g. `a/DET man/NOUN kick/VERB ... his/DET left/ADJ leg/NOUN`, see the real
`texts/000000.txt`), then start/end seconds (0.0 = the whole clip).

Templates are token sequences `word/TAG` with `{slot}`s filled from the clip's attributes (speed,
path, side, count, ...), so a caption says what the clip does: a mirrored clip's "left hand"
becomes "right hand" because its attributes were mirrored with its joints.
"""

from __future__ import annotations

import itertools
from collections import Counter
from typing import Any

import numpy as np

from tcat2m_jax.data.part_of_speech import lemmatize_noun, lemmatize_verb

__all__ = ["TEMPLATES", "caption_distribution", "caption_key", "caption_lines", "format_line",
           "lemma_of", "parse_tokens"]

_SUBJECTS = (
    "a/DET person/NOUN", "someone/PRON", "a/DET man/NOUN", "a/DET woman/NOUN",
    "the/DET person/NOUN", "a/DET figure/NOUN", "the/DET man/NOUN", "a/DET human/NOUN",
)
_NUMBERS = {1: "once/ADV", 2: "twice/ADV", 3: "three/NUM times/NOUN", 4: "four/NUM times/NOUN",
            5: "five/NUM times/NOUN", 6: "six/NUM times/NOUN", 7: "seven/NUM times/NOUN",
            8: "eight/NUM times/NOUN"}  # fmt: skip

_CARDINALS = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 6: "six", 7: "seven",
              8: "eight", 9: "nine", 10: "ten"}  # fmt: skip

_SPEED = {
    "slow": ("slowly/ADV", "at/ADP a/DET slow/ADJ pace/NOUN", "slowly/ADV"),
    "normal": ("", "at/ADP a/DET normal/ADJ pace/NOUN", "casually/ADV", "steadily/ADV"),
    "fast": ("quickly/ADV", "fast/ADV", "at/ADP a/DET fast/ADJ pace/NOUN", "briskly/ADV"),
}
_PATH = {
    "forward": ("forward/ADV", "straight/ADV ahead/ADV", "in/ADP a/DET straight/ADJ line/NOUN"),
    "backward": ("backward/ADV", "backwards/ADV"),
    "circle_left": ("in/ADP a/DET circle/NOUN", "in/ADP a/DET counterclockwise/ADJ circle/NOUN",
                    "around/ADV in/ADP a/DET circle/NOUN to/ADP the/DET left/NOUN"),
    "circle_right": ("in/ADP a/DET circle/NOUN", "in/ADP a/DET clockwise/ADJ circle/NOUN",
                     "around/ADV in/ADP a/DET circle/NOUN to/ADP the/DET right/NOUN"),
    "curve_left": ("forward/ADV and/CCONJ curves/VERB to/ADP the/DET left/NOUN",
                   "forward/ADV then/ADV turns/VERB left/ADV"),
    "curve_right": ("forward/ADV and/CCONJ curves/VERB to/ADP the/DET right/NOUN",
                    "forward/ADV then/ADV turns/VERB right/ADV"),
}

TEMPLATES: dict[str, tuple[str, ...]] = {
    "walk": (
        "{subj} walks/VERB {path} {speed}",
        "{subj} is/AUX walking/VERB {path} {speed}",
        "{subj} strolls/VERB {path} {speed}",
        "{subj} takes/VERB a/DET walk/NOUN {path}",
        "{subj} walks/VERB {speed} {path}",
        "{subj} steps/VERB {path} {speed}",
    ),
    "run": (
        "{subj} runs/VERB {path} {speed}",
        "{subj} is/AUX running/VERB {path}",
        "{subj} jogs/VERB {path} {speed}",
        "{subj} is/AUX jogging/VERB {speed} {path}",
        "{subj} runs/VERB {speed} {path}",
    ),
    "jump": (
        "{subj} jumps/VERB {where} {count}",
        "{subj} jumps/VERB {high} {where}",
        "{subj} hops/VERB {where} {count}",
        "{subj} bends/VERB their/DET knees/NOUN and/CCONJ jumps/VERB {where}",
        "{subj} is/AUX jumping/VERB {where}",
        "{subj} leaps/VERB {where} {count}",
    ),
    "sit_down": (
        "{subj} sits/VERB down/ADP {speed}",
        "{subj} sits/VERB down/ADP on/ADP a/DET chair/NOUN",
        "{subj} lowers/VERB themselves/PRON onto/ADP a/DET seat/NOUN {speed}",
        "{subj} takes/VERB a/DET seat/NOUN",
        "{subj} is/AUX standing/VERB and/CCONJ then/ADV sits/VERB down/ADP",
    ),
    "stand_up": (
        "{subj} stands/VERB up/ADP {speed}",
        "{subj} stands/VERB up/ADP from/ADP a/DET chair/NOUN",
        "{subj} gets/VERB up/ADP from/ADP a/DET seat/NOUN {speed}",
        "{subj} rises/VERB from/ADP a/DET sitting/VERB position/NOUN",
        "{subj} is/AUX sitting/VERB and/CCONJ then/ADV stands/VERB up/ADP",
    ),
    "wave": (
        "{subj} waves/VERB with/ADP {hand}",
        "{subj} raises/VERB {hand} and/CCONJ waves/VERB",
        "{subj} is/AUX waving/VERB {hand}",
        "{subj} waves/VERB hello/INTJ with/ADP {hand}",
        "{subj} waves/VERB {hand} in/ADP the/DET air/NOUN",
    ),
    "kick": (
        "{subj} kicks/VERB with/ADP {leg} {count}",
        "{subj} kicks/VERB {high} with/ADP {leg}",
        "{subj} does/VERB a/DET kick/NOUN with/ADP {leg}",
        "{subj} is/AUX kicking/VERB forward/ADV with/ADP {leg}",
        "{subj} lifts/VERB {leg} and/CCONJ kicks/VERB forward/ADV",
    ),
    "turn": (
        "{subj} turns/VERB {turn}",
        "{subj} turns/VERB {turn} in/ADP place/NOUN",
        "{subj} is/AUX turning/VERB {turn}",
        "{subj} rotates/VERB {turn}",
        "{subj} steps/VERB in/ADP place/NOUN and/CCONJ turns/VERB {turn}",
    ),
    "squat": (
        "{subj} squats/VERB down/ADP {count}",
        "{subj} does/VERB squats/NOUN {arms}",
        "{subj} squats/VERB {arms}",
        "{subj} is/AUX squatting/VERB {count}",
        "{subj} bends/VERB their/DET knees/NOUN and/CCONJ squats/VERB {count}",
        "{subj} crouches/VERB down/ADP and/CCONJ stands/VERB back/ADV up/ADP {count}",
    ),
    "crawl": (
        "{subj} crawls/VERB {path} on/ADP their/DET hands/NOUN and/CCONJ knees/NOUN",
        "{subj} is/AUX crawling/VERB {path} {speed}",
        "{subj} crawls/VERB on/ADP all/DET fours/NOUN {speed}",
        "{subj} crawls/VERB {speed} {path}",
        "{subj} crawls/VERB on/ADP their/DET hands/NOUN and/CCONJ knees/NOUN",
    ),
    "jumping_jacks": (
        "{subj} does/VERB jumping/VERB jacks/NOUN",
        "{subj} does/VERB {number} jumping/VERB jacks/NOUN",
        "{subj} is/AUX doing/VERB jumping/VERB jacks/NOUN",
        "{subj} jumps/VERB and/CCONJ spreads/VERB their/DET arms/NOUN and/CCONJ legs/NOUN",
        "{subj} does/VERB star/NOUN jumps/NOUN",
    ),
    "punch": (
        "{subj} punches/VERB with/ADP {hand} {count}",
        "{subj} throws/VERB punches/NOUN with/ADP {hand}",
        "{subj} is/AUX punching/VERB forward/ADV with/ADP {hand}",
        "{subj} boxes/VERB and/CCONJ punches/VERB with/ADP {hand}",
        "{subj} punches/VERB the/DET air/NOUN with/ADP {hand}",
    ),
}


def _side_phrases(side: str | None, part: str) -> tuple[str, ...]:
    plural = {"hand": "hands", "leg": "legs", "arm": "arms", "foot": "feet"}[part]
    if side == "both":
        return (f"both/DET {plural}/NOUN", f"both/DET {plural}/NOUN", f"their/DET {plural}/NOUN")
    if side not in ("left", "right"):
        return (f"their/DET {part}/NOUN",)
    return (f"their/DET {side}/ADJ {part}/NOUN", f"the/DET {side}/ADJ {part}/NOUN",
            f"their/DET {side}/ADJ {part}/NOUN")


def _slot_options(category: str, attrs: dict[str, Any]) -> dict[str, tuple[str, ...]]:
    count = int(attrs.get("count", 1))
    count_words = ("", _NUMBERS.get(count, "several/ADJ times/NOUN"))
    if count > 1:
        count_words += ("repeatedly/ADV",)
    side = attrs.get("side")
    opts: dict[str, tuple[str, ...]] = {
        "subj": _SUBJECTS,
        "speed": _SPEED.get(attrs.get("speed", "normal"), ("",)),
        "path": _PATH.get(attrs.get("path", "forward"), ("forward/ADV",)),
        "count": count_words,
        "number": (f"{_CARDINALS[count]}/NUM" if count in _CARDINALS else "several/ADJ",),
        "where": ("forward/ADV", "ahead/ADV") if attrs.get("forward") else
                 ("in/ADP place/NOUN", "up/ADP and/CCONJ down/ADP", "on/ADP the/DET spot/NOUN"),
        "high": ("high/ADV",) if attrs.get("high") else ("a/DET little/ADJ", "lightly/ADV"),
        "hand": _side_phrases(side, "hand"),
        "leg": _side_phrases(side, "leg"),
        "arms": {"forward": ("with/ADP arms/NOUN stretched/VERB forward/ADV",
                             "with/ADP their/DET arms/NOUN out/ADV in/ADP front/NOUN"),
                 "hips": ("with/ADP hands/NOUN on/ADP their/DET hips/NOUN",),
                 "down": ("",)}.get(attrs.get("arms", "down"), ("",)),
    }
    angle = int(attrs.get("angle", 180))
    direction = attrs.get("side", "left")
    opts["turn"] = {
        90: (f"to/ADP the/DET {direction}/NOUN", f"{direction}/ADV",
             f"ninety/NUM degrees/NOUN to/ADP the/DET {direction}/NOUN"),
        180: ("around/ADV", f"around/ADV to/ADP the/DET {direction}/NOUN",
              f"around/ADV over/ADP their/DET {direction}/ADJ shoulder/NOUN"),
        270: (f"three/NUM quarters/NOUN to/ADP the/DET {direction}/NOUN",),
        360: ("in/ADP a/DET full/ADJ circle/NOUN", f"all/ADV the/DET way/NOUN around/ADV to/ADP "
              f"the/DET {direction}/NOUN", "a/DET full/ADJ turn/NOUN"),
    }.get(angle, ("around/ADV",))
    return opts


def _fill(template: str, opts: dict[str, tuple[str, ...]], rng: np.random.Generator) -> list[str]:
    tokens: list[str] = []
    for piece in template.split():
        if piece.startswith("{") and piece.endswith("}"):
            choices = opts[piece[1:-1]]
            chosen = choices[int(rng.integers(len(choices)))]
            tokens.extend(chosen.split())
        else:
            tokens.append(piece)
    # Possessives and reflexives agree with the subject ("a man ... his", "a woman ... her").
    subject = tokens[1] if len(tokens) > 1 else tokens[0]
    agree = _AGREEMENT.get(subject.split("/")[0], {})
    return [agree.get(tok, tok) for tok in tokens]


_AGREEMENT = {
    "man": {"their/DET": "his/DET", "themselves/PRON": "himself/PRON"},
    "woman": {"their/DET": "her/DET", "themselves/PRON": "herself/PRON"},
}


def lemma_of(word: str, tag: str) -> str:
    """HumanML3D writes NOUN and VERB tokens as lemmas (`data/part_of_speech.py`'s rules)."""
    if tag == "VERB":
        return lemmatize_verb(word)
    return lemmatize_noun(word) if tag == "NOUN" else word


def format_line(tokens: list[str], *, period: bool = True) -> str:
    """`["walks/VERB", ...]` -> `"caption#walk/VERB ...#0.0#0.0"` (NOUN/VERB lemmatised)."""
    words, tagged = [], []
    for tok in tokens:
        word, tag = tok.rsplit("/", 1)
        words.append(word)
        lemma = lemma_of(word, tag)
        tagged.append(f"{lemma.lower()}/{tag}")
    caption = " ".join(words) + ("." if period else "")
    return f"{caption}#{' '.join(tagged)}#0.0#0.0"


def parse_tokens(line: str) -> list[tuple[str, str]]:
    """The `(word, POS)` pairs of one HumanML3D caption line."""
    parts = line.rstrip("\n").split("#")
    if len(parts) < 4:
        raise ValueError(f"caption line: expected 'caption#tokens#start#end', got {line!r}")
    return [tuple(tok.rsplit("/", 1)) for tok in parts[1].split()]


def caption_lines(rng: np.random.Generator, category: str, attributes: dict[str, Any], *,
                  num: int = 3) -> list[str]:
    """`num` distinct caption lines (different templates when possible) for one clip."""
    if category not in TEMPLATES:
        raise ValueError(f"category: expected one of {tuple(TEMPLATES)}, got {category!r}")
    templates = TEMPLATES[category]
    opts = _slot_options(category, attributes)
    order = rng.permutation(len(templates))
    lines: list[str] = []
    for i in range(num * 4):
        template = templates[order[i % len(templates)]]
        line = format_line(_fill(template, opts, rng), period=bool(rng.random() < 0.6))
        if line not in lines:
            lines.append(line)
        if len(lines) == num:
            break
    return lines


# The pronouns that agree with the subject: like the subject, independent of the clip.
_NEUTRAL = {"his": "their", "her": "their", "himself": "themselves", "herself": "themselves"}


def caption_key(line: str) -> str:
    """What of a caption line depends on its clip: its words after the subject, lower case,
    pronouns made neutral, no final period ("a man waves his hand." -> "waves their hand")."""
    words = line.split("#")[0].rstrip(".").lower().split()
    for subj in _SUBJECTS:
        head = [w.rsplit("/", 1)[0] for w in subj.split()]
        if words[: len(head)] == head:
            words = words[len(head):]
            break
    return " ".join(_NEUTRAL.get(w, w) for w in words)


def caption_distribution(category: str, attributes: dict[str, Any]) -> dict[str, float]:
    """The exact probability of each `caption_key` that one caption of a clip with these
    attributes takes: a template uniformly at random, each slot's phrase uniformly at random
    (`caption_lines`' draws, without its one-caption-per-template preference among a clip's
    lines). What an evaluator that knew everything a clip's captions depend on would rank by
    (benchmarks/caption_ceiling.py)."""
    if category not in TEMPLATES:
        raise ValueError(f"category: expected one of {tuple(TEMPLATES)}, got {category!r}")
    opts = {k: v for k, v in _slot_options(category, attributes).items() if k != "subj"}
    templates = TEMPLATES[category]
    probs: Counter = Counter()
    for template in templates:
        pieces = template.split()[1:]  # "{subj}" first in every template
        slots = [p[1:-1] for p in pieces if p.startswith("{")]
        combos = list(itertools.product(*(opts[slot] for slot in slots)))
        for combo in combos:
            chosen = iter(combo)
            tokens = " ".join(next(chosen) if p.startswith("{") else p for p in pieces).split()
            sentence = " ".join(t.rsplit("/", 1)[0] for t in tokens)
            probs[caption_key(sentence)] += 1 / (len(templates) * len(combos))
    return dict(probs)
