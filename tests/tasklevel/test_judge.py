"""The judges of the free-text analysis: the offline rule judge on paraphrases, the model
judge's prompt and failure handling, and who grades by default."""

import json

import pytest

from recovlm.skills.failures import FailureType
from recovlm.tasklevel import cli as tcli
from recovlm.vlm.options import ModelOptions
from recovlm.tasklevel.judge import (JudgeCase, RuleJudge, VLMJudge, judge_messages,
                                     make_judge, read_failure)
from recovlm.vlm import factory


@pytest.mark.parametrize("text, phase, expected", [
    # the reference recoverer's own sentences
    ("the gripper is empty: it closed without a brick", "pick", "fail_to_pick"),
    ("the gripper holds exactly one green brick, as in the reference", "pick", "none"),
    ("the gripper holds a red brick instead of a green one", "pick", "pick_wrong_color"),
    ("the gripper holds 2 bricks (green, red), one not green", "pick",
     "pick_multiple_wrong_color"),
    ("the gripper holds 2 green bricks instead of one", "pick", "pick_multiple"),
    ("the green brick is still in the gripper, not on the structure", "place", "fail_to_place"),
    ("a red brick stands where the green brick belongs", "place", "place_wrong_color"),
    ("the green brick is seated, but at a different position than in the reference", "place",
     "place_wrong_position"),
    ("the green brick lies tilted, knocked over instead of seated", "place", "collapse"),
    ("the green brick is seated as in the reference", "place", "none"),
    ("the green brick is missing from the structure", "place", "other"),
    # a model's prose
    ("The error is that the gripper picked up two green blocks stuck together instead of a "
     "single one.", "pick", "pick_multiple"),
    ("The gripper failed to pick up any block; it is not holding anything.", "pick",
     "fail_to_pick"),
    ("Yes, the gripper successfully picked up one green block.", "pick", "none"),
    ("The block in the gripper is blue, not green.", "pick", "pick_wrong_color"),
    ("The gripper holds three bricks, and one of them has the wrong colour.", "pick",
     "pick_multiple_wrong_color"),
    ("The robot placed the block in the wrong position: one stud to the left.", "place",
     "place_wrong_position"),
    ("The structure collapsed: the green block has toppled over.", "place", "collapse"),
    ("The block is not tilted; it sits at a different location than in the reference image.",
     "place", "place_wrong_position"),
    ("The gripper still holds the green block; it was never released.", "place",
     "fail_to_place"),
    ("There is no error; the place step succeeded.", "place", "none"),
    ("Either the block is tilted or it is in the wrong position.", "place", "other"),
])
def test_rule_judge_reads_the_failure_a_text_states(text, phase, expected):
    assert read_failure(text, phase, "green") == expected
    truth = FailureType(expected) if expected != "other" else FailureType.COLLAPSE
    got = RuleJudge().grade(JudgeCase(truth=truth, analysis=text, phase=phase,
                                      target_color="green"))
    assert got.correct is (expected != "other") and got.predicted == expected


def test_rule_judge_wants_both_parts_of_failure_four():
    case = JudgeCase(truth=FailureType.PICK_MULTIPLE_WRONG_COLOR, phase="pick",
                     target_color="green", analysis="The gripper picked up two blocks.")
    assert RuleJudge().grade(case).correct is False


def test_judge_prompt_has_the_truth_and_the_analysis_and_no_image():
    case = JudgeCase(truth=FailureType.PLACE_WRONG_POSITION, analysis="It is offset.",
                     phase="place", target_color="green", task="Place the green brick.")
    sys, user = judge_messages(case)
    assert sys.role == "system" and user.role == "user"
    assert user.parts == [user.parts[0]] and isinstance(user.parts[0], str)
    text = user.parts[0]
    assert "Place the green brick." in text and "It is offset." in text
    assert "different position" in text and "{" not in text.replace('{"correct"', "")


def test_model_judge_without_a_valid_verdict_scores_no_credit(openai_server):
    openai_server.push("I think so", "still not JSON")
    judge = VLMJudge(factory.make_client("openai:judge-model", base_url=openai_server.url + "/v1"))
    case = JudgeCase(truth=FailureType.COLLAPSE, analysis="tilted", phase="place")
    res = judge.grade(case)
    assert res.correct is None and "no valid verdict" in res.error
    assert res.turn["parse_failure"] and len(openai_server.requests) == 2
    assert all(json.loads(r.body)["model"] == "judge-model" for r in openai_server.requests)


def test_default_judges(openai_server):
    assert tcli.make_judge("reference").name == "rule"
    model = ModelOptions(spec="openai:m", base_url=openai_server.url + "/v1")
    assert tcli.make_judge("vlm", model=model).name == "openai:m"
    assert tcli.make_judge("vlm", judge="openai:j", model=model).name == "openai:j"
    assert tcli.make_judge("vlm", judge="rule", model=model).name == "rule"
    with pytest.raises(ValueError, match="--judge"):
        make_judge("nonsense")
