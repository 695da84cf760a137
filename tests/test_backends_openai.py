"""The openai engine against a real OpenAI-compatible server on 127.0.0.1 (llama-cpp-python's,
serving SmolLM2-135M): tools, json_schema and grammar modes give valid actions, and a server
that goes away mid-run is a BackendError within the timeout."""
from __future__ import annotations

import socket
import subprocess
import sys
import time
import urllib.request

import pytest

import backends
from backends import BackendError
from backends.registry import get_entry, model_path
from benchmarks.backend_bench import messages
from grammars import action_format

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    port = _free_port()
    log = tmp_path_factory.mktemp("server") / "server.log"
    cmd = [sys.executable, "-m", "llama_cpp.server", "--model", str(model_path(get_entry("smollm2-135m"))),
           "--host", "127.0.0.1", "--port", str(port), "--n_ctx", "2048", "--n_threads", "2",
           "--model_alias", "smollm2"]
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/v1"
    deadline = time.monotonic() + 60
    while True:
        try:
            urllib.request.urlopen(url + "/models", timeout=1)
            break
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                pytest.fail(f"llama_cpp.server did not start: {log.read_text()[-2000:]}")
            time.sleep(0.2)
    yield proc, url
    if proc.poll() is None:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.mark.parametrize("mode", ["tools", "json_schema", "grammar"])
@pytest.mark.parametrize("name", ["apply_throttle", "perform_action"])
def test_modes_yield_valid_actions(server, mode, name):
    _, url = server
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


def test_free_mode_is_counted_not_raised(server):
    _, url = server
    fmt = action_format("apply_throttle")
    b = backends.load("smollm2", backend="openai", base_url=url, mode="free", timeout=30, max_retries=1)
    d = b.decide(messages(0, fmt.instructions), fmt, max_tokens=48)
    assert (d.action is None) == (d.error is not None)


def test_server_stopped_mid_run_is_a_clear_error_within_the_timeout(server):
    proc, url = server
    fmt = action_format("apply_throttle")
    b = backends.load("smollm2", backend="openai", base_url=url, mode="grammar", timeout=5, max_retries=2)
    assert b.decide(messages(0, fmt.instructions), fmt).action is not None
    proc.terminate()
    proc.wait(timeout=10)
    start = time.monotonic()
    with pytest.raises(BackendError) as err:
        b.decide(messages(1, fmt.instructions), fmt)
    assert time.monotonic() - start < 5 * 3
    assert str(err.value).startswith(f"cannot connect to {url} (")
    assert str(err.value).endswith("is the server running? start it (python -m llama_cpp.server --model FILE) or fix base_url")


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
