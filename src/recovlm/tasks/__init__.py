"""Motion-level tasks of the benchmark; see :mod:`recovlm.tasks.registry` to add one."""

from recovlm.tasks.registry import get_task_class, make_task, task_ids

__all__ = ["get_task_class", "make_task", "task_ids"]
