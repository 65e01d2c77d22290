"""Planning is only credited for a detected failure and a plan without irrelevant skills."""

from recovlm.skills.failures import build_scenario
from recovlm.skills.grading import CaseSummary, grade_summary


def _grade(failure, plan, detected=True, failure_type=None):
    scenario = build_scenario(failure)
    summary = CaseSummary(detected=detected, failure_type=failure_type or failure, plan=plan)
    return grade_summary(summary, failure, scenario)


def test_no_planning_credit_without_detection():
    g = _grade("fail_to_pick", ["Pick"], detected=False, failure_type="none")
    assert not g.detection and not g.planning
    assert "no failure was detected" in g.plan_reason


def test_viable_minimal_plan_is_credited():
    assert _grade("fail_to_pick", ["Pick"]).planning


def test_redundant_move_is_tolerated():
    assert _grade("fail_to_pick", ["Move to pickup location", "Pick"]).planning


def test_irrelevant_extra_skill_fails_planning():
    plan = ["Pick", "Move to discard location", "Place", "Move to pickup location", "Pick"]
    g = _grade("fail_to_pick", plan)
    assert g.verdict.viable  # it would rebuild the structure...
    assert not g.planning  # ...but with skills that do nothing useful
    assert "irrelevant extra skill" in g.plan_reason


def test_success_trial_planning_means_no_false_alarm():
    assert _grade("none", [], detected=False, failure_type="none").planning
    assert not _grade("none", ["Pick"], detected=True, failure_type="fail_to_pick").planning
