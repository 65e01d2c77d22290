# Prompt facts for lego-assembly, read by recovlm.prompting (see templates.py).
# The original scene is the held brick above the grey structure on the green baseplate; the
# red square in each view is the key visual element added by optimization 1 (paper,
# Sec. IV-A), so none of the elements belongs to the scene.
context: >-
  The gripper holds a yellow Lego brick just above a small structure of two light bluish grey
  Lego bricks on a green baseplate. Move the held brick in the horizontal plane until it is exactly over
  the structure, its studs over the structure's studs, so that it can be pressed down onto
  it. The height is already right.
# names used when the key visual elements are hidden
names:
  tool: the held yellow Lego brick
  target: the structure
# what the unmarked things look like (said only when the key visual elements are hidden)
looks:
  - The structure is light bluish grey, the same size as the held brick and straight below
    its place; the gripper's fingers are plain grey.
# names used when they are shown (one red square in each view)
names_with_elements:
  tool: the held yellow Lego brick
  target: the red square
elements:
  target_marker: >-
    a small red square in each view marks the target. Top view (the square is on the
    baseplate): the held brick is right in the up/down direction when its centre is on the
    same image row as the square. Side view (the square is on the structure): it is right in
    the left/right direction when its centre is straight above the square. Judge each
    direction only in its own view.
cameras:
  top: the view from above
  side: the view from the left side
sizes:
  - The held yellow Lego brick is 3.2 cm long and 1.6 cm wide; in the top view its 1.6 cm side runs up and down the image, in the side view its 3.2 cm side runs left to right.
# the small marker a strategy's style may recolour or resize (recovlm.prompting.builder)
markers:
  phrase: red square
  colour: red
