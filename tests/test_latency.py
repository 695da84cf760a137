"""Calibrated latency: the cost model recovers what it is fitted on, charges the same episode the
same way every time, and differs between seeds as real timing does. The model is scripted (the only
fake here); the simulator and the control loop are the real ones."""
import json

import numpy as np
import pytest

import sim
from agent import LLMOperator, run_episode
from comparison.running.calibration import file_name, load_for
from agent.latency import FEATURES, features, fit, load
from agent.loop import check_latency, parse_latency
from agent.transcript import read
from backends import Decision

TRUE_MS = {"call": 40.0, "new_prompt_tokens": 6.0, "sampled_tokens": 30.0, "forced_tokens": 4.0, "attention_kpos": 0.9}


def _samples(rng, n=120, noise=0.03):
    out = []
    for i in range(n):
        cached = int(rng.integers(0, 1800))
        new = int(rng.choice([80, 90, 250, 450, 900]))
        forced = int(rng.integers(5, 20))
        sampled = int(rng.choice([8, 10, 40, 90]))
        s = {"leg": i % 4, "prompt_tokens": cached + new, "cached_tokens": cached,
             "completion_tokens": sampled + forced, "forced_tokens": forced}
        true = float(features(s) @ np.array([TRUE_MS[f] for f in FEATURES])) / 1000
        s["wall_s"] = s["cpu_s"] = true * float(np.exp(rng.normal(0, noise)))
        out.append(s)
    return out


def _model(**kw):
    samples = _samples(np.random.default_rng(0))
    return fit(samples, model="scripted", groups=[s["leg"] for s in samples],
               profile={"name": "onboard", "threads": 1, "n_ctx": 2048}, **kw)


def test_the_fit_recovers_known_costs_and_says_how_well_it_predicts_a_held_out_leg():
    cm = _model()
    for name in ("new_prompt_tokens", "sampled_tokens", "attention_kpos"):
        assert cm.coefficients_ms[name] == pytest.approx(TRUE_MS[name], rel=0.1), name
    # a fixed overhead and a few forced tokens a call are hard to tell apart under 3% noise on
    # seconds-long calls; what matters is that fresh decisions are predicted well
    fresh = _samples(np.random.default_rng(1), n=200, noise=0.0)
    rel = np.array([abs(cm.predict(s) / s["wall_s"] - 1) for s in fresh])
    assert np.median(rel) < 0.02 and rel.max() < 0.08
    assert cm.fit["r2"] > 0.98
    assert cm.fit["in_sample"]["n"] == 120 and cm.fit["in_sample"]["median_rel_error"] < 0.05
    assert set(cm.fit["held_out"]) == {"0", "1", "2", "3"}
    assert all(e["worst_rel_error"] < 0.25 for e in cm.fit["held_out"].values())
    # the attention term is what tells a long context from a short one with the same new tokens
    short = {"prompt_tokens": 180, "cached_tokens": 100, "completion_tokens": 20, "forced_tokens": 10}
    long = {"prompt_tokens": 1880, "cached_tokens": 1800, "completion_tokens": 20, "forced_tokens": 10}
    true_extra = TRUE_MS["attention_kpos"] * (80 * 1700 + 20 * 1700) / 1000 / 1000  # 153 ms
    assert cm.predict(long) - cm.predict(short) == pytest.approx(true_extra, rel=0.15)


class Step:
    """A decision as the charge function sees it."""

    def __init__(self, source="model", prompt=500, cached=400, completion=20, forced=9):
        self.source, self.prompt_tokens, self.cached_tokens = source, prompt, cached
        self.completion_tokens, self.forced_tokens = completion, forced


def test_charges_are_a_function_of_token_counts_and_seed_only():
    cm = _model()
    steps = [Step(prompt=500 + 100 * i, cached=400 + 100 * i) for i in range(30)]
    a, b = cm.charger(seed=3), cm.charger(seed=3)
    first = [a(s) for s in steps]
    assert first == [b(s) for s in steps]  # to the last digit
    other = [cm.charger(seed=4)(s) for s in steps]
    assert other != first
    # the jitter is the calibration's own spread: every ratio is one of its residuals
    ratios = np.log(np.array(first) / np.array([cm.predict(s) for s in steps]))
    assert all(np.isclose(r, cm.residuals).any() for r in ratios)
    # hand-written replies and baselines ask no model: no mission time, no draw from the stream
    c = cm.charger(seed=3)
    assert c(Step(source="fewshot")) == 0.0 and c(Step(source="policy")) == 0.0
    assert [c(s) for s in steps] == first


def test_a_stored_cost_model_charges_exactly_as_the_fitted_one(tmp_path):
    cm = _model(machine={"cpu": "test"})
    job = {"subject": "scripted@default", "model": "scripted", "profile": {"name": "onboard", "threads": 1, "n_ctx": 2048}}
    path = cm.save(tmp_path / file_name(job))
    assert path.name == "scripted@onboard.json"
    again = load_for(job, tmp_path)
    steps = [Step(prompt=p, cached=p - 90) for p in range(200, 2000, 150)]
    assert [again.charger(7)(s) for s in steps] == [cm.charger(7)(s) for s in steps]
    assert again.digest() == cm.digest() and again.machine == {"cpu": "test"}

    two_threads = {**job, "profile": {**job["profile"], "threads": 2}}
    with pytest.raises(ValueError, match="calibrated with threads=1, this run has 2"):
        load_for(two_threads, tmp_path)
    (tmp_path / "foreign.json").write_text(json.dumps({"hello": 1}))
    with pytest.raises(ValueError, match="not a cost model file"):
        load(tmp_path / "foreign.json")
    with pytest.raises(ValueError, match="no cost model at"):
        load(tmp_path / "missing.json")


def test_calibrated_latency_needs_a_cost_model_and_is_a_valid_mode():
    assert check_latency("Calibrated") == "calibrated" and check_latency("250") == 250.0
    with pytest.raises(ValueError, match="needs a cost model"):
        parse_latency("calibrated")


class Replies:
    """A scripted model speaking the Backend interface, with token counts like a real one's."""

    name, mode, context_length = "scripted", "free", 4096

    def __init__(self):
        self.calls = 0

    def count_tokens(self, text):
        return len(text.split())

    def describe(self):
        return {"backend": "scripted"}

    def decide(self, messages, fmt, *, max_tokens=64, temperature=0.0, seed=None):
        self.calls += 1
        text = 'apply_throttle({"throttle": [1, 0, 0]})' if self.calls % 3 else 'apply_throttle({"throttle": [0, 1, 0]})'
        prompt = sum(self.count_tokens(m["content"]) + 6 for m in messages)
        return Decision(text, fmt.parse_free(text), None, 0.001, prompt, max(prompt - 80, 0), 19, forced_tokens=9)


def test_calibrated_episodes_repeat_exactly_and_seeds_differ_through_the_jitter(tmp_path):
    cm = _model()

    def fly(seed, path):
        return run_episode(sim.make("pe1_e1_i3", episode_timeout=120.0), LLMOperator(Replies(), "compact"), seed=seed,
                           latency="calibrated", cost_model=cm, transcript=path)

    a, b, c = fly(0, tmp_path / "a.jsonl"), fly(0, tmp_path / "b.jsonl"), fly(1, tmp_path / "c.jsonl")
    assert a.closest_approach == b.closest_approach and a.charged_latency_total == b.charged_latency_total
    assert c.closest_approach != a.closest_approach and c.charged_latency_total != a.charged_latency_total
    decisions = [r for r in read(tmp_path / "a.jsonl") if r["type"] == "decision"]
    for d in decisions:  # charged = prediction x a calibration residual; the measured 1 ms plays no part
        assert d["predicted_s"] == pytest.approx(cm.predict(d))
        assert np.isclose(np.log(d["charged_s"] / d["predicted_s"]), cm.residuals).any()
    assert a.forced_tokens == 9 * a.decisions
    assert a.latency_fit["wall"]["n"] == a.decisions and a.latency_fit["wall"]["measured_mean_ms"] < 5


def test_a_tuned_models_calibration_flies_its_own_short_prompt_first():
    """Fitted only on the untuned prompts, the tuned SmolLM2's cost model overcharged its own
    decisions by 32% in the finetune study; its calibration now starts with its own prompt."""
    import backends
    from agent.calibration import WORKLOADS, Leg, own_strategy, calibrate, legs_for

    assert legs_for("quick") == WORKLOADS["quick"]
    assert legs_for("quick", "tuned+discrete") == (Leg("tuned+discrete", "constrained", "pe1_e1_i3", 30.0),
                                                   *WORKLOADS["quick"])
    assert own_strategy("smollm2-135m-q4_0-mpc-discrete") == "tuned+discrete"
    assert own_strategy("smollm2-135m") is None and own_strategy("/some/file.gguf") is None
    engine = backends.load("smollm2-135m-q4_0-mpc-discrete", threads=1)
    try:
        cm = calibrate(engine, model="smollm2-135m-q4_0-mpc-discrete", workload="quick", own_strategy="tuned+discrete",
                       profile={"name": "t", "threads": 1, "n_ctx": 4096, "memory_gib": 0})
    finally:
        engine.close()
    assert cm.meta["legs"][0] == "tuned+discrete constrained pe1_e1_i3 30s"
    own = [s for s in cm.samples if s["leg"] == 0]
    others = [s for s in cm.samples if s["leg"] > 0]
    assert len(own) >= 5 and others
    assert max(s["prompt_tokens"] for s in own) < min(s["prompt_tokens"] for s in others)  # the short prompt
