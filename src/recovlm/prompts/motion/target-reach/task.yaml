# Prompt facts for target-reach (the paper's geometry), read by recovlm.prompting (see
# templates.py). As in the paper's release, the goal is a green box drawn on the frame around
# where the held cube is seen when it is at the goal; the red square drawn on its centre (half
# its width) is the key visual element added by optimization 1 (paper, Sec. III-C). Both are
# drawn over everything, the cube too. The wide goal (a 12 cm square on the table) is the task
# target-reach-wide.
context: >-
  A robot gripper holds a blue cube just above a table. The cube has to be moved in the
  table plane until it is seen inside the green box drawn on the image.
# names used when the key visual elements are hidden
names:
  tool: the blue cube
  target: the green box
# names used when they are shown (the paper's "blue cube" -> "red square")
names_with_elements:
  tool: the blue cube
  target: the red square
elements:
  goal_area: a green box drawn on the image marks the goal, where the blue cube is seen when it is there
  target_marker: a small red square drawn on the centre of the green box is the exact target
cameras:
  top: the camera view from above the table
# true sizes a prompt may state (the literal answerer reads its scale from them); the box and
# the square are drawn in the image, so they have no size on the table to state
sizes:
  - The blue cube is 4 cm wide.
sizes_with_elements:
  - The blue cube is 4 cm wide.
# the small marker a strategy's style may recolour or resize (recovlm.prompting.builder)
markers:
  phrase: red square
  colour: red
