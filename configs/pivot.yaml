name: pivot
description: >-
  PIVOT (iterative visual prompting, Nasiriany et al.) on the paper's six motion tasks: 6
  candidate moves (rotation: turns of the base) drawn as numbered circles where the tool would
  be, 3 iterations a step, with the literal answerer (its ceiling of the words), beside the
  reference and the paper's method (the full strategy, literal answerer); clean and mild scenes.
episodes: 10
seed: 0
save_frames: false
groups:
  - tasks: [lego-assembly, rotation, target-reach, grasp-1d, grasp-2d, grasp-3d]
    variation: [clean, mild]
    policies: [pivot, vlm]
    models: ["literal:"]
    strategies: [full]
  - tasks: [lego-assembly, rotation, target-reach, grasp-1d, grasp-2d, grasp-3d]
    variation: [clean, mild]
    policies: [reference]
