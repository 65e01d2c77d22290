"""The failure table (``skills/failure_types.yaml``) is the one source of the failure types:
the enum, the suites, the prompts' closed-set list, the grader's labels, the judge's truths
and Table III's paper column all follow it."""

from __future__ import annotations

import typing

from recovlm.eval.tables import paper_results
from recovlm.skills.failures import (FAILURE_TABLE, FAILURES, SUITES, FailureType,
                                     failure_list_text)
from recovlm.skills.grading import FailureLabel
from recovlm.tasklevel.judge import _truths
from recovlm.tasklevel.trials import suite_failures


def test_every_row_is_a_failure_type_of_its_suite_and_of_the_prompts():
    rows = FAILURE_TABLE.failure_types
    assert [f.value for f in FailureType] == [r.id for r in rows]
    listed = failure_list_text()
    for r in rows:
        assert FAILURES[FailureType(r.id)].number == r.number
        assert r.id in typing.get_args(FailureLabel)
        assert _truths()[r.id] == r.judge_truth
        if r.phase is None:
            assert r.id not in listed  # success is not a failure the model may pick
            continue
        (suite,) = [s for s, phase in SUITES.items() if phase == r.phase]
        assert FailureType(r.id) in suite_failures(suite)
        assert f"  - {r.id}: {r.name}" in listed


def test_table_three_rows_come_from_the_table_and_add_up_to_the_papers_totals():
    spec = paper_results()["table_III"]
    rows = spec["failure_types"]
    assert [t["aliases"][0] for t in rows] == [f.value for f in FailureType
                                               if f is not FailureType.NONE]
    assert [t["id"] for t in rows] == list(range(1, 9))
    for col in ("D", "A", "P"):  # the paper prints its totals; the rows must sum to them
        assert sum(t[col] for t in rows) == spec["total"][col]
    assert len(rows) * spec["n_per_type"] == spec["total"]["n"]
