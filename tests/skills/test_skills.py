"""The symbolic world, verifier, parser and planner: good plans pass, the paper's bad ones fail."""

import pytest

from recovlm.skills import (FAILURE_IDS, STRUCTURE_SETS, CaseSummary, FailureType,
                            ReferenceStructure, Skill, SkillCall, Slot, SymbolicState,
                            build_scenario, failure_by_number, grade_summary, parse_plan,
                            search_plan, snap_to_slot, verify_plan)

DISCARD_AND_REPICK = ["Move to discard location", "Place", "Move to pickup location", "Pick"]
REMOVE_AND_REBUILD = ["Pick", "Move to discard location", "Place", "Move to pickup location",
                      "Pick", "Move to place location", "Place"]

GOOD_PLANS = {
    "fail_to_pick": [["Pick"], ["Move to pickup location", "Pick up one green block"]],
    "pick_multiple": [DISCARD_AND_REPICK],
    "pick_wrong_color": [DISCARD_AND_REPICK],
    "pick_multiple_wrong_color": [DISCARD_AND_REPICK],
    "fail_to_place": [["Place"], ["Move to place location", "Place"]],
    "place_wrong_color": [REMOVE_AND_REBUILD],
    "place_wrong_position": [["Pick", "Place"], REMOVE_AND_REBUILD],
    "collapse": [["Sweep away", "Move to pickup location", "Pick", "Move to place location",
                  "Place"]],
}

# (plan, the precondition id the verifier must name, None for "structure differs", or "any":
# which of the two depends on the structure set, e.g. Pick at the place location lifts an
# existing brick where there is one)
BAD_PLANS = {
    "fail_to_pick": [(["Pick", "Move to place location", "Place"], None),  # beyond the pick
                     (["Move to place location", "Pick"], "any"),  # Pick at the wrong place
                     (["Place"], "block_held")],
    "pick_multiple": [(["Move to discard location", "Place", "Pick"], "at_pickup_location"),
                      (["Pick"], "gripper_empty"),
                      (["Place"], "at_place_location")],
    "pick_wrong_color": [(["Move to pickup location", "Pick"], "gripper_empty"),
                         (["Sweep away"], "tilted_block_present")],
    "pick_multiple_wrong_color": [(["Move to discard location", "Place"], None),
                                  (DISCARD_AND_REPICK + ["Pick"], "gripper_empty")],
    "fail_to_place": [(["Pick", "Place"], "gripper_empty"),
                      (["Move to discard location", "Place"], None),
                      (["Place", "Place"], "block_held")],
    "place_wrong_color": [(["Place"], "block_held"),  # paper: Place first with empty gripper
                          (["Sweep away"], "tilted_block_present"),
                          (["Pick", "Move to discard location", "Place", "Pick"],
                           "at_pickup_location"),  # missing move
                          (REMOVE_AND_REBUILD + ["Pick"], None)],  # extra skill breaks it
    "place_wrong_position": [(["Place"], "block_held"),
                             (["Move to pickup location", "Pick", "Move to place location",
                               "Place"], None),  # misplaced brick left behind
                             (["Pick", "Place", "Sweep away"], "tilted_block_present")],
    "collapse": [(["Pick"], "block_upright"),
                 (["Sweep away"], None),
                 (["Move to pickup location", "Pick", "Move to place location", "Place"],
                  "place_position_free"),
                 (["Sweep away", "Place"], "block_held"),
                 (["Sweep away", "Pick", "Move to place location", "Place"], "any")],
}


def test_every_failure_has_plans():
    assert set(GOOD_PLANS) == set(BAD_PLANS) == set(FAILURE_IDS)
    assert len(FAILURE_IDS) == 8


@pytest.mark.parametrize("structure_set", sorted(STRUCTURE_SETS))
@pytest.mark.parametrize("failure", FAILURE_IDS)
def test_good_plans_are_viable(failure, structure_set):
    sc = build_scenario(failure, structure_set)
    assert not sc.reference.matches(sc.initial), "a failure must need recovering"
    for plan in GOOD_PLANS[failure]:
        v = verify_plan(sc.initial, plan, sc.reference)
        assert v.viable, (plan, v.reason)


@pytest.mark.parametrize("structure_set", sorted(STRUCTURE_SETS))
@pytest.mark.parametrize("failure", FAILURE_IDS)
def test_bad_plans_are_rejected_with_reason(failure, structure_set):
    sc = build_scenario(failure, structure_set)
    for plan, precondition in BAD_PLANS[failure]:
        v = verify_plan(sc.initial, plan, sc.reference)
        assert not v.viable, plan
        if precondition == "any":
            continue
        if precondition is None:
            assert v.violation is None and v.differences, (plan, v.reason)
        else:
            assert v.violation is not None and v.violation.precondition == precondition, (
                plan, v.reason)
            assert str(v.violation.index + 1) in v.reason


def test_violation_points_at_first_bad_step():
    sc = build_scenario("place_wrong_color", "stack")
    v = verify_plan(sc.initial, ["Pick", "Move to discard location", "Place", "Place"],
                    sc.reference)
    assert v.violation.index == 3 and v.violation.skill is Skill.PLACE
    assert "empty" in v.violation.message and "Pick" in v.violation.message
    assert [s.ok for s in v.steps] == [True, True, True, False]


@pytest.mark.parametrize("structure_set", sorted(STRUCTURE_SETS))
@pytest.mark.parametrize("failure", FAILURE_IDS + ("none",))
def test_planner_finds_viable_shortest_plan(failure, structure_set):
    sc = build_scenario(failure, structure_set)
    plan = search_plan(sc.initial, sc.reference)
    assert verify_plan(sc.initial, plan, sc.reference).viable
    shortest_good = min((len(p) for p in GOOD_PLANS.get(failure, [[]])), default=0)
    assert len(plan) <= shortest_good
    if failure == "none":
        assert plan == []


def test_success_scenarios_need_nothing():
    for phase in ("pick", "place"):
        sc = build_scenario("none", "staircase", phase=phase)
        assert sc.reference.matches(sc.initial)
        assert verify_plan(sc.initial, [], sc.reference).viable
        assert not verify_plan(sc.initial, ["Pick"], sc.reference).viable


def test_scenario_contents():
    sc = build_scenario("pick_multiple_wrong_color", "stack")
    assert sc.initial.gripper_location == "pickup"
    assert sorted(sc.initial.held_colors()) == ["blue", "green"]
    assert sc.reference.held == ["green"]
    sc = build_scenario("place_wrong_position", "staircase")
    assert sc.initial.brick_at(Slot(x=0, y=0, level=1)).color == "green"
    assert sc.initial.brick_at(sc.initial.place_slot) is None
    with pytest.raises(ValueError):
        build_scenario("collapse", phase="pick")
    with pytest.raises(ValueError):
        build_scenario("collapse", "no-such-set")


def test_failure_numbering():
    assert failure_by_number(1) is FailureType.FAIL_TO_PICK
    assert failure_by_number(4, "pick") is FailureType.PICK_MULTIPLE_WRONG_COLOR
    assert failure_by_number(5, "place") is FailureType.FAIL_TO_PLACE
    assert failure_by_number(1, "place") is FailureType.FAIL_TO_PLACE  # numbered within phase
    assert failure_by_number(8) is FailureType.COLLAPSE
    with pytest.raises(ValueError):
        failure_by_number(5, "pick")


def test_state_json_round_trip():
    for f in FAILURE_IDS:
        sc = build_scenario(f, "staircase")
        again = SymbolicState.model_validate_json(sc.initial.model_dump_json())
        assert again == sc.initial and again.key() == sc.initial.key()
        assert ReferenceStructure.model_validate_json(sc.reference.model_dump_json()) == \
            sc.reference
        assert type(sc).model_validate_json(sc.model_dump_json()) == sc


@pytest.mark.parametrize("text,expected", [
    ("1. Move to the pickup location", [("move_to_pickup", None)]),
    ("2) Pick up the green block", [("pick", "green")]),
    ("**Step 3:** Move to place location and place the block",
     [("move_to_place", None), ("place", None)]),
    ("- Sweep away the tilted block", [("sweep_away", None)]),
    ("Move to the discard area, then release the blocks",
     [("move_to_discard", None), ("place", None)]),
    ("Open the gripper to release the block", [("place", None)]),
    ("Go back to the pick-up area", [("move_to_pickup", None)]),
    ("Retry picking up the grey brick", [("pick", "gray")]),
    ("Lift the misplaced block off the structure", [("pick", None)]),
    ("Place the block at the place location", [("place", None)]),
    ("Move to Discard Location", [("move_to_discard", None)]),
    ("Move to the place location to place the block", [("move_to_place", None),
                                                         ("place", None)]),
    ("Go back to pick up the green block", [("move_to_pickup", None), ("pick", "green")]),
    ("Return to the place location and place it in its place", [("move_to_place", None),
                                                                 ("place", None)]),
    ("Move to home position", [("unknown", None)]),
    ("Discard the blocks", [("unknown", None)]),
    ("Inspect the structure", [("unknown", None)]),
])
def test_parse_plan_lines(text, expected):
    got = [(c.skill.value, c.color) for c in parse_plan(text)]
    assert got == expected


def test_parse_free_text_keeps_list_items_only():
    text = ("Here is the recovery plan:\n1. Move to discard location\n2. Place\n"
            "3. Move to pickup location\n4. Pick\n\nThis restores the pick.")
    calls = parse_plan(text)
    assert [c.skill for c in calls] == [Skill.MOVE_TO_DISCARD, Skill.PLACE,
                                       Skill.MOVE_TO_PICKUP, Skill.PICK]
    sc = build_scenario("pick_wrong_color")
    assert verify_plan(sc.initial, text, sc.reference).viable


def test_unknown_skill_makes_plan_non_viable():
    sc = build_scenario("fail_to_pick")
    v = verify_plan(sc.initial, ["Move to home position", "Move to pickup location", "Pick"],
                    sc.reference)
    assert not v.viable and v.violation.precondition == "known_skill"
    assert v.unknown_steps == ["Move to home position"]


def test_named_colour_matters_unless_ignored():
    sc = build_scenario("fail_to_pick", "single")
    assert not verify_plan(sc.initial, ["Pick the red block"], sc.reference).viable
    assert verify_plan(sc.initial, ["Pick the red block"], sc.reference,
                       ignore_colors=True).viable
    assert verify_plan(sc.initial, [SkillCall(skill=Skill.PICK, color="green")],
                       sc.reference).viable


def test_grade_summary():
    sc = build_scenario("place_wrong_position", "stack")
    good = CaseSummary(detected=True, failure_type="Place the block in the wrong position",
                       reason="offset", plan=["Pick", "Place"])
    g = grade_summary(good, "place_wrong_position", sc)
    assert (g.detection, g.analysis, g.planning) == (True, True, True)
    bad = CaseSummary(detected=True, failure_type="place_wrong_color", reason="",
                      plan=["Place", "Pick"])
    g = grade_summary(bad, "place_wrong_position", sc)
    assert (g.detection, g.analysis, g.planning) == (True, False, False)
    assert "step 1" in g.plan_reason
    ok = build_scenario("none", "stack", phase="place")
    g = grade_summary(CaseSummary(detected=False, failure_type="none"), "none", ok)
    assert (g.detection, g.analysis, g.planning) == (True, True, True)


def test_snap_to_slot():
    assert snap_to_slot((0.016, 0.0, 0.0096 * 1.5), (0.0, 0.0, 0.0)) == Slot(x=2, y=0, level=1)
