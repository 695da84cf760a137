"""The texts the operator sends: system prompts and observation messages, in the paper's wording.

Every observation style is a pure function of `Features`, so tests can assert on the numbers in
a prompt and the comparison can count exactly what each style costs in tokens.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from agent.games.base import tight, vec  # noqa: F401 (pe1's texts use them; re-exported)
from agent.games.pe1.features import Features
from sim import frames

GENERAL_SYSTEM = (
    "You operate as an autonomous agent controlling a pursuit spacecraft in Kerbal Space Program. "
    "Your spacecraft and the evader both orbit the planet Kerbin. Your goal is to capture the evader: "
    "bring your spacecraft as close to it as you can. About every 5 seconds you receive an observation "
    "with positions [m] and velocities [m/s] given as (x,y,z) in the planet's inertial reference frame. "
    "Reply by calling apply_throttle with a throttle (x,y,z) in that frame, each value between -1 and 1; "
    "the throttle is applied until the next observation."
)

COT_SYSTEM = (
    "You operate as an autonomous agent controlling a pursuit spacecraft. Your goal is to apply "
    "throttles to capture the evader given the positions and velocities of the pursuer and evader in "
    "celestial body reference frame and the direction of pursuer's velocity relative to evader or "
    "prograde. Throttles must be given in your vessel reference frame wherein the x axis points to the "
    "right, the y axis points towards the target and the z axis points upwards. The maximum throttle is "
    "1. Reason step-by-step. After reasoning call the perform_action function."
)

FINETUNED_SYSTEM = (
    "You operate as an autonomous agent controlling a pursuit spacecraft. Your goal is to apply "
    "throttles to capture the evader given the positions and velocities of the pursuer and evader and "
    "considering that maximum throttle is 1. As a hint you should accelerate in the direction of the "
    "relative position to the evader. Do not show neither reasoning nor calculations. After reasoning "
    "call the perform_action function."
)

# The fine-tuned models' prompts: a tuned model needs no instructions, and every token is latency.
TUNED_SYSTEM = "Pilot the pursuer to capture the evader. Reply with apply_throttle, inertial frame."
TUNED_DISCRETE_SYSTEM = "Pilot the pursuer to capture the evader. Reply with perform_action, vessel frame."

COMPACT_LEGEND = (
    " Observation fields: t mission time [s]; d distance to the evader [m]; u direction to accelerate "
    "to approach the evader; v relative velocity, yours minus the evader's [m/s]; then the closest "
    "approach if neither of you thrusts: its time from now [s], distance d1 [m] and direction u1."
)


COT_QUESTION = "Given these observations {observation}, what is the best throttle to capture evader?"

# The paper's one-shot example (Fig. 5): a past observation with the reasoning it wants to see.
COT_EXAMPLE_OBSERVATION = (
    "{pursuer position: (721474.9, -212396.1, -0.1) [m], pursuer velocity: (617.2, 2096.7, 0.0) [m/s], "
    "evader position: (722049.4, -210256.8, -0.4) [m], evader velocity: (611.6, 2098.4, 0.0) [m/s], "
    "prograde: (0.61, -0.77, -0.18)}"
)
COT_EXAMPLE_REPLY = (
    "The x coordinate of prograde is positive, indicating that evader is moving to the right. The y "
    "coordinate of prograde is negative, indicating that evader is approaching. The z coordinate of "
    "prograde is negative, indicating that evader is moving down. To capture the evader, we should move "
    "in the opposite direction in the x axis, towards the target in the y axis, and in the opposite "
    "direction in the z axis. This means we should apply throttles to move left, forward and up. "
    'Therefore we should call perform_action({"ft": "forward", "rt": "left", "dt": "up"}).'
)


def raw_observation(f: Features) -> str:
    """The baseline: the raw 15-float observation, each field named, nothing derived."""
    return "\n".join([
        f"Elapsed Time: {f.time:.2f} [s]",
        f"pursuer mass: {f.mass:.1f} [kg]",
        f"pursuer propellant: {f.propellant:.1f} [units]",
        f"pursuer position (x,y,z): {vec(f.pursuer_position, 1)} [m]",
        f"pursuer velocity (x,y,z): {vec(f.pursuer_velocity, 2)} [m/s]",
        f"evader position (x,y,z): {vec(f.evader_position, 1)} [m]",
        f"evader velocity (x,y,z): {vec(f.evader_velocity, 2)} [m/s]",
    ])


def verbose_observation(f: Features) -> str:
    """The paper's Fig. 2 prompt, line for line (relative vectors printed pursuer minus evader)."""
    ca = f.closest
    return "\n".join([
        f"Elapsed Time: {f.time:.2f} [s]",
        "Current state:",
        f"pursuer position (x,y,z): {vec(f.pursuer_position, 1)} [m]",
        f"evader position (x,y,z): {vec(f.evader_position, 1)} [m]",
        f"relative position (pursuer position minus evader position): {vec(-f.relative.position, 1)} [m]",
        f"distance: {f.relative.distance:.1f} [m]",
        f"direction to accelerate to approach evader: {vec(f.u, 2)}",
        f"relative velocity (pursuer velocity minus evader velocity): {vec(f.v_rel_paper, 2)} [m/s]",
        "If your spacecraft and the evader both stop accelerating, this will be the simulated closest "
        f"approach (happens at time {f.t1:.0f}s):",
        f"pursuer position (x,y,z): {vec(ca.pursuer_position, 1)} [m]",
        f"evader position (x,y,z): {vec(ca.evader_position, 1)} [m]",
        "relative position at closest approach (pursuer position minus evader position): "
        f"{vec(-np.asarray(ca.relative_position), 1)} [m]",
        f"distance at closest approach: {float(ca.distance):.1f} [m]",
        f"direction to accelerate to approach evader at closest approach: {vec(f.u1, 2)}",
        "relative velocity (pursuer velocity minus evader velocity) at closest approach: "
        f"{vec(-np.asarray(ca.relative_velocity), 2)} [m/s]",
    ])


def compact_observation(f: Features) -> str:
    """The same decision facts in the fewest tokens: relative state and closest approach only.

    Absolute positions are left out on purpose: the paper found models cannot use those 7-digit
    numbers, and each digit is a token for the smallest models (~15 ms apiece on this CPU).
    """
    return (
        f"t {f.time:.0f}; d {f.relative.distance:.0f}; u {tight(f.u, 2)}; v {tight(f.v_rel_paper, 1)}; "
        f"closest in {f.t1:.0f}s: d1 {float(f.closest.distance):.0f}, u1 {tight(f.u1, 2)}"
    )


_AXIS_WORDS = (("forward", "backward"), ("right", "left"), ("down", "up"))  # perform_action's own words


def worded(v: np.ndarray, digits: int) -> str:
    """A body-frame vector as magnitudes and the action words of its signs: `6.2 right, 7.5 up`.

    A key is then a word to copy from the observation rather than the sign of the k-th number in a
    tuple, which is what a small model finds hard to learn (it attends by content, not by position)."""
    parts = []
    for x, (plus, minus) in zip(v, _AXIS_WORDS):
        r = round(float(x), digits) + 0.0
        parts.append(f"{abs(r):g} {plus if r >= 0 else minus}")
    return ", ".join(parts)


def vessel_observation(f: Features) -> str:
    """The compact facts in the vessel frame the discrete actions push along (forward, right, down).

    The nose points at the evader, so the direction to it is always forward and is left out; what
    remains is your velocity relative to the evader and the direction to the evader at the predicted
    closest approach, each axis named by the key that pushes along it (`worded`). From these
    numbers a small classifier predicts the mpc expert's held-out keys 78-81% right per axis (the
    majority key 49-54%; 46-77% from the inertial observation) and, flown in the model's place,
    captures on PE1 E1, E2 and E4 I3 and passes E3 at 60 m (`scripts/probe_imitation.py`).
    """
    vb = frames.to_body(f.v_rel_paper, f.body_axes)
    u1b = frames.to_body(f.u1, f.body_axes)
    return (
        f"t {f.time:.0f}; d {f.relative.distance:.0f}; you move {worded(vb, 1)}; "
        f"closest in {f.t1:.0f}s: d1 {float(f.closest.distance):.0f}, evader {worded(u1b, 2)}"
    )


def cot_observation(f: Features) -> str:
    """The observation in the CoT prompt: states plus the vessel-frame prograde (Fig. 5)."""
    return (
        f"{{pursuer position: {vec(f.pursuer_position, 1)} [m], pursuer velocity: "
        f"{vec(f.pursuer_velocity, 1)} [m/s], evader position: {vec(f.evader_position, 1)} [m], "
        f"evader velocity: {vec(f.evader_velocity, 1)} [m/s], prograde: "
        f"{vec(_unit(f.prograde_vessel), 2)}}}"
    )


def cot_message(f: Features, with_example: bool) -> str:
    """The CoT user prompt; the first one carries the worked example, later ones only the question."""
    question = COT_QUESTION.format(observation=cot_observation(f))
    if not with_example:
        return question
    return (
        COT_QUESTION.format(observation=COT_EXAMPLE_OBSERVATION) + "\n" + COT_EXAMPLE_REPLY
        + "\nNow answer the following question:\n" + question
    )


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else np.zeros(3)


def system_prompt(strategy: Any, instructions: str | None = None) -> str:
    """A strategy's system message on pe1; `instructions` (free mode) tells the model how to write its call."""
    if strategy.style == "tuned":
        text = TUNED_DISCRETE_SYSTEM if strategy.action_name == "perform_action" else TUNED_SYSTEM
    else:
        text = {"cot": COT_SYSTEM, "finetuned": FINETUNED_SYSTEM}.get(strategy.style, GENERAL_SYSTEM)
    if strategy.style == "compact":
        text += COMPACT_LEGEND
    if instructions:
        text += " " + instructions
    return text

def user_message(strategy: Any, features: Features, first: bool) -> str:
    """The observation as `strategy` words it on pe1; `first` marks the episode's first message."""
    if strategy.style == "cot":
        return cot_message(features, with_example=first)
    if strategy.style == "verbose":
        return verbose_observation(features)
    if strategy.style == "tuned" and strategy.action_name == "perform_action":
        return vessel_observation(features)  # the frame its keys push along
    if strategy.style in ("compact", "tuned"):
        return compact_observation(features)
    text = raw_observation(features)
    if strategy.style == "finetuned":
        text += "\nrelative position to the evader (x,y,z): " + vec(features.relative.position, 1) + " [m]"
    return text
