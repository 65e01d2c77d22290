# Prompt facts for grasp-3d-tape: grasp-3d with red tape on the fingertips.
extends: [grasp-3d, grasp-tape]
judge: >-
  In the side view the gripper is at the right height when the centre of the red tape is
  level with (on the same image row as) the centre of the blue box, and at the right
  distance when the red tape reaches the blue box: the tape's front (right) end touches the
  box's near (left) side. In the top view it is centred sideways when the point midway
  between the two red tapes is on the same image column as the centre of the blue box.
