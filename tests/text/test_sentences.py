"""Long and streamed text in sentences: abbreviations, grouping, cuts, streaming."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avatar_runtime.errors import TextInputError
from avatar_runtime.text.sentences import (
    GROUP_CHARS,
    MAX_PIECE_CHARS,
    SentenceBuffer,
    split_sentences,
)


def test_split_keeps_abbreviations_and_starts_with_one_sentence():
    pieces = split_sentences("Hello Dr. Smith. How are you? I am fine! " + "It rains. " * 40)
    assert pieces[0] == "Hello Doctor Smith."
    assert pieces[1].startswith("How are you? I am fine!")
    assert all(len(p) <= GROUP_CHARS + MAX_PIECE_CHARS for p in pieces)
    assert " ".join(pieces).count("It rains.") == 40
    assert split_sentences("Just one sentence.") == ["Just one sentence."]


def test_a_run_on_sentence_is_cut_at_clauses():
    text = ", ".join(["the cat sat on the mat"] * 40) + "."
    pieces = split_sentences(text)
    assert len(pieces) > 1 and all(len(p) <= MAX_PIECE_CHARS for p in pieces)
    assert all(p.endswith((",", ".")) for p in pieces)


def test_empty_text_is_refused():
    with pytest.raises(TextInputError):
        split_sentences("   ")


def test_streaming_completes_sentences_as_they_arrive():
    b = SentenceBuffer()
    got = [b.push(t) for t in ["Hello Dr.", " Smith, it is 3.", "14 degrees.", " And you",
                               "?", " Fine"]]
    assert got == [[], [], ["Hello Doctor Smith, it is three point one four degrees."], [],
                   ["And you?"], []]
    assert b.flush() == ["Fine"] and b.flush() == []
    with pytest.raises(TextInputError, match="limit"):
        SentenceBuffer(max_chars=10).push("x" * 11)
    assert SentenceBuffer().flush() == [] and not SentenceBuffer().push("...")


@settings(max_examples=40, deadline=None)
@given(st.lists(st.sampled_from(["Hi", " there", ". ", " How", " are", " you", "? ", " I",
                                 " am", " 4.5", " ok", "! ", " "]), max_size=30),
       st.integers(1, 7))
def test_chunking_never_changes_the_words(tokens, size):
    """However text is cut into chunks, the words spoken are those of the whole text (text
    where a sentence mark is followed by a space, as written prose is: "a.b" cut after "a."
    is read as a sentence end, since the rest has not arrived)."""
    text = "".join(tokens)
    chunks = [text[i:i + size] for i in range(0, len(text), size)]
    b = SentenceBuffer()
    streamed = [s for c in chunks for s in b.push(c)] + b.flush()
    whole = SentenceBuffer()
    once = whole.push(text) + whole.flush()
    words = lambda ps: " ".join(ps).replace(".", " ").replace("?", " ").replace("!", " ").split()  # noqa: E731
    assert words(streamed) == words(once)
