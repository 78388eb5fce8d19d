"""Action categories of clips, derived from the verbs of their captions (docs/design.md section 2).

The paper groups HumanML3D into 110 categories and KIT-ML into 52 "derived from textual
descriptions" without publishing how; this is our reproducible, inspectable rule:

1. Per caption, the verbs: the `VERB` tokens of the HumanML3D `lemma/POS` tags, or of the fallback
   tagger (`part_of_speech.tag_caption`) when a caption has no tags. Lemmas are re-lemmatised
   (`part_of_speech.lemmatize_verb`, a no-op on lemmas) and mapped to canonical actions by
   `SYNONYMS` (stroll/stride/march -> walk, jog/sprint -> run, hop/leap -> jump, ...; unlisted
   verbs are their own action). After a light verb ("does a squat", "performs a cartwheel") the
   action noun that follows is the action; "stands up" / "gets up" is `stand_up` (`_PHRASAL`),
   while "stands" alone is background. Verbs in `IGNORED_VERBS` (be, have, seem, start, ...) are no
   action; verbs in `BACKGROUND_VERBS` (stand, move, go, hold, ...) count only for a clip whose
   captions name nothing else.
2. Per clip, its actions ranked by: foreground before background, the number of its captions
   that mention the action (descending), the first mention (caption order, then word order),
   then the name. The rank is deterministic given the caption file.
3. The K most frequent top-ranked actions over all clips are kept (ties by name); a clip's
   category is its best-ranked kept action, else `other`.

Categories are written to / read from a JSON file a user can edit:
`{"version": 1, "categories": [K names..., "other"], "clips": {clip_id: name}}`; sub-clips have
ids `ID:first-stop` (`captions.clip_id`).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tcat2m_jax import fs
from tcat2m_jax.data import part_of_speech
from tcat2m_jax.data.captions import Caption, clip_id, group_by_span, read_caption_file

OTHER = "other"
CATEGORY_FILE_VERSION = 1

# canonical action -> synonyms (lemmas). Our own table, chosen for the vocabulary of HumanML3D
# and KIT-ML captions; edit with care, since it defines the categories.
_SYNONYM_TABLE: dict[str, tuple[str, ...]] = {
    "walk": ("stroll", "stride", "march", "pace", "wander", "saunter", "amble", "trudge",
             "tiptoe", "step", "sidestep", "strut", "shuffle"),
    "run": ("jog", "sprint", "dash", "race"),
    "jump": ("hop", "leap", "bounce", "vault", "hurdle"),
    "kick": ("punt",),
    "punch": ("jab", "box", "strike", "hit", "slap", "swat", "smash", "pound"),
    "throw": ("toss", "pitch", "hurl", "fling", "lob", "cast"),
    "dance": ("waltz", "twirl"),
    "sit": ("seat",),
    "squat": ("crouch",),
    "lie": ("recline",),
    "crawl": ("creep",),
    "climb": ("ascend",),
    "turn": ("rotate", "spin", "pivot", "curve", "veer"),
    "bend": ("hunch", "arch"),
    "lift": ("hoist",),
    "raise": ("extend",),
    "pick": ("grab", "grasp", "grip"),
    "push": ("shove",),
    "pull": ("tug", "yank", "drag"),
    "stumble": ("trip", "stagger", "wobble"),
    "fall": ("tumble", "collapse"),
    "wipe": ("wash", "clean", "scrub", "rub"),
    "shake": ("wiggle", "jiggle", "shiver", "tremble"),
    "fight": ("spar",),
    "stomp": ("stamp",),
    "place": ("set",),
    "look": ("glance", "peer", "search", "watch", "observe"),
    "wave": ("flail", "flap"),
    "dodge": ("duck", "evade"),
    "block": ("guard", "defend"),
    "swing": ("sway",),
    "stand_up": ("rise",),  # also "stands up", "gets up" (see _PHRASAL)
    "stretch": ("flex", "straighten"),
    "drink": ("sip",),
    "clap": ("applaud",),
    "cartwheel": (),
    "handstand": ("headstand",),
    "somersault": ("flip",),
    "lunge": (),
    "jumping_jacks": ("jumping_jack", "star_jump"),  # merged compounds (see _COMPOUNDS)
}
SYNONYMS: dict[str, str] = {
    syn: canonical for canonical, syns in _SYNONYM_TABLE.items() for syn in (canonical, *syns)
}

IGNORED_VERBS = frozenset(
    "be have do make take give get seem appear try use start begin continue keep repeat "
    "perform execute complete attempt practice pretend act mimic imitate let want need".split()
)
LIGHT_VERBS = frozenset("do perform make take give execute complete attempt practice".split())
BACKGROUND_VERBS = frozenset(
    "stand move go come return hold put place stop rest wait pause shift face remain "
    "leave bring carry".split()
)
# Nouns that name an action after a light verb ("does a squat"), beyond verbs used as nouns.
ACTION_NOUNS = frozenset(
    "cartwheel handstand headstand somersault flip squat lunge jump kick punch walk run turn "
    "spin dance bow stretch push pull jog hop leap step wave throw swing crawl salute seat "
    "jumping_jacks star_jump".split()
)
# Verb + particle -> action ("stands up" is an action, "stands" alone is background).
_PHRASAL = {("stand", "up"): "stand_up", ("get", "up"): "stand_up"}
# Two-word action names merged into one VERB token before the rules run ("jumping jacks").
# Captions in the HumanML3D format carry lemmas ("jump/VERB jack/NOUN"), hence both forms.
_COMPOUNDS = {("jumping", "jack"): "jumping_jacks", ("jumping", "jacks"): "jumping_jacks",
              ("jump", "jack"): "jumping_jacks", ("jump", "jacks"): "jumping_jacks",
              ("star", "jump"): "star_jump", ("star", "jumps"): "star_jump"}
_LIGHT_SKIP_POS = frozenset({"DET", "ADJ", "NUM", "ADV", "PRON"})


def canonical_action(lemma: str) -> str:
    """The canonical action of a verb lemma (itself when it has no synonym entry)."""
    lemma = part_of_speech.lemmatize_verb(lemma)
    return SYNONYMS.get(lemma, lemma)


def _tagged(caption: Caption) -> list[tuple[str, str]]:
    tokens = caption.tokens or part_of_speech.tag_caption(caption.text)
    out: list[tuple[str, str]] = []
    for token in tokens:
        word, _, tag = token.rpartition("/")
        word, tag = word.lower(), tag.upper()
        if out and (out[-1][0], word) in _COMPOUNDS:
            out[-1] = (_COMPOUNDS[(out[-1][0], word)], "VERB")
            continue
        out.append((word, tag))
    return out


def caption_actions(caption: Caption) -> list[str]:
    """Canonical actions of one caption in order of first mention (no duplicates)."""
    tokens = _tagged(caption)
    actions: list[str] = []
    for i, (word, tag) in enumerate(tokens):
        if tag != "VERB":
            continue
        lemma = part_of_speech.lemmatize_verb(word)
        if lemma in LIGHT_VERBS:
            # "does a squat", "performs a cartwheel": the action noun that follows.
            for next_word, next_tag in tokens[i + 1 : i + 4]:
                if next_tag in _LIGHT_SKIP_POS:
                    continue
                noun = part_of_speech.lemmatize_noun(next_word) if next_tag == "NOUN" else next_word
                if noun in ACTION_NOUNS or (next_tag == "VERB" and noun not in IGNORED_VERBS):
                    lemma = part_of_speech.lemmatize_verb(noun)
                break
        particle = tokens[i + 1][0] if i + 1 < len(tokens) else ""
        action = _PHRASAL.get((lemma, particle))
        if action is None:
            if lemma in IGNORED_VERBS:
                continue
            action = canonical_action(lemma)
        if action not in actions:
            actions.append(action)
    return actions


def rank_actions(captions: Sequence[Caption]) -> list[str]:
    """A clip's canonical actions, best first (rule 2 of the module docstring)."""
    count: Counter[str] = Counter()
    first: dict[str, tuple[int, int]] = {}
    for c, caption in enumerate(captions):
        for w, action in enumerate(caption_actions(caption)):
            count[action] += 1
            first.setdefault(action, (c, w))
    return sorted(count, key=lambda a: (a in BACKGROUND_VERBS, -count[a], first[a], a))


@dataclass(frozen=True)
class CategoryMap:
    """Category names (`other` last) and the category of each clip id."""

    names: tuple[str, ...]
    clips: Mapping[str, str] = field(repr=False)

    def __post_init__(self):
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(self.names)})

    @property
    def other_id(self) -> int:
        return self._index[OTHER]

    def id_of(self, name: str) -> int:
        if name not in self._index:
            raise KeyError(f"unknown category {name!r}; known: {list(self.names)[:10]}...")
        return self._index[name]

    def category_of(self, clip: str) -> str:
        """The clip's category; `other` for a clip the map does not list."""
        return self.clips.get(clip, OTHER)

    def histogram(self) -> dict[str, int]:
        """Clips per category, most frequent first (ties by name)."""
        counts = Counter(self.clips.values())
        return dict(sorted(((n, counts.get(n, 0)) for n in self.names),
                           key=lambda kv: (-kv[1], kv[0])))

    def to_json(self) -> dict:
        return {"version": CATEGORY_FILE_VERSION, "categories": list(self.names),
                "clips": dict(sorted(self.clips.items()))}


def derive_categories(
    clips: Mapping[str, Sequence[Caption]], *, num_categories: int
) -> CategoryMap:
    """Categories of clips from their captions (rules 1-3 of the module docstring)."""
    if not isinstance(num_categories, int | np.integer) or num_categories < 1:
        raise ValueError(f"num_categories: expected an int >= 1, got {num_categories!r}")
    ranked = {cid: rank_actions(caps) for cid, caps in clips.items()}
    top = Counter(r[0] for r in ranked.values() if r)
    top.pop(OTHER, None)
    kept = sorted(top, key=lambda a: (-top[a], a))[:num_categories]
    kept_set = set(kept)
    mapping = {}
    for cid, r in ranked.items():
        mapping[cid] = next((a for a in r if a in kept_set), OTHER)
    return CategoryMap(names=(*kept, OTHER), clips=mapping)


def _detect_fps(data_dir: Path) -> float:
    """20 fps (HumanML3D) unless `Mean.npy` has KIT-ML's 251 features (12.5 fps)."""
    mean = data_dir / "Mean.npy"
    if mean.is_file() and np.load(mean, mmap_mode="r").shape[-1] == 251:
        return 12.5
    return 20.0


def read_clip_captions(
    data_dir: str | Path, *, fps: float | None = None
) -> tuple[dict[str, list[Caption]], list]:
    """Captions of every clip and sub-clip under `data_dir/texts/` (sorted by file id).

    Returns `({clip_id: captions}, caption_errors)`.
    """
    data_dir = Path(data_dir)
    texts = data_dir / "texts"
    if not texts.is_dir():
        raise FileNotFoundError(f"data directory {data_dir}: no texts/ folder of caption files")
    fps = _detect_fps(data_dir) if fps is None else fps
    clips: dict[str, list[Caption]] = {}
    errors = []
    for path in sorted(texts.glob("*.txt")):
        captions, errs = read_caption_file(path)
        errors.extend(errs)
        for span, group in group_by_span(captions, fps).items():
            clips[clip_id(path.stem, span)] = group
    return clips, errors


def build_category_file(
    data_dir: str | Path, out_path: str | Path, *, num_categories: int, fps: float | None = None
) -> dict:
    """Derive categories from `data_dir/texts/*.txt` and write the JSON mapping to `out_path`.

    `fps` (sub-clip frame spans) defaults to 20, or 12.5 when `Mean.npy` is KIT-ML's.
    Returns a summary: clip and category counts, the top-30 histogram, caption errors.
    """
    clips, errors = read_clip_captions(data_dir, fps=fps)
    if not clips:
        raise ValueError(f"data directory {data_dir}: texts/ holds no readable captions")
    cmap = derive_categories(clips, num_categories=num_categories)
    out_path = fs.write_text(out_path, json.dumps(cmap.to_json(), indent=1) + "\n")
    hist = cmap.histogram()
    untagged = sum(1 for caps in clips.values() for c in caps if not c.tokens)
    return {
        "out": str(out_path),
        "clips": len(clips),
        "categories": len(cmap.names) - 1,
        "other": hist.get(OTHER, 0),
        "top30": {n: c for n, c in list(hist.items())[:30] if n != OTHER},
        "captions_without_pos_tags": untagged,
        "bad_caption_lines": [str(e) for e in errors],
    }


def load_category_file(path: str | Path) -> CategoryMap:
    """Read a category JSON file (as written by `build_category_file`), validating it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"category file {path}: not found")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"category file {path}: not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"category file {path}: expected a JSON object, got {type(data).__name__}")
    if data.get("version") != CATEGORY_FILE_VERSION:
        raise ValueError(f"category file {path}: field 'version': expected "
                         f"{CATEGORY_FILE_VERSION}, got {data.get('version')!r}")
    names = data.get("categories")
    if (not isinstance(names, list) or not names
            or not all(isinstance(n, str) and n for n in names)):
        raise ValueError(f"category file {path}: field 'categories': expected a non-empty list "
                         f"of non-empty strings, got {names!r}")
    duplicates = sorted(n for n, c in Counter(names).items() if c > 1)
    if duplicates:
        raise ValueError(f"category file {path}: field 'categories': duplicate names {duplicates}")
    if OTHER not in names:
        names = [*names, OTHER]
    clips = data.get("clips")
    if not isinstance(clips, dict):
        raise ValueError(f"category file {path}: field 'clips': expected an object "
                         f"{{clip_id: category}}, got {type(clips).__name__}")
    known = set(names)
    for cid, name in clips.items():
        if not isinstance(name, str) or name not in known:
            raise ValueError(f"category file {path}: clip {cid!r} has unknown category {name!r} "
                             f"(not in 'categories')")
    # `other` last, so that ids of named categories are their positions in the file.
    names = [n for n in names if n != OTHER] + [OTHER]
    return CategoryMap(names=tuple(names), clips=dict(clips))
