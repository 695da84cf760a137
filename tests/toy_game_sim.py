"""A toy game's simulator half, defined here through the public registry alone (`sim.games.register`).

"beacon": a point mass starts `start` metres from a fixed beacon at the origin and flies to it;
throttle (any frame: the toy has no attitude) accelerates it at up to 1 m/s^2 per axis. Captured
within 5 m; timed out after `episode_timeout` seconds. The observation keeps KSPDG's first three
numbers (mission time, mass, propellant), then position and velocity: 9 floats.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sim.scenarios import normalise

OBS_LEN = 9
CAPTURE = 5.0


@dataclass(frozen=True)
class BeaconScenario:
    name: str
    start: float  # [m] along x


SCENARIOS = {f"toy1_b{i}": BeaconScenario(f"toy1_b{i}", 40.0 * i) for i in (1, 2)}


def lookup(name: str | BeaconScenario) -> BeaconScenario:
    if isinstance(name, BeaconScenario):
        return name
    key = normalise(name)
    if key not in SCENARIOS:
        raise ValueError(f"unknown toy1 scenario {name!r}; valid names: {', '.join(SCENARIOS)}")
    return SCENARIOS[key]


def roll_of(name: str) -> float:
    lookup(name)
    return 0.0


class BeaconEnv(gym.Env):
    """The toy env: KSPDG's action dict (or [x, y, z, duration]) held for its duration."""

    def __init__(self, scenario: str | BeaconScenario = "toy1_b1", episode_timeout: float = 60.0) -> None:
        self.scenario = lookup(scenario)
        self.episode_timeout = float(episode_timeout)
        self.roll_deg = 0.0
        self.observation_space = spaces.Box(-np.inf, np.inf, (OBS_LEN,), np.float64)
        self.action_space = spaces.Box(-1.0, 10.0, (4,), np.float64)

    def _obs(self) -> np.ndarray:
        return np.concatenate([[self.t, 100.0, self.fuel], self.p, self.v])

    def _info(self) -> dict[str, Any]:
        return {"closest_approach": self.closest, "pursuer_fuel_usage": 100.0 - self.fuel,
                "is_captured": self.closest < CAPTURE}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        jitter = self.np_random.uniform(-1.0, 1.0, 3)
        self.t, self.fuel = 0.0, 100.0
        self.p = np.array([self.scenario.start, 0.0, 0.0]) + jitter
        self.v = np.zeros(3)
        self.closest = float(np.linalg.norm(self.p))
        return self._obs(), self._info()

    def step(self, action: Any):
        if isinstance(action, dict):
            x, y, z, dur = action["burn_vec"]
        else:
            x, y, z, dur = action
        a = np.clip([x, y, z], -1.0, 1.0)
        dur = float(dur)
        self.p = self.p + self.v * dur + 0.5 * a * dur * dur
        self.v = self.v + a * dur
        self.fuel -= float(np.abs(a).sum()) * dur * 0.01
        self.t += dur
        self.closest = min(self.closest, float(np.linalg.norm(self.p)))
        terminated = self.closest < CAPTURE
        truncated = not terminated and self.t >= self.episode_timeout - 1e-9
        return self._obs(), -float(np.linalg.norm(self.p)), terminated, truncated, self._info()


class BeaconVectorEnv(gym.vector.SyncVectorEnv):
    def __init__(self, scenario: str | BeaconScenario = "toy1_b1", num_envs: int = 1, **options: Any) -> None:
        sc = lookup(scenario)
        super().__init__([lambda: BeaconEnv(sc, **options) for _ in range(num_envs)])


Env, VectorEnv = BeaconEnv, BeaconVectorEnv
