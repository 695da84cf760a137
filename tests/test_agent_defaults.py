"""What `agent run` flies when a user names no strategy or mode, and the study it rests on.

The defaults come from results/paper (the README's "The paper's ablations"): an untuned model flies
the compact facts with the hand-written replies, with the bare call, except Gemma 3 270M on pe1,
which writes a line of text first; the paper's own prompt, when named, keeps that line; a tuned
model keeps the bare call it was trained on.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from agent.build import BASE_MODEL, DEFAULT_MODEL, build_operator, default_mode, default_strategy
from comparison.reading.cells import overall
from comparison.reading.stats import compare
from tests.paper_cells import paper_cells, screened

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = "http://127.0.0.1:9/v1"  # never called: building an operator asks the server nothing


@pytest.mark.parametrize("kwargs,strategy,mode", [
    ({"model": "smollm2-135m", "scenario": "pe1_e1_i3"}, "compact+fewshot", "constrained"),
    ({"model": "smollm2-135m", "scenario": "pe1_e1_i3", "strategy": "augmented+fewshot"},
     "augmented+fewshot", "text"),
    ({"model": "smollm2-135m", "scenario": "pe1_e1_i3", "mode": "free"}, "compact+fewshot", "free"),
    # Gemma through an OpenAI-compatible server: `make setup` installs no Gemma file, and the
    # choice follows the model's name whichever engine serves it (nothing is asked here).
    ({"model": "gemma3-270m", "backend": "openai", "base_url": LOOPBACK, "scenario": "pe1_e1_i3"},
     "compact+fewshot", "text"),
    ({"model": "gemma3-270m", "backend": "openai", "base_url": LOOPBACK, "scenario": "lbg1_lg0_i1"},
     "compact+fewshot", "constrained"),
    ({"model": "smollm2-135m", "scenario": "lbg1_lg0_i1"}, "compact+fewshot", "constrained"),
    ({"model": DEFAULT_MODEL, "scenario": "pe1_e1_i3"}, "tuned+discrete", "constrained"),
])
def test_an_operator_built_without_a_strategy_or_mode_takes_the_studys_choice(kwargs, strategy, mode):
    from agent.strategies import parse

    op = build_operator(threads=1, **kwargs)
    try:
        assert op.strategy == parse(strategy)
        # an OpenAI-compatible server constrains the call with function calling: "tools"
        assert op.mode == ("tools" if mode == "constrained" and kwargs.get("backend") == "openai" else mode)
        assert op.text_chars == (160 if mode == "text" else 0)
    finally:
        op.backend.close()


def test_the_default_mode_is_keyed_by_strategy_not_by_how_it_is_spelled():
    assert default_mode("augmented+fewshot") == default_mode("fewshot+augmented") == "text"
    assert default_mode("compact+fewshot") == default_mode("cot") == default_mode("tuned+discrete") == "constrained"
    assert default_mode("compact+fewshot", "gemma3-270m") == default_mode("fewshot+compact", "gemma3-270m") == "text"
    assert default_mode("compact+fewshot", "gemma3-270m", "sb1") == "constrained"  # measured on pe1 only
    assert default_strategy("pe1") == default_strategy("lbg1") == default_strategy("sb1") == "compact+fewshot"


def _by_scenario(cell: dict[str, dict]) -> dict[str, list[float]]:
    """{scenario: closest approaches}, as the report's tests (comparison.reading.findings) take them."""
    return {sc: row["values"] for sc, row in cell.items()}


def test_the_committed_study_still_supports_the_defaults():
    """If a rerun of results/paper moves these, the defaults must be revisited. For each untuned
    model the default pair ends closest of the cells flown to every scenario at the screen's 3 seeds
    whose replies never failed; a mode a model is given on its own (MODEL_MODES) flies
    significantly closer than the strategy's default there; on the paper's prompt, where the line
    of text is the default, it is significantly closer than the bare call for SmolLM2 and Gemma and
    for no model significantly farther (Qwen's bare call is 15.9 m closer, p = 0.54); and free
    replies (no grammar) did fail where the grammar's never did."""
    from agent.build import MODEL_MODES

    cells = paper_cells()
    failures = lambda cell: sum(row["failed"] for row in cell.values())  # noqa: E731
    screen = screened(cells)
    models = ("smollm2-135m", "gemma3-270m", "qwen2.5-coder-0.5b", "qwen2.5-coder-1.5b")
    assert BASE_MODEL in models
    strategy = default_strategy("pe1")
    for model in models:
        sound = {k: v for k, v in screen.items() if k[0] == model and failures(v) == 0}
        assert min(sound, key=lambda k: overall(sound[k])) == (model, strategy, default_mode(strategy, model)), model
    for (game, model, named), mode in MODEL_MODES.items():
        assert game == "pe1"
        own, usual = cells[(model, named, mode)], cells[(model, named, default_mode(named))]
        test = compare(_by_scenario(own), _by_scenario(usual))
        assert test.difference < 0 and test.p_value < 0.05, (model, test)
    paper = "augmented+fewshot"
    assert default_mode(paper) == "text"
    for model in models:
        text, bare = cells[(model, paper, "text")], cells[(model, paper, "constrained")]
        assert failures(text) == 0, model
        test = compare(_by_scenario(text), _by_scenario(bare))
        if model in ("smollm2-135m", "gemma3-270m"):
            assert test.difference < 0 and test.p_value < 0.05, (model, test)
        else:
            assert test.difference < 0 or test.p_value > 0.05, (model, test)
    assert any(failures(cells[(m, paper, "free")]) > 0 for m in models)
    assert all(failures(cells[(m, s, mode)]) == 0 for m, s, mode in screen if mode != "free")


def test_the_default_model_decides_every_second_and_everything_else_every_five():
    """results/interval-1s: the merged default flies PE1 E1-E4 I3 closer asked every 1 s (5.1 m
    against 7.0 m every 5 s); nothing else was measured at another interval, so it keeps the paper's 5 s."""
    from agent.build import DEFAULT_INTERVAL, default_interval

    assert default_interval(DEFAULT_MODEL) == 1.0
    assert default_interval(BASE_MODEL) == default_interval("smollm2-135m-q4_0-mpc-dagger") == DEFAULT_INTERVAL == 5.0
    assert default_interval(None) == 5.0  # a baseline policy
