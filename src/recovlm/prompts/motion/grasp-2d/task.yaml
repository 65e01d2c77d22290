# Prompt facts for grasp-2d; names, elements and cameras come from motion/grasp/task.yaml.
extends: grasp
context: >-
  A water bottle stands on one board of a shelf (the top, middle or bottom one) in front of
  the robot, and the open gripper points horizontally at the shelf. Move the gripper up or
  down and forward or backward until it is level with the middle of the bottle, with its
  fingertips about 3 cm in front of the bottle; sideways it is already centred on the bottle.
  Do not push into the bottle or the shelf. After the last step the gripper moves forward,
  closes on the bottle and lifts it.
