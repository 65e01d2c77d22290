# Prompt facts shared by grasp-1d, grasp-2d and grasp-3d (each `extends: grasp`).
# The original scene is the gripper and a water bottle on a shelf; the red marker the release
# draws on the gripper and the detector's blue box around the bottle are the key visual
# elements added by optimization 1 (paper, Sec. IV-A), so none of them belongs to the scene.
# The -tape variants put red tape on the fingers instead (motion/grasp-tape/task.yaml).
# names used when the key visual elements are hidden
names:
  tool: the gripper
  target: the water bottle
# what the unmarked things look like (said only when the key visual elements are hidden)
looks:
  - The gripper is black, with grey and white fingers that point towards the shelf, at the end
    of the white arm.
  - The water bottle is pale cyan, with a white cap; seen from above it is a white circle on
    the brown board.
# what "aligned" means without the key visual elements: the fingertips (the gripper's front
# end) stop about 3 cm short of the bottle (measured at the pre-grasp pose that tasks/grasp.py
# solves from the drawn marker: 3.0 to 3.2 cm on every board; the tape's is 1 cm)
alignment:
  forward/backward:
    tool: the right edge
    target: the left edge
    gap_cm: 3
    side: left of
# names used when they are shown (the paper's "red square" -> "blue bounding box")
names_with_elements:
  tool: the red marker on the gripper
  target: the blue box around the bottle
elements:
  detector_box: an object detector draws a blue box around the water bottle
  gripper_marker: >-
    a red marker is drawn on the gripper's fingertips (a bar 30 pixels long in the side
    view, a square in the top view)
cameras:
  side: the view from the robot's right side
  top: the view from straight above
# what "aligned" means on each axis (the grasp task's pre-grasp pose is defined by these)
alignment_with_elements:
  forward/backward:  # the marker reaches the box: its right end touches the box's near side
    tool: the right edge
    target: the left edge
  left/right: >-
    the centre of the red marker is at the same left-right position as the centre of the
    blue box in the "top" image, to within half a step ({half})
# true sizes a prompt states (the literal answerer reads its scale from them)
sizes:
  - The water bottle is 4 cm wide.
# how the release reads a grasp answer (gpt_action_grasp_combine_3d.py, simple_parse_action):
# its words name the actions themselves, in this order of precedence (wording: paper)
paper_answer_words:
  upward: up
  above: up
  downward: down
  below: down
  forward: forward
  backward: backward
  left: left
  right: right
# the release's words for the grasp tasks name the red square and the blue bounding box:
# --wording paper needs the key visual elements shown (the full rung)
paper_needs_elements: true
