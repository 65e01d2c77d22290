"""Task ids -> task classes. A new task is a module under ``recovlm.tasks`` decorated with
:func:`register_task` and named in :data:`TASK_MODULES`; the CLI, the Gymnasium ids and the
harness all read this registry (:class:`recovlm.registry.Registry`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from recovlm.registry import Registry, UnknownNameError

if TYPE_CHECKING:
    from recovlm.tasks.base import MotionTask

# Modules that define tasks; imported on first lookup so `recovlm tasks` stays cheap to start.
TASK_MODULES = ("recovlm.tasks.target_reach", "recovlm.tasks.rotation", "recovlm.tasks.grasp",
                "recovlm.tasks.lego_assembly")


class UnknownTaskError(UnknownNameError):
    """A task id that is not registered."""


TASKS: Registry[type] = Registry("task", TASK_MODULES, UnknownTaskError)


def register_task(cls):
    """Class decorator: register a :class:`MotionTask` subclass under its ``id``."""
    return TASKS.register(cls.id, cls)


def task_ids() -> list[str]:
    return TASKS.names()


def get_task_class(task_id: str) -> type["MotionTask"]:
    return TASKS.get(task_id)


def make_task(task_id: str, **kwargs) -> "MotionTask":
    return get_task_class(task_id)(**kwargs)
