# Prompt facts shared by grasp-1d, grasp-2d and grasp-3d (each `extends: grasp`).
# The original scene is the gripper and a water bottle on a shelf; the red tape on the
# fingertips and the detector's blue box around the bottle are the key visual elements added
# by optimization 1 (paper, Sec. IV-A), so none of them belongs to the scene.
# names used when the key visual elements are hidden
names:
  tool: the gripper
  target: the water bottle
# what the unmarked things look like (said only when the key visual elements are hidden)
looks:
  - The gripper is black, with grey and white fingers that point towards the shelf, at the end
    of the white arm.
  - The water bottle is pale cyan, with a white cap; seen from above it is a white circle on
    the brown board.
# what "aligned" means without the key visual elements: the fingertips (the gripper's front
# end) stop about 1 cm short of the bottle (measured in the side view at the pre-grasp pose
# that tasks/grasp.py solves from the elements: 0.7 to 0.9 cm on every board)
alignment:
  forward/backward:
    tool: the right edge
    target: the left edge
    gap_cm: 1
    side: left of
# names used when they are shown (the paper's "red tape" -> "blue bounding box")
names_with_elements:
  tool: the red tape on the gripper
  target: the blue box around the bottle
elements:
  detector_box: an object detector draws a blue box around the water bottle
  gripper_tape: red tape is wrapped on the tips of the gripper fingers
cameras:
  side: the view from the robot's right side
  top: the view from straight above
# what "aligned" means on each axis (the grasp task's pre-grasp pose is defined by these)
alignment_with_elements:
  forward/backward:  # the tape reaches the box: its front (right) end touches the box's near side
    tool: the right edge
    target: the left edge
  left/right: >-
    the midpoint between the two pieces of red tape is at the same left-right position as
    the centre of the blue box in the "top" image, to within half a step ({half})
# true sizes a prompt states (the literal answerer reads its scale from them)
sizes:
  - The water bottle is 4 cm wide.
