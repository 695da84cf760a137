"""An OpenAI-compatible server killed (SIGKILL, as a crash) mid-episode and started again on the same
port: the episode goes on, each decision while it is down is a counted failure, and the operator
reconnects by itself once it is back (the SDK retries each call with backoff)."""
from __future__ import annotations

import json
import threading
import time

import pytest

import backends
import sim
from agent import LLMOperator, run_episode
from agent.transcript import read
from tests.servers import LlamaServer

pytestmark = pytest.mark.slow


def _decisions(path) -> list[dict]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if rec.get("type") == "decision":
            out.append(rec)
    return out


def test_a_server_killed_mid_episode_and_restarted_costs_counted_failures_and_the_episode_goes_on(tmp_path):
    server = LlamaServer(tmp_path / "server.log").start()
    path = tmp_path / "transcript.jsonl"
    outage: dict[str, int] = {}

    def saboteur() -> None:
        while len(_decisions(path)) < 2:
            time.sleep(0.05)
        server.kill()
        outage["killed_after"] = len(_decisions(path))
        while sum(d["command"] is None for d in _decisions(path)) < 2:  # let it fail while down
            time.sleep(0.05)
        server.start()
        outage["back_at"] = len(_decisions(path))

    thread = threading.Thread(target=saboteur, daemon=True)
    try:
        backend = backends.load("smollm2", backend="openai", base_url=server.url, mode="grammar", timeout=60,
                                max_retries=2, n_ctx=2048)  # the server's context: the prompt budget
        thread.start()
        result = run_episode(sim.make("pe1_e1_i3"), LLMOperator(backend, "compact"), seed=0,
                             latency="none", transcript=path)
        thread.join(timeout=5)
    finally:
        server.stop()
    records = list(read(path))
    decisions = [r for r in records if r["type"] == "decision"]
    assert result.info["complete"] and records[-1]["type"] == "result"
    assert [d["index"] for d in decisions] == list(range(1, result.decisions + 1)) and result.decisions == 48
    assert result.failures == sum(d["command"] is None for d in decisions)
    down = [d for d in decisions if (d["error"] or "").startswith("backend unavailable")]
    assert len(down) == result.failure_reasons["backend unavailable"] >= 2
    assert all(d["error"].startswith((f"backend unavailable: cannot connect to {server.url} (",  # down
                                      f"backend unavailable: {server.url} did not answer within 60 s"))  # loading
               for d in down)
    assert all(outage["killed_after"] < d["index"] <= outage["back_at"] + 1 for d in down)  # only while it was down
    after = decisions[outage["back_at"] + 1:]
    assert after and all(d["command"] is not None for d in after)  # reconnected: flying on the model again
