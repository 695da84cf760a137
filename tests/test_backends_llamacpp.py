"""SmolLM2-135M through llama.cpp, for real: every constrained reply is a valid action in range,
free mode counts its failures without raising, and the KV cache is reused between decisions."""
from __future__ import annotations

import pytest

import backends
from benchmarks.backend_bench import messages
from grammars import action_format

pytestmark = pytest.mark.slow
MODEL = "smollm2-135m"


@pytest.fixture(scope="module")
def model():
    b = backends.load(MODEL, n_ctx=2048)
    yield b
    b.close()


@pytest.fixture(scope="module")
def prompts():
    """Varied observation-like conversations (swap for real sim observations here)."""
    return [messages(k) for k in range(50)]


def test_fifty_constrained_decisions_are_all_valid_and_in_range(model, prompts):
    fmt = action_format("apply_throttle")
    decisions = [model.decide(p, fmt, max_tokens=48) for p in prompts]
    bad = [(d.text, d.error) for d in decisions if d.action is None]
    assert bad == []
    for d in decisions:
        assert all(-1.0 <= x <= 1.0 for x in d.action.throttle)
        assert fmt.grammar.matches(d.text)
        assert d.completion_tokens <= 48 and d.prompt_tokens > 250
    assert sum(d.cached_tokens > 0 for d in decisions[1:]) == 49  # the system prompt is reused every time


def test_discrete_and_reasoning_formats_are_valid(model, prompts):
    for fmt in (action_format("perform_action"), action_format("perform_action", reasoning=True, reasoning_max_chars=60),
                action_format("apply_throttle", reasoning=True, reasoning_max_chars=60)):
        for p in prompts[:5]:
            d = model.decide(p, fmt)
            assert d.action is not None, (d.text, d.error)
            assert fmt.grammar.matches(d.text)
            if fmt.reasoning:
                assert len(d.action.reasoning) <= 60


def test_free_mode_never_raises_and_fails_exactly_the_replies_the_tolerant_parser_rejects(prompts):
    from grammars import ParseError

    b = backends.load(MODEL, mode="free", n_ctx=2048)
    fmt = action_format("apply_throttle")
    try:
        decisions = [b.decide(messages(k, fmt.instructions), fmt, max_tokens=40) for k in range(12)]
    finally:
        b.close()
    for d in decisions:  # what is counted as failed is the parser's verdict on the text, nothing else
        try:
            assert d.action == fmt.parse_free(d.text) and d.error is None
        except ParseError as exc:
            assert d.action is None and d.error in (exc.reason, f"reply cut at max_tokens=40: {exc.reason}")
    assert all(all(-1 <= x <= 1 for x in d.action.throttle) for d in decisions if d.action)


def test_prefix_cache_evaluates_only_new_tokens_and_is_deterministic(model):
    fmt = action_format("apply_throttle")
    first = model.decide(messages(3), fmt)
    again = model.decide(messages(3), fmt)
    assert again.text == first.text  # temperature 0: same reply
    assert again.cached_tokens == again.prompt_tokens - 1  # only the last prompt token re-evaluated
    model.reset_cache()
    cold = model.decide(messages(3), fmt)
    assert cold.cached_tokens == 0 and cold.text == first.text


def test_baseline_path_gives_valid_actions_too(prompts):
    b = backends.load(MODEL, impl="baseline", n_ctx=2048)
    fmt = action_format("apply_throttle")
    try:
        for p in prompts[:3]:
            d = b.decide(p, fmt, max_tokens=48)
            assert d.action is not None, (d.text, d.error)
    finally:
        b.close()


def test_sampling_with_a_seed_is_reproducible(model):
    fmt = action_format("apply_throttle")
    a = model.decide(messages(1), fmt, temperature=0.8, seed=7)
    b = model.decide(messages(1), fmt, temperature=0.8, seed=7)
    assert a.text == b.text and a.action is not None


def test_describe_and_token_counting(model):
    info = model.describe()
    assert info["backend"] == "llamacpp" and info["model"] == MODEL and info["threads"] == 2
    assert info["sha256"] == "b179c9523d0e6a0f98a330c7562b682750a6f8c8c15e5bc70ea373728110db53"
    assert model.count_tokens("0.75") == 4  # SmolLM2 spells numbers digit by digit
    assert model.context_length == 2048


def _copy_prompt(throttle: str) -> list[dict[str, str]]:
    """A conversation whose answer is to copy a throttle, shown twice with negatives."""
    ask = "Apply the throttle {}. Reply with the call only."
    return [{"role": "system", "content": "You fly a spacecraft. You answer with one function call."},
            {"role": "user", "content": ask.format("[-0.31, 0.72, -0.05]")},
            {"role": "assistant", "content": '{"throttle": [-0.31, 0.72, -0.05]}'},
            {"role": "user", "content": ask.format("[0.2, -0.9, 0.1]")},
            {"role": "assistant", "content": '{"throttle": [0.2, -0.9, 0.1]}'},
            {"role": "user", "content": ask.format(throttle)}]


@pytest.mark.parametrize("throttle, expected", [
    ("[-0.54, 0.84, 0.0]", (-0.54, 0.84, 0.0)),
    ("[0.66, -0.12, -0.4]", (0.66, -0.12, -0.4)),
    ("[-0.88, -0.48, 0.0]", (-0.88, -0.48, 0.0)),
    ("[-1, 0.5, -0.25]", (-1.0, 0.5, -0.25)),
])
def test_a_constrained_call_can_write_the_minus_signs_it_is_asked_to_copy(model, throttle, expected):
    """Forcing ` [` or `, ` and asking for a lone `-` next (a split the tokenizer never makes:
    ` [-` and ` -` are its tokens) once turned every negative component positive; the forced
    run's last token is now left to the model, and llama.cpp's own GBNF sampler agrees."""
    fmt = action_format("apply_throttle")
    d = model.decide(_copy_prompt(throttle), fmt, max_tokens=48)
    assert d.action is not None, (d.text, d.error)
    assert tuple(d.action.throttle) == pytest.approx(expected), d.text
    gbnf = backends.load(MODEL, impl="baseline", n_ctx=2048)
    try:
        assert gbnf.decide(_copy_prompt(throttle), fmt, max_tokens=48).text == d.text
    finally:
        gbnf.close()


def test_reply_tokens_spell_a_reply_as_the_tokenizer_does(model):
    """What a fine-tune is trained on is the tokenizer's own spelling of the reply, ` [-` included,
    so a tuned model learns the tokens the healed decoder offers it."""
    fmt = action_format("apply_throttle")
    for text in ('{"throttle": [-0.54, -0.84, 0.0]}', '{"throttle": [0.5, 1.0, -1]}'):
        natural = model.llm.tokenize(text.encode(), add_bos=False, special=False)
        assert model.reply_tokens(text, fmt) == natural


def test_a_longer_line_of_text_costs_no_more_token_table_memory(model):
    """Gemma 3 270M ran out of its 2 GiB at a 256-character line: the decoder kept one array of
    allowed tokens per position of the line (1.1 MB each on Gemma's vocabulary). Positions with
    room for every token now share one array, so doubling the line costs nothing."""
    from backends.constrain import TokenConstraint

    def table_bytes(chars: int) -> int:
        fmt = action_format("apply_throttle", preamble_max_chars=chars)
        tc, state = TokenConstraint(fmt.program, model.token_texts()), fmt.program.initial
        for _ in range(chars):  # every position of the line asked for, as a reply that long does
            tc.allowed(state)
            state = fmt.program.walk(state, "a")
        return sum({id(a): a.nbytes for a in tc._allowed.values()}.values())

    assert table_bytes(512) == table_bytes(256)


def test_llguidance_writes_the_same_replies_as_our_engine_minus_signs_and_reasoning_included(model, prompts):
    """impl="llguidance" swaps our constraint engine for llguidance's on the same GBNF: at
    temperature 0 every reply (numbers with signs, discrete words, a reasoning string, and the
    copied negatives that once broke our decoder) is the same text. llguidance may spell a reply
    with one token more than ours (2 of these 13, both `{"throttle": [1.0, 1.0, 1.0]}`), never fewer."""
    llg = backends.load(MODEL, impl="llguidance", n_ctx=2048)
    try:
        cases = [(p, action_format("apply_throttle")) for p in prompts[:6]]
        cases += [(p, action_format("perform_action")) for p in prompts[6:9]]
        cases += [(p, action_format("apply_throttle", reasoning=True, reasoning_max_chars=60)) for p in prompts[9:11]]
        cases += [(_copy_prompt(t), action_format("apply_throttle")) for t in ("[-0.54, 0.84, 0.0]", "[-1, 0.5, -0.25]")]
        for conversation, fmt in cases:
            ours, theirs = model.decide(conversation, fmt, max_tokens=96), llg.decide(conversation, fmt, max_tokens=96)
            assert theirs.action is not None, (theirs.text, theirs.error)
            assert theirs.text == ours.text
            assert ours.completion_tokens <= theirs.completion_tokens <= ours.completion_tokens + 1
        assert tuple(theirs.action.throttle) == (-1.0, 0.5, -0.25)
    finally:
        llg.close()
