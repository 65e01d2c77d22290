# Prompt facts for target-reach, read by recovlm.prompting (see templates.py).
# The paper's original Target Reach scene already has the green goal area; the red square on
# the goal centre is the key visual element added by optimization 1 (paper, Sec. III-C).
context: >-
  A robot gripper holds a blue cube just above a table. The cube has to be moved in the
  table plane until it lies over the green goal area on the table.
# names used when the key visual elements are hidden
names:
  tool: the blue cube
  target: the green goal area
# names used when they are shown (the paper's "blue cube" -> "red square")
names_with_elements:
  tool: the blue cube
  target: the red square
elements:
  goal_area: a green square on the table is the goal area
  target_marker: a small red square marks the centre of the green goal area; it is the exact target
cameras:
  top: the camera view from above the table
# true sizes a prompt may state (the literal answerer reads its scale from them)
sizes:
  - The blue cube is 4 cm wide.
  - The green goal area is 12 cm wide.
sizes_with_elements:
  - The blue cube is 4 cm wide.
  - The green goal area is 12 cm wide.
  - The red square is 2.5 cm wide.
# the small marker a strategy's style may recolour or resize (recovlm.prompting.builder)
markers:
  phrase: red square
  colour: red
