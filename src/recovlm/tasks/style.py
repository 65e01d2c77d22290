"""The look of a task's key visual elements, which a prompt strategy may change.

It lives with the tasks (a task applies it to its marker geoms and detector boxes); a
strategy (:class:`recovlm.prompting.strategy.Strategy`) says which look it asks for, so the
prompting layer imports it from here and never the other way round.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ElementStyle:
    """The look of a task's key visual elements: what a simulated task applies to its marker
    geoms and detector boxes (:meth:`recovlm.tasks.base.MotionTask.set_element_style`)."""

    marker_scale: float = 1.0
    marker_color: str = "default"
    marker_opacity: float = 1.0
    box_thickness: int = 2
    box_labels: bool = True

    @property
    def is_default(self) -> bool:
        return self == ElementStyle()
