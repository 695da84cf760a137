"""Operators from plain choices (a baseline's name, or a model, backend and strategy), and the defaults.

The CLI, the study worker and the KSPDG adapter all build operators the same way; keeping that
here (not in the CLI) lets each of them import it without importing the command line.
"""
from __future__ import annotations

from typing import Any
from agent import games
from agent.operator import LLMOperator
from agent.strategies import parse
import backends

DEFAULT_MODEL = "smollm2-135m-q4_0-mpc-dagger-merged"  # pe1: the tuned model that flies best, its adapter merged (faster)
BASE_MODEL = "smollm2-135m"  # an untuned model's default: another game, or another --strategy
DEFAULT_SCENARIO = "pe1_e3_i3"
# An untuned model's strategy when none is named, on every game. pe1: the study that chose it is
# results/paper (README, "The paper's ablations": the figures, intervals and tests are there and in
# results/paper/report.md, not here): the compact facts with the hand-written replies flew closest,
# or level with the closest, for each model, at about a quarter of the paper's prompt's new tokens a
# decision. lbg1 and sb1: no study has ranked the strategies there.
DEFAULT_STRATEGY = "compact+fewshot"
# Reply modes: the grammar makes the call only ("constrained"), a line of free text then the call
# ("text", the paper's reply shape with the call still valid), or nothing ("free", the tolerant parser).
MODES = ("constrained", "text", "free")
# The mode a strategy flies in when none is named: "text" where results/paper found the line of
# text flies closer than the bare call and never fails (augmented+fewshot; README, "The paper's
# ablations"); "constrained" for every other strategy (mixed or unmeasured) and for a tuned model,
# which was trained on bare calls.
DEFAULT_MODES = {"augmented+fewshot": "text"}
# Where one model's measured mode differs from its strategy's, per (game, model, strategy): on
# pe1's compact prompt Gemma 3 270M flies closer with the line (README, "The paper's ablations").
MODEL_MODES = {("pe1", "gemma3-270m", "compact+fewshot"): "text"}
DEFAULT_TEXT_CHARS = 160  # "text" mode: longest line before the call (each character costs decode time)
DEFAULT_INTERVAL = 5.0  # seconds between decisions: the paper's agent, and what every study flies unless it says
# Where a study found a model flies closer deciding more often: the merged default decides in about
# 110 ms (charged), and asked every 1 s it flies PE1 E1-E4 I3 at 5.1 m against 7.0 m every 5 s
# (results/interval-1s and results/finetune, 20 seeds; README, "Faster decisions on one thread").
MODEL_INTERVALS = {DEFAULT_MODEL: 1.0}


def default_interval(model: str | None) -> float:
    """Seconds between decisions when --interval is not given: MODEL_INTERVALS for `model` (a
    models.toml name) where a study measured it, else DEFAULT_INTERVAL (baselines included)."""
    return MODEL_INTERVALS.get(model or "", DEFAULT_INTERVAL)


def default_strategy(game: str = "pe1") -> str:
    """The strategy an untuned model flies on `game` when none is named: DEFAULT_STRATEGY on every
    game today (a game whose study ranks another first would name it here)."""
    return DEFAULT_STRATEGY


def default_mode(strategy: Any, model: str | None = None, game: str = "pe1") -> str:
    """The reply mode `strategy` (a name or a Strategy) flies in when none is named: MODEL_MODES
    for `model` on `game` where a study measured it, else DEFAULT_MODES, else constrained."""

    strat = parse(strategy)
    for (where, who, name), mode in MODEL_MODES.items():
        if where == game and who == model and parse(name) == strat:
            return mode
    return next((mode for name, mode in DEFAULT_MODES.items() if parse(name) == strat), "constrained")


def default_model(game: str = "pe1", strategy: str | None = None) -> str:
    """The model `agent run` flies when none is named: the tuned DEFAULT_MODEL on pe1 with the
    strategy it was trained for (or none given); the untuned BASE_MODEL for any other prompt or
    game, since a tuned model only knows its own prompt."""

    tuned = backends.load_registry().get(DEFAULT_MODEL)
    if game != "pe1" or tuned is None or not tuned.strategy:
        return BASE_MODEL
    return DEFAULT_MODEL if strategy is None or parse(strategy) == parse(tuned.strategy) else BASE_MODEL


def build_operator(*, policy: str | None = None, model: str | None = None, backend: str | None = None,
                   strategy: str | None = None, mode: str | None = None, threads: int | None = None,
                   n_ctx: int | None = None, max_tokens: int | None = None, temperature: float = 0.0,
                   seed: int | None = 0, base_url: str | None = None, episode_timeout: float = 240.0,
                   policy_options: dict[str, Any] | None = None, scenario: str | None = None,
                   game: str | None = None, text_chars: int = DEFAULT_TEXT_CHARS, api_key_env: str | None = None,
                   allow_insecure: bool = False, sha256: str | None = None) -> Any:
    """An operator from CLI-style choices: a baseline policy, or a model behind a backend.

    `model` None: `default_model(game, strategy)`.
    `strategy` None: the one a tuned model's models.toml entry names (what it was trained on),
    else `default_strategy(game)`. `mode` None: `default_mode(strategy, model, game)`. `scenario` (or `game`:
    pe1, lbg1, sb1) picks the KSPDG game it flies; pe1 when neither is given. `mode` "text" is
    constrained decoding with a line of free text (at most `text_chars`) before the call.
    `api_key_env` / `allow_insecure`: the key a `base_url` is sent, and whether over plain http to
    another host (the openai engine); `sha256`: what a model given by path must hash to.
    """
    game = games.get(game) if game else games.for_scenario(scenario)
    if policy:
        options = {"episode_timeout": episode_timeout} if policy in ("lambert", "mpc") else {}
        # policy_options: the policy's own knobs
        return games.make_policy(policy, game=game.name, **options, **(policy_options or {}))

    if mode is not None and mode not in MODES:
        raise ValueError(f"mode {mode!r} is not valid; choose from {', '.join(MODES)}")

    if model is None:
        model = default_model(game.name, strategy)

    if strategy is None:
        entry = backends.load_registry().get(model)
        strategy = (entry.strategy if entry else None) or default_strategy(game.name)
    strat = parse(strategy)  # fail on a typo before loading a model
    if mode is None:
        mode = default_mode(strat, model, game.name)
    games.check_strategy(strat, game)

    overrides = {k: v for k, v in {"threads": threads, "n_ctx": n_ctx, "base_url": base_url, "api_key_env": api_key_env,
                                   "allow_insecure": allow_insecure or None, "sha256": sha256}.items() if v is not None}
    engine = backends.load(model, backend=backend, mode="constrained" if mode == "text" else mode,
                           **overrides)
    return LLMOperator(engine, strat, max_tokens=max_tokens, temperature=temperature, seed=seed, game=game,
                       text_chars=text_chars if mode == "text" else 0)
