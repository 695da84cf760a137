"""The paper's prompting strategies as named, composable choices (`augmented+fewshot`, `cot`, ...).

A `Strategy` says which system prompt, which observation text, which action format and whether
the manual few-shot replies are used; the operator does the rest. `tuned` is the prompt a
fine-tuned model is trained on and flown with (`training/dataset.py` renders it with these very
functions): a short system prompt, the compact observation, no few-shot turns and no history;
`tuned+discrete` replies with the paper's vessel-frame `perform_action` and reads the observation in
that vessel frame. How a strategy is worded is its game's (`agent.games.<game>`: pe1's
`system_prompt(strategy, instructions)` and `user_message(strategy, features, first)` in
`agent.games.pe1.prompts`); a strategy itself is game-free, so every game parses the same specs. Parsing a spec checks the
combination once, so a typo fails before a model is loaded.
"""
from __future__ import annotations

from dataclasses import dataclass


STYLES = ("raw", "verbose", "compact", "cot", "finetuned", "tuned")

# token -> what it sets; "augmented" is the paper's verbose style, "compact" the same facts, shorter.
TOKENS = {
    "baseline": {"style": "raw"},
    "augmented": {"style": "verbose"},
    "verbose": {"style": "verbose"},
    "compact": {"style": "compact"},
    "augmented:compact": {"style": "compact"},
    "augmented:verbose": {"style": "verbose"},
    "fewshot": {"fewshot": True},
    "cot": {"style": "cot"},
    "finetuned": {"style": "finetuned"},
    "tuned": {"style": "tuned"},
    "discrete": {"discrete": True},
    "reasoning": {"reasoning": True},
}


class StrategyError(ValueError):
    """A strategy spec that names an unknown part or an impossible combination."""


@dataclass(frozen=True)
class Strategy:
    """One way of prompting: observation style, few-shot replies, action format, reasoning."""

    style: str = "verbose"
    fewshot: bool = False
    reasoning: bool = False
    discrete: bool = False  # the paper's vessel-frame perform_action instead of apply_throttle

    @property
    def name(self) -> str:
        """The canonical spec, e.g. `augmented+fewshot`; parse(name) gives this strategy back."""
        base = {"raw": "baseline", "verbose": "augmented", "compact": "compact"}.get(self.style, self.style)
        parts = [base] + (["fewshot"] if self.fewshot else []) + (["reasoning"] if self.reasoning and self.style != "cot" else [])
        if self.discrete and self.style not in ("cot", "finetuned"):
            parts.append("discrete")
        return "+".join(parts)

    @property
    def action_name(self) -> str:
        """The function the model calls: the paper's CoT and fine-tuned agents used discrete actions."""
        return "perform_action" if self.discrete or self.style in ("cot", "finetuned") else "apply_throttle"

    @property
    def wants_reasoning(self) -> bool:
        """Whether the reply grammar starts with a bounded reasoning string (always for CoT)."""
        return self.reasoning or self.style == "cot"

    @property
    def keeps_history(self) -> bool:
        """Whether earlier turns are sent again. A tuned model decides from the one observation it
        was trained on (system + one user message), so its prompt never grows."""
        return self.style != "tuned"

    @property
    def pins_first_message(self) -> bool:
        """The CoT example lives in the first user message, so trimming must keep it."""
        return self.style == "cot"


def parse(spec: str | Strategy) -> Strategy:
    """`augmented+fewshot` -> Strategy; unknown parts and impossible mixes fail with the choices."""
    if isinstance(spec, Strategy):
        return spec
    settings: dict = {}
    for token in [t.strip().lower() for t in str(spec).split("+") if t.strip()]:
        if token not in TOKENS:
            raise StrategyError(
                f"unknown strategy part {token!r} in {spec!r}; choose from {', '.join(TOKENS)} joined by '+', "
                "e.g. augmented+fewshot")
        for key, value in TOKENS[token].items():
            if key == "style" and settings.get("style", value) != value:
                raise StrategyError(f"strategy {spec!r} names two observation styles ({settings['style']}, {value}); pick one")
            settings[key] = value
    if not settings:
        raise StrategyError("empty strategy; try augmented+fewshot, cot, finetuned or baseline")
    strategy = Strategy(**{"style": "verbose", **settings})
    if strategy.discrete and strategy.style in ("cot", "finetuned"):  # discrete already: one canonical value
        strategy = Strategy(strategy.style, strategy.fewshot, strategy.reasoning, False)
    if strategy.style == "tuned" and (strategy.fewshot or strategy.reasoning):
        raise StrategyError(f"strategy {spec!r}: a tuned model answers with the action alone, from one observation; "
                            "use tuned or tuned+discrete")
    if strategy.fewshot and strategy.action_name != "apply_throttle":
        raise StrategyError(f"fewshot replies apply an inertial throttle; they combine with baseline, augmented "
                            f"or compact, not with {strategy.style}{' and discrete actions' if strategy.discrete else ''}")
    return strategy
