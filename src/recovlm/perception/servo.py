"""What a task gives the reference controller (:mod:`recovlm.policies.reference`): a
*feature function* that turns a step's images into pixel errors, one :class:`ServoError` per
camera. Each task's function sits with its task (``recovlm.tasks.<task>``) and registers itself
in :data:`FEATURES` under the task id; the servo logic that turns errors into an action is
shared by all of them.

Kept apart from the policy so that a task module can register its perception without importing
the controller, and the controller can find every task's without naming them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from recovlm.perception.color import largest_blob
from recovlm.registry import Registry

if TYPE_CHECKING:
    from recovlm.tasks.base import Observation


@dataclass
class ServoError:
    """In one camera: target minus tool in pixels, and pixels per unit of the step (m or deg)."""

    error_px: np.ndarray
    px_per_unit: float


FeatureFn = Callable[["Observation", dict[str, Any]], dict[str, ServoError]]

#: task id (or a spec's ``perception``) -> its feature function: ``@features_for("id")`` in a
#: module of :mod:`recovlm.tasks` declares it (read from the source; that module is imported
#: when the id is looked up)
FEATURES: Registry[FeatureFn] = Registry("reference perception", package="recovlm.tasks",
                                         decorator="features_for")


class PerceptionError(RuntimeError):
    """A key visual element the reference controller needs is not in the image."""


def features_for(*task_ids: str) -> Callable[[FeatureFn], FeatureFn]:
    """Decorator: register a feature function under one or more task ids."""
    def register(fn: FeatureFn) -> FeatureFn:
        for task_id in task_ids:
            FEATURES.register(task_id, fn)
        return fn

    return register


def has_features(name: str) -> bool:
    """Whether a reference perception is registered under ``name`` (a task id)."""
    return name in FEATURES


def detector_box(image: np.ndarray, min_area: int = 60) -> tuple[int, int, int, int] | None:
    """The blue detector box drawn on the image (the largest blue outline), if any."""
    box = largest_blob(image, "blue", min_area=min_area)
    return None if box is None else box.bbox
