"""Token masks for an action grammar over one model's vocabulary.

Why not llama.cpp's GBNF sampler: it re-checks the whole vocabulary against the grammar stacks at
every token (~25 ms/token here, more than the model's own step for a 135M model). Our grammars
are small automata (grammars.program), so the allowed token ids of each automaton state are
computed once, cached, and each step costs an argmax over a few dozen logits.
Tokens are kept only if their text is ASCII (the grammars' whole alphabet).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from grammars.program import Program, State, Text

__all__ = ["TokenConstraint", "greedy_tokenize"]


class TokenConstraint:
    """Allowed token ids per automaton state, for one program and one vocabulary."""

    def __init__(self, program: Program, texts: Sequence[str | None]) -> None:
        self.program = program
        self.texts = texts
        by_first: dict[str, list[int]] = {}
        for i, t in enumerate(texts):
            if t:
                by_first.setdefault(t[0], []).append(i)
        self._by_first = {c: np.array(ids, dtype=np.int64) for c, ids in by_first.items()}
        self._allowed: dict[State, np.ndarray] = {}
        self._next: dict[tuple[State, int], State | None] = {}
        self._covering: dict[tuple[State, str], np.ndarray] = {}
        self._text_allowed: dict[tuple[int, int], np.ndarray] = {}
        self._text_tables: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}

    def _text_table(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For Text piece k: ids of pure-text tokens and their lengths; ids of tokens that end the
        text (text prefix, then a valid start of what follows) and their prefix lengths."""
        if k not in self._text_tables:
            after = (k + 1, self.program.pieces[k + 1].initial) if k + 1 < len(self.program.pieces) else None
            chars = self.program.pieces[k].chars
            pure, pure_len, exits, exit_len = [], [], [], []
            for i, t in enumerate(self.texts):
                if not t:
                    continue
                j = 0
                while j < len(t) and t[j] in chars:
                    j += 1
                if j == len(t):
                    pure.append(i)
                    pure_len.append(j)
                elif after is not None and self.program.walk(after, t[j:]) is not None:
                    exits.append(i)
                    exit_len.append(j)
            self._text_tables[k] = (np.array(pure, dtype=np.int64), np.array(pure_len), np.array(exits, dtype=np.int64),
                                    np.array(exit_len))
        return self._text_tables[k]

    def allowed(self, state: State) -> np.ndarray:
        """Token ids that keep the reply inside the grammar from `state` (never empty before the end)."""
        hit = self._allowed.get(state)
        if hit is not None:
            return hit
        k, sub = state
        piece = self.program.pieces[k] if k < len(self.program.pieces) else None
        if isinstance(piece, Text):
            # Every position with room for the longest token allows the same tokens: they share one
            # array, so a long line costs no more memory than a short one (one array per position
            # was 1.1 MB each on Gemma's 262k vocabulary: 257 of them, about 290 MB computed, for a
            # 256-character line, which ran Gemma out of its 2 GiB).
            pure, pure_len, exits, exit_len = self._text_table(k)
            longest = max(int(pure_len.max(initial=0)), int(exit_len.max(initial=0)))
            room = min(piece.max_chars - sub, longest)
            ids = self._text_allowed.get((k, room))
            if ids is None:
                ids = self._text_allowed[(k, room)] = np.concatenate([pure[pure_len <= room], exits[exit_len <= room]])
        else:
            cands = [self._by_first[c] for c in self.program.next_chars(state) if c in self._by_first]
            ids_list = [int(i) for arr in cands for i in arr if self.program.walk(state, self.texts[int(i)]) is not None]
            ids = np.array(sorted(ids_list), dtype=np.int64)
        if len(ids) == 0 and not self.program.is_final(state):
            raise RuntimeError(f"no token of this vocabulary continues the grammar at state {state}")
        self._allowed[state] = ids
        return ids

    def covering(self, state: State, prefix: str) -> np.ndarray:
        """Allowed token ids from `state` whose text starts with `prefix` (token healing: the
        choice that replaces a forced run's last token may extend it, never split it)."""
        key = (state, prefix)
        hit = self._covering.get(key)
        if hit is None:
            hit = self._covering[key] = np.array(
                [i for i in self.allowed(state) if (self.texts[int(i)] or "").startswith(prefix)], dtype=np.int64)
        return hit

    def advance(self, state: State, token: int) -> State:
        key = (state, token)
        if key not in self._next:
            self._next[key] = self.program.walk(state, self.texts[token] or "\x00")
        nxt = self._next[key]
        if nxt is None:
            raise ValueError(f"token {token} ({self.texts[token]!r}) is not allowed at {state}")
        return nxt


def greedy_tokenize(text: str, lookup: dict[str, int], max_len: int = 24) -> list[int]:
    """Longest-match tokens spelling exactly `text` (fallback when the tokenizer adds a space)."""
    out, i = [], 0
    while i < len(text):
        for j in range(min(len(text), i + max_len), i, -1):
            tok = lookup.get(text[i:j])
            if tok is not None:
                out.append(tok)
                i = j
                break
        else:
            raise ValueError(f"no token spells {text[i]!r}")
    return out
