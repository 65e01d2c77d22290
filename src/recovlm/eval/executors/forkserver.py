"""How recovlm starts its worker processes (the local executor's workers, which run jobs of
every kind): forked from a **fork server** that has already imported
what every worker needs (:data:`WORKER_PRELOAD`), on Linux; spawned elsewhere (macOS forbids
much after a fork once system frameworks are loaded, and Windows has no fork).

Why not spawn: a spawned worker imports Python, NumPy, MuJoCo, OpenCV and recovlm again,
about a second of CPU each, before its first episode; a fork of the server starts with them
loaded. Why not a plain fork of the sweep: the sweep's process may hold an OpenGL context
(it rendered a trial, a report, a dry run's frames), which a forked child must not share.
The fork server is a fresh process that only imports: it never renders, so its children
open their own contexts as spawned ones do.

One difference from spawn is handled here: a fork server's children inherit *its*
environment, from when it started, not the parent's now. Each worker is therefore handed
the parent's environment when it starts (:func:`adopt_environment`), so an API key or a
trials folder set after the first pool still reaches the next. (``MUJOCO_GL`` is read when
MuJoCo loads, which the server did once: a process that changes it between pools gets the
backend it had at its first pool.)
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
from typing import Any

#: the modules a worker imports before its first job (recovlm.sim.gl first: it chooses the
#: OpenGL backend before MuJoCo loads); a name that fails to import is skipped by the server
WORKER_PRELOAD = ("recovlm.sim.gl", "mujoco", "cv2", "recovlm.eval.motion_kind",
                  "recovlm.eval.executors.local", "recovlm.tasks.registry",
                  "recovlm.policies.factory", "recovlm.tasklevel.kind")


def worker_context() -> Any:
    """The multiprocessing context for recovlm's worker processes: the fork server (with
    :data:`WORKER_PRELOAD`) on Linux, otherwise spawn."""
    if not sys.platform.startswith("linux") or "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(WORKER_PRELOAD))
    return ctx


def adopt_environment(env: dict[str, str]) -> None:
    """Make this worker's environment the parent's ``env`` (as a spawned worker's would be)."""
    if os.environ != env:
        os.environ.clear()
        os.environ.update(env)


def parent_alive() -> bool:
    """Whether the process that started this worker still runs (the fork server's children
    have the server as their OS parent, so ``os.getppid`` cannot tell)."""
    parent = mp.parent_process()
    return parent is None or parent.is_alive()
