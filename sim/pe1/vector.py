"""N pe1 episodes stepped in lockstep on arrays (Gymnasium ``VectorEnv``), for comparison sweeps.

Every row runs the very code of the single environment (``sim.pe1.kernel.step_env``), compiled once
and spread over the CPU cores, so for the same seeds the trajectories equal the single env's.
Seeding follows ``SyncVectorEnv``: ``reset(seed=s)`` seeds row i with ``s + i``.

The batching itself (seeding, ``reset_mask``, autoreset, KSPDG's batched action forms, the thread
pool: at least ``PARALLEL_MIN_ENVS`` rows, or as the ``parallel`` argument says) is
``sim.lockstep.LockstepVectorEnv``'s, the one every game's batched env is built on; this module
supplies pe1's kernel, its E2 burst buffers and its outputs.

Autoreset: ``"next_step"`` (Gymnasium's default) resets a finished row on the following ``step``
and ignores that row's action; ``"disabled"`` freezes finished rows (they report their final
observation, reward 0 and stay terminated/truncated) until ``reset(options={"reset_mask": m})``,
which is what a sweep that runs every episode to its end wants.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector.vector_env import AutoresetMode
from numpy.typing import NDArray

from sim import constants as C
from sim.lockstep import PARALLEL_MIN_ENVS, LockstepVectorEnv, batched_infos
from sim.pe1 import kernel as D
from sim.pe1.env import ENV_OPTIONS, ScenarioConfig, action_space, observation_space
from sim.scenarios import Scenario

__all__ = ["PursuitEvasionVectorEnv", "PARALLEL_MIN_ENVS"]


class PursuitEvasionVectorEnv(LockstepVectorEnv):
    """``num_envs`` copies of one pe1 scenario with shared options, stepped together."""

    def __init__(
        self,
        scenario: str | Scenario = "pe1_e1_i3",
        num_envs: int = 1,
        *,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        parallel: bool | int | None = None,
        **options: Any,
    ) -> None:
        unknown = [k for k in options if k not in ENV_OPTIONS or k == "render_mode"]
        if unknown:
            raise ValueError(f"unknown option(s) {unknown!r}; allowed: {', '.join(o for o in ENV_OPTIONS if o != 'render_mode')}")
        self._init_lockstep(num_envs, autoreset_mode, parallel, observation_space(), action_space(), D.NCMD)
        self.config = ScenarioConfig(scenario, **options)
        self.scenario = self.config.scenario
        n = self.num_envs
        self._params = self.config.params
        self._S = np.zeros((n, D.NSTATE))
        self._buf = np.zeros((n, D.E2_BUFFER_ROWS if self.config.uses_e2 else 1, 5))
        self._obs = np.zeros((n, D.NOBS))
        self._info = np.zeros((n, D.NINFO))

    # -- LockstepVectorEnv's hooks --------------------------------------------------------------

    def _initial(self, options: dict[str, Any]) -> NDArray[np.float64]:
        return self.config.initial_state(options)

    def _reset_row(self, i: int, y: NDArray[np.float64]) -> None:
        cfg = self.config
        D.reset_env(self._S[i], self._params, y, cfg.pursuer_propellant * C.KG_PER_UNIT,
                    cfg.evader_propellant * C.KG_PER_UNIT, self._buf[i], self._obs[i], self._info[i])
        if cfg.uses_e2:
            self._buf[i] = 0.0
            self._top_up(i, 0.0)
            D.start_e2_if_in_range(self._S[i], self._params, self._buf[i])

    def _top_up(self, i: int, seconds: float) -> None:
        row = self._buf[i].copy()
        out = D.ensure_e2_coverage(self._S[i], row, self._rngs[i], seconds)
        if out.shape[0] > self._buf.shape[1]:  # rare: grow every row's buffer
            grown = np.zeros((self.num_envs, out.shape[0], self._buf.shape[2]))
            grown[:, : self._buf.shape[1]] = self._buf
            self._buf = grown
        self._buf[i, : out.shape[0]] = out

    def _done_codes(self) -> NDArray[np.float64]:
        return self._S[:, D.DONE]

    def _run(self, live: NDArray[np.bool_]) -> None:
        if self.config.uses_e2:  # E2's bursts drawn ahead of the step, from each row's generator
            need = live & (self._S[:, D.E2_COVER] < self._cmd[:, 3] + 2.0)
            for i in np.flatnonzero(need):
                self._top_up(int(i), float(self._cmd[i, 3]))
        super()._run(live)

    def _kernel(self, rows: slice, live: NDArray[np.bool_]) -> None:
        D.step_rows(self._S[rows], self._params, self._cmd[rows], self._buf[rows], live[rows], self._obs[rows],
                    self._info[rows])

    def _outcome(self, live: NDArray[np.bool_]) -> tuple[NDArray, NDArray, NDArray]:
        done = self._S[:, D.DONE]
        rewards = np.where(live & (done != 0.0), -self._info[:, 6], 0.0)
        return rewards, done == 1.0, done == 2.0

    def _observations(self) -> NDArray[np.float64]:
        return self._obs.copy()

    def _infos(self) -> dict[str, NDArray]:
        return batched_infos({key: self._info[:, k] for k, key in enumerate(D.INFO_KEYS)})

    # -- helpers ------------------------------------------------------------------------------

    @property
    def roll_deg(self) -> float:
        """The body-frame roll every row flies [deg] (the scenario's, or the ``roll_deg`` option)."""
        return self.config.roll_deg

    @property
    def states(self) -> NDArray[np.float64]:
        """A copy of every row's internal state (layout in ``sim.pe1.kernel``)."""
        return self._S.copy()
