"""The same operator inside real KSPDG: `LLMOperatorAgent` is a `KSPDGBaseAgent`.

With `kspdg` and `krpc` installed and KSP running, KSPDG's own runner flies it unchanged:
    from kspdg.pe1.e3_envs import PE1_E3_I3_Env
    from kspdg.agent_api.runner import AgentEnvRunner
    from agent.kspdg import LLMOperatorAgent

    AgentEnvRunner(agent=LLMOperatorAgent(model="smollm2-135m", scenario="pe1_e3_i3"), env_cls=PE1_E3_I3_Env,
                   env_kwargs=None, runner_timeout=240).run()

It flies as `agent.loop.run_episode` does: KSPDG's runner asks for an action at every step and
re-sends the latest one; the agent decides every `interval` seconds of mission time, answers with
an action held for `action_duration` seconds (so KSPDG's steps, and its closest-approach samples,
come every `action_duration`), and returns None in between, which keeps the runner flying the
latest answer. In the real game the model's latency passes in the world by itself (KSP runs in
real time), so there is nothing to charge. `scenario` (or `roll_deg`) tells vessel-frame prompts
and conversions the body frame's roll (`sim.frames`); the default is PE1 I3's measured 37.0 deg.

The other games' environments take the same agent, told its game: `LLMOperatorAgent(model=...,
game="lbg1")` for `LBG1_LG*_Env` (21-float observations), `game="sb1"` for `SB1_E1_I*_Env`.
An observation the game hands over broken (NaN, infinite, wrong length, not numbers) never
reaches the operator: it is a counted failed decision (`decisions`, source "input") and the
vessel coasts or holds, as after a bad reply.
KSPDG stays an optional import: without it the class still works under the same call pattern.

`get_action` answers no sooner than `IDLE_S` after it was called (a model's decision takes longer
anyway; a hand-written few-shot reply, a None or a coast would come at once). KSPDG's runner asks for the next observation at once, and its environment process clears
the request flag just after sending an observation: a request made in that instant is lost, the
runner waits its 20 s poll timeout while the environment flies the last action, then ends the
episode as "non-responsive". Its environment's own polling threads can hold the interpreter lock
between the send and the clear for several milliseconds (seen with `agent serve`: an LBG1 episode
ended at 53 s, after an instant few-shot reply; docs/kspdg-server.md). The environment answers only between its
steps (`action_duration`, 0.4 s by default) anyway, so a wait shorter than a step costs nothing.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from sim import observation as ob
from agent.build import build_operator
from agent.decision import COAST, OperatorDecision, give_roll
from agent.loop import DEFAULT_ACTION_DURATION
from sim.frames import DEFAULT_ROLL_DEG
import sim

IDLE_S = 0.1  # [s] the soonest get_action answers (the module docstring says why)

try:  # pragma: no cover - exercised only where KSPDG is installed
    from kspdg.agent_api.base_agent import KSPDGBaseAgent
except Exception:  # KSPDG (and kRPC) are optional
    class KSPDGBaseAgent:  # type: ignore[no-redef]
        """Stand-in with KSPDG's interface: `get_action(observation) -> action`."""

        def __init__(self) -> None:
            pass

        def get_action(self, observation: Any) -> Any:
            raise NotImplementedError


class LLMOperatorAgent(KSPDGBaseAgent):
    """KSPDG agent whose `get_action` asks an `agent` operator (model or baseline)."""

    def __init__(self, operator: Any = None, *, model: str | None = None, backend: str | None = None,
                 strategy: str | None = None, interval: float = 5.0, action_duration: float | None = None,
                 burn: float | None = None, on_failure: str = "coast", scenario: str | None = None,
                 roll_deg: float | None = None, idle_s: float = IDLE_S, **options: Any) -> None:
        super().__init__()

        if operator is None:
            operator = build_operator(model=model, backend=backend, strategy=strategy, scenario=scenario, **options)
        if roll_deg is None:  # the scenario's, from its game's registry entry
            roll_deg = sim.roll_of(scenario) if scenario else DEFAULT_ROLL_DEG
        self.roll_deg = float(roll_deg)

        game = (getattr(getattr(operator, "game", None), "name", None) or options.get("game")
                or (sim.game_of(scenario) if scenario else "pe1"))
        self.obs_len = sim.games.obs_length(game)  # what a sound observation of this game holds (its registry entry)
        give_roll(operator, self.roll_deg)
        self.operator = operator
        self.interval = float(interval)
        self.action_duration = float(DEFAULT_ACTION_DURATION if action_duration is None else action_duration)
        self.burn = None if burn is None else float(burn)
        self.on_failure = on_failure
        self.idle_s = float(idle_s)  # 0 where no runner process races it (a synchronous loop)
        self.decisions: list[Any] = []
        self._last: Any = None
        self._next: float | None = None  # mission time of the next decision
        self._fires_until: float | None = None  # when the latest command stops firing (burn limit)
        operator.reset()

    def get_action(self, observation: Any) -> dict[str, Any] | None:
        """KSPDG calls this with its observation list (15, 21 or 18 floats) at every step; returns a
        KSPDG action dict at a decision, a coast when the burn limit ends, and None (keep flying)
        otherwise, no sooner than `idle_s` after the call (the module docstring says why)."""
        called = time.monotonic()
        answer = self._answer(observation)
        wait = min(self.idle_s, 0.5 * self.action_duration) - (time.monotonic() - called)
        if wait > 0.0:
            time.sleep(wait)
        return answer

    def _answer(self, observation: Any) -> dict[str, Any] | None:
        """What `get_action` returns, at once."""

        obs, problem = check_observation(observation, self.obs_len)
        if problem is not None:  # a broken observation is a failed decision now; the next one may be fine
            decision = OperatorDecision(command=None, source="input", latency_s=0.0, error=f"bad observation: {problem}")
            t = None
        else:
            t = float(obs[0])
            if self._next is not None and t < self._next - 1e-9:
                if self._fires_until is not None and t >= self._fires_until:
                    self._fires_until = None
                    return COAST.kspdg_action(self.action_duration)
                return None
            decision = self.operator.decide(obs)
        self.decisions.append(decision)
        command = decision.command
        if command is None:
            command = self._last if (self.on_failure == "hold" and self._last is not None) else COAST
        self._last = command
        if t is not None:
            self._next = t + self.interval
            self._fires_until = None if self.burn is None else t + float(decision.latency_s) + self.burn
        return command.kspdg_action(self.action_duration)


def check_observation(observation: Any, length: int = ob.LEN) -> tuple[np.ndarray | None, str | None]:
    """(the observation as `length` floats, None), or (None, what is wrong with it)."""
    try:
        obs = np.asarray(observation, dtype=float)
    except (TypeError, ValueError) as exc:
        return None, f"not a list of numbers ({exc})"
    if obs.shape != (length,):
        return None, f"expected {length} numbers, got shape {obs.shape}"
    bad = np.flatnonzero(~np.isfinite(obs))
    if len(bad):
        names = ob.NAMES if length == ob.LEN else [f"[{i}]" for i in range(length)]
        return None, "non-finite " + ", ".join(f"{names[i]}={obs[i]}" for i in bad)
    return obs, None
