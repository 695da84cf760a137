"""N pe1 episodes stepped in lockstep on arrays (Gymnasium ``VectorEnv``), for comparison sweeps.

Every row runs the very code of the single environment (``sim.dynamics.step_env``), compiled once
and spread over the CPU cores, so for the same seeds the trajectories equal the single env's.
Seeding follows ``SyncVectorEnv``: ``reset(seed=s)`` seeds row i with ``s + i``.

Rows are split into slices stepped on a small thread pool (one thread per core; the compiled
kernel releases the GIL) when there are at least ``PARALLEL_MIN_ENVS`` of them, or as the
``parallel`` argument says (``True``, ``False`` or a thread count).

Autoreset: ``"next_step"`` (Gymnasium's default) resets a finished row on the following ``step``
and ignores that row's action; ``"disabled"`` freezes finished rows (they report their final
observation, reward 0 and stay terminated/truncated) until ``reset(options={"reset_mask": m})``,
which is what a sweep that runs every episode to its end wants.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import VectorEnv
from gymnasium.vector.utils import batch_space
from gymnasium.vector.vector_env import AutoresetMode
from numpy.typing import NDArray

from sim import constants as C
from sim import dynamics as D
from sim.pursuit_evasion import (
    ENV_OPTIONS,
    ScenarioConfig,
    action_space,
    observation_space,
    parse_actions,
)
from sim.scenarios import Scenario

__all__ = ["PursuitEvasionVectorEnv", "PARALLEL_MIN_ENVS"]

PARALLEL_MIN_ENVS = 128  # below this many rows a step runs on one thread

_MODES = {
    "next_step": AutoresetMode.NEXT_STEP,
    "disabled": AutoresetMode.DISABLED,
    AutoresetMode.NEXT_STEP: AutoresetMode.NEXT_STEP,
    AutoresetMode.DISABLED: AutoresetMode.DISABLED,
}


class PursuitEvasionVectorEnv(VectorEnv):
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
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if autoreset_mode not in _MODES:
            raise ValueError(f"autoreset_mode must be 'next_step' or 'disabled', got {autoreset_mode!r}")
        self.autoreset_mode = _MODES[autoreset_mode]
        self.metadata = {"autoreset_mode": self.autoreset_mode}
        self.config = ScenarioConfig(scenario, **options)
        self.scenario = self.config.scenario
        self.num_envs = int(num_envs)
        if parallel is None:  # threads pay off only when each step has enough rows to share out
            threads = (os.cpu_count() or 1) if self.num_envs >= PARALLEL_MIN_ENVS else 1
        elif isinstance(parallel, bool):
            threads = (os.cpu_count() or 1) if parallel else 1
        elif isinstance(parallel, (int, np.integer)) and parallel >= 1:
            threads = int(parallel)
        else:
            raise ValueError(f"parallel must be True, False, None (automatic) or a thread count >= 1, got {parallel!r}")
        self.threads = max(1, min(threads, self.num_envs))
        self._pool: ThreadPoolExecutor | None = None
        self.single_observation_space = observation_space()
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        n = self.num_envs
        self._params = self.config.params
        self._S = np.zeros((n, D.NSTATE))
        self._buf = np.zeros((n, D.E2_BUFFER_ROWS if self.config.uses_e2 else 1, 5))
        self._obs = np.zeros((n, D.NOBS))
        self._info = np.zeros((n, D.NINFO))
        self._cmd = np.zeros((n, D.NCMD))
        self._rngs: list[np.random.Generator | None] = [None] * n
        self._autoreset = np.zeros(n, dtype=bool)
        self._reset_options: dict[str, Any] | None = None
        self._has_reset = False

    # -- reset --------------------------------------------------------------------------------

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset all rows (or those in ``options["reset_mask"]``); other options as the single env."""
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed must be None, an int or a list of {n} seeds, got {len(seeds)} seeds")
        opts = dict(options or {})
        mask = opts.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(n, dtype=bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (n,) or mask.dtype != np.bool_:
                raise ValueError(f"reset_mask must be a bool array of shape ({n},), got {mask.dtype} {mask.shape}")
        y = self.config.initial_state(opts)  # validates the options
        self._reset_options = opts
        for i in np.flatnonzero(mask):
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
            self._reset_row(int(i), y)
        self._autoreset[mask] = False
        self._has_reset = True
        return self._obs.copy(), self._infos()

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

    # -- step ---------------------------------------------------------------------------------

    def step(self, actions: Any):
        """Step every row with its action; returns batched obs, rewards, terminations, truncations, infos."""
        if not self._has_reset:
            raise ValueError("call reset() before step(): the episodes have not started")
        cmd = self._parse(actions)
        n = self.num_envs
        done_before = self._S[:, D.DONE] != 0.0
        live = ~done_before
        restart = np.zeros(n, dtype=bool)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            restart = self._autoreset.copy()
            if restart.any():
                y = self.config.initial_state(self._reset_options)
                for i in np.flatnonzero(restart):
                    self._reset_row(int(i), y)
            live = ~restart & (self._S[:, D.DONE] == 0.0)
        if self.config.uses_e2:
            need = live & (self._S[:, D.E2_COVER] < cmd[:, 3] + 2.0)
            for i in np.flatnonzero(need):
                self._top_up(int(i), float(cmd[i, 3]))
        self._cmd[:] = cmd
        self._run_kernel(live)
        done = self._S[:, D.DONE]
        terminated = done == 1.0
        truncated = done == 2.0
        rewards = np.where(live & (done != 0.0), -self._info[:, 6], 0.0)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            terminated &= ~restart
            truncated &= ~restart
            self._autoreset = terminated | truncated
        return self._obs.copy(), rewards, terminated, truncated, self._infos()

    def _parse(self, actions: Any) -> NDArray[np.float64]:
        """Validate a batch of actions into commands (N, 6); ValueError naming row and field."""
        return parse_actions(actions, self.num_envs)

    def _run_kernel(self, live: NDArray[np.bool_]) -> None:
        args = (self._S, self._params, self._cmd, self._buf, live, self._obs, self._info)
        if self.threads == 1:
            D.step_rows(*args)
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=self.threads - 1, thread_name_prefix="sim-vector")
        S, P, cmd, buf, _, obs, info = args
        edges = np.linspace(0, self.num_envs, self.threads + 1).astype(int)
        futures = [
            self._pool.submit(D.step_rows, S[a:b], P, cmd[a:b], buf[a:b], live[a:b], obs[a:b], info[a:b])
            for a, b in zip(edges[1:-1], edges[2:])
        ]
        a, b = edges[0], edges[1]
        D.step_rows(S[a:b], P, cmd[a:b], buf[a:b], live[a:b], obs[a:b], info[a:b])
        for f in futures:
            f.result()

    # -- helpers ------------------------------------------------------------------------------

    def _infos(self) -> dict[str, NDArray]:
        out: dict[str, NDArray] = {}
        mask = np.ones(self.num_envs, dtype=bool)
        for k, key in enumerate(D.INFO_KEYS):
            out[key] = self._info[:, k].copy()
            out["_" + key] = mask.copy()
        return out

    @property
    def roll_deg(self) -> float:
        """The body-frame roll every row flies [deg] (the scenario's, or the ``roll_deg`` option)."""
        return self.config.roll_deg

    @property
    def states(self) -> NDArray[np.float64]:
        """A copy of every row's internal state (layout in ``sim.dynamics``)."""
        return self._S.copy()

    def close_extras(self, **kwargs: Any) -> None:
        """Stop the worker threads, if any."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
