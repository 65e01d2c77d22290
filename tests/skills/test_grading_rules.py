"""Planning is only credited for a detected failure; P (the paper's) for a plan that rebuilds
the reference, planning_minimal for one without irrelevant skills; A from a judge's verdict
when one is given, the closed-set type otherwise."""

from recovlm.skills.failures import build_scenario
from recovlm.skills.grading import CaseSummary, grade_summary


def _grade(failure, plan, detected=True, failure_type=None, analysis=None):
    scenario = build_scenario(failure)
    summary = CaseSummary(detected=detected, failure_type=failure_type or failure, plan=plan)
    return grade_summary(summary, failure, scenario, analysis=analysis)


def test_no_planning_credit_without_detection():
    g = _grade("fail_to_pick", ["Pick"], detected=False, failure_type="none")
    assert not g.detection and not g.planning
    assert "no failure was detected" in g.plan_reason


def test_viable_minimal_plan_is_credited():
    g = _grade("fail_to_pick", ["Pick"])
    assert g.planning and g.planning_minimal


def test_redundant_move_is_tolerated():
    g = _grade("fail_to_pick", ["Move to pickup location", "Pick"])
    assert g.planning and g.planning_minimal


def test_irrelevant_extra_skill_fails_only_the_minimal_column():
    plan = ["Pick", "Move to discard location", "Place", "Move to pickup location", "Pick"]
    g = _grade("fail_to_pick", plan)
    assert g.verdict.viable and g.planning  # it rebuilds the reference: the paper's P...
    assert not g.planning_minimal  # ...but with skills that do nothing useful
    assert "irrelevant extra skill" in g.minimal_reason
    assert g.plan_reason == "the plan rebuilds the reference"


def test_a_plan_that_breaks_a_precondition_fails_both_columns():
    g = _grade("place_wrong_position", ["Place", "Pick"])
    assert not g.planning and not g.planning_minimal and "step 1" in g.plan_reason


def test_judge_verdict_is_the_analysis_column_and_the_closed_set_stays_beside_it():
    g = _grade("pick_multiple", ["Move to discard location", "Place", "Move to pickup location",
                                 "Pick"], failure_type="pick_wrong_color", analysis=True)
    assert g.analysis and not g.analysis_closed
    g = _grade("pick_multiple", [], failure_type="pick_multiple", analysis=False)
    assert not g.analysis and g.analysis_closed
    # no credit for an analysis of a failure it said was not there
    g = _grade("pick_multiple", [], detected=False, failure_type="none", analysis=True)
    assert not g.analysis and not g.analysis_closed
    # without a judge, A falls back to the closed set; no type asked: no closed-set credit
    assert _grade("collapse", [], failure_type="collapse").analysis
    summary = CaseSummary(detected=True, plan=[])
    g = grade_summary(summary, "collapse", build_scenario("collapse"))
    assert summary.failure_type is None and not g.analysis_closed


def test_success_trial_planning_means_no_false_alarm():
    assert _grade("none", [], detected=False, failure_type="none").planning
    assert not _grade("none", ["Pick"], detected=True, failure_type="fail_to_pick").planning
