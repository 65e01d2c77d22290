# The task-level failure types, one row each in the paper's order: the one table that the
# suites, the grading, the prompts' failure list, the judge and Table III's paper column are
# built from (recovlm.skills.failures reads it; see its docstring for how to add a type).
#
#   id            the failure id every record, prompt and answer uses
#   number        the paper's numbering: pick failures 1-4, place failures 5-8 (0: success)
#   phase         pick | place (the suite that holds it: suites below); none for success
#   name          as the paper writes it (the closed-set list the model picks from)
#   answer_names  other names a model answers with that mean this type (grading accepts them)
#   judge_truth   what the judge is told actually happened ({target_color}, {phase}): it must
#                 state the failure without the detector's words
#   paper         Table III (GPT-4o, optimized prompt): its row label, the names a sweep's
#                 labels may use, and D / A / P out of table_III.n_per_type
#                 (recovlm/eval/paper_results.yaml)
suites:
  lego-pick: {phase: pick, title: "Lego pick (task level: 4 pick failures + success)"}
  lego-place: {phase: place, title: "Lego place (task level: 4 place failures + success)"}
failure_types:
  - id: none
    number: 0
    phase: null
    name: "No failure"
    answer_names: ["no failure", "success"]
    judge_truth: "No failure: the {phase} step succeeded and the observation matches the reference."
  - id: fail_to_pick
    number: 1
    phase: pick
    name: "Fail to pick up block"
    answer_names: ["fail to pickup block"]
    judge_truth: "Failure 'fail to pick up block': the gripper closed but holds no block; nothing was picked up."
    paper: {label: "fail to pick up", aliases: [fail-to-pick, pick_fail1, no_pick, missed], D: 15, A: 15, P: 8}
  - id: pick_multiple
    number: 2
    phase: pick
    name: "Pick multiple blocks"
    judge_truth: "Failure 'pick multiple blocks': the gripper holds more than one {target_color} block instead of exactly one."
    paper: {label: "pick multiple", aliases: [multiple, pick_fail2], D: 13, A: 13, P: 7}
  - id: pick_wrong_color
    number: 3
    phase: pick
    name: "Pick a block of the wrong color"
    judge_truth: "Failure 'pick a block of the wrong colour': the gripper holds a single block that is not {target_color}."
    paper: {label: "wrong colour pick", aliases: [wrong_color, wrong_colour, wrong_color_pick, pick_fail3], D: 15, A: 15, P: 13}
  - id: pick_multiple_wrong_color
    number: 4
    phase: pick
    name: "Pick multiple blocks including the wrong color block"
    judge_truth: "Failure 'pick multiple blocks including a wrong-colour one': the gripper holds more than one block and at least one of them is not {target_color} (both the number and the colour are wrong)."
    paper: {label: "multiple with wrong colour", aliases: [multiple_wrong_color, multiple_wrong_colour, pick_fail4], D: 15, A: 10, P: 10}
  - id: fail_to_place
    number: 5
    phase: place
    name: "Fail to place block"
    judge_truth: "Failure 'fail to place block': the {target_color} block is still held by the gripper; it was not placed on the structure."
    paper: {label: "fail to place", aliases: [place_fail5], D: 15, A: 15, P: 12}
  - id: place_wrong_color
    number: 6
    phase: place
    name: "Place a block of the wrong color"
    judge_truth: "Failure 'place a block of the wrong colour': a block of another colour was placed where the {target_color} block belongs."
    paper: {label: "wrong colour place", aliases: [wrong_color_place, wrong_colour_place, place_fail6], D: 15, A: 15, P: 13}
  - id: place_wrong_position
    number: 7
    phase: place
    name: "Place the block in the wrong position"
    judge_truth: "Failure 'place the block in the wrong position': the {target_color} block was placed upright but at a different position on the structure than in the reference."
    paper: {label: "wrong position", aliases: [wrong_position, place_fail7], D: 13, A: 12, P: 10}
  - id: collapse
    number: 8
    phase: place
    name: "Collapse of the structure caused by excessive force applied during placement"
    answer_names: ["collapse of the placed structure"]
    judge_truth: "Failure 'collapse of the structure': the placed {target_color} block is tilted or knocked over (the structure collapsed from excessive force) instead of seated upright."
    paper: {label: "collapse", aliases: [place_collapse, structure_collapse, place_fail8], D: 15, A: 15, P: 15}
