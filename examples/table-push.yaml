# A real setup's task, in one file: the paper's table-top push (target reach) on a Kinova Gen3
# with one RealSense camera looking straight down. Start from `recovlm spec target-reach` and
# make every line TRUE of your own camera (docs/real-robot.md, "Calibrating the words"):
# image_dirs below were measured by moving the arm +5 cm along each base axis and watching
# where the cube went in the top image.
id: table-push
title: Push the held cube onto the goal (real arm)
cameras: [top]
protocol:
  actions: [up, down, forward, backward]
  max_steps: 20
  step_size: 0.04
  step_unit: m
  shrink: 0.98
  metric: coverage
effects:
  up:       {translation: [0.0, 1.0, 0.0],  image_dirs: {top: [0.0, -1.0]}}
  down:     {translation: [0.0, -1.0, 0.0], image_dirs: {top: [0.0, 1.0]}}
  forward:  {translation: [1.0, 0.0, 0.0],  image_dirs: {top: [1.0, 0.0]}}
  backward: {translation: [-1.0, 0.0, 0.0], image_dirs: {top: [-1.0, 0.0]}}
visual_elements: [goal_area, target_marker]
scene_elements: [goal_area]
facts:
  context: >-
    A robot gripper holds a blue cube just above a table. The cube has to be moved in the
    table plane until it lies over the green goal area on the table.
  names: {tool: the blue cube, target: the green goal area}
  names_with_elements: {tool: the blue cube, target: the red square}
  elements:
    goal_area: a green square of paper on the table is the goal area
    target_marker: a small red square of tape marks the centre of the green goal area; it is the exact target
  cameras:
    top: the camera view from straight above the table
  sizes:
    - The blue cube is 4 cm wide.
    - The green goal area is 12 cm wide.
  sizes_with_elements:
    - The blue cube is 4 cm wide.
    - The green goal area is 12 cm wide.
    - The red square is 2.5 cm wide.
# the reference perception that reads these images (reference policy; coverage from images)
perception: target-reach
lower_is_better: {coverage: false, pixel_distance: true}
# the client's view of the box; the server enforces its own --workspace regardless
workspace: [[0.30, -0.30, 0.02], [0.75, 0.30, 0.40]]
