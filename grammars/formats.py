"""Action formats: one object per reply shape, holding its grammar, schema, parser and serialiser.

The .gbnf and .schema.json files next to this module are the source of truth; this module only
loads them, fills in the knobs (decimals, reasoning length, free-text preamble length) and pairs
them with parsers.
"""
from __future__ import annotations

import copy
import json
import math
import re
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from importlib import resources
from typing import Any

from grammars import gbnf
from grammars.actions import DT, FT, RT, Action, DiscreteAction, ParseError, ThrottleAction, loads_reply, show
from grammars.free import parse_free
from grammars.program import PRINTABLE, Choice, Lit, Num, Program, Text, clean_text

__all__ = ["ActionFormat", "action_format", "NAMES", "load_text"]

NAMES = ("apply_throttle", "perform_action")
DEFAULT_REASONING_MAX_CHARS = 200
DEFAULT_DECIMALS = 2
DEFAULT_PREAMBLE_MAX_CHARS = 160


def load_text(filename: str) -> str:
    """A grammar or schema file shipped in this package."""
    return resources.files("grammars").joinpath(filename).read_text(encoding="utf-8")


def _sub_rule(text: str, rule: str, pattern: str, replacement: str) -> str:
    """Rewrite one bound inside one rule, failing loudly if the file no longer has it."""
    line_re = re.compile(rf"^({re.escape(rule)} ::= .*)$", re.M)
    m = line_re.search(text)
    if not m or not re.search(pattern, m.group(1)):
        raise RuntimeError(f"grammar file lost the rule {rule!r} with {pattern!r}")
    new_line = re.sub(pattern, replacement, m.group(1), count=1)
    return text[: m.start()] + new_line + text[m.end():]


def _build_gbnf(name: str, reasoning: bool, reasoning_max_chars: int, decimals: int, preamble: int = 0) -> str:
    text = load_text(f"{name}.gbnf")
    if name == "apply_throttle":
        text = _sub_rule(text, "digits", r"\{1,2\}", f"{{1,{decimals}}}")
        text = _sub_rule(text, "zeros", r"\{1,2\}", f"{{1,{decimals}}}")
    if reasoning:
        text = re.sub(r"^root ::= .*\n", "", text, flags=re.M)
        text = re.sub(r"^reasoned ::=", "root ::=", text, flags=re.M)
        r = _sub_rule(load_text("reasoning.gbnf"), "reasoning-text", r"\{0,200\}", f"{{0,{reasoning_max_chars}}}")
        text = text.rstrip("\n") + "\n" + r
    else:
        text = re.sub(r"^reasoned ::= .*\n", "", text, flags=re.M)
    if preamble:  # the call becomes `call`, preceded by a line of free text
        text = re.sub(r"^root ::=", "call ::=", text, flags=re.M)
        p = _sub_rule(load_text("preamble.gbnf"), "preamble-text", r"\{0,200\}", f"{{0,{preamble}}}")
        text = text.rstrip("\n") + "\n" + re.sub(r"^texted ::=", "root ::=", p, flags=re.M)
    return text


def _build_function(name: str, reasoning: bool, reasoning_max_chars: int) -> dict[str, Any]:
    fn = json.loads(load_text(f"{name}.schema.json"))
    if reasoning:
        r = json.loads(load_text("reasoning.schema.json"))
        r["maxLength"] = reasoning_max_chars
        params = fn["parameters"]
        params["properties"] = {"reasoning": r, **params["properties"]}
        params["required"] = ["reasoning", *params["required"]]
    return fn


def _format_number(x: float, decimals: int) -> str:
    """Shortest text the grammar accepts for x rounded to `decimals` and clamped to [-1, 1]."""
    x = max(-1.0, min(1.0, float(x)))
    s = f"{x:.{decimals}f}".rstrip("0").rstrip(".")
    if s in ("-0", ""):
        s = "0"
    return s


@dataclass(frozen=True, eq=False)
class ActionFormat:
    """A reply shape: grammar (`gbnf`), JSON schema, OpenAI tool, parsers and serialiser."""

    name: str
    reasoning: bool
    reasoning_max_chars: int
    decimals: int
    gbnf: str
    json_schema: dict[str, Any]
    tool: dict[str, Any]
    instructions: str
    program: Program = field(repr=False)
    preamble_max_chars: int = 0  # > 0: a line of free text before the call (the paper's reply shape)

    @property
    def key(self) -> tuple:
        """Hashable identity, for caches keyed by format (e.g. token masks)."""
        return (self.name, self.reasoning, self.reasoning_max_chars, self.decimals, self.preamble_max_chars)

    @cached_property
    def grammar(self) -> gbnf.Grammar:
        return gbnf.parse(self.gbnf)

    @cached_property
    def regex(self) -> str:
        """The grammar as a regular expression (for outlines and other regex-constrained decoders)."""
        return self.grammar.to_regex()

    @property
    def max_tokens(self) -> int:
        """A safe token budget for one constrained reply (a token is at least one character)."""
        longest = len(self.serialise(self._widest()))
        return longest + (self.reasoning_max_chars if self.reasoning else 0) + self.preamble_max_chars + 4

    def _widest(self) -> Action:
        r = "" if self.reasoning else None
        if self.name == "apply_throttle":
            x = -(1 - 10 ** -self.decimals)
            return ThrottleAction((x, x, x), r)
        return DiscreteAction("backward", "right", "none", r)

    # --- serialising -------------------------------------------------------------------------
    def serialise(self, action: Action) -> str:
        """The reply text the grammar accepts for `action` (numbers rounded and clamped); with a
        preamble, the action's reasoning is the line of text before the call."""
        if self.preamble_max_chars:
            line = clean_text(action.reasoning or "", self.preamble_max_chars, PRINTABLE)
            return line + "\n" + self._call(action if self.reasoning else type(action)(**{**action.__dict__, "reasoning": None}))
        return self._call(action)

    def _call(self, action: Action) -> str:
        head = ""
        if self.reasoning:
            head = f'"reasoning": "{clean_text(action.reasoning or "", self.reasoning_max_chars)}", '
        if self.name == "apply_throttle":
            if not isinstance(action, ThrottleAction):
                raise TypeError(f"apply_throttle serialises a ThrottleAction, not {type(action).__name__}")
            nums = ", ".join(_format_number(x, self.decimals) for x in action.throttle)
            return "{" + head + f'"throttle": [{nums}]' + "}"
        if not isinstance(action, DiscreteAction):
            raise TypeError(f"perform_action serialises a DiscreteAction, not {type(action).__name__}")
        return "{" + head + f'"ft": "{action.ft}", "rt": "{action.rt}", "dt": "{action.dt}"' + "}"

    # --- parsing ----------------------------------------------------------------------------
    def parse(self, text: str) -> Action:
        """Strict: the whole reply is one JSON object matching the schema (any JSON spacing);
        with a preamble, one line of at most N printable characters, a newline, then that object.
        The preamble is kept as the action's reasoning (unless the JSON carries its own)."""
        line = None
        if self.preamble_max_chars:
            if not isinstance(text, str) or "\n" not in text:
                raise ParseError("no newline between the text and the call")
            line, text = text.split("\n", 1)
            if len(line) > self.preamble_max_chars:
                raise ParseError(f"text before the call is {len(line)} characters, over {self.preamble_max_chars}")
            if any(ch not in PRINTABLE for ch in line):
                raise ParseError("text before the call is not printable ASCII")
        obj = loads_reply(text)
        action = self.from_arguments(obj, strict=True)
        if line is not None and not self.reasoning:
            action = type(action)(**{**action.__dict__, "reasoning": line.strip() or None})
        return action

    def from_arguments(self, obj: Any, *, strict: bool = True) -> Action:
        """An action from decoded function arguments; strict forbids extra or missing keys."""
        if not isinstance(obj, dict):
            raise ParseError(f"{self.name} arguments must be a JSON object, got {type(obj).__name__}")
        props = self.json_schema["properties"]
        if strict:
            extra = sorted(set(obj) - set(props))
            if extra:
                raise ParseError(f"unexpected key(s) {', '.join(show(k, 40) for k in extra[:5])} in {self.name} arguments")
        reasoning = obj.get("reasoning")
        if self.reasoning:
            if strict and not isinstance(reasoning, str):
                raise ParseError('missing "reasoning" string')
            if isinstance(reasoning, str) and len(reasoning) > self.reasoning_max_chars:
                if strict:
                    raise ParseError(f"reasoning is {len(reasoning)} characters, over {self.reasoning_max_chars}")
                reasoning = reasoning[: self.reasoning_max_chars]
        if not isinstance(reasoning, str) or not self.reasoning:
            reasoning = None
        if self.name == "apply_throttle":
            return ThrottleAction(_throttle(obj), reasoning)
        values = []
        for key, allowed in (("ft", FT), ("rt", RT), ("dt", DT)):
            v = obj.get(key)
            if not strict and isinstance(v, str):
                v = _SYNONYMS.get(v.strip().lower(), v.strip().lower())
            if not isinstance(v, str) or v not in allowed:
                raise ParseError(f"{key} must be one of {', '.join(allowed)}; got {show(v)}")
            values.append(v)
        return DiscreteAction(*values, reasoning)

    def parse_free(self, text: str) -> Action:
        """Tolerant: find the action in free text (function-call JSON, `f({...})`, `throttles: [..]`)."""
        return parse_free(self, text)


_SYNONYMS = {"top": "up", "bottom": "down", "back": "backward", "forwards": "forward",
             "backwards": "backward", "fwd": "forward", "": "none", "null": "none", "0": "none"}


def _throttle(obj: dict) -> tuple[float, float, float]:
    v = obj.get("throttle")
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ParseError(f'"throttle" must be a list of 3 numbers, got {show(v)}')
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise ParseError(f"throttle[{i}] is not a number: {show(x)}")
        try:
            f = float(x)  # an int of 400 digits does not fit a float: outside [-1, 1] anyway
        except OverflowError:
            f = math.inf if x > 0 else -math.inf
        if not math.isfinite(f) and isinstance(x, float):
            raise ParseError(f"throttle[{i}] is not a number: {show(x)}")
        if not -1.0 <= f <= 1.0:
            raise ParseError(f"throttle[{i}] = {show(x)} is outside [-1, 1]")
        out.append(f)
    return (out[0], out[1], out[2])


def _instructions(name: str, reasoning: bool, n: int, decimals: int, preamble: int = 0) -> str:
    lead = '{"reasoning": "<your reasoning, at most %d characters, no double quotes>", ' % n if reasoning else "{"
    ex = '{"reasoning": "...", ' if reasoning else "{"
    start = ("Reply with one line of at most %d characters saying what you do and why, then on the next line "
             "only one JSON object, " % preamble) if preamble else "Reply with only one JSON object, "
    if name == "apply_throttle":
        return (start + lead + '"throttle": [x, y, z]}: the throttle in the inertial '
                f"frame, each number between -1 and 1 with at most {decimals} decimals, for example "
                + ex + '"throttle": [0.5, -0.25, 0]}.')
    return (start + lead + '"ft": F, "rt": R, "dt": D} in the vessel frame, where F is '
            '"forward", "backward" or "none", R is "right", "left" or "none" and D is "down", "up" or "none", '
            "for example " + ex + '"ft": "forward", "rt": "none", "dt": "up"}.')


def _program(name: str, reasoning: bool, n: int, decimals: int, preamble: int = 0) -> Program:
    pieces: list = [Text(preamble, chars=PRINTABLE), Lit("\n{")] if preamble else [Lit("{")]
    if reasoning:
        pieces += [Lit('"reasoning": "'), Text(n), Lit('", ')]
    if name == "apply_throttle":
        num = Num(decimals)
        pieces += [Lit('"throttle": ['), num, Lit(", "), num, Lit(", "), num, Lit("]}")]
    else:
        pieces += [Lit('"ft": "'), Choice(FT), Lit('", "rt": "'), Choice(RT), Lit('", "dt": "'), Choice(DT), Lit('"}')]
    return Program(pieces)


@lru_cache(maxsize=None)
def action_format(name: str, *, reasoning: bool = False,
                  reasoning_max_chars: int = DEFAULT_REASONING_MAX_CHARS,
                  decimals: int = DEFAULT_DECIMALS, preamble_max_chars: int = 0) -> ActionFormat:
    """The reply format `name` ("apply_throttle" or "perform_action"), optionally reasoning first.

    `reasoning_max_chars` bounds the reasoning string (the latency cost of thinking);
    `decimals` (1-3) bounds the digits of each throttle number (fewer digits, fewer tokens);
    `preamble_max_chars` > 0 puts a line of free text of at most that many characters before the
    call (the paper's reply shape), the grammar still making the call valid.
    """
    if name not in NAMES:
        raise ValueError(f"unknown action format {name!r}; choose from {', '.join(NAMES)}")
    if not 1 <= int(decimals) <= 3:
        raise ValueError(f"decimals must be 1, 2 or 3, got {decimals}")
    if not 1 <= int(reasoning_max_chars) <= 4000:
        raise ValueError(f"reasoning_max_chars must be in 1..4000, got {reasoning_max_chars}")
    if not 0 <= int(preamble_max_chars) <= 4000:
        raise ValueError(f"preamble_max_chars must be in 0..4000 (0: no text before the call), got {preamble_max_chars}")
    n, d, pre = int(reasoning_max_chars), int(decimals), int(preamble_max_chars)
    fn = _build_function(name, reasoning, n)
    tool_fn = copy.deepcopy(fn)
    tool_fn["strict"] = True
    return ActionFormat(
        name=name, reasoning=bool(reasoning), reasoning_max_chars=n, decimals=d,
        gbnf=_build_gbnf(name, reasoning, n, d, pre),
        json_schema=fn["parameters"],
        tool={"type": "function", "function": tool_fn},
        instructions=_instructions(name, reasoning, n, d, pre),
        program=_program(name, reasoning, n, d, pre),
        preamble_max_chars=pre,
    )
