# Prompt facts for grasp-1d-tape: grasp-1d with red tape on the fingertips.
extends: [grasp-1d, grasp-tape]
judge: >-
  In the side view the gripper is at the right height when the centre of the red tape is
  level with (on the same image row as) the centre of the blue box.
