"""The openai engine against a real OpenAI-compatible server on 127.0.0.1 (llama-cpp-python's,
serving SmolLM2-135M): tools, json_schema and grammar modes give valid actions, and a server that
never answers is a BackendError within the timeout. (A server killed mid-episode and restarted,
free-mode failures and out-of-range numbers in flight: tests/faults.)"""
from __future__ import annotations

import socket
import time

import pytest

import backends
from backends import BackendError
from benchmarks.backend_bench import messages
from grammars import action_format

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("mode", ["tools", "json_schema", "grammar"])
@pytest.mark.parametrize("name", ["apply_throttle", "perform_action"])
def test_modes_yield_valid_actions(llama_server, mode, name):
    url = llama_server.url
    fmt = action_format(name)
    b = backends.load("smollm2", backend="openai", base_url=url, mode=mode, timeout=30, max_retries=1)
    for k in range(3):
        d = b.decide(messages(k, fmt.instructions), fmt, max_tokens=48)
        assert d.prompt_tokens > 250 and d.completion_tokens > 0
        if mode != "grammar" and name == "apply_throttle" and d.action is None:
            # Known limit of llama-cpp-python's server: its JSON-schema-to-grammar conversion drops
            # numeric minimum/maximum, so tools/json_schema replies are well-formed calls whose
            # numbers may be out of range (the strict parser catches it). mode="grammar" is exact.
            assert "is outside [-1, 1]" in d.error, (mode, d.text, d.error)
            continue
        assert d.action is not None, (mode, d.text, d.error)


def test_timeout_is_enforced_against_a_silent_server():
    """A server that accepts the connection and never answers: BackendError after timeout x retries."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(8)
        url = f"http://127.0.0.1:{s.getsockname()[1]}/v1"
        b = backends.load("m", backend="openai", base_url=url, timeout=1, max_retries=1)
        start = time.monotonic()
        with pytest.raises(BackendError) as err:
            b.decide([{"role": "user", "content": "hi"}], action_format("apply_throttle"))
        elapsed = time.monotonic() - start
    assert 1.0 <= elapsed < 6.0
    assert str(err.value) == f"{url} did not answer within 1 s (1 retries); check the server or raise timeout"
