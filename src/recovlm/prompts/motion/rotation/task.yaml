# Prompt facts for rotation (the paper's: the arm's base turns), read by recovlm.prompting. The
# original scene is the gripper above a water bottle; the detector's blue box around the bottle
# and the red marker drawn on the gripper are the key visual elements (paper, Sec. IV-A). The
# wrist task recovlm had under this name is rotation-wrist.
context: >-
  The gripper points straight down above a water bottle that stands on the table. The robot
  turns its base (its first joint) to the left or to the right, which swings the whole arm,
  and the gripper with it, sideways around the robot. Turn the base until the gripper is in
  line with the bottle in the image, right above it.
# names used when the key visual elements are hidden
names:
  tool: the gripper
  target: the water bottle
looks:
  - The gripper is black, with grey fingers, at the end of the white arm.
  - The water bottle is pale cyan, with a white cap.
names_with_elements:
  tool: the red marker
  target: the blue box
# a turn of the base moves the gripper sideways in the image: the templates ask for a position
wording:
  relation: position
  verb: move
  reach: get in line with
  reached: is in line with
# what each action does, true of the front view (a base turn, not a turn of the gripper)
meanings:
  rotate-left: >-
    turns the robot's base counter-clockwise as seen from above, which moves {tool} towards
    the right of the image
  rotate-right: >-
    turns the robot's base clockwise as seen from above, which moves {tool} towards the left
    of the image
elements:
  detector_box: an object detector draws a blue box around the water bottle
  gripper_marker: a red marker is drawn on the gripper's fingers
judge: >-
  Judge the position by these elements: the red marker shows where the gripper is; it has to
  be at the same left-right position as the centre of the blue box.
cameras:
  front: the view from across the table, facing the robot
# what "aligned" means, true of the front view ({half_arc}: half a step of the base, as the
# arc the gripper swings along)
alignment:
  rotate-left/rotate-right: >-
    the centre of {tool} is at the same left-right position as the centre of {target} in the
    image, to within half a step ({half_arc})
alignment_with_elements:
  rotate-left/rotate-right: >-
    the centre of the red marker is at the same left-right position as the centre of the blue
    box in the image, to within half a step ({half_arc})
# the gripper's reach: how far it swings per degree of the base (for {half_arc})
arc_radius_m: 0.52
sizes:
  - The water bottle is 4 cm wide.
# the release's words for this task name the red marker and the blue box: --wording paper
# needs the key visual elements shown (the full rung)
paper_needs_elements: true
