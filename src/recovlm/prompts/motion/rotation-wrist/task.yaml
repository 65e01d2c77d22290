# Prompt facts for rotation, read by recovlm.prompting (see templates.py).
# The original scene is the gripper above a yellow block; the red tape on the fingertips and
# the detector's blue box are the key visual elements added by optimization 1 (paper,
# Sec. IV-A), so none of them belongs to the scene.
context: >-
  The gripper points straight down just above a yellow block lying on the table. Turn the
  gripper about its vertical axis until the line through its two fingers is parallel to the
  long side of the block, so that the open fingers can close on the two ends of the block.
  The gripper only turns; it does not move.
# names used when the key visual elements are hidden
names:
  tool: the gripper
  target: the yellow block
# what the unmarked things look like (said only when the key visual elements are hidden)
looks:
  - The fingertips of the gripper are two small grey pads, one at the end of each of its black
    fingers, and they are the lowest grey parts of the gripper in the image.
# names used when they are shown
names_with_elements:
  tool: the red tape on the gripper fingers
  target: the yellow block in the blue box
# a rotation: the templates ask for an orientation, not a position
wording:
  relation: orientation
  verb: rotate
  reach: align with
  reached: is aligned with
judge: >-
  Judge the orientation by these elements: the line through the two pieces of red tape is the
  line along which the fingers close; it has to be parallel to the long side of the yellow
  block in the blue box.
elements:
  detector_box: >-
    an object detector draws a blue box around the yellow block (the box is upright in the
    image; it shows where the block is, not how it is turned)
  gripper_tape: >-
    red tape is wrapped on the tip of each of the two gripper fingers
cameras:
  top: the view from above the block, looking down at a slant from the robot's right
# what "aligned" means for the one turning axis, true of the top view
alignment:
  rotate-left/rotate-right: >-
    the line through the two fingertips of {tool} is parallel to the long side of
    {target} in the image, to within half a step ({half})
alignment_with_elements:
  rotate-left/rotate-right: >-
    the line through the two pieces of red tape is parallel to the long side of the yellow
    block in the image, to within half a step ({half})
