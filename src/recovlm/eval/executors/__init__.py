"""Executors run a sweep's motion episodes: the sweep (:mod:`recovlm.eval.bench`) submits
typed :class:`EpisodeJob` s, iterates :class:`EpisodeResult` s as they finish, and cancels
on an outage; it alone writes the cell logs.

``base``: the job, the result and the :class:`Executor` protocol. ``episode``: what runs one
job in any executor (tasks built once, policies per cell, the per-process GL lock). ``local``:
in this process, or in worker processes with episode threads. ``ray``: on a Ray cluster,
one more module beside ``local`` that speaks the same protocol (its shared rate limit and
response cache are in ``ray_services``). :func:`make_executor` picks one for a sweep.
"""

from collections.abc import Sequence
from typing import Any

from recovlm.eval.executors.base import EpisodeJob, EpisodeResult, Executor
from recovlm.eval.options import BenchOptions

#: names of ``local``, imported when first used: the cluster's rate-limit and cache actors
#: import :mod:`.ray_services`, and so this package, and need no simulator (``local``
#: brings MuJoCo and the tasks)
_LOCAL = ("InlineExecutor", "ProcessExecutor", "local_executor")


def __getattr__(name: str) -> Any:
    if name in _LOCAL:
        from recovlm.eval.executors import local
        return getattr(local, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

#: the executors ``--executor`` (or ``executor:`` in a sweep config) names
EXECUTORS = ("local", "ray")

__all__ = ["EpisodeJob", "EpisodeResult", "Executor", "InlineExecutor", "ProcessExecutor",
           "local_executor", "make_executor", "EXECUTORS"]


def make_executor(opts: BenchOptions, jobs: Sequence[EpisodeJob]) -> Executor:
    """The executor ``opts.executor`` names for ``jobs`` (``local`` when unset); Ray is
    imported only for ``ray``, and its absence is one line saying how to install it."""
    name = opts.executor or "local"
    if name == "local":
        from recovlm.eval.executors.local import local_executor
        return local_executor(opts, jobs)
    if name == "ray":
        from recovlm.eval.executors.ray import ray_executor
        return ray_executor(opts, jobs)
    raise ValueError(f"unknown executor {name!r}: choose one of {', '.join(EXECUTORS)}")
