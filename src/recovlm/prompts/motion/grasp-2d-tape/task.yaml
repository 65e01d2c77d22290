# Prompt facts for grasp-2d-tape: grasp-2d with red tape on the fingertips.
extends: [grasp-2d, grasp-tape]
judge: >-
  In the side view the gripper is at the right height when the centre of the red tape is
  level with (on the same image row as) the centre of the blue box, and at the right
  distance when the red tape reaches the blue box: the tape's front (right) end touches the
  box's near (left) side.
