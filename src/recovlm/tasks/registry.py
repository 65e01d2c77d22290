"""Task ids -> task classes. A new task is one module under ``recovlm.tasks`` whose class is
decorated with ``@register_task`` (the registry finds the modules that use the decorator by
reading the package and imports them on the first lookup, see :mod:`recovlm.registry`); the
CLI, the Gymnasium ids and the harness all read this registry."""

from __future__ import annotations

from typing import TYPE_CHECKING

from recovlm.registry import Registry, UnknownNameError

if TYPE_CHECKING:
    from recovlm.tasks.base import MotionTask


class UnknownTaskError(UnknownNameError):
    """A task id that is not registered."""


#: the modules of this package that use ``@register_task`` are imported on the first lookup
TASKS: Registry[type] = Registry("task", error=UnknownTaskError, package="recovlm.tasks",
                                 decorator="register_task")


def register_task(cls):
    """Class decorator: register a :class:`MotionTask` subclass under its ``id``."""
    return TASKS.register(cls.id, cls)


def task_ids() -> list[str]:
    return TASKS.names()


def get_task_class(task_id: str) -> type["MotionTask"]:
    return TASKS.get(task_id)


def make_task(task_id: str, **kwargs) -> "MotionTask":
    return get_task_class(task_id)(**kwargs)
