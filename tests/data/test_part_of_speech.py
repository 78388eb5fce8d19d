"""The part-of-speech tagger's lemmas (data/part_of_speech.py), the one lemma table of the package:
user captions are tagged with it and the synthetic captions' NOUN/VERB tokens come from it."""

from __future__ import annotations

import pytest

from tcat2m_jax.data.part_of_speech import lemmatize_noun, lemmatize_verb
from tcat2m_jax.data.synth_captions import lemma_of


@pytest.mark.parametrize("word, lemma", [
    ("walks", "walk"), ("walking", "walk"), ("ran", "run"), ("jogging", "jog"),
    ("stretched", "stretch"), ("does", "do"), ("bring", "bring"), ("threw", "throw"),
])
def test_verbs(word, lemma):
    assert lemmatize_verb(word) == lemma and lemma_of(word, "VERB") == lemma


@pytest.mark.parametrize("word, lemma", [
    ("arms", "arm"), ("boxes", "box"), ("feet", "foot"), ("knees", "knee"), ("circles", "circle"),
    ("hips", "hip"), ("people", "person"), ("pace", "pace"),
])
def test_nouns(word, lemma):
    assert lemmatize_noun(word) == lemma and lemma_of(word, "NOUN") == lemma


def test_other_tags_are_kept():
    assert lemma_of("forward", "ADV") == "forward" and lemma_of("slowly", "ADV") == "slowly"
