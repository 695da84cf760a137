"""Bad replies in real episodes: SmolLM2 served by a real llama_cpp.server, its replies rewritten on
cue by a proxy on 127.0.0.1 (garbage, no action, out-of-range numbers, too slow). Every episode
completes, every injected reply is a failed decision with its reason, counted in the transcript
and the result, the paper's correction goes to the model next, and no decision is lost."""
from __future__ import annotations

import pytest

import backends
import sim
from agent import LLMOperator, run_episode
from agent.operator import CORRECTION
from agent.transcript import read
from tests.servers import FaultProxy, reply_text, tool_arguments

pytestmark = pytest.mark.slow
INJECT_AT = (1, 2)  # 0-based model replies: decisions 2 and 3 of 4


@pytest.fixture()
def proxy(llama_server):
    p = FaultProxy(llama_server.url)
    yield p
    p.close()


def _fly(url: str, mode: str, tmp_path, latency="none", **options):
    options.setdefault("timeout", 120.0)  # a loaded machine is slow; only the timeout test wants it short
    backend = backends.load("smollm2", backend="openai", base_url=url, mode=mode, max_retries=0, **options)
    path = tmp_path / "transcript.jsonl"
    operator = LLMOperator(backend, "compact", max_tokens=48 if mode == "free" else None)  # free: no 256-token essays
    result = run_episode(sim.make("pe1_e1_i3", episode_timeout=20.0), operator, seed=0, latency=latency,
                         transcript=path)
    records = list(read(path))
    return result, [r for r in records if r["type"] == "decision"], records


@pytest.mark.parametrize("mode,fault,reason", [
    ("free", reply_text("I think we should go fast!"), "no apply_throttle call or throttle list found in the reply"),
    ("free", reply_text('apply_throttle({"throttle": [1.7, 0, 0]})'),
     "apply_throttle call found but invalid: throttle[0] = 1.7 is outside [-1, 1]"),
    ("tools", reply_text("I will close in on the evader."), "no apply_throttle tool call in the reply"),
    ("tools", tool_arguments('{"throttle": [1.7, 0, 0]}'), "throttle[0] = 1.7 is outside [-1, 1]"),
    ("json_schema", reply_text('{"throttle": [0, -2.5, 0]}'), "throttle[1] = -2.5 is outside [-1, 1]"),
    ("grammar", reply_text("apply_throttle("), "reply is not JSON: Expecting value: line 1 column 1 (char 0)"),
], ids=["free-garbage", "free-out-of-range", "tools-no-call", "tools-out-of-range", "json_schema-out-of-range",
        "grammar-garbage"])
def test_a_bad_reply_is_a_counted_failure_and_the_episode_flies_on(proxy, tmp_path, mode, fault, reason):
    proxy.faults = {i: fault for i in INJECT_AT}
    result, decisions, records = _fly(proxy.url, mode, tmp_path)
    assert result.info["complete"] and result.mission_time == pytest.approx(20.0)
    assert [d["index"] for d in decisions] == list(range(1, 5)) and result.decisions == 4  # nothing lost
    for i in INJECT_AT:
        bad = decisions[i]
        assert bad["error"] == reason and bad["command"] is None and bad["action"] is None
        assert decisions[i + 1]["messages"][0]["content"].startswith(CORRECTION.format(function="apply_throttle"))
    failed = [d for d in decisions if d["command"] is None]
    assert result.failures == len(failed) >= len(INJECT_AT)
    assert sum(result.failure_reasons.values()) == result.failures
    assert result.failure_reasons[reason.split(":", 1)[0]] >= len(INJECT_AT)
    assert records[-1]["type"] == "result" and records[-1]["failures"] == result.failures


def test_a_reply_slower_than_the_timeout_is_a_counted_failure_and_the_episode_flies_on(proxy, tmp_path):
    proxy.faults = {i: 25.0 for i in INJECT_AT}  # seconds the proxy sits on the real reply
    result, decisions, _ = _fly(proxy.url, "grammar", tmp_path, timeout=10.0)
    assert result.info["complete"] and result.decisions == 4
    for i in INJECT_AT:
        bad = decisions[i]
        assert bad["error"] == (f"backend unavailable: {proxy.url} did not answer within 10 s (0 retries); "
                                "check the server or raise timeout")
        assert bad["command"] is None and bad["latency_s"] >= 10.0  # it waited out the timeout, then flew on
    failed = [d for d in decisions if d["command"] is None]  # on a loaded machine a real reply may time out too
    assert result.failures == len(failed) and set(result.failure_reasons) == {"backend unavailable"}
