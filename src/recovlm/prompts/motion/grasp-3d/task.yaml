# Prompt facts for grasp-3d; names, elements and cameras come from motion/grasp/task.yaml.
extends: grasp
context: >-
  A water bottle stands at the front edge of the top board of a shelf in front of the robot,
  and the open gripper points horizontally at the shelf. Move the gripper up or down, left
  or right and forward or backward until it is level with the middle of the bottle, centred
  on it sideways, with its fingertips just in front of the bottle. Do not push into the
  bottle or the shelf. After the last step the gripper moves forward, closes on the bottle
  and lifts it.
# shown with the key visual elements (tasks/grasp.py defines the pre-grasp pose by them)
judge: >-
  In the side view the gripper is at the right height when the centre of the red marker is
  level with (on the same image row as) the centre of the blue box, and at the right
  distance when the red marker reaches the blue box: the marker's front (right) end touches
  the box's near (left) side. In the top view it is centred sideways when the centre of the
  red marker is on the same image column as the centre of the blue box.
