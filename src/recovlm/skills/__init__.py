"""Task-level Lego world: symbolic state, the paper's six skills, plan verification, the
eight failure types, a shortest-plan search and the D/A/P grader."""

from .failures import (DEFAULT_STRUCTURE_SET, FAILURE_IDS, FAILURES, STRUCTURE_SETS,
                       FailureInfo, FailureScenario, FailureType, StructureSet, all_scenarios,
                       build_scenario, failure_by_number)
from .grading import CaseSummary, Grade, grade_summary
from .library import (SKILL_NAMES, PreconditionError, Skill, SkillCall, SkillEffect, apply_effect,
                      apply_skill, resolve_skill)
from .planner import NoPlanError, search_plan
from .state import (Brick, PlacedBrick, ReferenceStructure, Slot, SymbolicState,
                    snap_to_slot)
from .verifier import PlanVerdict, Violation, parse_plan, verify_plan

__all__ = [
    "Brick", "CaseSummary", "DEFAULT_STRUCTURE_SET", "FAILURES", "FAILURE_IDS", "FailureInfo",
    "FailureScenario", "FailureType", "Grade", "NoPlanError", "PlacedBrick", "PlanVerdict",
    "PreconditionError", "ReferenceStructure", "SKILL_NAMES", "STRUCTURE_SETS", "Skill",
    "SkillCall", "SkillEffect", "Slot", "StructureSet", "SymbolicState", "Violation", "all_scenarios",
    "apply_effect", "apply_skill", "build_scenario", "resolve_skill", "failure_by_number", "grade_summary", "parse_plan",
    "search_plan", "snap_to_slot", "verify_plan",
]
