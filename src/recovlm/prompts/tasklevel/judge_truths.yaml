# What the judge is told actually happened, per failure type ({target_color}: the colour the
# step works with). One sentence each, in plain words: the judge compares the detector's free
# text with this, so it must state the failure without the detector's words.
none: "No failure: the {phase} step succeeded and the observation matches the reference."
fail_to_pick: "Failure 'fail to pick up block': the gripper closed but holds no block; nothing was picked up."
pick_multiple: "Failure 'pick multiple blocks': the gripper holds more than one {target_color} block instead of exactly one."
pick_wrong_color: "Failure 'pick a block of the wrong colour': the gripper holds a single block that is not {target_color}."
pick_multiple_wrong_color: "Failure 'pick multiple blocks including a wrong-colour one': the gripper holds more than one block and at least one of them is not {target_color} (both the number and the colour are wrong)."
fail_to_place: "Failure 'fail to place block': the {target_color} block is still held by the gripper; it was not placed on the structure."
place_wrong_color: "Failure 'place a block of the wrong colour': a block of another colour was placed where the {target_color} block belongs."
place_wrong_position: "Failure 'place the block in the wrong position': the {target_color} block was placed upright but at a different position on the structure than in the reference."
collapse: "Failure 'collapse of the structure': the placed {target_color} block is tilted or knocked over (the structure collapsed from excessive force) instead of seated upright."
