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
  # D / A / P out of 15 for each failure type, GPT-4o with the optimized prompt: in the
  # failure table, recovlm/skills/failure_types.yaml (its rows' `paper`), added here as
  # table_III.failure_types when the file is read
  total: {D: 116, A: 110, P: 88, n: 120}
  original_prompt_total: {D: 109, A: 103, P: 79, n: 120}
