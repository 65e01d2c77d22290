"""The classical recoverer: a shortest viable skill plan, found by breadth-first search.

It is the task-level "reference" policy (no model needed) and the yardstick for a model's
plans: if the planner finds a 2-step recovery and a model proposes 9 steps that also pass,
both count as viable, but the log shows the gap.
"""

from __future__ import annotations

from collections import deque

from .library import PreconditionError, Skill, SkillCall, apply_skill, skill_menu
from .state import ReferenceStructure, SymbolicState


class NoPlanError(RuntimeError):
    """No plan within the length bound rebuilds the reference."""


def _menu(state: SymbolicState) -> list[SkillCall]:
    calls = skill_menu()
    colors = sorted({b.color for b in state.pickup_area} | {b.color for b in state.structure})
    calls += [SkillCall(skill=Skill.PICK, color=c) for c in colors]
    return calls


def search_plan(initial: SymbolicState, reference: ReferenceStructure,
                max_length: int = 12) -> list[SkillCall]:
    """A shortest plan from ``initial`` to ``reference`` (colour-free calls preferred)."""
    if reference.matches(initial):
        return []
    seen = {initial.key()}
    queue: deque[tuple[SymbolicState, list[SkillCall]]] = deque([(initial, [])])
    while queue:
        state, plan = queue.popleft()
        if len(plan) >= max_length:
            continue
        for call in _menu(state):
            try:
                nxt = apply_skill(state, call)
            except PreconditionError:
                continue
            k = nxt.key()
            if k in seen:
                continue
            seen.add(k)
            new_plan = [*plan, call]
            if reference.matches(nxt):
                return new_plan
            queue.append((nxt, new_plan))
    raise NoPlanError(f"no plan of at most {max_length} skills reaches the reference")
