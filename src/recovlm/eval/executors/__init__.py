"""Executors run a sweep's motion episodes: the sweep (:mod:`recovlm.eval.bench`) submits
typed :class:`EpisodeJob` s, iterates :class:`EpisodeResult` s as they finish, and cancels
on an outage; it alone writes the cell logs.

``base``: the job, the result and the :class:`Executor` protocol. ``episode``: what runs one
job in any executor (tasks built once, policies per cell, the per-process GL lock). ``local``:
in this process, or in worker processes with episode threads. Another executor (a cluster)
is one more module beside ``local`` that speaks the same protocol.
"""

from recovlm.eval.executors.base import EpisodeJob, EpisodeResult, Executor
from recovlm.eval.executors.local import InlineExecutor, ProcessExecutor, local_executor

__all__ = ["EpisodeJob", "EpisodeResult", "Executor", "InlineExecutor", "ProcessExecutor",
           "local_executor"]
