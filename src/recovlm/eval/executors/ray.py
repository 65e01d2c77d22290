"""The Ray executor: a sweep's jobs (motion episodes, task-level trials: every kind of
:mod:`recovlm.eval.kinds`) on a Ray cluster (``recovlm bench --executor ray``), speaking the
same :class:`~recovlm.eval.executors.base.Executor` protocol as ``local``.

The picture: the driver (this process) keeps the queue of jobs and is the only writer; it
sends each job to one of ``workers`` **simulator actors** (``num_cpus=1`` each, one per CPU of
the cluster by default) and yields each :class:`EpisodeResult` as ``ray.wait`` returns it, so
the sweep appends and fsyncs it at once and ``--resume`` reads the folder as it does for the
local executor. At most ``workers x threads`` episodes are in flight.

Why actors and not one Ray task per episode: an actor is an engine that stays (its MuJoCo
scenes take seconds to build and are built once, as in a local worker process), and a model
cell needs many episodes waiting on the model per CPU: an actor runs ``threads`` of them
(a threaded actor, its simulator calls behind one GL lock, as :mod:`.local` does), where
tasks would need one process, and one MuJoCo, each. MuJoCo is imported only in the actors;
``MUJOCO_GL`` goes to them through ``runtime_env`` when the driver has it set (otherwise each
node probes its own backend: a GPU node's EGL, a CPU node's OSMesa), unless the driver
started this Ray itself with that value (its workers have it, and an actor without a
``runtime_env`` can start in an idle worker Ray prestarted rather than in a new process).

Shared by every node: the rate limit and the response cache, one actor each on the driver's
node (:mod:`.ray_services`, which says why).

Faults: a job whose actor dies (its process killed, its node lost) is sent again to another
live actor (at most ``max_attempts`` times in all) and the dead actor is replaced; a result
is yielded once, from the attempt that finished, so nothing is lost or written twice.
``cancel`` dispatches nothing new; the episodes in flight finish and are yielded. Leaving the
context (the sweep ended, an error, Ctrl-C) kills the actors, so nothing keeps running, and
shuts Ray down when this executor started it; what was in flight is not recorded and
``--resume`` runs it again with the same seed.
"""

from __future__ import annotations

import logging
import collections
import dataclasses
import math
import os
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from recovlm.eval.executors.base import EpisodeResult, Executor
from recovlm.eval.kinds import KINDS, Worker, adopt_kinds, uses_model
from recovlm.eval.options import BenchOptions

INSTALL_HINT = "pip install 'recovlm[ray]'"
#: environment variables a worker needs to render as the driver does (never API keys: those
#: come from each node's own environment, so they never sit in Ray's job metadata)
FORWARDED_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM")
#: the object store of a Ray this executor starts (results and jobs are small)
LOCAL_OBJECT_STORE = 200 * 1024 * 1024
#: how long the sweep waits with no live simulator actor before it gives up
NO_WORKER_TIMEOUT_S = 300.0

_log = logging.getLogger(__name__)


class RayUnavailableError(RuntimeError):
    """``--executor ray`` without Ray installed, or a cluster that cannot be reached."""


def import_ray() -> Any:
    """The ``ray`` module, or a one-line error saying how to install it."""
    try:
        import ray
    except ImportError:
        raise RayUnavailableError(f"--executor ray needs Ray, which is not installed: "
                                  f"{INSTALL_HINT}") from None
    return ray


#: (its GCS address, the forwarded variables as they were) for the Ray this process last
#: started of its own: its raylet, and so every worker it starts, has that environment
_STARTED_WITH: tuple[str | None, dict[str, str | None]] | None = None


def runtime_env() -> dict[str, Any]:
    """What the actors' processes get: the GL backend the driver was told to use, unless
    they have it already. A Ray this process started gave its workers this process's
    environment, so what has not changed since is not sent again: an actor with a
    ``runtime_env`` cannot take one of the idle workers Ray started beforehand and waits for
    a fresh process (Python, Ray and recovlm imported again)."""
    env = {k: os.environ[k] for k in FORWARDED_ENV if os.environ.get(k)}
    if _STARTED_WITH is not None and _current_gcs() == _STARTED_WITH[0]:
        env = {k: v for k, v in env.items() if _STARTED_WITH[1].get(k) != v}
    return {"env_vars": env} if env else {}


def _current_gcs() -> str | None:
    """The GCS address of the Ray this process is connected to (None: none)."""
    import ray

    return ray.get_runtime_context().gcs_address if ray.is_initialized() else None


def connect(ray: Any, address: str | None, init_kwargs: dict[str, Any] | None = None) -> bool:
    """Join the cluster at ``address`` (``None``: start a Ray of its own on this machine,
    even where `ray start` left a cluster's address behind), unless this process already has
    one; True when this call started Ray (so its caller shuts it down)."""
    if ray.is_initialized():
        return False
    kwargs: dict[str, Any] = {"log_to_driver": False, "configure_logging": False,
                              **(init_kwargs or {})}
    if address:
        _check_reachable(address)
        kwargs["address"] = address
    else:
        kwargs["address"] = "local"
        kwargs.setdefault("num_cpus", os.cpu_count() or 1)
        kwargs.setdefault("object_store_memory", LOCAL_OBJECT_STORE)
        kwargs.setdefault("include_dashboard", False)
    global _STARTED_WITH
    started_with = {k: os.environ.get(k) for k in FORWARDED_ENV}
    try:
        ray.init(**kwargs)
    except (ConnectionError, RuntimeError, ValueError) as err:
        raise RayUnavailableError(f"cannot reach the Ray cluster at {address}: "
                                  f"{str(err).splitlines()[0] if str(err) else err}") from None
    _STARTED_WITH = None if address else (_current_gcs(), started_with)
    return True


def _check_reachable(address: str, timeout_s: float = 10.0) -> None:
    """A ``host:port`` (or ``ray://host:port``) that nothing answers at fails in seconds with
    one line; ``ray.init`` itself would wait for the GCS for minutes. ``auto`` is Ray's."""
    import socket
    import time

    target = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = target.rpartition(":")
    if not sep or not port.isdigit() or address == "auto":
        return
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host.strip("[]") or "127.0.0.1", int(port)),
                                          timeout=2.0):
                return
        except OSError as err:
            if time.monotonic() >= deadline:
                raise RayUnavailableError(
                    f"cannot reach the Ray cluster at {address}: nothing answers there "
                    f"({err.strerror or err}) after {timeout_s:.0f} s; start it with `ray "
                    "start --head` or check --address") from None
        time.sleep(0.5)


class _ClusterWorker(Worker):
    """A :class:`~recovlm.eval.kinds.Worker` whose model clients use the cluster's cache
    (the actor serving the driver's file) instead of opening the path a job names."""

    def __init__(self, limiter: Any, gl_lock: threading.Lock, caches: dict[str, Any]):
        super().__init__(limiter, gl_lock)
        self.caches = caches

    def model_cache(self, cache: Any, mode: str | None) -> Any:
        if isinstance(cache, str) and cache:
            return self.caches.get(cache_key(cache, mode), cache)
        return cache


def cache_key(path: str, mode: str | None) -> str:
    return f"{Path(path).expanduser().resolve()}|{mode or 'use'}"


class SimulatorWorker:
    """A simulator actor: ``threads`` episode threads (Ray's threaded actor), each with its
    own :class:`~recovlm.eval.kinds.Worker`, sharing one GL lock; jobs of every kind."""

    def __init__(self, limiter: Any, caches: dict[str, Any],
                 kinds: dict[str, Any] | None = None):
        import recovlm.sim.gl  # noqa: F401  (choose the OpenGL backend before mujoco loads)
        adopt_kinds(kinds or {})  # the driver's table of kinds
        self.limiter, self.caches = limiter, caches
        self.gl_lock = threading.Lock()
        self.local = threading.local()

    def ready(self) -> dict[str, Any]:
        import ray

        return {"node": ray.get_runtime_context().get_node_id(), "pid": os.getpid()}

    def run(self, job: Any) -> tuple[EpisodeResult, str]:
        """The job's result and the node that ran it."""
        import ray

        from recovlm.eval.executors.local import _crossable, _run_job

        runner = getattr(self.local, "runner", None)
        if runner is None:
            runner = self.local.runner = _ClusterWorker(self.limiter, self.gl_lock, self.caches)
        # a worker told to stop (its node shutting down sends SIGTERM) gets SystemExit in
        # the episode it runs: that ends the task, not the episode, so the driver runs the
        # episode again elsewhere (see RayExecutor._collect)
        return (_crossable(_run_job(runner, job, reraise=(SystemExit,))),
                ray.get_runtime_context().get_node_id())


@dataclasses.dataclass
class _Slot:
    """One simulator actor as the driver sees it."""

    actor: Any
    ready: Any  # the ref of its ready() call, None once it answered
    in_flight: int = 0
    node: str | None = None
    pid: int | None = None
    alive: bool = True


class RayExecutor:
    """Episodes on a Ray cluster; see the module docstring.

    ``address``: ``None`` starts a local Ray (or uses the one this process already has),
    ``auto`` joins the cluster this machine is part of, ``ray://host:10001`` a remote one.
    ``workers``: simulator actors (``None``: one per CPU of the cluster); ``threads``:
    episodes in flight per actor. ``rpm``, ``tpm``, ``max_concurrency``: the cluster-wide
    limits of model calls (one actor; no limit actor when ``limit_models`` is false).
    ``init``: extra keyword arguments for ``ray.init`` when this executor starts Ray.
    """

    def __init__(self, address: str | None = None, workers: int | None = None,
                 threads: int = 1, rpm: float | None = None, tpm: float | None = None,
                 max_concurrency: int | None = None, limit_models: bool = False,
                 max_attempts: int = 3, init: dict[str, Any] | None = None,
                 echo: Any = None):
        self.ray = import_ray()
        self.address, self.workers, self.threads = address, workers, max(1, threads)
        self.rpm, self.tpm, self.max_concurrency = rpm, tpm, max_concurrency
        self.limit_models = limit_models
        self.max_attempts = max(1, max_attempts)
        self.init_kwargs = dict(init or {})
        self.echo = echo if echo is not None else _log.info
        self.jobs: list[Any] = []
        self.cancelled = False
        self.started_ray = False
        self.slots: list[_Slot] = []
        self.services: dict[str, Any] = {}  # "limiter" and cache keys -> actor handles
        self.limiter: Any = None
        self.caches: dict[str, Any] = {}
        self.placement: dict[tuple[str, int], str] = {}  # (cell, index) -> node that ran it
        self.attempts: dict[tuple[str, int], int] = {}
        self.retried = 0

    # -- the protocol ----------------------------------------------------------------------
    def submit(self, jobs: Iterable[Any]) -> None:
        if self.slots:
            raise RuntimeError("submit every job before iterating the results")
        self.jobs.extend(jobs)

    def cancel(self) -> None:
        self.cancelled = True

    def __enter__(self) -> "RayExecutor":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- the cluster -----------------------------------------------------------------------
    def _connect(self) -> None:
        self.started_ray = connect(self.ray, self.address, self.init_kwargs) or self.started_ray

    def _driver_node(self) -> Any:
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        return NodeAffinitySchedulingStrategy(self.ray.get_runtime_context().get_node_id(),
                                              soft=True)

    def _start_services(self) -> None:
        """The rate-limit actor (model jobs only) and one cache actor per cache file."""
        ray = self.ray
        from recovlm.eval.executors.ray_services import (KEEP_S, CacheService, ClusterCache,
                                                         ClusterRateLimiter, RateLimitService)

        here = self._driver_node()
        if self.limit_models and (self.rpm or self.tpm or self.max_concurrency):
            actor = ray.remote(RateLimitService).options(
                num_cpus=0, max_concurrency=10_000, scheduling_strategy=here).remote(
                    self.rpm, self.tpm, self.max_concurrency)
            self.services["limiter"] = actor
            # only a cap on calls in flight: a process keeps its slots between calls
            self.limiter = ClusterRateLimiter(
                actor, keep_s=0.0 if (self.rpm or self.tpm) else KEEP_S)
        for job in self.jobs:
            path, mode = job.model_cache or (None, None)
            if not path or not isinstance(path, str):
                continue
            mode = mode or "use"
            key = cache_key(path, mode)
            if key in self.caches or mode == "off":
                continue
            resolved = str(Path(path).expanduser().resolve())
            actor = ray.remote(CacheService).options(
                num_cpus=0, max_concurrency=16, scheduling_strategy=here).remote(resolved, mode)
            self.services[key] = actor
            self.caches[key] = ClusterCache(actor, resolved, mode)

    def _await_services(self) -> None:
        """Wait for the services, started with the simulator actors rather than before
        them (each is a process to start): a cache that cannot be opened fails here, in one
        line, and leaving the executor kills the actors."""
        if self.services:
            self.ray.get([a.__ray_ready__.remote() for a in self.services.values()])

    def _new_slot(self) -> _Slot:
        ray = self.ray
        actor = ray.remote(SimulatorWorker).options(
            num_cpus=1, max_concurrency=self.threads, max_restarts=0, max_task_retries=0,
            runtime_env=runtime_env() or None).remote(self.limiter, self.caches, dict(KINDS))
        return _Slot(actor, actor.ready.remote())

    def _start_workers(self) -> None:
        cpus = int(self.ray.cluster_resources().get("CPU", 1))
        count = self.workers or max(1, cpus)
        count = max(1, min(count, len(self.jobs)))
        self.slots = [self._new_slot() for _ in range(count)]
        nodes = len([n for n in self.ray.nodes() if n.get("Alive")])
        self.echo(f"ray: {nodes} node{'s' * (nodes != 1)}, {cpus} CPUs; {count} simulator "
                  f"actors x {self.threads} episode threads"
                  + (f"; model calls limited cluster-wide ({self._limits()})"
                     if self.limiter else ""))

    def _limits(self) -> str:
        parts = [f"{self.max_concurrency} in flight" if self.max_concurrency else "",
                 f"{self.rpm:g} rpm" if self.rpm else "", f"{self.tpm:g} tpm" if self.tpm else ""]
        return ", ".join(p for p in parts if p)

    def close(self) -> None:
        """Kill every actor this executor started (cancelling what they run) and shut Ray
        down when this executor started it."""
        ray = self.ray
        if not ray.is_initialized():
            return
        for slot in self.slots:
            try:
                ray.kill(slot.actor)
            except Exception:  # already dead
                pass
        for actor in self.services.values():
            try:
                ray.kill(actor)
            except Exception:
                pass
        self.slots, self.services = [], {}
        if self.started_ray:
            ray.shutdown()
            self.started_ray = False

    # -- the loop --------------------------------------------------------------------------
    def results(self) -> Iterator[EpisodeResult]:
        if not self.jobs:
            return
        ray = self.ray
        self._connect()
        self._start_services()
        self._start_workers()
        self._await_services()
        queue: collections.deque[Any] = collections.deque(self.jobs)
        running: dict[Any, tuple[Any, _Slot]] = {}  # ref -> (job, slot)
        idle_since = time.monotonic()
        while queue or running:
            if not self.cancelled:
                self._dispatch(queue, running)
            elif not running:
                return  # cancelled: the jobs not started stay unrun
            waiting = [s.ready for s in self.slots if s.ready is not None]
            refs = list(running) + waiting
            if not refs:
                raise RuntimeError("no simulator actor is left to run the "
                                   f"{len(queue)} episodes still queued")
            done, _ = ray.wait(refs, num_returns=1, timeout=1.0)
            if not running and not any(s.ready is None and s.alive for s in self.slots):
                if time.monotonic() - idle_since > NO_WORKER_TIMEOUT_S:
                    raise RuntimeError(f"no simulator actor started in "
                                       f"{NO_WORKER_TIMEOUT_S:.0f} s (does the cluster have "
                                       "a free CPU?)")
            else:
                idle_since = time.monotonic()
            for ref in done:
                if ref in running:
                    result = self._collect(ref, running.pop(ref), queue)
                    if result is not None:
                        yield result
                else:
                    self._ready(ref)

    def _dispatch(self, queue: collections.deque[Any],
                  running: dict[Any, tuple[Any, _Slot]]) -> None:
        while queue:
            free = [s for s in self.slots if s.alive and s.ready is None
                    and s.in_flight < self.threads]
            if not free:
                return
            slot = min(free, key=lambda s: s.in_flight)
            job = queue.popleft()
            key = (job.cell, job.key)
            self.attempts[key] = self.attempts.get(key, 0) + 1
            slot.in_flight += 1
            running[slot.actor.run.remote(job)] = (job, slot)

    def _ready(self, ref: Any) -> None:
        for slot in self.slots:
            if slot.ready is not None and slot.ready == ref:
                try:
                    info = self.ray.get(ref)
                    slot.node, slot.pid, slot.ready = info["node"], info["pid"], None
                except self.ray.exceptions.RayError:  # it died starting: start another
                    self._replace(slot)
                return

    def _replace(self, slot: _Slot) -> None:
        if not slot.alive:
            return
        slot.alive, slot.ready = False, None  # never waited on again
        try:
            self.ray.kill(slot.actor)
        except Exception:
            pass
        self.slots.append(self._new_slot())
        self.slots = [s for s in self.slots if s.alive or s.in_flight]

    def _collect(self, ref: Any, entry: tuple[Any, _Slot],
                 queue: collections.deque[Any]) -> EpisodeResult | None:
        """The job's result, or None when its actor died and the job was queued again."""
        ray = self.ray
        job, slot = entry
        slot.in_flight -= 1
        key = (job.cell, job.key)
        try:
            result, node = ray.get(ref)
        except ray.exceptions.RayError as err:
            stopped = isinstance(getattr(err, "cause", None), SystemExit)
            if isinstance(err, ray.exceptions.RayTaskError) and not stopped:
                # raised outside the episode (pickling)
                return EpisodeResult(job, error=f"{type(err.cause).__name__}: {err.cause}"
                                     .splitlines()[0], detail=str(err))
            # the actor's process or node died, or the worker was told to stop (a node that
            # shuts down sends its workers SIGTERM, and Ray raises SystemExit in the episode
            # the worker was running): the episode runs again elsewhere
            self._replace(slot)
            if self.attempts.get(key, 0) >= self.max_attempts:
                return EpisodeResult(job, error=f"{type(err).__name__}: the episode's worker "
                                     f"died {self.max_attempts} times".splitlines()[0],
                                     detail=str(err))
            self.retried += 1
            queue.appendleft(job)
            return None
        self.placement[key] = node
        return result


def ray_executor(opts: BenchOptions, jobs: Sequence[Any]) -> Executor:
    """The Ray executor for ``jobs``: as many episode threads per actor as the model calls
    allowed in flight need (``max_concurrency`` over the actors), one when no job calls a
    model; ``--workers`` above 1 sets the number of actors (else one per CPU)."""
    ray = import_ray()
    model = uses_model(jobs)
    workers = opts.workers if opts.workers > 1 else None
    executor = RayExecutor(getattr(opts, "address", None), workers, 1, opts.rpm, opts.tpm,
                           opts.max_concurrency if model else None, model)
    if model:
        executor._connect()
        count = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        executor.threads = max(1, math.ceil(opts.max_concurrency / count))
    return executor
