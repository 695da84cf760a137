"""The tolerant parser for free (unconstrained) replies: what the paper needed to read GPT-3.5.

It accepts the shapes models actually write: function-call JSON ({"name": ..., "arguments": ...},
tool_calls), bare arguments ({"throttle": [...]}), `apply_throttle({...})`, `throttles: [a, b, c]`,
code fences and prose around them. The last valid action in the text wins (a chain of thought
may quote an example first). Out-of-range numbers are a failure, not clamped, so failure rates
stay comparable with the paper's. Any string is a ParseError at worst, in bounded time: nesting
past the recursion limit, numbers over Python's digit limit and megabytes of text included (the
last 32,768 characters are searched).
"""
from __future__ import annotations

import json
import re
from collections.abc import Callable
from itertools import accumulate
from typing import Any, Iterator, Protocol

from grammars.actions import Action, ParseError, loads_reply
from grammars.program import clean_text

__all__ = ["parse_free"]

# one way to match each number (digits, then an optional fraction): a run of 20,000 digits costs
# linear time, not the quadratic `\d+\.?\d*` took
_NUM = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
_LIST = re.compile(rf"throttles?\W{{0,3}}\s*[:=]?\s*[\[\(]\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*[\]\)]", re.I)
_WORDS = {
    "ft": re.compile(r"\bft\W{0,3}\s*[:=]\s*\W{0,2}(\w+)", re.I),
    "rt": re.compile(r"\brt\W{0,3}\s*[:=]\s*\W{0,2}(\w+)", re.I),
    "dt": re.compile(r"\bdt\W{0,3}\s*[:=]\s*\W{0,2}(\w+)", re.I),
}
_DECODER = json.JSONDecoder()
_START = re.compile(r"\{(?=\s*[\"}])")
MAX_DEPTH = 8  # how deep inside a decoded object a call is looked for
MAX_NESTING, NESTING_WINDOW = 32, 256  # a start nested deeper than this, this close, is no call
MAX_SCAN = 32768  # characters searched, from the end (a reply of 4,096 tokens is about 16,000)


class Format(Protocol):
    """What the parser needs of an action format (grammars.formats.ActionFormat has it)."""

    name: str
    reasoning: bool
    reasoning_max_chars: int

    def from_arguments(self, obj: Any, *, strict: bool = True) -> Action: ...


def _loosen(text: str) -> str:
    """Common non-JSON spellings: single quotes, Python literals, trailing commas, tuples."""
    text = re.sub(r"'([^'\n]*)'", r'"\1"', text)
    text = re.sub(r"\bTrue\b", "true", re.sub(r"\bFalse\b", "false", re.sub(r"\bNone\b", "null", text)))
    text = re.sub(r",\s*([}\]])", r"\1", text)
    return re.sub(r"\(\s*(" + _NUM + r"\s*(?:,\s*" + _NUM + r"\s*)+)\)", r"[\1]", text)


def _too_deep(source: str) -> Callable[[int], bool]:
    """Whether the object starting at i opens more than MAX_NESTING brackets within the next
    NESTING_WINDOW characters: nothing a call looks like, and decoding each such start again costs
    the recursion limit every time (a reply of 50,000 `{"a":` would take seconds)."""
    opens = [0, *accumulate(ch in "{[" for ch in source)]
    closes = [0, *accumulate(ch in "}]" for ch in source)]
    n = len(source)

    def deep(i: int) -> bool:
        j = min(n, i + NESTING_WINDOW)
        return (opens[j] - opens[i]) - (closes[j] - closes[i]) > MAX_NESTING
    return deep


def _objects(text: str) -> Iterator[tuple[int, dict]]:
    """Every JSON object in the text (as written, then loosened), with its end position."""
    for source in (text, _loosen(text)):
        deep: Callable[[int], bool] | None = None  # made on the first start nested past the recursion limit
        for start in _START.finditer(source):  # `{` then a key or `}`: where an object can begin
            i = start.start()
            obj, end = None, i + 1
            if deep is None or not deep(i):
                try:
                    obj, end = _DECODER.raw_decode(source, i)
                except RecursionError:
                    deep = deep or _too_deep(source)
                except (json.JSONDecodeError, ValueError):  # not JSON; a number over Python's digit limit
                    pass
            if isinstance(obj, dict):
                yield end, obj


def _arguments(obj: Any, fname: str, depth: int = 0) -> Iterator[Any]:
    """Argument dicts inside a decoded object: function calls, tool calls, or the bare arguments
    (looked for at most MAX_DEPTH levels down: a call is never nested deeper, and a reply nested
    a thousand lists deep must not exhaust the stack)."""
    if depth > MAX_DEPTH:
        return
    if isinstance(obj, list):
        for item in obj:
            yield from _arguments(item, fname, depth + 1)
        return
    if not isinstance(obj, dict):
        return
    for key in ("tool_calls", "function_call", "function", "call"):
        if key in obj:
            yield from _arguments(obj[key], fname, depth + 1)
    if "arguments" in obj or "parameters" in obj:
        args = obj.get("arguments", obj.get("parameters"))
        if isinstance(args, str):
            try:
                args = loads_reply(args)
            except ParseError:
                try:
                    args = loads_reply(_loosen(args))
                except ParseError:
                    args = None
        if isinstance(args, dict):
            yield args
    if "throttles" in obj and "throttle" not in obj:
        yield {**obj, "throttle": obj["throttles"]}
    if any(k in obj for k in ("throttle", "ft", "rt", "dt")):
        yield obj


def parse_free(fmt: Format, text: str) -> Action:
    """The last valid `fmt` action found in free text, or ParseError saying why there is none."""
    if not isinstance(text, str) or not text.strip():
        raise ParseError("empty reply")
    text = text[-MAX_SCAN:]  # the last action wins; a longer reply is searched in its tail only
    found: list[tuple[int, Action]] = []
    reasons: list[str] = []
    for end, obj in _objects(text):
        for args in _arguments(obj, fmt.name):
            try:
                found.append((end, fmt.from_arguments(args, strict=False)))
            except ParseError as exc:
                reasons.append(exc.reason)
    if fmt.name == "apply_throttle":
        for m in _LIST.finditer(text):
            try:
                found.append((m.end(), fmt.from_arguments({"throttle": [float(g) for g in m.groups()]}, strict=False)))
            except ParseError as exc:
                reasons.append(exc.reason)
    else:
        words = {k: list(p.finditer(text)) for k, p in _WORDS.items()}
        if all(words.values()):
            args = {k: ms[-1].group(1) for k, ms in words.items()}
            try:
                found.append((max(ms[-1].end() for ms in words.values()),
                              fmt.from_arguments(args, strict=False)))
            except ParseError as exc:
                reasons.append(exc.reason)
    if not found:
        if reasons:
            raise ParseError(f"{fmt.name} call found but invalid: {reasons[-1]}")
        what = "throttle list" if fmt.name == "apply_throttle" else "ft/rt/dt values"
        raise ParseError(f"no {fmt.name} call or {what} found in the reply")
    end, action = max(found, key=lambda pair: pair[0])
    if fmt.reasoning and getattr(action, "reasoning", None) is None:
        prose = clean_text(re.sub(r"```\w*", " ", text), fmt.reasoning_max_chars)
        action = type(action)(**{**action.__dict__, "reasoning": prose or None})
    return action
