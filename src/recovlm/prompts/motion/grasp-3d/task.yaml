# Prompt facts for grasp-3d; names, elements and cameras come from motion/grasp/task.yaml.
extends: grasp
context: >-
  A water bottle stands on the top board of a shelf in front of the robot, and the open
  gripper points horizontally at the shelf. Move the gripper up or down, left or right and
  forward or backward until it is level with the middle of the bottle, centred on it
  sideways, with its fingertips about 3 cm in front of the bottle. Do not push into the
  bottle or the shelf. After the last step the gripper moves forward, closes on the bottle
  and lifts it.
