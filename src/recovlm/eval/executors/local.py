"""Executors on this machine, for jobs of every kind: :class:`InlineExecutor` runs them in
this process (one after another, or in threads); :class:`ProcessExecutor` runs them in
``workers`` worker processes (forked from a fork server that has imported recovlm, see
:mod:`.forkserver`) with ``threads`` threads each.

Threads exist for model latency: with ``max_concurrency`` C and W workers, a sweep with model
policies runs ceil(C / W) threads per worker (:func:`local_executor`; with one worker, C
threads in this process), so C model calls can be in flight while simulation stays in W
processes; rendering inside one process is serialized by its GL lock. Rate limits are split evenly over the workers. Workers die with the parent
(its fork server exits with it, the workers with the server: ``PR_SET_PDEATHSIG``; and a
parent check), and a cancelled pool starts no new episode.
"""

from __future__ import annotations

import math
import os
import pickle
import queue
import signal
import sys
import threading
import traceback
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import replace
from typing import Any

from recovlm.eval.executors.base import EpisodeResult, Executor
from recovlm.eval.kinds import KINDS, Worker, adopt_kinds, uses_model
from recovlm.eval.executors.forkserver import adopt_environment, parent_alive, worker_context
from recovlm.eval.options import BenchOptions
from recovlm.eval.outdir import OutputDirError
from recovlm.eval.runner import is_outage


def _limiter(rpm: float | None, tpm: float | None) -> Any:
    if not (rpm or tpm):
        return None
    from recovlm.eval.ratelimit import RateLimiter
    return RateLimiter(rpm, tpm)


class InlineExecutor:
    """Jobs in this process: one after another, or in ``threads`` threads (for model latency;
    their simulator calls share one GL lock). Jobs here may carry objects that cannot cross
    a process (``recovlm run``'s task and policy, a recoverer a Python caller built).
    One after another, an output folder that cannot be written raises at once (as a single
    ``run`` does); any other error is a result."""

    def __init__(self, rpm: float | None = None, tpm: float | None = None, threads: int = 1):
        self.rpm, self.tpm, self.threads = rpm, tpm, max(1, threads)
        self.jobs: list[Any] = []
        self.cancelled = threading.Event()

    def submit(self, jobs: Iterable[Any]) -> None:
        self.jobs.extend(jobs)

    @property
    def capacity(self) -> int:
        """Jobs run at once."""
        return max(1, min(self.threads, len(self.jobs)))

    def results(self) -> Iterator[EpisodeResult]:
        limiter, gl_lock = _limiter(self.rpm, self.tpm), threading.Lock()
        if self.threads == 1 or len(self.jobs) <= 1:
            yield from self._serial(Worker(limiter, gl_lock))
        else:
            yield from self._threaded(limiter, gl_lock)

    def _serial(self, worker: Worker) -> Iterator[EpisodeResult]:
        try:
            for job in self.jobs:
                if self.cancelled.is_set():
                    return
                yield _run_job(worker, job, reraise=(OutputDirError,))
        finally:
            worker.close()

    def _threaded(self, limiter: Any, gl_lock: threading.Lock) -> Iterator[EpisodeResult]:
        todo: queue.SimpleQueue = queue.SimpleQueue()
        for job in self.jobs:
            todo.put(job)
        done: queue.SimpleQueue = queue.SimpleQueue()

        def loop() -> None:
            worker = Worker(limiter, gl_lock)
            try:
                while not self.cancelled.is_set():
                    try:
                        job = todo.get_nowait()
                    except queue.Empty:
                        return
                    done.put(_run_job(worker, job))
            finally:
                worker.close()
                done.put(None)

        threads = [threading.Thread(target=loop, daemon=True, name="recovlm-job")
                   for _ in range(min(self.threads, len(self.jobs)))]
        for t in threads:
            t.start()
        running = len(threads)
        try:
            while running:
                result = done.get()
                if result is None:
                    running -= 1
                else:
                    yield result
        except BaseException:  # Ctrl-C, an error: start nothing more, wait for nothing
            self.cancelled.set()  # (the threads die with the process; a resume redoes it)
            raise
        finally:
            self.cancelled.set()  # the caller stopped early: start nothing more

    def cancel(self) -> None:
        self.cancelled.set()

    def __enter__(self) -> "InlineExecutor":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.cancel()


def _die_with_parent() -> None:
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except Exception:  # not Linux's libc: the parent check in the loop still holds
            pass


def _run_job(worker: Worker, job: Any,
             reraise: tuple[type[BaseException], ...] = ()) -> EpisodeResult:
    """The job's result; whatever it raises is its error (and the worker lives on),
    except the exceptions in ``reraise``, which end the worker's task instead."""
    try:
        return EpisodeResult(job, record=worker.run(job))
    except reraise:
        raise
    except BaseException as err:  # report it, keep the worker alive
        fatal = is_outage(err) or isinstance(err, OutputDirError)
        return EpisodeResult(job, error=f"{type(err).__name__}: {err}".splitlines()[0],
                             fatal=fatal, detail=traceback.format_exc(), exception=err)


def _crossable(result: EpisodeResult) -> EpisodeResult:
    """The result as it can cross to another process: its exception object kept when it
    pickles (a one-cell run re-raises it as what it was), else left out (its type, message
    and traceback travel as text)."""
    if result.exception is None:
        return result
    try:
        pickle.dumps(result.exception)
        return result
    except Exception:
        return replace(result, exception=None)


def _worker_main(jobs: Any, results: Any, threads: int, rpm: float | None, tpm: float | None,
                 env: dict[str, str], stop: Any, kinds: dict[str, Any]) -> None:
    """A worker process: ``threads`` episode threads pulling jobs until a ``None`` arrives
    (or ``stop`` is set: the sweep was cancelled; episodes in flight finish first)."""
    _die_with_parent()
    adopt_environment(env)
    adopt_kinds(kinds)
    import recovlm.sim.gl  # noqa: F401  (choose the OpenGL backend before mujoco loads)
    limiter = _limiter(rpm, tpm)
    gl_lock = threading.Lock()

    def loop() -> None:
        worker = Worker(limiter, gl_lock)
        try:
            while not stop.is_set():
                job = jobs.get()
                if job is None or not parent_alive() or stop.is_set():
                    return
                result = _run_job(worker, job)
                results.put(_crossable(result))
        finally:
            worker.close()

    pool = [threading.Thread(target=loop, daemon=True) for _ in range(threads)]
    for t in pool:
        t.start()
    for t in pool:
        t.join()


class ProcessExecutor:
    """Episodes in ``workers`` worker processes, ``threads`` episode threads each; started
    when ``results`` is first iterated, with no more workers than jobs."""

    def __init__(self, workers: int, threads: int = 1, rpm: float | None = None,
                 tpm: float | None = None):
        self.ctx = worker_context()
        self.workers, self.threads, self.rpm, self.tpm = workers, threads, rpm, tpm
        self.jobs: list[Any] = []
        self.stop = self.ctx.Event()
        self.procs: list[Any] = []
        self.queues: tuple[Any, Any] | None = None

    def submit(self, jobs: Iterable[Any]) -> None:
        if self.procs:
            raise RuntimeError("submit every job before iterating the results")
        self.jobs.extend(jobs)

    @property
    def capacity(self) -> int:
        """Jobs run at once: a thread of each worker process each."""
        return max(1, min(self.workers, len(self.jobs)) * self.threads)

    def _start(self) -> Any:
        workers = max(1, min(self.workers, len(self.jobs)))
        # held on self: a queue collected before the workers unpickle it is gone for them
        self.queues = jq, rq = self.ctx.Queue(), self.ctx.Queue()
        for job in self.jobs:
            jq.put(job)
        for _ in range(workers * self.threads):
            jq.put(None)
        rpm = self.rpm / workers if self.rpm else None
        tpm = self.tpm / workers if self.tpm else None
        self.procs = [self.ctx.Process(target=_worker_main, daemon=True,
                                       args=(jq, rq, self.threads, rpm, tpm, dict(os.environ),
                                             self.stop, dict(KINDS)))
                      for _ in range(workers)]
        for p in self.procs:
            p.start()
        return rq

    def results(self) -> Iterator[EpisodeResult]:
        if not self.jobs:
            return
        rq = self._start()
        pending = len(self.jobs)
        while pending:
            try:
                result = rq.get(timeout=1.0)
            except queue.Empty:
                if not any(p.is_alive() for p in self.procs):
                    if self.stop.is_set():
                        return  # cancelled: the jobs not started stay unrun
                    raise RuntimeError(f"all workers exited with {pending} episodes left "
                                       f"(exit codes {[p.exitcode for p in self.procs]})"
                                       ) from None
                continue
            pending -= 1
            yield result

    def cancel(self) -> None:
        self.stop.set()

    def __enter__(self) -> "ProcessExecutor":
        return self

    def __exit__(self, *exc: Any) -> None:
        for p in self.procs:
            p.join(timeout=5)
            if p.is_alive():
                p.kill()


def local_executor(opts: BenchOptions, jobs: Sequence[Any]) -> Executor:
    """The executor for ``jobs`` on this machine: worker processes when asked for
    (``--workers`` above 1), else this process; threads for model latency when any job
    calls a model (in this process they take turns at one GL lock, as a worker's do, and
    start no process: for a model-bound cell the latency is the cost, not the CPU)."""
    workers = max(opts.workers, 1)
    threads = max(1, math.ceil(opts.max_concurrency / workers)) if uses_model(jobs) else 1
    if opts.workers <= 1:
        return InlineExecutor(opts.rpm, opts.tpm, threads)
    return ProcessExecutor(opts.workers, threads, opts.rpm, opts.tpm)
