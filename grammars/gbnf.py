"""A small reader for the GBNF subset our grammar files use, independent of llama.cpp.

Why: the tests need a matcher for "does the grammar accept this string?" that is not the code that
generated the string, and the hf backend needs the same grammar as a regular expression for outlines.
Supported: rules `name ::= ...` (may span lines), `#` comments, "literals" with escapes, [classes]
with ranges and ^, ( groups ), `|`, and the repetitions ? * + {m} {m,} {m,n}. Recursion is allowed
by the matcher but not by `to_regex` (our action grammars are regular).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache
from typing import Union

__all__ = ["Grammar", "GbnfError", "parse", "Lit", "Cls", "Ref", "Seq", "Alt", "Rep"]


class GbnfError(ValueError):
    """The grammar text is not GBNF we understand."""


@dataclass(frozen=True)
class Lit:
    text: str


@dataclass(frozen=True)
class Cls:
    ranges: tuple[tuple[str, str], ...]
    negated: bool = False

    def contains(self, ch: str) -> bool:
        inside = any(lo <= ch <= hi for lo, hi in self.ranges)
        return inside != self.negated


@dataclass(frozen=True)
class Ref:
    name: str


@dataclass(frozen=True)
class Seq:
    items: tuple["Node", ...]


@dataclass(frozen=True)
class Alt:
    options: tuple["Node", ...]


@dataclass(frozen=True)
class Rep:
    node: "Node"
    min: int
    max: int | None


Node = Union[Lit, Cls, Ref, Seq, Alt, Rep]

_ESCAPES = {"n": "\n", "t": "\t", "r": "\r", '"': '"', "\\": "\\", "[": "[", "]": "]", "-": "-", "^": "^"}
_RULE_START = re.compile(r"^([A-Za-z][A-Za-z0-9-]*)\s*::=", re.M)


class _Reader:
    def __init__(self, text: str) -> None:
        self.s = text
        self.i = 0

    def error(self, msg: str) -> GbnfError:
        line = self.s.count("\n", 0, self.i) + 1
        return GbnfError(f"GBNF line {line}: {msg}")

    def skip(self) -> None:
        while self.i < len(self.s):
            c = self.s[self.i]
            if c in " \t\r\n":
                self.i += 1
            elif c == "#":
                while self.i < len(self.s) and self.s[self.i] != "\n":
                    self.i += 1
            else:
                return

    def char(self, quote: str) -> str:
        c = self.s[self.i]
        if c != "\\":
            self.i += 1
            return c
        e = self.s[self.i + 1]
        if e == "x":
            self.i += 4
            return chr(int(self.s[self.i - 2:self.i], 16))
        if e == "u":
            self.i += 6
            return chr(int(self.s[self.i - 4:self.i], 16))
        if e not in _ESCAPES:
            raise self.error(f"unknown escape \\{e}")
        self.i += 2
        return _ESCAPES[e]

    def alternatives(self, stop: str) -> Node:
        options = [self.sequence(stop)]
        while self.i < len(self.s) and self.s[self.i] == "|":
            self.i += 1
            options.append(self.sequence(stop))
        return options[0] if len(options) == 1 else Alt(tuple(options))

    def sequence(self, stop: str) -> Node:
        items: list[Node] = []
        while True:
            self.skip()
            if self.i >= len(self.s) or self.s[self.i] in stop + "|":
                break
            if _RULE_START.match(self.s, self.i):
                break
            items.append(self.postfix(self.atom()))
        return items[0] if len(items) == 1 else Seq(tuple(items))

    def atom(self) -> Node:
        c = self.s[self.i]
        if c == '"':
            self.i += 1
            out = []
            while self.s[self.i] != '"':
                out.append(self.char('"'))
            self.i += 1
            return Lit("".join(out))
        if c == "[":
            self.i += 1
            negated = self.s[self.i] == "^"
            self.i += negated
            ranges = []
            while self.s[self.i] != "]":
                lo = self.char("]")
                hi = lo
                if self.s[self.i] == "-" and self.s[self.i + 1] != "]":
                    self.i += 1
                    hi = self.char("]")
                ranges.append((lo, hi))
            self.i += 1
            return Cls(tuple(ranges), negated)
        if c == "(":
            self.i += 1
            node = self.alternatives(")")
            self.skip()
            if self.i >= len(self.s) or self.s[self.i] != ")":
                raise self.error("unclosed (")
            self.i += 1
            return node
        m = re.compile(r"[A-Za-z][A-Za-z0-9-]*").match(self.s, self.i)
        if not m:
            raise self.error(f"unexpected {c!r}")
        self.i = m.end()
        return Ref(m.group())

    def postfix(self, node: Node) -> Node:
        while self.i < len(self.s):
            c = self.s[self.i]
            if c in "?*+":
                self.i += 1
                node = Rep(node, 1 if c == "+" else 0, 1 if c == "?" else None)
            elif c == "{":
                m = re.compile(r"\{(\d+)(,(\d*))?\}").match(self.s, self.i)
                if not m:
                    raise self.error("bad repetition")
                self.i = m.end()
                lo = int(m.group(1))
                hi = lo if m.group(2) is None else (int(m.group(3)) if m.group(3) else None)
                node = Rep(node, lo, hi)
            else:
                break
        return node


@dataclass(frozen=True)
class Grammar:
    """Parsed rules; `root` names the start rule."""

    rules: dict[str, Node]
    root: str = "root"

    def with_root(self, root: str) -> "Grammar":
        if root not in self.rules:
            raise GbnfError(f"no rule {root!r}")
        return Grammar(self.rules, root)

    def matches(self, text: str) -> bool:
        """Whether the whole of `text` is in the language (a set-of-positions recursive matcher)."""
        return len(text) in self._ends(Ref(self.root), text, 0)

    def _ends(self, node: Node, s: str, i: int) -> frozenset[int]:
        return _ends(self, node, s, i)

    def to_regex(self) -> str:
        """The language as a Python/outlines regular expression (non-recursive grammars only)."""
        return _regex(self, Ref(self.root), ())

    def __hash__(self) -> int:  # rules is a dict; identity is enough for caching
        return id(self)


def _ends(g: Grammar, node: Node, s: str, i: int) -> frozenset[int]:
    if isinstance(node, Lit):
        return frozenset([i + len(node.text)]) if s.startswith(node.text, i) else frozenset()
    if isinstance(node, Cls):
        return frozenset([i + 1]) if i < len(s) and node.contains(s[i]) else frozenset()
    if isinstance(node, Ref):
        return _ends(g, g.rules[node.name], s, i)
    if isinstance(node, Alt):
        return frozenset().union(*(_ends(g, o, s, i) for o in node.options))
    if isinstance(node, Seq):
        pos = frozenset([i])
        for item in node.items:
            pos = frozenset().union(*(_ends(g, item, s, p) for p in pos)) if pos else pos
        return pos
    if isinstance(node, Rep):
        out = {i} if node.min == 0 else set()
        frontier = frozenset([i])
        count = 0
        seen = {i}
        while frontier and (node.max is None or count < node.max):
            nxt = frozenset().union(*(_ends(g, node.node, s, p) for p in frontier))
            count += 1
            if count >= node.min:
                out |= nxt
            frontier = nxt - seen if node.max is None else nxt
            seen |= nxt
        return frozenset(out)
    raise TypeError(node)


def _class_regex(c: Cls) -> str:
    parts = []
    for lo, hi in c.ranges:
        parts.append(re.escape(lo) if lo == hi else f"{re.escape(lo)}-{re.escape(hi)}")
    return "[" + ("^" if c.negated else "") + "".join(parts) + "]"


def _regex(g: Grammar, node: Node, stack: tuple[str, ...]) -> str:
    if isinstance(node, Lit):  # control characters as escapes: regex engines other than re read them too
        return re.escape(node.text).replace("\\\n", "\\n").replace("\\\t", "\\t")
    if isinstance(node, Cls):
        return _class_regex(node)
    if isinstance(node, Ref):
        if node.name in stack:
            raise GbnfError(f"rule {node.name!r} is recursive: no regular expression")
        return _regex(g, g.rules[node.name], stack + (node.name,))
    if isinstance(node, Alt):
        return "(?:" + "|".join(_regex(g, o, stack) for o in node.options) + ")"
    if isinstance(node, Seq):
        return "".join(_regex(g, item, stack) for item in node.items)
    if isinstance(node, Rep):
        inner = "(?:" + _regex(g, node.node, stack) + ")"
        hi = "" if node.max is None else str(node.max)
        return f"{inner}{{{node.min},{hi}}}"
    raise TypeError(node)


@lru_cache(maxsize=64)
def parse(text: str, root: str = "root") -> Grammar:
    """Parse GBNF text into rules; every referenced rule must be defined."""
    r = _Reader(text)
    rules: dict[str, Node] = {}
    while True:
        r.skip()
        if r.i >= len(r.s):
            break
        m = _RULE_START.match(r.s, r.i)
        if not m:
            raise r.error("expected `name ::=`")
        r.i = m.end()
        name = m.group(1)
        if name in rules:
            raise r.error(f"rule {name!r} defined twice")
        rules[name] = r.alternatives("")
    missing = sorted(_refs(rules) - set(rules))
    if missing:
        raise GbnfError(f"undefined rule(s): {', '.join(missing)}")
    if root not in rules:
        raise GbnfError(f"no rule {root!r}")
    return Grammar(rules, root)


def _refs(rules: dict[str, Node]) -> set[str]:
    out: set[str] = set()

    def walk(n: Node) -> None:
        if isinstance(n, Ref):
            out.add(n.name)
        elif isinstance(n, (Seq, Alt)):
            for c in (n.items if isinstance(n, Seq) else n.options):
                walk(c)
        elif isinstance(n, Rep):
            walk(n.node)

    for node in rules.values():
        walk(node)
    return out
