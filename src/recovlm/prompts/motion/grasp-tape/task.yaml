# Prompt facts shared by grasp-1d-tape, grasp-2d-tape and grasp-3d-tape: the grasp tasks
# with red tape on the fingertips (recovlm's physical marker) where the paper protocol draws
# the release's red marker. Each variant says `extends: [grasp-<n>d, grasp-tape]`.
names_with_elements:
  tool: the red tape on the gripper
elements:
  gripper_tape: red tape is wrapped on the tips of the gripper fingers
# without the key visual elements: the fingertips stop about 1 cm short of the bottle
# (measured in the side view at the pre-grasp pose solved from the tape: 0.7 to 0.9 cm on
# every board)
alignment:
  forward/backward:
    tool: the right edge
    target: the left edge
    gap_cm: 1
    side: left of
alignment_with_elements:
  left/right: >-
    the midpoint between the two pieces of red tape is at the same left-right position as
    the centre of the blue box in the "top" image, to within half a step ({half})
