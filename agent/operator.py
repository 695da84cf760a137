"""Operators: what turns an observation into a throttle command, language model or not.

Every operator answers `decide(observation) -> OperatorDecision`; the control loop neither knows
nor cares whether a model, a few-shot rule or a Lambert solver produced it, which is what lets the
baselines share the episode loop, the transcripts and the comparison tables with the models.

Operators that convert between the inertial and the body frame (the CoT prompt's vessel-frame
prograde, Lambert's body throttles) read their `roll_deg` attribute: the body frame's roll of the
scenario (`sim.frames`). `agent.loop.run_episode` sets it from the env before every episode; the
KSPDG adapter takes it as an argument.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from agent import games
from agent.conversation import Conversation
from agent.decision import (BODY, COAST, INERTIAL, Command, Operator, OperatorDecision,  # noqa: F401 (re-exported)
                            action_dict, command_from_action)
from agent.games.pe1.features import DEFAULT_HORIZON, Features
from agent.fewshot import FewShotSchedule
from agent.strategies import Strategy, parse
from backends.base import FREE_MAX_TOKENS, BackendError, ContextOverflowError
from grammars import ThrottleAction, action_format
from sim.frames import DEFAULT_ROLL_DEG

CORRECTION = "Error: you did not call a function. Remember to use {function} at the end of every response."
DEFAULT_BUDGET = 2048  # prompt tokens of history kept by default (see Conversation for trimming)


class LLMOperator:
    """A language model flying with one strategy: builds the conversation, asks, parses, corrects."""

    def __init__(self, backend: Any, strategy: str | Strategy = "augmented+fewshot", *,
                 max_tokens: int | None = None, temperature: float = 0.0, seed: int | None = 0,
                 reasoning_max_chars: int = 160, context_budget: int | None = None,
                 max_turns: int | None = None, fewshot: FewShotSchedule | None = None,
                 horizon: float = DEFAULT_HORIZON, game: str | games.Game | None = None,
                 text_chars: int = 0) -> None:
        self.backend = backend
        self.strategy = parse(strategy)
        self.game = games.get(game)  # what the observations are and how they are worded (pe1 by default)
        games.check_strategy(self.strategy, self.game)
        free = getattr(backend, "mode", "constrained") == "free"
        # text_chars > 0, constrained: a line of free text (at most that long) before the call, as
        # the paper's replies and the few-shot ones are written; the grammar still makes the call valid.
        self.text_chars = 0 if free else int(text_chars)
        self.format = action_format(self.strategy.action_name, reasoning=self.strategy.wants_reasoning,
                                    reasoning_max_chars=reasoning_max_chars, preamble_max_chars=self.text_chars)
        # the hand-written replies keep one shape in every mode: their text, a newline, the call
        self.call_format = action_format(self.strategy.action_name, reasoning=self.strategy.wants_reasoning,
                                         reasoning_max_chars=reasoning_max_chars)
        # None: the backend's safe budget for the format (what the grammar can emit; 256 in free mode).
        self.max_tokens = max_tokens
        # The room the reply needs, as the backend will ask for it (backends.base): 256 tokens in
        # free mode, the format's safe budget when constrained. History that leaves less than that
        # free overflows the context at every long prompt.
        reserve = max_tokens or (FREE_MAX_TOKENS if free else max(
            self.format.max_tokens,
            48 + (reasoning_max_chars // 2 if self.strategy.wants_reasoning else 0) + self.text_chars // 2))
        self.temperature = temperature
        self.seed = seed
        self.horizon = horizon
        self.roll_deg = DEFAULT_ROLL_DEG  # the scenario's, set by the control loop
        self.max_turns = max_turns
        context = int(getattr(backend, "context_length", 4096) or 4096)
        # History beyond ~2k tokens buys small models nothing but attention time on a CPU.
        self.context_budget = context_budget or max(256, min(context - reserve - 64, DEFAULT_BUDGET))
        self.fewshot = (fewshot or self.game.fewshot()) if self.strategy.fewshot else None
        self.name = f"{getattr(backend, 'name', 'model')}:{self.strategy.name}"
        self.reset()

    def reset(self) -> None:
        """A fresh conversation and a cold cache for a new episode.

        The cache goes too, so an episode's token counts (and so its calibrated latency) never
        depend on which episode the same process flew before it.
        """
        reset_cache = getattr(self.backend, "reset_cache", None)
        if callable(reset_cache):
            reset_cache()
        free = getattr(self.backend, "mode", "constrained") == "free"
        system = self.game.system_prompt(self.strategy, self.format.instructions if free or self.text_chars else None)
        self.conversation = Conversation(system, self.backend.count_tokens, budget=self.context_budget,
                                         max_turns=self.max_turns)
        self._pending_correction: str | None = None
        self._first = True
        self._unanswered: BackendError | None = None  # the last ask's backend failure, if any
        if self.fewshot:
            self.fewshot.reset()

    @property
    def mode(self) -> str:
        """The reply mode: "constrained" (the call only), "text" (text, then the call) or "free"."""
        return "text" if self.text_chars else getattr(self.backend, "mode", "constrained")

    def describe(self) -> dict[str, Any]:
        """What produced the decisions, for results and transcripts (never a secret)."""
        info = dict(self.backend.describe()) if hasattr(self.backend, "describe") else {}
        info.setdefault("remote", bool(getattr(self.backend, "remote", False)))
        info.update(strategy=self.strategy.name, game=self.game.name, action_format=self.format.name, mode=self.mode,
                    text_chars=self.text_chars or None, max_tokens=self.max_tokens,
                    temperature=self.temperature, seed=self.seed)
        return info

    def decide(self, observation: np.ndarray) -> OperatorDecision:
        """Ask the model for the next throttle; a bad reply is a failed decision, never an error."""
        features = self.game.observe(observation, self.horizon, self.roll_deg)
        user = self.game.user_message(self.strategy, features, self._first)
        if not self.strategy.keeps_history:
            return self._single_turn(user)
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

        decision = self._ask(self.conversation.messages(), user)
        if self._unanswered is not None:
            # Nothing was answered, so the question is withdrawn and asked afresh (first message,
            # correction and all) at the next decision, which is also the reconnect (the SDK retries
            # with backoff); over the context, the history is cut shorter first.
            self.conversation.pop()
            self._first, self._pending_correction = first, correction
            if isinstance(self._unanswered, ContextOverflowError):
                self.conversation.shrink()
            return decision
        self.conversation.add("assistant", decision.text, pinned=pin)
        if decision.command is None:
            self._pending_correction = CORRECTION.format(function=self.format.name)
        return decision

    def _single_turn(self, user: str) -> OperatorDecision:
        """System + this one observation, nothing else (a tuned model's prompt): no history to
        count or trim, no correction carried over, the system prefix cached by the backend."""
        self._first = False
        return self._ask([{"role": "system", "content": self.conversation.system}, {"role": "user", "content": user}], user)

    def _ask(self, messages: list[dict[str, str]], user: str) -> OperatorDecision:
        """One backend call; a reply without a valid action is a failed decision (command None)."""
        cpu_start, start = time.thread_time(), time.perf_counter()
        self._unanswered = None
        try:
            decision = self.backend.decide(messages, self.format, max_tokens=self.max_tokens,
                                           temperature=self.temperature, seed=self.seed)
        except BackendError as exc:
            # A dead server, a timeout, a prompt over the context: a counted failure, never the end
            # of the flight (the caller withdraws the question)
            self._unanswered = exc
            overflow = isinstance(exc, ContextOverflowError)
            return OperatorDecision(command=None, source="model", latency_s=time.perf_counter() - start,
                                    error=f"{'context overflow' if overflow else 'backend unavailable'}: {exc}",
                                    new_messages=[{"role": "user", "content": user}])
        cpu_s = time.thread_time() - cpu_start
        new = [{"role": "user", "content": user}, {"role": "assistant", "content": decision.text}]
        common = dict(source="model", latency_s=decision.latency_s, text=decision.text, new_messages=new,
                      prompt_tokens=decision.prompt_tokens, cached_tokens=decision.cached_tokens,
                      completion_tokens=decision.completion_tokens, forced_tokens=decision.forced_tokens,
                      cpu_s=cpu_s)
        if decision.action is None:
            return OperatorDecision(command=None, error=decision.error or "no valid action in the reply", **common)
        return OperatorDecision(command=command_from_action(decision.action), action=action_dict(decision.action), **common)

    def _manual(self, features: Features, manual: Any, user: str) -> OperatorDecision:
        """A hand-written reply stands in for the model at this decision (no model call)."""
        start = time.perf_counter()
        throttle = manual.throttle(features)
        reasoning = manual.reasoning(throttle)
        with_reasoning = self.strategy.wants_reasoning
        action = ThrottleAction(throttle=tuple(round(float(x), 2) for x in throttle),
                                reasoning=reasoning if with_reasoning else None)
        text = self.call_format.serialise(action)
        if not with_reasoning:
            text = reasoning + "\n" + text
        self.conversation.add("assistant", text, pinned=True)
        return OperatorDecision(
            command=command_from_action(action), source="fewshot", latency_s=time.perf_counter() - start,
            text=text, action=action_dict(action),
            new_messages=[{"role": "user", "content": user}, {"role": "assistant", "content": text}])
