# The pin sweep (tests/eval/test_pin_episodes.py): every motion task with the reference
# controller and with the literal answerer (strategy full, and on target-reach in the paper's
# words too: target-reach, rotation, grasp-2d), the grasps' tape variants, and task-level trials of both suites with the reference recoverer. Small enough
# to run in well under a minute.
name: pin
episodes: 2
seed: 0
save_frames: false
groups:
  - name: reference
    tasks: [target-reach, target-reach-wide, rotation, rotation-wrist, lego-assembly, grasp-1d,
            grasp-2d, grasp-3d, grasp-1d-tape, grasp-2d-tape, grasp-3d-tape]
    policies: [reference]
  - name: literal
    tasks: [target-reach, rotation, lego-assembly, grasp-1d, grasp-2d, grasp-3d]
    policies: [vlm]
    strategies: [full]
    models: ["literal:"]
    episodes: 1
  - name: literal-paper-words
    tasks: [target-reach, rotation, grasp-2d]
    policies: [vlm]
    strategies: [full]
    wording: [paper]
    models: ["literal:"]
    episodes: 1
  - name: tasklevel
    tasks: [lego-pick, lego-place]
    policies: [reference]
    episodes: 1
    options:
      structure_sets: [single]
