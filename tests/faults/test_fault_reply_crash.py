"""No reply can crash an episode: whatever string a model (or a server in front of it) sends, the
strict parser, the tolerant one and the openai engine's `tools` path give a failed decision with a
reason, in bounded time; nesting past Python's recursion limit, numbers past its digit limit or no
float's range, megabytes of text and unpaired surrogates included."""
from __future__ import annotations

import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from backends.base import parse_reply
from grammars import ParseError, action_format
from grammars.actions import DiscreteAction, ThrottleAction
from tests.servers import FakeOpenAI, text_reply, tool_reply

FORMATS = [action_format("apply_throttle"), action_format("perform_action"),
           action_format("apply_throttle", reasoning=True), action_format("perform_action", preamble_max_chars=160)]

ADVERSARIAL = {
    "50,000 objects deep": '{"a":' * 50000,
    "100,000 lists deep": "[" * 100000,
    "a throttle list 30,000 deep": '{"throttle": [' * 30000,
    "a tool call 900 lists deep": '{"tool_calls": ' + "[" * 900 + "]" * 900 + "}",
    "arguments 20,000 deep": '{"arguments": "' + '{\\"a\\":' * 20000 + '"}',
    "a 5,000-digit number": '{"throttle": [' + "9" * 5000 + ", 0, 0]}",
    "an integer no float holds": '{"throttle": [' + "1" * 400 + ", 0, 0]}",
    "a key 400 digits long": '{"ft": ' + "7" * 400 + ', "rt": "none", "dt": "none"}',
    "a tuple of 20,000 digits": "apply_throttle((1," + "1" * 20000,
    "100,000 braces": "{" * 100000,
    "a megabyte of prose": "the evader is close " * 50000,
    "an unpaired surrogate": '\ud800{"throttle": [0.5, 0, 0]}\udfff',
    "NUL bytes": "\x00" * 1000 + '{"ft": "forward"',
}


def _check(fmt, text: str, free: bool) -> tuple[object, str | None]:
    action, error = parse_reply(fmt, text, free=free)
    assert (action is None) != (error is None)  # one of the two, never both
    if error is not None:
        assert isinstance(error, str) and error and len(error) < 1000
    elif isinstance(action, ThrottleAction):
        assert all(-1.0 <= x <= 1.0 for x in action.throttle)
    else:
        assert isinstance(action, DiscreteAction)
    return action, error


@pytest.mark.parametrize("name", list(ADVERSARIAL))
def test_adversarial_replies_are_failed_decisions_in_bounded_time(name):
    text = ADVERSARIAL[name]
    for fmt in FORMATS:
        for free in (False, True):
            start = time.perf_counter()
            _check(fmt, text, free)
            assert time.perf_counter() - start < 2.0, (fmt.name, free)  # was 14-36 s for the deep ones, free


def test_the_reasons_say_what_was_wrong():
    fmt = action_format("apply_throttle")
    assert parse_reply(fmt, '{"a":' * 50000, free=False) == (None, "reply is not usable JSON: nested too deep")
    assert parse_reply(fmt, ADVERSARIAL["an integer no float holds"], free=False) == (
        None, "throttle[0] = <an integer of 1326 bits> is outside [-1, 1]")
    assert parse_reply(fmt, ADVERSARIAL["a 5,000-digit number"], free=False)[1].startswith(
        "reply is not usable JSON: Exceeds the limit (4300 digits)")
    # a valid call after the deep part is still found by the tolerant parser: the last action wins
    action, error = parse_reply(fmt, '{"a":' * 50000 + ' apply_throttle({"throttle": [0.5, 0, -0.25]})', free=True)
    assert error is None and action.throttle == (0.5, 0.0, -0.25)


_TOKENS = st.sampled_from(['{', '}', '[', ']', '"', ':', ',', ' ', '\n', '\\', "'", '(', ')', '{"throttle": [',
                           '{"ft": "', '"arguments": "', '{"tool_calls": [', 'apply_throttle(', 'throttles: [',
                           '0.5', '-1', '1e999', 'NaN', 'Infinity', '9' * 40, 'true', 'null', 'forward', 'ft=',
                           '```json', '\u202e', '\ud800', '\U0001f680', '\x00'])
_FRAGMENT = st.one_of(st.lists(_TOKENS, max_size=40).map("".join),
                      st.text(st.characters(codec=None, exclude_categories=()), max_size=60))
_REPLY = st.tuples(st.lists(_FRAGMENT, max_size=8).map("".join), st.integers(1, 2000),
                   st.lists(_FRAGMENT, max_size=4).map("".join)).map(lambda t: t[0] * t[1] + t[2])


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(text=_REPLY, which=st.integers(0, len(FORMATS) - 1), free=st.booleans())
def test_any_string_is_an_action_or_a_reason_never_an_exception(text, which, free):
    _check(FORMATS[which], text, free)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=_REPLY)
def test_the_strict_parser_raises_only_parse_errors(text):
    for fmt in FORMATS:
        try:
            fmt.parse(text)
        except ParseError:
            pass


@pytest.mark.parametrize("arguments", [ADVERSARIAL["50,000 objects deep"], ADVERSARIAL["a 5,000-digit number"],
                                       ADVERSARIAL["an integer no float holds"]])
def test_the_openai_tools_path_turns_any_arguments_into_a_failed_decision(arguments):
    """The paid service stands in as a fake speaking its wire format: a tool call whose arguments
    are adversarial is a Decision with an error, the episode goes on."""
    import backends

    fmt = action_format("apply_throttle")
    server = FakeOpenAI(lambda body: tool_reply(fmt.name, arguments))
    try:
        backend = backends.load("gpt-4o-mini", backend="openai", base_url=server.url, max_retries=0)
        decision = backend.decide([{"role": "user", "content": "fly"}], fmt)
        assert decision.action is None and decision.error
        assert decision.error.startswith(("tool arguments are not usable JSON", "throttle[0] = <an integer"))
        backend.close()
    finally:
        server.close()


def test_the_openai_free_path_too():
    import backends

    fmt = action_format("apply_throttle")
    server = FakeOpenAI(lambda body: text_reply('{"a":' * 50000))
    try:
        backend = backends.load("gpt-4o-mini", backend="openai", base_url=server.url, mode="free", max_retries=0)
        decision = backend.decide([{"role": "user", "content": "fly"}], fmt)
        assert decision.action is None and decision.error == "no apply_throttle call or throttle list found in the reply"
        backend.close()
    finally:
        server.close()
