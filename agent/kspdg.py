"""The same operator inside real KSPDG: `LLMOperatorAgent` is a `KSPDGBaseAgent`.

With `kspdg` and `krpc` installed and KSP running, KSPDG's own runner flies it unchanged:

    from kspdg.pe1.e3_envs import PE1_E3_I3_Env
    from kspdg.agent_api.runner import AgentEnvRunner
    from agent.kspdg import LLMOperatorAgent

    AgentEnvRunner(agent=LLMOperatorAgent(model="smollm2-135m"), env_cls=PE1_E3_I3_Env,
                   env_kwargs=None, runner_timeout=240).run()

In the real game, the model's latency passes in the world by itself (KSP runs in real time), so
there is nothing to charge; each answer is held for `burn` seconds, as the paper's agent held it.
An observation the game hands over broken (NaN, infinite, wrong length, not numbers) never
reaches the operator: it is a counted failed decision (`decisions`, source "input") and the
vessel coasts or holds, as after a bad reply.
KSPDG stays an optional import: without it the class still works under the same call pattern.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from sim import observation as ob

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
                 strategy: str | None = None, burn: float = 5.0, on_failure: str = "coast",
                 **options: Any) -> None:
        super().__init__()
        if operator is None:
            from agent.build import DEFAULT_STRATEGY, build_operator

            operator = build_operator(model=model, backend=backend, strategy=strategy or DEFAULT_STRATEGY, **options)
        self.operator = operator
        self.burn = float(burn)
        self.on_failure = on_failure
        self.decisions: list[Any] = []
        self._last: Any = None
        operator.reset()

    def get_action(self, observation: Any) -> dict[str, Any]:
        """KSPDG calls this with its 15-float observation list; returns a KSPDG action dict."""
        from agent.operator import COAST, OperatorDecision

        obs, problem = check_observation(observation)
        if problem is None:
            decision = self.operator.decide(obs)
        else:
            decision = OperatorDecision(command=None, source="input", latency_s=0.0, error=f"bad observation: {problem}")
        self.decisions.append(decision)
        command = decision.command
        if command is None:
            command = self._last if (self.on_failure == "hold" and self._last is not None) else COAST
        self._last = command
        return command.kspdg_action(self.burn)


def check_observation(observation: Any) -> tuple[np.ndarray | None, str | None]:
    """(the observation as 15 floats, None), or (None, what is wrong with it)."""
    try:
        obs = np.asarray(observation, dtype=float)
    except (TypeError, ValueError) as exc:
        return None, f"not a list of numbers ({exc})"
    if obs.shape != (ob.LEN,):
        return None, f"expected {ob.LEN} numbers, got shape {obs.shape}"
    bad = np.flatnonzero(~np.isfinite(obs))
    if len(bad):
        return None, "non-finite " + ", ".join(f"{ob.NAMES[i]}={obs[i]}" for i in bad)
    return obs, None
