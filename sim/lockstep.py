"""The game-independent half of a batched KSPDG environment: N state rows stepped in lockstep.

A game subclasses :class:`LockstepVectorEnv` and supplies its compiled kernel and its outputs;
this class does the rest, for every game (pe1's ``sim.pe1.vector``, sb1's on it, lbg1's): seeding as ``SyncVectorEnv``
(``reset(seed=s)`` seeds row i with ``s + i``), ``reset_mask``, Gymnasium's two autoreset modes
("next_step" resets a finished row on the following ``step`` and ignores its action; "disabled"
freezes finished rows until they are reset), KSPDG's action forms batched, and the kernel spread
over a small thread pool (one thread per core; compiled kernels release the GIL) once there are at
least ``PARALLEL_MIN_ENVS`` rows.

Subclass hooks: ``_initial(options)`` (validated reset options -> what a row starts from),
``_reset_row(i, start)``, ``_kernel(rows, live)`` (step the rows of a slice), ``_done_codes()``,
``_outcome(live)`` (rewards, terminated, truncated after a step) and ``_infos()``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import VectorEnv
from gymnasium.vector.utils import batch_space
from gymnasium.vector.vector_env import AutoresetMode
from numpy.typing import NDArray

from sim.pe1.env import parse_actions

__all__ = ["LockstepVectorEnv", "PARALLEL_MIN_ENVS", "batched_infos"]

PARALLEL_MIN_ENVS = 128  # below this many rows a step runs on one thread

_MODES = {
    "next_step": AutoresetMode.NEXT_STEP,
    "disabled": AutoresetMode.DISABLED,
    AutoresetMode.NEXT_STEP: AutoresetMode.NEXT_STEP,
    AutoresetMode.DISABLED: AutoresetMode.DISABLED,
}


def batched_infos(values: Mapping[str, NDArray]) -> dict[str, NDArray]:
    """Gymnasium's vector info layout: each key's array plus an all-True ``_key`` mask."""
    out: dict[str, NDArray] = {}
    for key, v in values.items():
        out[key] = np.array(v, copy=True)
        out["_" + key] = np.ones(len(out[key]), dtype=bool)
    return out


class LockstepVectorEnv(VectorEnv):
    """``num_envs`` episodes of one scenario stepped together (see the module docstring)."""

    def _init_lockstep(self, num_envs: int, autoreset_mode: str | AutoresetMode, parallel: bool | int | None,
                       single_observation_space: spaces.Space, single_action_space: spaces.Space,
                       ncmd: int) -> None:
        """Validate the common arguments and allocate the command buffer; call from ``__init__``."""
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if autoreset_mode not in _MODES:
            raise ValueError(f"autoreset_mode must be 'next_step' or 'disabled', got {autoreset_mode!r}")
        self.autoreset_mode = _MODES[autoreset_mode]
        self.metadata = {"autoreset_mode": self.autoreset_mode}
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
        self.single_observation_space = single_observation_space
        self.single_action_space = single_action_space
        self.observation_space = batch_space(single_observation_space, self.num_envs)
        self.action_space = batch_space(single_action_space, self.num_envs)
        self._cmd = np.zeros((self.num_envs, ncmd))
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._reset_options: dict[str, Any] | None = None
        self._has_reset = False

    # -- hooks ----------------------------------------------------------------------------------

    def _initial(self, options: dict[str, Any]) -> Any:
        raise NotImplementedError

    def _reset_row(self, i: int, start: Any) -> None:
        raise NotImplementedError

    def _kernel(self, rows: slice, live: NDArray[np.bool_]) -> None:
        raise NotImplementedError

    def _done_codes(self) -> NDArray[np.float64]:
        raise NotImplementedError

    def _outcome(self, live: NDArray[np.bool_]) -> tuple[NDArray, NDArray, NDArray]:
        raise NotImplementedError

    def _infos(self) -> dict[str, NDArray]:
        raise NotImplementedError

    def _observations(self) -> NDArray[np.float64]:
        raise NotImplementedError

    # -- reset ----------------------------------------------------------------------------------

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
        start = self._initial(opts)  # validates the options
        self._reset_options = opts
        for i in np.flatnonzero(mask):
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
            self._reset_row(int(i), start)
        self._autoreset[mask] = False
        self._has_reset = True
        return self._observations(), self._infos()

    # -- step -----------------------------------------------------------------------------------

    def step(self, actions: Any):
        """Step every live row with its action; returns batched obs, rewards, terminations, truncations, infos."""
        if not self._has_reset:
            raise ValueError("call reset() before step(): the episodes have not started")
        cmd = self._parse(actions)
        restart = np.zeros(self.num_envs, dtype=bool)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            restart = self._autoreset.copy()
            if restart.any():
                start = self._initial(dict(self._reset_options or {}))
                for i in np.flatnonzero(restart):
                    self._reset_row(int(i), start)
        live = ~restart & (self._done_codes() == 0.0)
        self._cmd[:, : cmd.shape[1]] = cmd
        self._run(live)
        rewards, terminated, truncated = self._outcome(live)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            terminated &= ~restart
            truncated &= ~restart
            self._autoreset = terminated | truncated
        return self._observations(), rewards, terminated, truncated, self._infos()

    def _run(self, live: NDArray[np.bool_]) -> None:
        """The kernel over every row, on the thread pool when there are enough rows."""
        if self.threads == 1:
            self._kernel(slice(0, self.num_envs), live)
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=self.threads - 1, thread_name_prefix="sim-lockstep")
        edges = np.linspace(0, self.num_envs, self.threads + 1).astype(int)
        futures = [self._pool.submit(self._kernel, slice(a, b), live) for a, b in zip(edges[1:-1], edges[2:])]
        self._kernel(slice(edges[0], edges[1]), live)
        for f in futures:
            f.result()

    def _parse(self, actions: Any) -> NDArray[np.float64]:
        """Validate a batch of actions into commands (N, 6); ValueError naming row and field."""
        return parse_actions(actions, self.num_envs)

    def close_extras(self, **kwargs: Any) -> None:
        """Stop the worker threads, if any."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
