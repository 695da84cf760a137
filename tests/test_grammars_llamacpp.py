"""The GBNF files checked by llama.cpp's own grammar engine (the one the llamacpp backend and
llama.cpp servers use): it parses them, accepts what our reference matcher accepts and
rejects out-of-range numbers. Needs only SmolLM2's vocabulary (vocab_only load, well under a second)."""
from __future__ import annotations

import ctypes
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grammars import action_format
from tests.test_grammars import actions, from_grammar

llama_cpp = pytest.importorskip("llama_cpp")

FORMATS = [action_format(n, reasoning=r, reasoning_max_chars=40) for n in ("apply_throttle", "perform_action")
           for r in (False, True)] + [action_format("apply_throttle", preamble_max_chars=30)]


@pytest.fixture(scope="module")
def vocab_model():
    from backends.registry import get_entry, model_path

    llm = llama_cpp.Llama(str(model_path(get_entry("smollm2-135m"))), vocab_only=True, verbose=False)
    yield llm
    llm.close()


def llama_accepts(llm, gbnf: str, text: str) -> bool:
    """Feed `text` token by token through llama.cpp's grammar sampler; end must then be allowed."""
    vocab = llama_cpp.llama_model_get_vocab(llm.model)
    smpl = llama_cpp.llama_sampler_init_grammar(vocab, gbnf.encode(), b"root")
    assert smpl, "llama.cpp rejected the grammar text"
    try:
        tokens = llm.tokenize(text.encode(), add_bos=False, special=False) + [llm.token_eos()]
        for i, tok in enumerate(tokens):
            data = (llama_cpp.llama_token_data * 1)(llama_cpp.llama_token_data(tok, 0.0, 0.0))
            arr = llama_cpp.llama_token_data_array(data, 1, -1, False)
            llama_cpp.llama_sampler_apply(smpl, ctypes.byref(arr))
            if math.isinf(data[0].logit):
                return False
            if i < len(tokens) - 1:
                llama_cpp.llama_sampler_accept(smpl, tok)
        return True
    finally:
        llama_cpp.llama_sampler_free(smpl)


@pytest.mark.parametrize("fmt", FORMATS, ids=lambda f: f"{f.name}-r{int(f.reasoning)}-text{f.preamble_max_chars}")
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_llama_cpp_accepts_what_the_grammar_generates(vocab_model, fmt, data):
    text = data.draw(from_grammar(fmt.grammar))
    assert llama_accepts(vocab_model, fmt.gbnf, text), text


@pytest.mark.parametrize("fmt", FORMATS, ids=lambda f: f"{f.name}-r{int(f.reasoning)}-text{f.preamble_max_chars}")
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_llama_cpp_accepts_every_serialised_action(vocab_model, fmt, data):
    text = fmt.serialise(data.draw(actions(fmt)))
    assert llama_accepts(vocab_model, fmt.gbnf, text), text


@pytest.mark.parametrize("value", ["1.5", "-1.01", "2", "0.123", "+0.5"])
def test_llama_cpp_rejects_out_of_range_numbers(vocab_model, value):
    fmt = action_format("apply_throttle")
    assert not llama_accepts(vocab_model, fmt.gbnf, '{"throttle": [%s, 0, 0]}' % value)
