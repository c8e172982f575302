"""Long and streamed text in sentences, so speech can start at the first one.

``split_sentences`` cuts text into pieces a TTS engine speaks one at a time: after each ``.``,
``?``, ``!`` or ``...`` of the *normalized* text (where "Dr." has become "Doctor", so an
abbreviation never ends a sentence), with the first piece one sentence (the time to first frame
depends on it alone) and later ones grouped up to ``GROUP_CHARS``; a sentence longer than
``MAX_PIECE_CHARS`` is cut again at ``;``, ``:`` or ``,``, and at a space as a last resort.

``SentenceBuffer`` does the same for text that arrives in chunks (an LLM's tokens): ``push``
returns the sentences completed so far (a chunk that ends in a sentence mark completes one at
once, unless a digit is before the mark), ``flush`` the rest at the end.
"""

from __future__ import annotations

from avatar_runtime.text.normalize import DEFAULT_MAX_CHARS, normalize_text

MAX_TEXT_CHARS = 20_000
"""Longest text of one utterance (normalized), spoken sentence by sentence: about 20 minutes."""
GROUP_CHARS = 240
"""Later pieces hold whole sentences up to about this many characters."""
MAX_PIECE_CHARS = 400
"""A piece longer than this is cut at a clause mark or a space."""
_ENDS = (". ", "? ", "! ")
_CLAUSES = ("; ", ": ", ", ")


def _sentences(normalized: str) -> list[str]:
    out, start = [], 0
    i = 0
    while i < len(normalized) - 1:
        if normalized[i:i + 2] in _ENDS:
            out.append(normalized[start:i + 1].strip())
            start = i + 2
        i += 1
    tail = normalized[start:].strip()
    if tail:
        out.append(tail)
    return [s for s in out if s]


def _cut(piece: str) -> list[str]:
    """``piece`` in parts of at most ``MAX_PIECE_CHARS``, cut at the last clause mark (else
    space) before the limit."""
    out = []
    while len(piece) > MAX_PIECE_CHARS:
        window = piece[:MAX_PIECE_CHARS]
        at = max(window.rfind(mark) for mark in _CLAUSES)
        at = at + 1 if at > 0 else window.rfind(" ")
        if at <= 0:
            at = MAX_PIECE_CHARS
        out.append(piece[:at].strip())
        piece = piece[at:].strip()
    return [*out, piece] if piece else out


def split_sentences(text: str, *, max_chars: int = DEFAULT_MAX_CHARS) -> list[str]:
    """Normalized ``text`` in pieces to speak one after another (module docstring).

    Raises:
        TextInputError: empty, unspeakable or over-long text (``normalize_text``).
    """
    pieces = [p for s in _sentences(normalize_text(text, max_chars=max_chars)) for p in _cut(s)]
    if len(pieces) <= 1:
        return pieces
    out = [pieces[0]]
    group = ""
    for p in pieces[1:]:
        if group and len(group) + 1 + len(p) > GROUP_CHARS:
            out.append(group)
            group = p
        else:
            group = f"{group} {p}" if group else p
    if group:
        out.append(group)
    return out


def _ends_sentence(head: str, max_chars: int) -> bool:
    from avatar_runtime.errors import TextInputError

    try:
        return normalize_text(head.strip(), max_chars=max_chars)[-1] in ".?!"
    except TextInputError:  # nothing speakable yet
        return False


class SentenceBuffer:
    """Text chunks in, complete sentences out (module docstring).

    Args:
        max_chars: the cap on the whole text, counted as it arrives (raw characters).
    """

    def __init__(self, *, max_chars: int = MAX_TEXT_CHARS) -> None:
        self.max_chars = max_chars
        self.pending = ""
        self.total = 0

    def push(self, chunk: str) -> list[str]:
        """Add ``chunk``; return the normalized sentences it completed (maybe none).

        Raises:
            TextInputError: the text so far passes ``max_chars``.
        """
        from avatar_runtime.errors import TextInputError

        self.total += len(chunk)
        if self.total > self.max_chars:
            raise TextInputError(f"the streamed text passes the limit of {self.max_chars} "
                                 "characters")
        self.pending += chunk
        # the last sentence end followed by a space, where normalization keeps the mark (so
        # not "Dr. " or "e.g. ")
        cut = -1
        p = self.pending.rstrip()
        for i in range(len(p) - 1, -1, -1):
            # a mark before a space ends a sentence; so does one at the very end, unless a
            # digit is before it ("3." may be "3.14" still arriving)
            at_end = i == len(p) - 1
            if p[i] in ".?!" and (at_end and not (i and p[i - 1].isdigit())
                                  or not at_end and p[i + 1].isspace()):
                if _ends_sentence(self.pending[:i + 1], self.max_chars):
                    cut = i + 1
                    break
        if cut < 0:
            return []
        done, self.pending = self.pending[:cut], self.pending[cut:]
        return [p for s in _sentences(normalize_text(done, max_chars=self.max_chars))
                for p in _cut(s)]

    def flush(self) -> list[str]:
        """The rest of the text as sentences (an empty or unspeakable rest gives none)."""
        from avatar_runtime.errors import TextInputError

        rest, self.pending = self.pending.strip(), ""
        if not rest:
            return []
        try:
            normalized = normalize_text(rest, max_chars=self.max_chars)
        except TextInputError:
            return []  # only punctuation or spaces were left
        return [p for s in _sentences(normalized) for p in _cut(s)]
