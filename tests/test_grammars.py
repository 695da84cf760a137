"""The reply grammars: what the grammar accepts is a valid in-range action, and every valid action
can be written so the grammar accepts it. The GBNF file is checked by an independent matcher
(grammars.gbnf) against the JSON schema, the decoder's automaton and the parsers."""
from __future__ import annotations

import json
import re

import jsonschema
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from grammars import DiscreteAction, ParseError, ThrottleAction, action_format
from grammars import gbnf
from grammars.formats import NAMES

FORMATS = [action_format(n, reasoning=r, reasoning_max_chars=40, decimals=d)
           for n in NAMES for r in (False, True) for d in ((1, 2, 3) if n == "apply_throttle" else (2,))]
FORMATS += [action_format(n, preamble_max_chars=30) for n in NAMES]  # a line of text, then the call
IDS = [f"{f.name}-r{int(f.reasoning)}-d{f.decimals}" + (f"-text{f.preamble_max_chars}" if f.preamble_max_chars else "")
       for f in FORMATS]


def call_json(fmt, text: str):
    """The call's JSON arguments in a reply (after the line of text, for formats with one)."""
    return json.loads(text.split("\n", 1)[1] if fmt.preamble_max_chars else text)
ASCII = [chr(c) for c in range(0x20, 0x7F)]


def from_grammar(g: gbnf.Grammar, node: gbnf.Node | None = None) -> st.SearchStrategy[str]:
    """Strings of the grammar's language, built from the GBNF syntax tree (not from any regex)."""
    node = gbnf.Ref(g.root) if node is None else node
    if isinstance(node, gbnf.Lit):
        return st.just(node.text)
    if isinstance(node, gbnf.Cls):
        return st.sampled_from([c for c in ASCII if node.contains(c)])
    if isinstance(node, gbnf.Ref):
        return from_grammar(g, g.rules[node.name])
    if isinstance(node, gbnf.Seq):
        return st.tuples(*(from_grammar(g, i) for i in node.items)).map("".join)
    if isinstance(node, gbnf.Alt):
        return st.one_of(*(from_grammar(g, o) for o in node.options))
    if isinstance(node, gbnf.Rep):
        hi = node.max if node.max is not None else node.min + 5
        return st.lists(from_grammar(g, node.node), min_size=node.min, max_size=hi).map("".join)
    raise TypeError(node)


def actions(fmt) -> st.SearchStrategy:
    """Any valid action of the format: arbitrary-precision throttles in [-1, 1], any reasoning text."""
    reasoning = st.text(max_size=300) if fmt.reasoning or fmt.preamble_max_chars else st.none()
    if fmt.name == "apply_throttle":
        x = st.floats(-1.0, 1.0, allow_nan=False)
        return st.builds(lambda a, b, c, r: ThrottleAction((a, b, c), r), x, x, x, reasoning)
    return st.builds(DiscreteAction, st.sampled_from(["forward", "backward", "none"]),
                     st.sampled_from(["right", "left", "none"]), st.sampled_from(["down", "up", "none"]), reasoning)


@pytest.mark.parametrize("fmt", FORMATS, ids=IDS)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_every_string_the_grammar_accepts_is_a_valid_in_range_action(fmt, data):
    text = data.draw(from_grammar(fmt.grammar))
    assert fmt.grammar.matches(text)
    action = fmt.parse(text)
    jsonschema.validate(call_json(fmt, text), fmt.json_schema)  # grammar language is inside the schema
    assert fmt.program.accepts(text)  # and inside the decoder's automaton
    assert re.fullmatch(fmt.regex, text)  # and inside the regex given to outlines
    if fmt.name == "apply_throttle":
        assert all(-1.0 <= x <= 1.0 for x in action.throttle)
    if fmt.reasoning:
        assert len(action.reasoning) <= fmt.reasoning_max_chars
    if fmt.preamble_max_chars:  # the text before the call is kept, as the action's reasoning
        assert (action.reasoning or "") == text.split("\n", 1)[0].strip()


@pytest.mark.parametrize("fmt", FORMATS, ids=IDS)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_every_in_range_action_serialises_to_a_string_the_grammar_accepts(fmt, data):
    action = data.draw(actions(fmt))
    text = fmt.serialise(action)
    assert fmt.grammar.matches(text), text
    assert fmt.program.accepts(text), text
    jsonschema.validate(call_json(fmt, text), fmt.json_schema)
    back = fmt.parse(text)
    if fmt.name == "apply_throttle":
        step = 10 ** -fmt.decimals
        assert all(abs(a - b) <= step / 2 + 1e-12 for a, b in zip(back.throttle, action.throttle))
    else:
        assert (back.ft, back.rt, back.dt) == (action.ft, action.rt, action.dt)


@pytest.mark.parametrize("fmt", FORMATS, ids=IDS)
@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_decoder_automaton_and_gbnf_agree_on_near_misses(fmt, data):
    """Mutate a valid reply by one character: the automaton and the GBNF say the same thing."""
    text = data.draw(from_grammar(fmt.grammar))
    i = data.draw(st.integers(0, len(text)))
    op = data.draw(st.sampled_from(["insert", "delete", "replace"]))
    ch = data.draw(st.sampled_from(list('0123456789.-, ]}"{fbnr\n') + ["a"]))
    if op == "insert":
        text = text[:i] + ch + text[i:]
    elif op == "delete":
        text = text[:i] + text[i + 1:]
    else:
        text = text[:i] + ch + text[i + 1:]
    assert fmt.program.accepts(text) == fmt.grammar.matches(text) == bool(re.fullmatch(fmt.regex, text))


@pytest.mark.parametrize("value", ["1.5", "-1.01", "2", "1.1", "-1.000001", "0.123", "01", ".5", "+0.5", "1e-1"])
def test_out_of_range_or_long_numbers_cannot_be_generated(value):
    fmt = action_format("apply_throttle")
    text = '{"throttle": [%s, 0, 0]}' % value
    assert not fmt.grammar.matches(text)
    assert not fmt.program.accepts(text)


def test_schema_is_the_papers_function_and_tool_is_strict():
    fmt = action_format("apply_throttle")
    fn = fmt.tool["function"]
    assert fmt.tool["type"] == "function" and fn["name"] == "apply_throttle" and fn["strict"] is True
    assert fn["description"] == "Move the pursuer spacecraft with a (x,y,z) throttle."
    items = fmt.json_schema["properties"]["throttle"]["items"]
    assert items == {"type": "number", "minimum": -1.0, "maximum": 1.0}
    r = action_format("perform_action", reasoning=True, reasoning_max_chars=80)
    assert list(r.json_schema["properties"]) == ["reasoning", "ft", "rt", "dt"]
    assert r.json_schema["properties"]["reasoning"]["maxLength"] == 80
    assert r.json_schema["required"] == ["reasoning", "ft", "rt", "dt"]


def test_reasoning_bound_is_in_the_grammar():
    fmt = action_format("apply_throttle", reasoning=True, reasoning_max_chars=10)
    ok = '{"reasoning": "0123456789", "throttle": [0, 0, 0]}'
    assert fmt.grammar.matches(ok) and fmt.program.accepts(ok)
    too_long = ok.replace("0123456789", "0123456789x")
    assert not fmt.grammar.matches(too_long) and not fmt.program.accepts(too_long)
    with pytest.raises(ParseError, match="reasoning is 11 characters, over 10"):
        fmt.parse(too_long)


def test_serialise_rounds_clamps_and_keeps_it_short():
    fmt = action_format("apply_throttle")
    assert fmt.serialise(ThrottleAction((0.499999, -1.7, -0.001))) == '{"throttle": [0.5, -1, 0]}'
    r = action_format("apply_throttle", reasoning=True, reasoning_max_chars=20)
    text = r.serialise(ThrottleAction((1, 0, 0), 'go "now"\nfast, \\ ok é and more words here'))
    assert text == '{"reasoning": "go \'now\' fast, / ok", "throttle": [1, 0, 0]}'


def test_strict_parse_errors_say_what_is_wrong():
    fmt = action_format("apply_throttle")
    cases = {
        'throttle: [1, 0, 0]': "reply is not JSON",
        '{"throttle": [1, 0]}': '"throttle" must be a list of 3 numbers, got [1, 0]',
        '{"throttle": [1, 0, 1.5]}': "throttle[2] = 1.5 is outside [-1, 1]",
        '{"throttle": [1, 0, 0], "why": 1}': "unexpected key(s) 'why' in apply_throttle arguments",
        '{"throttle": [true, 0, 0]}': "throttle[0] is not a number: True",
    }
    for text, message in cases.items():
        with pytest.raises(ParseError) as err:
            fmt.parse(text)
        assert message in err.value.reason, (text, err.value.reason)


@pytest.mark.parametrize("text, expected", [
    ('```json\n{"throttle": [0.1, 0.2, 0.3]}\n```', (0.1, 0.2, 0.3)),
    ('Accelerate toward it.\napply_throttle({"throttle": [1, -1, 0]})', (1.0, -1.0, 0.0)),
    ("We are getting close. Let's intercept.\nthrottles: [-0.75, 0.66, -0.0]", (-0.75, 0.66, 0.0)),
    ('{"name": "apply_throttle", "arguments": "{\\"throttle\\": [0.5, 0.5, 0]}"}', (0.5, 0.5, 0.0)),
    ('{"tool_calls": [{"function": {"name": "apply_throttle", "arguments": {"throttle": [0, 1, 0]}}}]}', (0.0, 1.0, 0.0)),
    ("apply_throttle({'throttle': (0.2, -0.4, 0.6),})  # that should do it", (0.2, -0.4, 0.6)),
    ('First {"throttle": [1, 1, 1]} was wrong; final: {"throttle": [0, 0, -1]} done.', (0.0, 0.0, -1.0)),
])
def test_tolerant_parser_reads_what_models_write(text, expected):
    action = action_format("apply_throttle").parse_free(text)
    assert action.throttle == pytest.approx(expected)


def test_tolerant_parser_discrete_and_failures():
    fmt = action_format("perform_action")
    a = fmt.parse_free('Therefore we should call perform_action({"ft": "forward", "rt": "left", "dt": "up"}).')
    assert (a.ft, a.rt, a.dt) == ("forward", "left", "up")
    b = fmt.parse_free("ft: Forward, rt: none, dt: top")
    assert (b.ft, b.rt, b.dt) == ("forward", "none", "up")
    with pytest.raises(ParseError, match="no perform_action call or ft/rt/dt values found in the reply"):
        fmt.parse_free("I think we should go left.")
    t = action_format("apply_throttle")
    with pytest.raises(ParseError, match=r"apply_throttle call found but invalid: throttle\[2\] = 5.0 is outside"):
        t.parse_free("throttle = (0.2, 0.1, 5)")
    with pytest.raises(ParseError, match="empty reply"):
        t.parse_free("  ")


def test_tolerant_parser_keeps_prose_as_reasoning_when_asked():
    fmt = action_format("apply_throttle", reasoning=True, reasoning_max_chars=30)
    a = fmt.parse_free('The evader is ahead, so go "forward".\nthrottles: [1, 0, 0]')
    assert a.reasoning == "The evader is ahead, so go 'fo"


def test_unknown_format_and_bad_knobs():
    with pytest.raises(ValueError, match="unknown action format 'fly'; choose from apply_throttle, perform_action"):
        action_format("fly")
    with pytest.raises(ValueError, match="decimals must be 1, 2 or 3"):
        action_format("apply_throttle", decimals=5)


def test_forced_text_is_everything_up_to_the_first_choice():
    fmt = action_format("apply_throttle")
    p = fmt.program
    assert p.forced(p.initial) == '{"throttle": ['
    s = p.walk(p.initial, '{"throttle": [0.75')
    assert p.forced(s) == ", "  # two decimals used: the number is over
    s = p.walk(p.initial, '{"throttle": [1.')
    assert p.forced(s) == "0"
    d = action_format("perform_action").program
    s = d.walk(d.initial, '{"ft": "f')
    assert d.forced(s) == 'orward", "rt": "'
