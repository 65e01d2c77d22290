"""What runs one :class:`~recovlm.eval.executors.base.EpisodeJob`, in whichever executor.

An :class:`EpisodeRunner` belongs to one thread: it builds each task once and keeps it for
all its episodes (MuJoCo models and renderers are slow to build), and one policy per cell
(behind the executor's rate limiter). Threads of one process share a GL lock: every simulator
call of a task holds it (:class:`LockedTask`), since one OpenGL/MuJoCo context may serve one
caller at a time, while model calls of other threads wait concurrently.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from recovlm.eval.executors.base import EpisodeJob
from recovlm.eval.runner import episode_frames_dir, run_episode
from recovlm.eval.wiring import wrap_policy_client


class LockedTask:
    """A task whose simulator calls hold a per-process lock (one OpenGL/MuJoCo user at a time),
    so several episode threads of one worker can wait on model calls concurrently."""

    _LOCKED = {"reset", "observe", "step", "move_continuous", "metrics", "finish", "close"}

    def __init__(self, task: Any, lock: threading.Lock):
        object.__setattr__(self, "_task", task)
        object.__setattr__(self, "_lock", lock)

    def __getattr__(self, name: str) -> Any:
        value = getattr(self._task, name)
        if name in self._LOCKED and callable(value):
            lock = self._lock

            def locked(*a: Any, **k: Any) -> Any:
                with lock:
                    return value(*a, **k)
            return locked
        return value

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self._task, name, value)


class EpisodeRunner:
    """One thread's tasks (built once each) and policies (one per cell)."""

    def __init__(self, limiter: Any, gl_lock: threading.Lock):
        self.tasks: dict[tuple, LockedTask] = {}
        self.policies: dict[str, Any] = {}
        self.limiter = limiter
        self.gl_lock = gl_lock

    def policy(self, job: EpisodeJob) -> Any:
        if job.cell not in self.policies:
            from recovlm.policies.factory import make_policy
            policy = make_policy(job.policy, **job.policy_options)
            wrap_policy_client(policy, self.limiter)
            self.policies[job.cell] = policy
        return self.policies[job.cell]

    def task(self, task_id: str, elements: Any, variation: str = "clean",
             style: Any = None) -> LockedTask:
        key = (task_id, elements if isinstance(elements, (bool, str)) else tuple(elements),
               variation, style)
        if key not in self.tasks:
            from recovlm.tasks.registry import make_task
            with self.gl_lock:
                env = make_task(task_id, key_visual_elements=elements, variation=variation)
                env.set_element_style(style)
                self.tasks[key] = LockedTask(env, self.gl_lock)
        return self.tasks[key]

    def run(self, job: EpisodeJob) -> dict[str, Any]:
        """The episode's record, as :func:`recovlm.eval.runner.run_episode` returns it."""
        policy = self.policy(job)
        task = self.task(job.task, policy.visual_elements, job.variation,
                         getattr(policy, "element_style", None))
        out = Path(job.out)
        frames = episode_frames_dir(out, job.index) if job.save_frames else None
        return run_episode(task, policy, job.seed, frames, root=out)

    def close(self) -> None:
        for task in self.tasks.values():
            try:
                task.close()
            except Exception:  # closing a renderer that failed to open: nothing to keep
                pass
