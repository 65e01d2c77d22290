"""Task ids -> task classes. A new task is a module under ``recovlm.tasks`` decorated with
:func:`register_task`; the CLI, the Gymnasium ids and the harness all read this table."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from recovlm.tasks.base import MotionTask

_TASKS: dict[str, type] = {}
# Modules that define tasks; imported on first lookup so `recovlm tasks` stays cheap to start.
TASK_MODULES = ("recovlm.tasks.target_reach", "recovlm.tasks.rotation", "recovlm.tasks.grasp",
                "recovlm.tasks.lego_assembly")


class UnknownTaskError(KeyError):
    def __str__(self) -> str:
        return self.args[0]


def register_task(cls):
    if cls.id in _TASKS and _TASKS[cls.id] is not cls:
        raise ValueError(f"task id {cls.id!r} registered twice")
    _TASKS[cls.id] = cls
    return cls


def _load_all() -> None:
    for module in TASK_MODULES:
        importlib.import_module(module)


def task_ids() -> list[str]:
    _load_all()
    return list(_TASKS)


def get_task_class(task_id: str) -> type["MotionTask"]:
    _load_all()
    try:
        return _TASKS[task_id]
    except KeyError:
        raise UnknownTaskError(f"unknown task {task_id!r}; known tasks: {', '.join(_TASKS)}") from None


def make_task(task_id: str, **kwargs) -> "MotionTask":
    return get_task_class(task_id)(**kwargs)
