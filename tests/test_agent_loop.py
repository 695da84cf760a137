"""The control loop: latency is charged to mission time, failures never end an episode, the
transcript keeps every decision as it goes. Uses the real simulator and the real parsers."""
import json
import time

import numpy as np
import pytest

import sim
from agent import LLMOperator, run_episode
from agent.loop import parse_latency
from agent.decision import INERTIAL
from agent.games.pe1.policies import NaivePolicy
from agent.transcript import read
from backends import Decision


class ScriptedReplies:
    """Stands in for a model (the only fake here): replies from a script, parsed by the real
    free-mode parser, latency from a real sleep. Speaks the Backend interface."""

    name = "scripted"
    mode = "free"
    context_length = 4096

    def __init__(self, replies, sleep=0.0):
        self.replies = list(replies)
        self.sleep = sleep
        self.calls = 0
        self.seen = []

    def count_tokens(self, text):
        return len(text.split())

    def describe(self):
        return {"backend": "scripted"}

    def decide(self, messages, action_format, *, max_tokens=64, temperature=0.0, seed=None):
        start = time.perf_counter()
        time.sleep(self.sleep)
        self.seen.append(messages)
        text = self.replies[self.calls % len(self.replies)]
        self.calls += 1
        try:
            action, error = action_format.parse_free(text), None
        except Exception as exc:  # the parser's rejection, as a Decision would carry it
            action, error = None, str(exc)
        return Decision(text=text, action=action, error=error, latency_s=time.perf_counter() - start,
                        prompt_tokens=sum(self.count_tokens(m["content"]) for m in messages), cached_tokens=0,
                        completion_tokens=self.count_tokens(text))


GARBAGE = ["I think we should go fast!", '{"throttle": [0.5, "left"]}', "throttles: [2.5, nan, 1]", "",
           "apply_throttle(", "```json\n{}\n```"]


def test_garbage_replies_complete_the_episode_with_every_failure_counted(tmp_path):
    backend = ScriptedReplies(GARBAGE)
    op = LLMOperator(backend, "augmented")
    result = run_episode(sim.make("pe1_e1_i3"), op, seed=1, latency="none", transcript=tmp_path / "t.jsonl")
    assert result.mission_time >= 240.0 and not result.captured
    assert result.decisions == backend.calls == 48  # one every 5 s, t = 0 ... 235
    assert result.failures == result.decisions and result.failure_rate == 1.0
    assert sum(result.failure_reasons.values()) == result.failures
    # The paper's correction message goes to the model with the next observation.
    assert "Error: you did not call a function" in backend.seen[1][-1]["content"]
    # Coasting on failure: no fuel was burnt.
    assert result.pursuer_fuel_usage == pytest.approx(0.0, abs=1e-9)


def test_valid_free_text_replies_are_flown_in_the_inertial_frame(tmp_path):
    backend = ScriptedReplies(['apply_throttle({"throttle": [0.0, 1.0, 0.0]})'])
    op = LLMOperator(backend, "augmented")
    result = run_episode(sim.make("pe1_e1_i3"), op, seed=0, latency="none", transcript=tmp_path / "t.jsonl")
    assert result.failures == 0 and result.pursuer_fuel_usage > 100
    decisions = [r for r in read(tmp_path / "t.jsonl") if r["type"] == "decision"]
    assert decisions[0]["command"] == {"throttle": [0.0, 1.0, 0.0], "ref_frame": INERTIAL}


def test_latency_passes_in_the_world_while_the_previous_command_is_held(tmp_path):
    reply = 'apply_throttle({"throttle": [1.0, 0.0, 0.0]})'
    op = LLMOperator(ScriptedReplies([reply]), "augmented")
    path = tmp_path / "t.jsonl"
    result = run_episode(sim.make("pe1_e1_i3"), op, seed=0, latency=2000, interval=5.0, transcript=path)
    records = list(read(path))
    decisions = [r for r in records if r["type"] == "decision"]
    assert all(d["charged_s"] == pytest.approx(2.0) for d in decisions)
    assert result.charged_latency_total == pytest.approx(2.0 * result.decisions)
    # per-decision charges are kept, so a reader can recompute a median, not only the mean
    assert (result.charged_latency_p50, result.charged_latency_p95, result.charged_latency_max) == pytest.approx((2.0, 2.0, 2.0))
    assert result.mission_time >= result.charged_latency_total
    # The first 2 s pass coasting (nothing to hold yet), then the answer fires; every command is
    # flown in KSPDG steps of the action duration (0.4 s), cut short only where the command changes.
    steps = [r for r in records if r["type"] == "step"]
    t = np.array([r["t"] for r in steps])
    assert np.diff(t).max() == pytest.approx(0.4) and np.diff(t).min() > 0.0
    assert all(r["throttle"] == [0.0, 0.0, 0.0] for r in steps[1:] if r["t"] <= 2.0 + 1e-9)
    assert np.isclose(t, 2.0).any() and steps[int(np.searchsorted(t, 2.0 + 1e-9))]["throttle"] == [1.0, 0.0, 0.0]
    # Later latency windows hold the previous answer.
    assert all(r["throttle"] == [1.0, 0.0, 0.0] for r in steps if 5.0 < r["t"] <= 7.0 + 1e-9)
    assert np.isclose(t, 7.0).any()
    # Decisions start every 5 s of mission time.
    assert [d["t"] for d in decisions[:4]] == pytest.approx([0.0, 5.0, 10.0, 15.0])


def test_measured_latency_is_charged_from_the_wall_clock(tmp_path):
    op = LLMOperator(ScriptedReplies(['apply_throttle({"throttle": [1, 0, 0]})'], sleep=0.05), "augmented")
    result = run_episode(sim.make("pe1_e1_i3", episode_timeout=30.0), op, seed=0, latency="measured")
    assert result.decisions == 6  # t = 0, 5, ..., 25
    assert result.charged_latency_total >= 6 * 0.05
    assert result.latency_p50 >= 0.05


def test_a_slow_operator_flies_stale_commands_for_longer():
    fast = run_episode(sim.make("pe1_e1_i3"), NaivePolicy(), seed=0, latency="none")
    slow = run_episode(sim.make("pe1_e1_i3"), NaivePolicy(), seed=0, latency=7000)
    # Deciding every 7 s instead of every 5 s: fewer decisions in the same mission time.
    assert slow.decisions < fast.decisions
    assert slow.charged_latency_total == pytest.approx(7.0 * slow.decisions)


def test_a_crash_mid_episode_keeps_every_finished_decision_in_the_transcript(tmp_path):
    class Dies(ScriptedReplies):
        def decide(self, *a, **k):
            if self.calls == 5:
                raise RuntimeError("power cut")
            return super().decide(*a, **k)

    path = tmp_path / "t.jsonl"
    with pytest.raises(RuntimeError, match="power cut"):
        run_episode(sim.make("pe1_e1_i3"), LLMOperator(Dies(['apply_throttle({"throttle": [1, 0, 0]})']), "augmented"),
                    seed=0, latency="none", transcript=path)
    records = list(read(path))
    assert [r["index"] for r in records if r["type"] == "decision"] == [1, 2, 3, 4, 5]
    assert records[-1]["type"] == "result" and records[-1]["info"]["complete"] is False


def test_the_transcript_never_holds_the_api_key(tmp_path, monkeypatch):
    key = "sk-test-" + "z" * 40
    monkeypatch.setenv("OPENAI_API_KEY", key)
    op = LLMOperator(ScriptedReplies([f"my key is {key}"]), "augmented")
    run_episode(sim.make("pe1_e1_i3", episode_timeout=20.0), op, seed=0, latency="none", transcript=tmp_path / "t.jsonl")
    text = (tmp_path / "t.jsonl").read_text()
    assert key not in text and "[redacted]" in text


@pytest.mark.parametrize("value,ok", [("measured", True), ("none", True), ("250", True), (0, True),
                                      ("fast", False), ("-5", False), ("inf", False)])
def test_latency_option_values(value, ok):
    if ok:
        parse_latency(value)
    else:
        with pytest.raises(ValueError, match="latency"):
            parse_latency(value)


def test_commands_fly_in_kspdg_steps_of_the_action_duration_and_kspdgs_metric_is_sampled_there(tmp_path):
    from agent.games.pe1.policies import PredictivePolicy

    runs = {}
    for duration in (0.4, 5.0):
        path = tmp_path / f"{duration}.jsonl"
        runs[duration] = run_episode(sim.make("pe1_e1_i3"), NaivePolicy(), seed=0, latency="none",
                                     action_duration=duration, transcript=path)
        t = np.array([r["t"] for r in read(path) if r["type"] == "step"])
        assert np.diff(t).max() == pytest.approx(duration)
        assert runs[duration].info["action_duration"] == duration and runs[duration].info["roll_deg"] == 37.0
    fine, coarse = runs[0.4], runs[5.0]
    # the naive pursuer flies the same trajectory either way (body-frame forward only) ...
    assert fine.closest_approach_continuous == pytest.approx(coarse.closest_approach_continuous, abs=1e-6)
    # ... but KSPDG, sampling at the end of each step, sees it 0.4 s or 5 s at a time (78 m/s at CA)
    assert coarse.closest_approach - coarse.closest_approach_continuous > 5.0
    assert 0.0 <= fine.closest_approach - fine.closest_approach_continuous < 1.0
    with pytest.raises(ValueError, match="action_duration"):
        run_episode(sim.make("pe1_e1_i3"), PredictivePolicy(), action_duration=12.0)


def test_the_operator_flies_in_the_envs_body_frame():
    class Records(NaivePolicy):
        roll_deg = None

        def decide(self, observation):
            self.seen = self.roll_deg
            return super().decide(observation)

    op = Records()
    run_episode(sim.make("pe1_e1_i1", episode_timeout=5.0), op, seed=0, latency="none")
    assert op.seen == sim.make("pe1_e1_i1").roll_deg == 57.5
    run_episode(sim.make("pe1_e1_i1", episode_timeout=5.0, roll_deg=12.0), op, seed=0, latency="none")
    assert op.seen == 12.0
