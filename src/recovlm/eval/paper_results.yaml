# The paper's own numbers (Chen et al., "Automating Robot Failure Recovery Using
# Vision-Language Models With Optimized Prompts"), from its Tables I, II and III and its text.
# recovlm.eval.tables prints them beside our results. Rates are fractions; counts are k of n.
table_I:
  columns:
    lego: {task: lego-assembly, metric: final_distance_m, label: "lego dist (m)"}
    rotation: {task: rotation, metric: final_angle_error_deg, label: "rotation angle (deg)"}
    coverage: {task: target-reach, metric: coverage, label: "target-reach coverage"}
    grasp_1d: {task: grasp-1d, metric: success, label: "grasp 1D"}
    grasp_2d: {task: grasp-2d, metric: success, label: "grasp 2D"}
    grasp_3d: {task: grasp-3d, metric: success, label: "grasp 3D"}
  rows:
    - label: "OpenVLA"
      match: {policy: openvla}
      values: {lego: 0.016, rotation: 24.3, coverage: 0.0, grasp_1d: [4, 10], grasp_2d: [6, 10], grasp_3d: [0, 10]}
    - label: "GPT-4o, optimized"
      match: {policy: vlm, strategy: full, model: "openai:gpt-4o"}
      values: {lego: 0.005, rotation: 7.4, coverage: 0.6578, grasp_1d: [10, 10], grasp_2d: [8, 10], grasp_3d: [4, 10]}
table_II:
  task: target-reach
  model: "openai:gpt-4o"
  rows:
    - {strategy: original, label: "original prompt", coverage: 0.0, pixel_distance: 215}
    - {strategy: relative, label: "+ relative", coverage: 0.0499, pixel_distance: 202}
    - {strategy: decomposed, label: "+ relative and decomposition", coverage: 0.3142, pixel_distance: 34}
    - {strategy: full, label: "+ full optimizations", coverage: 0.6578, pixel_distance: 19}
table_III:
  n_per_type: 15
  # D / A / P out of 15 each, GPT-4o with the optimized prompt
  failure_types:
    - {id: 1, suite: lego-pick, name: "fail to pick up", aliases: [fail_to_pick, fail-to-pick, pick_fail1, no_pick, missed], D: 15, A: 15, P: 8}
    - {id: 2, suite: lego-pick, name: "pick multiple", aliases: [pick_multiple, multiple, pick_fail2], D: 13, A: 13, P: 7}
    - {id: 3, suite: lego-pick, name: "wrong colour pick", aliases: [pick_wrong_color, wrong_color, wrong_colour, wrong_color_pick, pick_fail3], D: 15, A: 15, P: 13}
    - {id: 4, suite: lego-pick, name: "multiple with wrong colour", aliases: [pick_multiple_wrong_color, multiple_wrong_color, multiple_wrong_colour, pick_fail4], D: 15, A: 10, P: 10}
    - {id: 5, suite: lego-place, name: "fail to place", aliases: [fail_to_place, place_fail5], D: 15, A: 15, P: 12}
    - {id: 6, suite: lego-place, name: "wrong colour place", aliases: [place_wrong_color, wrong_color_place, wrong_colour_place, place_fail6], D: 15, A: 15, P: 13}
    - {id: 7, suite: lego-place, name: "wrong position", aliases: [place_wrong_position, wrong_position, place_fail7], D: 13, A: 12, P: 10}
    - {id: 8, suite: lego-place, name: "collapse", aliases: [collapse, place_collapse, structure_collapse, place_fail8], D: 15, A: 15, P: 15}
  total: {D: 116, A: 110, P: 88, n: 120}
  original_prompt_total: {D: 109, A: 103, P: 79, n: 120}
