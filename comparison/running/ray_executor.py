"""Batches as Ray tasks, for studies that outgrow one machine (`agent compare --executor ray`).

Each batch is one Ray task asking for the profile's threads as `num_cpus` and its memory cap as
`memory`, so Ray places batches on nodes with room for them and never runs more on a node than its
CPUs allow. Inside, the task is a one-batch local executor: it spawns the same fresh worker
process the local executor does (`worker.batch_main`), which leases cores of its own on that node
(`limits.claim_cores`: Ray counts CPUs but does not name cores, so the worker picks free ones),
caps its address space and resolves the model there. The task is a Ray streaming generator: every
record is yielded the moment its episode ends and the driver appends it to the results file as
`ray.wait` reports it, so a driver killed mid-study keeps everything written, and the rerun runs
again only what is missing. A task that dies (its node lost, its process killed) ends its batch;
the runner turns the unfinished episodes into `error` rows. Ray never retries a batch on its own
(`max_retries=0`): a rerun of the study does, and says so in the results.
"""
from __future__ import annotations

import contextlib
import os
import socket
import sys
from collections.abc import Iterator
from typing import Any

from comparison.running.executor import Event, Executor, LocalExecutor
from comparison.running.profile import Profile, StudyError
from comparison.running.limits import usable_cores
from agent.transcript import plain
from backends.secrets import secrets

EXTRA_HINT = "the ray executor needs Ray: pip install -e '.[ray]' (make setup installs it)"
_task: Any = None  # the remote function, made on first use so that importing this module needs no Ray


def import_ray() -> Any:
    """Ray, or a StudyError naming the extra (one line from the CLI, exit 2)."""
    try:
        import ray
    except ImportError:
        raise StudyError(EXTRA_HINT) from None
    return ray


def resources(profile: Profile) -> dict[str, Any]:
    """What one batch asks Ray for: the profile's threads as CPUs, its memory cap as bytes."""
    out: dict[str, Any] = {"num_cpus": profile.resolved_threads()}
    if profile.memory_gib > 0:
        out["memory"] = int(profile.memory_gib * 2**30)
    return out


def node_capacity(node_resources: dict[str, float], ask: dict[str, Any]) -> int:
    """How many batches asking for `ask` fit on a node with `node_resources` at once."""
    fits = int(node_resources.get("CPU", 0) // ask["num_cpus"])
    if "memory" in ask:
        fits = min(fits, int(node_resources.get("memory", 0) // ask["memory"]))
    return max(0, fits)


def reachable(address: str, timeout: float = 10.0) -> None:
    """A HOST:PORT that nothing answers is a StudyError now, not minutes of Ray retrying it."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "://" in address:
        return  # "auto", ray:// and the like: Ray resolves them
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        raise StudyError(f"--address {address}: no Ray cluster answers there ({exc.strerror or exc}); start one "
                         "with `ray start --head` and give the address it prints") from None


@contextlib.contextmanager
def _loopback_node(ray: Any) -> Iterator[None]:
    """While a private cluster starts: its node's address is 127.0.0.1, so the GCS, the raylet and
    the workers listen on loopback only, not on every interface of the machine. Ray turns a node
    address of 127.0.0.1 into the machine's own unless clusters are off (its rule for macOS and
    Windows, `RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER`), so they are off for the start, then as they were:
    a later driver joining a real cluster advertises its real address again."""
    constants = getattr(getattr(ray, "_private", None), "ray_constants", None)
    before = getattr(constants, "ENABLE_RAY_CLUSTER", None)
    if constants is not None and before is not None:
        constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        if constants is not None and before is not None:
            constants.ENABLE_RAY_CLUSTER = before


def run_on_node(spec: dict[str, Any]) -> Iterator[dict[str, Any]]:
    """The task's body: fly one batch in a fresh worker process on this node, yielding its records.

    The last item is `{"end": why}` (None for a clean end) when the worker process ended on its own.
    """
    import ray

    ctx = ray.get_runtime_context()
    where = {"node_id": ctx.get_node_id(), "assigned": ctx.get_assigned_resources()}  # host, CPU: `environment`
    cwd = spec.get("driver", {}).get("cwd")
    if cwd and os.path.isdir(cwd):  # relative model paths mean what they meant on the driver
        os.chdir(cwd)
    local = LocalExecutor(workers=1)
    local.start(0, spec)
    try:
        while True:
            for _, record, why in local.poll(0.5):
                if record is None:
                    yield {"end": why}
                    return
                record["ray"] = where
                yield record
    finally:
        local.close()


def _remote() -> Any:
    global _task
    if _task is None:
        ray = import_ray()
        _task = ray.remote(num_returns="streaming", max_retries=0, max_calls=1)(run_on_node)
    return _task


class RayExecutor(Executor):
    """Batches on a Ray cluster: `address` None starts a private one on this machine, listening on
    127.0.0.1 only (Ray's token authentication, on by default for local clusters since 2.59, guards it besides)."""

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        self._ray = import_ray()
        self.address, self.workers = address, workers
        self._owned = False  # whether this executor started (and so shuts down) the Ray connection
        self._gens: dict[int, Any] = {}

    def _connect(self) -> Any:
        """Join the cluster (or start a private one) on first use, so a finished study starts nothing."""
        ray = self._ray
        if ray.is_initialized():
            return ray
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # nothing leaves the machine
        if self.address:
            reachable(self.address)
        try:
            if self.address:
                ray.init(address=self.address, log_to_driver=False, logging_level="WARNING")
            else:
                with _loopback_node(ray):
                    ray.init(address="local", num_cpus=len(usable_cores()), include_dashboard=False,
                             log_to_driver=False, logging_level="WARNING", _node_ip_address="127.0.0.1")
        except ConnectionError as exc:
            raise StudyError(f"--address {self.address}: no Ray cluster there ({exc}); start one with "
                             "`ray start --head` and give the address it prints") from None
        self._owned = True
        return ray

    def slots(self, profile: Profile) -> int:
        """Every batch at once unless --workers says fewer: Ray queues them and places each on a node with room."""
        ask = resources(profile)
        nodes = [n for n in self._connect().nodes() if n.get("Alive")]
        if not any(node_capacity(n["Resources"], ask) for n in nodes):
            have = ", ".join(f"{n['NodeManagerAddress']}: {n['Resources'].get('CPU', 0):g} CPUs, "
                             f"{n['Resources'].get('memory', 0) / 2**30:.1f} GiB" for n in nodes) or "no nodes"
            need = f"{ask['num_cpus']} CPUs" + (f" and {ask['memory'] / 2**30:g} GiB" if "memory" in ask else "")
            raise StudyError(f"profile {profile.name!r}: no node of the Ray cluster has {need} for one batch "
                             f"({have}); lower the profile's threads or memory_gib, or add a bigger node")
        return self.workers or sys.maxsize

    def start(self, batch_id: int, spec: dict[str, Any]) -> None:
        profile = Profile(**spec["jobs"][0]["profile"])
        self._connect()
        # a task's arguments live in the cluster's object store and its dashboards: redacted, as every file is
        self._gens[batch_id] = _remote().options(**resources(profile)).remote(plain(spec, secrets()))

    def poll(self, timeout: float) -> list[Event]:
        ray = self._ray
        if not self._gens:
            return []
        ids = {id(g): b for b, g in self._gens.items()}
        ready, _ = ray.wait(list(self._gens.values()), num_returns=1, timeout=timeout)
        events: list[Event] = []
        while ready:
            for gen in ready:
                events += self._next(ids[id(gen)], gen)
            ready, _ = ray.wait(list(self._gens.values()), num_returns=len(self._gens), timeout=0) \
                if self._gens else ([], [])
        return events

    def _next(self, batch_id: int, gen: Any) -> list[Event]:
        """One item of a ready generator as events: a record, or the batch's end (with why, if it died)."""
        ray = self._ray
        try:
            item = ray.get(next(gen))
        except StopIteration:
            del self._gens[batch_id]
            return [(batch_id, None, None)]
        except Exception as exc:  # noqa: BLE001 - the task died (worker killed, node lost): the batch ends
            del self._gens[batch_id]
            return [(batch_id, None, f"Ray task failed: {type(exc).__name__}: {str(exc).splitlines()[0][:300]}")]
        if "end" in item:
            del self._gens[batch_id]
            return [(batch_id, None, item["end"])]
        return [(batch_id, item, None)]

    def describe(self) -> dict[str, Any]:
        ctx = self._connect().get_runtime_context()
        return {"executor": self.name, "ray": self._ray.__version__, "address": ctx.gcs_address}

    def close(self) -> None:
        for gen in self._gens.values():
            try:
                self._ray.cancel(gen, force=True)
            except Exception:  # noqa: BLE001 - already gone
                pass
        self._gens.clear()
        if self._owned and self._ray.is_initialized():
            self._ray.shutdown()
            self._owned = False
