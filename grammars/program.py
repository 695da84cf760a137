"""The action grammar as a character automaton, for decoders that constrain token by token.

Why a second form of the grammar: a decoder needs, at each step, "which characters may come next"
and "what text is forced from here" (forced text is evaluated in one batch instead of being sampled
token by token). The GBNF file stays the source of truth; tests check that every string this
automaton accepts is accepted by the GBNF, and the other way round for serialised actions.

A program is a sequence of pieces: Lit (fixed text), Num (a number in [-1, 1] with at most D
decimals), Choice (one of a few words) and Text (up to N characters of reasoning or free text). A state is
(piece index, piece state); the program accepts when the index passes the last piece.
"""
from __future__ import annotations

import re

from dataclasses import dataclass
from typing import Hashable, Sequence

__all__ = ["Lit", "Num", "Choice", "Text", "Program", "TEXT_CHARS", "PRINTABLE", "State", "clean_text"]

# printable ASCII without '"' and '\\' - the GBNF's reasoning-char class [ !#-\[\]-~]
TEXT_CHARS = frozenset(chr(c) for c in range(0x20, 0x7F)) - {'"', "\\"}
# all printable ASCII - the GBNF's preamble-char class [ -~] (text outside the JSON needs no escapes)
PRINTABLE = frozenset(chr(c) for c in range(0x20, 0x7F))


def clean_text(text: str, max_chars: int, chars: frozenset[str] = TEXT_CHARS) -> str:
    """Make free text fit a Text piece (or the preamble's `chars`): one line of printable ASCII,
    no quote or backslash inside JSON, at most `max_chars`."""
    if chars is TEXT_CHARS:
        text = text.replace('"', "'").replace("\\", "/")
    text = "".join(ch if ch in chars else " " for ch in text.replace("\n", " "))
    return re.sub(r" {2,}", " ", text).strip()[:max_chars].rstrip()


DIGITS = frozenset("0123456789")

State = tuple[int, Hashable]


@dataclass(frozen=True)
class Lit:
    text: str
    initial: Hashable = 0

    def step(self, sub: int, ch: str) -> int | None:
        return sub + 1 if sub < len(self.text) and self.text[sub] == ch else None

    def accepting(self, sub: int) -> bool:
        return sub == len(self.text)

    def next_chars(self, sub: int) -> frozenset[str]:
        return frozenset(self.text[sub]) if sub < len(self.text) else frozenset()


@dataclass(frozen=True)
class Num:
    """-?(0(.d{1,D})?|1(.0{1,D})?): states are (lead, digits after the point) with lead in
    '' (start), '-' , '0', '1'; digits None before the point, 0.. after it."""

    decimals: int = 2
    initial: Hashable = ("", None)

    def step(self, sub: tuple, ch: str) -> tuple | None:
        lead, frac = sub
        if lead == "" and ch == "-":
            return ("-", None)
        if lead in ("", "-") and ch in "01":
            return (ch, None)
        if lead in ("0", "1"):
            if frac is None:
                return (lead, 0) if ch == "." else None
            if frac < self.decimals and (ch in DIGITS if lead == "0" else ch == "0"):
                return (lead, frac + 1)
        return None

    def accepting(self, sub: tuple) -> bool:
        lead, frac = sub
        return lead in ("0", "1") and frac != 0

    def next_chars(self, sub: tuple) -> frozenset[str]:
        lead, frac = sub
        if lead == "":
            return frozenset("-01")
        if lead == "-":
            return frozenset("01")
        if frac is None:
            return frozenset(".")
        if frac < self.decimals:
            return DIGITS if lead == "0" else frozenset("0")
        return frozenset()


@dataclass(frozen=True)
class Choice:
    options: tuple[str, ...]
    initial: Hashable = ""

    def step(self, sub: str, ch: str) -> str | None:
        nxt = sub + ch
        return nxt if any(o.startswith(nxt) for o in self.options) else None

    def accepting(self, sub: str) -> bool:
        return sub in self.options

    def next_chars(self, sub: str) -> frozenset[str]:
        return frozenset(o[len(sub)] for o in self.options if o.startswith(sub) and len(o) > len(sub))


@dataclass(frozen=True)
class Text:
    max_chars: int
    initial: Hashable = 0
    chars: frozenset[str] = TEXT_CHARS

    def step(self, sub: int, ch: str) -> int | None:
        return sub + 1 if sub < self.max_chars and ch in self.chars else None

    def accepting(self, sub: int) -> bool:
        return True

    def next_chars(self, sub: int) -> frozenset[str]:
        return self.chars if sub < self.max_chars else frozenset()


Piece = Lit | Num | Choice | Text


class Program:
    """A character automaton over a sequence of pieces (see the module docstring)."""

    def __init__(self, pieces: Sequence[Piece]) -> None:
        self.pieces = tuple(pieces)
        self.initial: State = self._normalise((0, self.pieces[0].initial))

    def _normalise(self, state: State) -> State:
        # A finished literal has one way on: step over it, so equal states get equal keys.
        k, sub = state
        while k < len(self.pieces) and isinstance(self.pieces[k], Lit) and self.pieces[k].accepting(sub):
            k += 1
            sub = self.pieces[k].initial if k < len(self.pieces) else None
        return (k, sub)

    def is_final(self, state: State) -> bool:
        return state[0] >= len(self.pieces)

    def step(self, state: State, ch: str) -> State | None:
        """The state after one more character, or None where the grammar forbids it."""
        k, sub = state
        while k < len(self.pieces):
            piece = self.pieces[k]
            nxt = piece.step(sub, ch)
            if nxt is not None:
                return self._normalise((k, nxt))
            if not piece.accepting(sub):
                return None
            k += 1
            sub = self.pieces[k].initial if k < len(self.pieces) else None
        return None

    def walk(self, state: State | None, text: str) -> State | None:
        for ch in text:
            if state is None:
                return None
            state = self.step(state, ch)
        return state

    def next_chars(self, state: State) -> frozenset[str]:
        """Every character the grammar allows next (empty at the end)."""
        k, sub = state
        out: set[str] = set()
        while k < len(self.pieces):
            piece = self.pieces[k]
            out |= piece.next_chars(sub)
            if not piece.accepting(sub):
                break
            k += 1
            sub = self.pieces[k].initial if k < len(self.pieces) else None
        return frozenset(out)

    def forced(self, state: State) -> str:
        """The text that must come next, up to the next real choice (empty if there is one now)."""
        out = []
        while not self.is_final(state):
            chars = self.next_chars(state)
            if len(chars) != 1:
                break
            (ch,) = chars
            out.append(ch)
            state = self.step(state, ch)  # type: ignore[assignment]
        return "".join(out)

    def accepts(self, text: str) -> bool:
        state = self.walk(self.initial, text)
        return state is not None and self.is_final(state)
