# Prompt facts for grasp-1d; names, elements and cameras come from motion/grasp/task.yaml.
extends: grasp
context: >-
  A water bottle stands at the front edge of one board of a shelf (the top, middle or bottom
  one) in front of the robot, and the open gripper points horizontally at the shelf. Move the
  gripper up or down until it is level with the middle of the bottle; it is already at the
  right distance, its fingertips just in front of the bottle, and centred on the bottle
  sideways. After the last step the gripper moves forward, closes on the bottle and lifts it.
# shown with the key visual elements (tasks/grasp.py defines the pre-grasp pose by them)
judge: >-
  In the side view the gripper is at the right height when the centre of the red marker is
  level with (on the same image row as) the centre of the blue box.
