"""Fallback tagger, lemmatiser and action categories (`part_of_speech.py`, `categories.py`)."""

from __future__ import annotations

import json
import random

import pytest

from tcat2m_jax.cli import main as cli_main
from tcat2m_jax.data import part_of_speech
from tcat2m_jax.data.captions import Caption, read_caption_file
from tcat2m_jax.data.categories import (
    OTHER,
    SYNONYMS,
    build_category_file,
    caption_actions,
    derive_categories,
    load_category_file,
    rank_actions,
)


def _cap(text: str) -> Caption:
    return Caption(text=text, tokens=())


@pytest.mark.parametrize(
    "word, lemma",
    [("walks", "walk"), ("walking", "walk"), ("walked", "walk"), ("ran", "run"),
     ("running", "run"), ("jogs", "jog"), ("jogging", "jog"), ("dances", "dance"),
     ("dancing", "dance"), ("punches", "punch"), ("carries", "carry"), ("stepped", "step"),
     ("falling", "fall"), ("threw", "throw"), ("sat", "sit"), ("kneeling", "kneel"),
     ("walk", "walk"), ("bring", "bring"), ("lying", "lie")],
)
def test_lemmatize_verb(word, lemma):
    assert part_of_speech.lemmatize_verb(word) == lemma


def test_fallback_tagger_forms():
    assert part_of_speech.tag_caption("A person walks forward.") == (
        "a/DET", "person/NOUN", "walk/VERB", "forward/ADV")
    tags = dict(t.split("/") for t in part_of_speech.tag_caption("someone jogs in place"))
    assert tags["jog"] == "VERB" and tags["place"] == "NOUN"
    # After a determiner a verb-like word is a noun; after "to" it is a verb.
    assert "kick/NOUN" in part_of_speech.tag_caption("he does a kick")
    assert "walk/VERB" in part_of_speech.tag_caption("he starts to walk")
    # Inflected forms after a particle or a bare adjective are verbs; inside a noun phrase not.
    assert "stand/VERB" in part_of_speech.tag_caption("a person sits down stands up")
    assert "walk/VERB" in part_of_speech.tag_caption("a person turns right walks away")
    assert "turn/NOUN" in part_of_speech.tag_caption("a person makes a left turn")
    assert "jump/NOUN" in part_of_speech.tag_caption("a series of jumps")


@pytest.mark.parametrize(
    "text, action",
    [("a person walks forward", "walk"), ("someone jogs in place", "run"),
     ("a man strolls around the room", "walk"), ("a person sprints", "run"),
     ("a figure hops on one foot", "jump"), ("the person leaps over an obstacle", "jump"),
     ("a person does a squat", "squat"), ("someone performs a cartwheel", "cartwheel"),
     ("a standing person kicks with the left leg", "kick"),
     ("a person stands still and then kicks", "kick"),
     ("the man is doing jumping jacks", "jumping_jacks"), ("the person takes a seat", "sit"),
     ("someone gets up from a chair", "stand_up"), ("a person stands up", "stand_up"),
     ("a person rises from the floor", "stand_up"), ("a figure curves to the left", "turn")],
)
def test_caption_to_category(text, action):
    assert rank_actions([_cap(text)])[0] == action


def test_synonym_table_targets_are_known_verbs():
    # Every synonym must be recognisable as a verb by the fallback tagger (action nouns and
    # phrasal actions such as stand_up excepted).
    unknown = sorted(s for s in SYNONYMS if s not in part_of_speech.VERBS and s not in
                     {"cartwheel", "handstand", "headstand", "collapse", "applaud", "sip",
                      "jiggle", "stand_up", "jumping_jacks", "jumping_jack",
                      "star_jump"})
    assert unknown == []


def test_tagged_humanml3d_captions(shared_data):
    # 000000.txt: every caption describes a left-leg kick (read the file).
    captions, _ = read_caption_file(shared_data / "humanml3d" / "texts" / "000000.txt")
    assert all(c.tokens for c in captions)
    assert rank_actions(captions)[0] == "kick"


def test_rank_tie_break_and_background():
    a, b = _cap("a person walks"), _cap("a person runs")
    # Equal counts: the first mention wins, so the order of captions decides, deterministically.
    assert rank_actions([a, b]) == ["walk", "run"]
    assert rank_actions([b, a]) == ["run", "walk"]
    # More captions beat first mention.
    assert rank_actions([a, b, _cap("someone jogs")])[0] == "run"
    # Background verbs (stand) rank after any foreground action, even if more frequent.
    stand = _cap("a person stands still")
    assert rank_actions([stand, stand, _cap("a person waves")]) == ["wave", "stand"]
    assert rank_actions([stand]) == ["stand"]
    assert caption_actions(_cap("it is what it is")) == []


def test_derive_keeps_top_k_and_falls_back():
    clips = {
        "w1": [_cap("a person walks")], "w2": [_cap("a man walks")],
        "w3": [_cap("someone strides")], "r1": [_cap("a person runs")],
        "r2": [_cap("a person jogs")], "j1": [_cap("a person jumps then runs")],
        "n1": [_cap("it is what it is")],
    }
    cmap = derive_categories(clips, num_categories=2)
    assert cmap.names == ("walk", "run", OTHER)
    # j1's top action (jump) is not kept: its next-ranked kept action (run) is its category.
    assert cmap.clips == {"w1": "walk", "w2": "walk", "w3": "walk", "r1": "run", "r2": "run",
                          "j1": "run", "n1": OTHER}
    assert cmap.id_of("walk") == 0 and cmap.other_id == 2
    assert cmap.histogram() == {"walk": 3, "run": 3, OTHER: 1}
    with pytest.raises(ValueError, match="num_categories: expected an int >= 1"):
        derive_categories(clips, num_categories=0)


def test_real_captions_properties_and_determinism(shared_data):
    # 7,248 real HumanML3D captions without POS tags: the fallback tagger path.
    data = json.loads((shared_data / "captions" / "humanml3d_captions_2427.json").read_text())
    sample = data[:400]
    clips = {d["humanml_id"]: [_cap(t) for t in d["captions"]] for d in sample}
    cmap = derive_categories(clips, num_categories=110)
    assert set(cmap.clips) == set(clips)
    assert set(cmap.clips.values()) <= set(cmap.names)
    assert next(iter(cmap.histogram())) == "walk"  # the most frequent action of HumanML3D
    # A clip whose captions all name exactly one action is in that action's category.
    for cid, caps in clips.items():
        acts = {tuple(caption_actions(c)) for c in caps}
        if len(acts) == 1 and len(next(iter(acts))) == 1:
            assert cmap.clips[cid] == next(iter(acts))[0]
    # Independent of the order of the clips.
    items = list(clips.items())
    random.Random(0).shuffle(items)
    assert derive_categories(dict(items), num_categories=110) == cmap


def _write_texts(root, files: dict[str, str]):
    (root / "texts").mkdir(parents=True)
    for name, text in files.items():
        (root / "texts" / f"{name}.txt").write_text(text)


def test_build_and_load_category_file(tmp_path):
    _write_texts(tmp_path, {
        "000001": "a person walks.#a/DET person/NOUN walk/VERB#0.0#0.0\n"
                  "a man jogs.#a/DET man/NOUN jog/VERB#1.0#3.0\n",
        "000002": "a person walks forward##0.0#0.0\nnot a caption line\n",
        "000003": "a person throws a ball##0.0#0.0\n",
    })
    out = tmp_path / "cats" / "categories.json"
    summary = build_category_file(tmp_path, out, num_categories=1)
    assert summary["clips"] == 4 and summary["categories"] == 1
    assert summary["top30"] == {"walk": 2} and summary["other"] == 2
    assert summary["captions_without_pos_tags"] == 2
    assert len(summary["bad_caption_lines"]) == 1 and "000002.txt:2:" in \
        summary["bad_caption_lines"][0]
    data = json.loads(out.read_text())
    assert data["version"] == 1 and data["categories"] == ["walk", OTHER]
    assert data["clips"] == {"000001": "walk", "000001:20-60": OTHER, "000002": "walk",
                             "000003": OTHER}
    cmap = load_category_file(out)
    assert cmap.to_json() == data


def test_cli_data_categories(tmp_path, capsys):
    _write_texts(tmp_path, {"a": "a person walks##0.0#0.0\n", "b": "a person runs##0.0#0.0\n"})
    out = tmp_path / "c.json"
    assert cli_main(["data", "categories", "--data", str(tmp_path), "--out", str(out),
                     "--num-categories", "5"]) == 0
    assert json.loads(capsys.readouterr().out)["clips"] == 2
    assert load_category_file(out).clips == {"a": "walk", "b": "run"}
    assert cli_main(["data", "categories", "--data", str(tmp_path / "nope"), "--out",
                     str(out)]) == 2
    assert "no texts/ folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "expected a JSON object"),
        ('{"version": 2, "categories": ["walk"], "clips": {}}', "field 'version': expected 1"),
        ('{"version": 1, "categories": [], "clips": {}}', "field 'categories'"),
        ('{"version": 1, "categories": ["walk", "walk"], "clips": {}}', "duplicate names"),
        ('{"version": 1, "categories": ["walk"], "clips": []}', "field 'clips'"),
        ('{"version": 1, "categories": ["walk"], "clips": {"x": "swim"}}',
         "clip 'x' has unknown category 'swim'"),
    ],
)
def test_load_category_file_errors(tmp_path, content, message):
    path = tmp_path / "c.json"
    path.write_text(content)
    with pytest.raises(ValueError, match=message) as info:
        load_category_file(path)
    assert str(path) in str(info.value)


def test_load_category_file_missing_and_other_appended(tmp_path):
    with pytest.raises(FileNotFoundError, match="category file .*nope.json"):
        load_category_file(tmp_path / "nope.json")
    path = tmp_path / "c.json"
    path.write_text('{"version": 1, "categories": ["other", "kick", "walk"], '
                    '"clips": {"a": "kick", "b": "other"}}')
    cmap = load_category_file(path)
    assert cmap.names == ("kick", "walk", OTHER)
    assert cmap.category_of("a") == "kick" and cmap.category_of("unlisted") == OTHER


@pytest.mark.parametrize("text", ["a person does jumping jacks", "someone is doing jumping jacks",
                                  "a man performs star jumps"])
def test_jumping_jacks_is_its_own_action(text):
    from tcat2m_jax.data.captions import Caption
    from tcat2m_jax.data.categories import caption_actions

    actions = caption_actions(Caption(text=text, tokens=()))
    assert actions[0] == "jumping_jacks", actions
    assert "jump" not in actions
