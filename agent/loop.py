"""The control loop: observe, decide, let the world move on while deciding, then fly the answer.

Timeline of one decision started at mission time t0 (the KSPDG agent's, made explicit):
1. the operator decides from the observation at t0;
2. its latency passes in the world (`latency`: "measured" wall time, a fixed figure in ms,
   "calibrated" from a cost model and the decision's token counts, or "none") while the
   *previous* command is still held, as the paper's agent held it;
3. the new command is held from its arrival until the next decision's answer arrives, but fires
   for at most `burn` seconds (None: no limit); a failed reply coasts or holds (`on_failure`);
4. the next decision starts at t0 + `interval`, or at once if the answer came later than that.
A slow model therefore flies stale commands for longer: that is the cost the comparison measures.

Step granularity (`action_duration`): a command is flown as KSPDG's runner flies an agent's
action, as a KSPDG action held for `action_duration` seconds and sent again step after step until
a new one replaces it. That sets how often KSPDG would have sampled its metrics (the env's
`closest_approach` is sampled at the end of every step) and how often an inertial throttle is
converted to the body frame (once per step, as KSPDG does). The default, 0.4 s, is the duration
the paper's agent gave its `apply_throttle` actions (its `perform_action` agents used 0.5 s). A
step is cut short only where the loop changes command, a `burn` limit ends, or the next decision
takes its observation.

The operator flies in the env's body frame: before each episode the loop sets the operator's
`roll_deg` (where it has one) to the env's roll, so vessel-frame prompts and conversions use the
axes the env's body-frame actions push along.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from agent.latency import LATENCY_MODES, CostModel, Latency, error_stats  # noqa: F401 (LATENCY_MODES re-exported)
from agent.decision import COAST, Command, Operator, OperatorDecision, give_roll
from agent.results import EpisodeResult, summarise
from agent.transcript import TranscriptWriter

MAX_STEP = 10.0  # KSPDG's longest burn per step
DEFAULT_ACTION_DURATION = 0.4  # [s] burn_vec[3] of each step: the paper's agent's apply_throttle actions


def check_latency(latency: str | float | None) -> str | float | None:
    """`measured` | `calibrated` | `none` | FIXED_MS, normalised (`agent.latency.Latency.parse`)."""
    return None if latency is None else Latency.parse(latency).value


def parse_latency(latency: str | float | Latency | None, cost_model: CostModel | None = None,
                  seed: int | None = None) -> Callable[[OperatorDecision], float]:
    """The charge function: decision -> seconds of mission time (`Latency.charger`)."""
    return Latency.parse(latency).charger(cost_model, seed)


class _Flight:
    """Holds a command in the env over time in steps of `step` seconds, honouring the burn limit."""

    def __init__(self, env: Any, burn: float | None, step: float, on_step: Callable[[np.ndarray, Command], None]) -> None:
        self.env, self.burn, self.step, self.on_step = env, burn, step, on_step
        self.command, self.age = COAST, 0.0
        self.done, self.info, self.obs = False, {}, None
        self.terminated = False

    def start(self, command: Command) -> None:
        self.command, self.age = command, 0.0

    def advance(self, duration: float) -> None:
        """Let `duration` seconds of mission time pass, firing the held command while allowed."""
        remaining = duration
        while remaining > 1e-9 and not self.done:
            firing = self.burn is None or self.age < self.burn - 1e-9
            chunk = min(remaining, self.step)
            if firing and self.burn is not None:
                chunk = min(chunk, self.burn - self.age)
            command = self.command if firing else COAST
            obs, _, terminated, truncated, info = self.env.step(command.kspdg_action(chunk))
            self.obs, self.info = obs, info
            self.done = bool(terminated or truncated)
            self.terminated = bool(terminated)
            self.age += chunk
            remaining -= chunk
            self.on_step(obs, command)


def run_episode(env: Any, operator: Operator, *, seed: int | None = None, interval: float = 5.0,
                burn: float | None = None, latency: str | float | None = "measured",
                on_failure: str = "coast", transcript: str | TranscriptWriter | None = None,
                on_update: Callable[[dict[str, Any]], None] | None = None,
                scenario: str | None = None, cost_model: CostModel | None = None,
                action_duration: float = DEFAULT_ACTION_DURATION, options: dict[str, Any] | None = None,
                header: dict[str, Any] | None = None) -> EpisodeResult:
    """Fly one episode to its end (capture or timeout) and return its metrics.

    Nothing a backend returns ends the episode early: a failed reply is a coast (or hold) and a
    counted failure. The transcript, if given, gets every decision the moment it is made.
    `cost_model` charges `latency="calibrated"` (seeded by `seed`); given with another latency
    mode it only predicts, so the result says how well it matched the measured latency.
    `action_duration` is the length of each KSPDG step the commands are flown in (module doc).
    `options` go to `env.reset` (e.g. `pursuer_state`/`evader_state` for a randomised start);
    `header` adds fields to the transcript's header (e.g. how that start was drawn).
    """
    if not (isinstance(interval, (int, float)) and math.isfinite(interval) and interval > 0):
        raise ValueError(f"interval {interval!r} must be a positive number of seconds")
    if not (isinstance(action_duration, (int, float)) and 0 < action_duration <= MAX_STEP):
        raise ValueError(f"action_duration {action_duration!r} must be seconds in (0, {MAX_STEP:g}], "
                         f"the burn_vec[3] of each KSPDG step (default {DEFAULT_ACTION_DURATION})")
    if burn is not None and not (math.isfinite(burn) and burn > 0):
        raise ValueError(f"burn {burn!r} must be a positive number of seconds, or None for no limit")
    if on_failure not in ("coast", "hold"):
        raise ValueError(f"on_failure {on_failure!r} is not valid; use 'coast' or 'hold'")
    setting = Latency.parse(latency)  # parsed once: the charge and an expert's plan read the same value
    latency = setting.value if isinstance(latency, Latency) else latency  # recorded as the caller gave it
    charge = setting.charger(cost_model, seed)
    scenario = scenario or _scenario_name(env)
    writer = TranscriptWriter(transcript) if isinstance(transcript, (str, bytes)) or hasattr(transcript, "__fspath__") else transcript

    wall_start = time.perf_counter()
    roll = _fly_in_env_frame(operator, env)
    obs, info = env.reset(seed=seed, options=options) if options else env.reset(seed=seed)
    if hasattr(operator, "set_episode"):  # operators that plan with a model are told what a KSPDG agent knows
        operator.set_episode(scenario=scenario, interval=interval, latency=setting, action_duration=action_duration)
    operator.reset()
    decisions: list[OperatorDecision] = []
    charged: list[float] = []
    predicted: list[float | None] = []
    state: dict[str, float | None] = {"latency": None}  # the last decision's, for the live line

    def on_step(o: np.ndarray, command: Command) -> None:
        if writer:
            writer.write({"type": "step", "t": float(o[0]), "obs": o, "throttle": list(command.throttle),
                          "ref_frame": command.ref_frame})
        if on_update:
            on_update({"obs": o, "command": command, "latency": state["latency"], "decisions": len(decisions),
                       "failures": sum(d.command is None for d in decisions)})

    flight = _Flight(env, burn, float(action_duration), on_step)
    flight.obs, flight.info = obs, info
    if writer:
        writer.write({"type": "header", "scenario": scenario, "seed": seed, "operator": operator.describe(),
                      "interval": interval, "burn": burn, "latency": latency, "on_failure": on_failure,
                      "action_duration": action_duration, "roll_deg": roll, **(header or {})})
        writer.write({"type": "step", "t": float(obs[0]), "obs": obs, "throttle": [0.0, 0.0, 0.0], "ref_frame": 0})
    try:
        while not flight.done:
            t0 = float(flight.obs[0])
            decision = operator.decide(np.array(flight.obs, copy=True))
            cost = charge(decision)
            guess = cost_model.predict(decision) if cost_model is not None and decision.source == "model" else None
            decisions.append(decision)
            charged.append(cost)
            predicted.append(guess)
            state["latency"] = decision.latency_s
            if writer:
                writer.write(_decision_record(len(decisions), t0, flight.obs, decision, cost, guess))
            flight.advance(cost)  # the world moves on while the model thinks
            if flight.done:
                break
            if decision.command is not None:
                flight.start(decision.command)
            elif on_failure == "coast":
                flight.start(COAST)
            flight.advance(max(t0 + interval - float(flight.obs[0]), 0.0))
    finally:
        info = flight.info
        result = summarise(
            scenario=scenario, seed=seed, operator=operator.name, info=info,
            mission_time=float(flight.obs[0]), captured=flight.terminated, decisions=decisions,
            charged=charged, wall_time=time.perf_counter() - wall_start,
            extra={"interval": interval, "burn": burn, "latency": latency, "on_failure": on_failure,
                   "action_duration": action_duration, "roll_deg": roll, "complete": flight.done},
            latency_fit=_fit(decisions, predicted) if cost_model is not None else None)
        if writer:
            writer.write({"type": "result", **result.to_dict()})
            if writer is not transcript:
                writer.close()
    return result


def _fly_in_env_frame(operator: Any, env: Any) -> float | None:
    """Give the operator the env's body-frame roll (when both have one); returns it."""
    return give_roll(operator, getattr(getattr(env, "unwrapped", env), "roll_deg", None))


def _scenario_name(env: Any) -> str:
    """The scenario's name as sim.make knows it (pe1_e3_i3), whatever wrapper the env wears."""
    inner = getattr(env, "unwrapped", env)
    sc = getattr(inner, "scenario", None)
    return str(getattr(sc, "name", sc) or getattr(getattr(env, "spec", None), "id", "unknown"))


def _fit(decisions: list[OperatorDecision], predicted: list[float | None]) -> dict[str, Any]:
    """How the cost model's predictions matched the measured latency (wall, and thread CPU time)."""
    pairs = [(d, p) for d, p in zip(decisions, predicted) if p is not None]
    out: dict[str, Any] = {"wall": error_stats([d.latency_s for d, _ in pairs], [p for _, p in pairs])}
    cpu = [(d.cpu_s, p) for d, p in pairs if d.cpu_s is not None]
    if cpu:
        out["thread_cpu"] = error_stats([c for c, _ in cpu], [p for _, p in cpu])
    return out


def _decision_record(index: int, t0: float, obs: np.ndarray, d: OperatorDecision, charged: float,
                     predicted: float | None = None) -> dict[str, Any]:
    return {
        "type": "decision", "index": index, "t": t0, "observation": obs, "source": d.source,
        "messages": d.new_messages, "text": d.text, "action": d.action,
        "command": None if d.command is None else {"throttle": list(d.command.throttle), "ref_frame": d.command.ref_frame},
        "error": d.error, "latency_s": d.latency_s, "charged_s": charged, "predicted_s": predicted,
        "prompt_tokens": d.prompt_tokens, "cached_tokens": d.cached_tokens, "completion_tokens": d.completion_tokens,
        "forced_tokens": d.forced_tokens, "cpu_s": d.cpu_s,
        **({"label": d.label} if d.label is not None else {}),
    }
