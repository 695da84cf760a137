"""Operators: what turns an observation into a throttle command, language model or not.

Every operator answers `decide(observation) -> OperatorDecision`; the control loop neither knows
nor cares whether a model, a few-shot rule or a Lambert solver produced it, which is what lets the
baselines share the episode loop, the transcripts and the comparison tables with the models.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from agent.conversation import Conversation
from agent.features import Features, observe
from agent.fewshot import FewShotSchedule
from agent.prompts import CORRECTION
from agent.strategies import Strategy, parse
from backends.base import BackendError, ContextOverflowError

BODY, INERTIAL = 0, 1  # KSPDG ref_frame codes
DEFAULT_BUDGET = 2048  # prompt tokens of history kept by default (see Conversation for trimming)


@dataclass(frozen=True)
class Command:
    """A throttle to hold: three components in `ref_frame` (0 body, 1 inertial), each in [-1, 1]."""

    throttle: tuple[float, float, float]
    ref_frame: int

    def kspdg_action(self, duration: float) -> dict[str, Any]:
        """The KSPDG action dict that holds this throttle for `duration` seconds."""
        return {"burn_vec": [*map(float, self.throttle), float(duration)], "ref_frame": self.ref_frame, "vec_type": 0}


COAST = Command((0.0, 0.0, 0.0), BODY)


@dataclass
class OperatorDecision:
    """One decision as the transcript records it. `command` is None when the reply failed."""

    command: Command | None
    source: str  # "model", "fewshot" or "policy"
    latency_s: float
    text: str = ""
    action: dict[str, Any] | None = None
    error: str | None = None
    new_messages: list[dict[str, str]] = field(default_factory=list)
    prompt_tokens: int = 0
    cached_tokens: int = 0
    completion_tokens: int = 0


class Operator(Protocol):
    """The one interface the control loop needs."""

    name: str

    def reset(self) -> None: ...

    def decide(self, observation: np.ndarray) -> OperatorDecision: ...

    def describe(self) -> dict[str, Any]: ...


def command_from_action(action: Any) -> Command:
    """A parsed backend action -> the command it means (inertial throttle or vessel-frame keys)."""
    if hasattr(action, "throttle"):
        return Command(tuple(float(x) for x in action.throttle), INERTIAL)
    forward = {"forward": 1.0, "backward": -1.0, "none": 0.0}[action.ft]
    right = {"right": 1.0, "left": -1.0, "none": 0.0}[action.rt]
    down = {"down": 1.0, "up": -1.0, "none": 0.0}[action.dt]
    return Command((forward, right, down), BODY)


def action_dict(action: Any) -> dict[str, Any]:
    """A parsed action as plain JSON data for transcripts."""
    if hasattr(action, "throttle"):
        out: dict[str, Any] = {"throttle": [float(x) for x in action.throttle]}
    else:
        out = {"ft": action.ft, "rt": action.rt, "dt": action.dt}
    if getattr(action, "reasoning", None):
        out["reasoning"] = action.reasoning
    return out


class LLMOperator:
    """A language model flying with one strategy: builds the conversation, asks, parses, corrects."""

    def __init__(self, backend: Any, strategy: str | Strategy = "augmented+fewshot", *,
                 max_tokens: int | None = None, temperature: float = 0.0, seed: int | None = 0,
                 reasoning_max_chars: int = 160, context_budget: int | None = None,
                 max_turns: int | None = None, fewshot: FewShotSchedule | None = None,
                 horizon: float = 300.0) -> None:
        from grammars import action_format

        self.backend = backend
        self.strategy = parse(strategy)
        self.format = action_format(self.strategy.action_name, reasoning=self.strategy.wants_reasoning,
                                    reasoning_max_chars=reasoning_max_chars)
        # None: the backend's safe budget for the format (what the grammar can emit; 256 in free mode).
        self.max_tokens = max_tokens
        reserve = max_tokens or (48 + (reasoning_max_chars // 2 if self.strategy.wants_reasoning else 0))
        self.temperature = temperature
        self.seed = seed
        self.horizon = horizon
        self.max_turns = max_turns
        context = int(getattr(backend, "context_length", 4096) or 4096)
        # History beyond ~2k tokens buys small models nothing but attention time on a CPU.
        self.context_budget = context_budget or max(256, min(context - reserve - 64, DEFAULT_BUDGET))
        self.fewshot = (fewshot or FewShotSchedule()) if self.strategy.fewshot else None
        self.name = f"{getattr(backend, 'name', 'model')}:{self.strategy.name}"
        self.reset()

    def reset(self) -> None:
        """A fresh conversation for a new episode."""
        free = getattr(self.backend, "mode", "constrained") == "free"
        system = self.strategy.system_prompt(self.format.instructions if free else None)
        self.conversation = Conversation(system, self.backend.count_tokens, budget=self.context_budget,
                                         max_turns=self.max_turns)
        self._pending_correction: str | None = None
        self._first = True
        if self.fewshot:
            self.fewshot.reset()

    def describe(self) -> dict[str, Any]:
        """What produced the decisions, for results and transcripts (never a secret)."""
        info = dict(self.backend.describe()) if hasattr(self.backend, "describe") else {}
        info.setdefault("remote", bool(getattr(self.backend, "remote", False)))
        info.update(strategy=self.strategy.name, action_format=self.format.name,
                    mode=getattr(self.backend, "mode", "constrained"), max_tokens=self.max_tokens,
                    temperature=self.temperature, seed=self.seed)
        return info

    def decide(self, observation: np.ndarray) -> OperatorDecision:
        """Ask the model for the next throttle; a bad reply is a failed decision, never an error."""
        features = observe(observation, self.horizon)
        user = self.strategy.user_message(features, first=self._first)
        correction = self._pending_correction
        if correction:
            user = correction + "\n" + user
            self._pending_correction = None
        first, self._first = self._first, False
        manual = self.fewshot.check(features) if self.fewshot else None
        pin = manual is not None or (first and self.strategy.pins_first_message)
        self.conversation.add("user", user, pinned=pin)
        if manual is not None:
            return self._manual(features, manual, user)

        start = time.perf_counter()
        try:
            decision = self.backend.decide(self.conversation.messages(), self.format, max_tokens=self.max_tokens,
                                           temperature=self.temperature, seed=self.seed)
        except BackendError as exc:
            # A dead server, a timeout, a prompt over the context: a counted failure, never the end of
            # the flight. Nothing was answered, so the question is withdrawn and asked afresh (first
            # message, correction and all) at the next decision, which is also the reconnect (the SDK
            # retries with backoff); over the context, the history is cut shorter first.
            self.conversation.pop()
            self._first, self._pending_correction = first, correction
            overflow = isinstance(exc, ContextOverflowError)
            if overflow:
                self.conversation.shrink()
            return OperatorDecision(command=None, source="model", latency_s=time.perf_counter() - start,
                                    error=f"{'context overflow' if overflow else 'backend unavailable'}: {exc}",
                                    new_messages=[{"role": "user", "content": user}])
        self.conversation.add("assistant", decision.text, pinned=pin)
        new = [{"role": "user", "content": user}, {"role": "assistant", "content": decision.text}]
        common = dict(source="model", latency_s=decision.latency_s, text=decision.text, new_messages=new,
                      prompt_tokens=decision.prompt_tokens, cached_tokens=decision.cached_tokens,
                      completion_tokens=decision.completion_tokens)
        if decision.action is None:
            self._pending_correction = CORRECTION.format(function=self.format.name)
            return OperatorDecision(command=None, error=decision.error or "no valid action in the reply", **common)
        return OperatorDecision(command=command_from_action(decision.action), action=action_dict(decision.action), **common)

    def _manual(self, features: Features, manual: Any, user: str) -> OperatorDecision:
        """A hand-written reply stands in for the model at this decision (no model call)."""
        start = time.perf_counter()
        throttle = manual.throttle(features)
        reasoning = manual.reasoning(throttle)
        from grammars import ThrottleAction

        with_reasoning = self.strategy.wants_reasoning
        action = ThrottleAction(throttle=tuple(round(float(x), 2) for x in throttle),
                                reasoning=reasoning if with_reasoning else None)
        text = self.format.serialise(action)
        if not with_reasoning:
            text = reasoning + "\n" + text
        self.conversation.add("assistant", text, pinned=True)
        return OperatorDecision(
            command=command_from_action(action), source="fewshot", latency_s=time.perf_counter() - start,
            text=text, action=action_dict(action),
            new_messages=[{"role": "user", "content": user}, {"role": "assistant", "content": text}])
