"""What the operator derives from one raw observation, computed once per decision.

The paper's augmented prompt, its few-shot triggers, the chain-of-thought prompt and the
`predictive` baseline all read the same derived quantities; computing them here keeps the four
consistent and the hot path to one closest-approach prediction per decision.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim import frames, observation as ob, predict

DEFAULT_HORIZON = 300.0  # [s] of the closest-approach prediction the operator's prompts read (and datasets render)


@dataclass(frozen=True)
class Features:
    """Derived state at one decision. Relative vectors follow the paper: r_rel = r_E - r_P."""

    time: float
    mass: float
    propellant: float
    pursuer_position: np.ndarray
    pursuer_velocity: np.ndarray
    evader_position: np.ndarray
    evader_velocity: np.ndarray
    relative: predict.RelativeState
    closest: predict.ClosestApproach
    body_axes: np.ndarray  # rows: forward, right, down in the inertial frame, at the scenario's roll

    @property
    def u(self) -> np.ndarray:
        """Direction to accelerate to approach the evader now."""
        return np.asarray(self.relative.direction, dtype=float)

    @property
    def u1(self) -> np.ndarray:
        """Direction to the evader at the predicted closest approach."""
        return np.asarray(self.closest.direction, dtype=float)

    @property
    def t1(self) -> float:
        """Seconds from now to the predicted closest approach if neither vessel thrusts."""
        return float(self.closest.time)

    @property
    def v_rel_paper(self) -> np.ndarray:
        """Relative velocity as the paper prints it: pursuer minus evader."""
        return -np.asarray(self.relative.velocity, dtype=float)

    @property
    def prograde_vessel(self) -> np.ndarray:
        """Pursuer velocity relative to the evader in the CoT vessel frame (x right, y target, z up).

        The paper's reading holds because the axes are the ones the body-frame actions push along:
        x > 0 means the pursuer drifts right of the evader, so "left" (rt = -1) corrects it; z < 0
        means it drifts down, so "up" corrects it."""
        body = frames.to_body(self.v_rel_paper, self.body_axes)
        return np.array([body[1], body[0], -body[2]])


def observe(observation: np.ndarray, horizon: float = 300.0, roll_deg: float = frames.DEFAULT_ROLL_DEG) -> Features:
    """Derive every quantity a strategy or rule needs from a 15-float KSPDG observation.

    ``roll_deg`` is the body frame's roll of the scenario flown (``env.unwrapped.roll_deg``); the
    control loop hands it to the operator. The default is the value measured on PE1 I3."""
    obs = np.asarray(observation, dtype=float)
    r_p, v_p = obs[ob.PURSUER_POS], obs[ob.PURSUER_VEL]
    r_e, v_e = obs[ob.EVADER_POS], obs[ob.EVADER_VEL]
    return Features(
        time=float(obs[ob.TIME]),
        mass=float(obs[ob.MASS]),
        propellant=float(obs[ob.PROPELLANT]),
        pursuer_position=r_p,
        pursuer_velocity=v_p,
        evader_position=r_e,
        evader_velocity=v_e,
        relative=predict.relative_state(obs),
        closest=predict.closest_approach(r_p, v_p, r_e, v_e, horizon=horizon),
        body_axes=frames.body_axes(r_p, v_p, r_e, roll_deg),
    )
