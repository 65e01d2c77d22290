name: monitor
description: >-
  The VLM as a runtime monitor (issue 30): the reference controller with failures injected at
  seeded steps (--policy scripted: drift, oscillate or stall in 2 of 3 episodes), watched by no
  monitor, by the oscillation / no-progress detector (no model) and by the paper's corrector
  asked every step (the literal answerer, full strategy); on an alarm the corrector takes over.
  Clean and mild scenes.
episodes: 10
seed: 0
save_frames: false
groups:
  - name: unwatched
    tasks: [lego-assembly, rotation, target-reach, grasp-1d, grasp-2d, grasp-3d]
    variation: [clean, mild]
    policies: [scripted]
    options: {monitor: none}
  - name: oscillation
    tasks: [lego-assembly, rotation, target-reach, grasp-1d, grasp-2d, grasp-3d]
    variation: [clean, mild]
    policies: [scripted]
    options: {monitor: oscillation}
  - name: vlm
    tasks: [lego-assembly, rotation, target-reach, grasp-1d, grasp-2d, grasp-3d]
    variation: [clean, mild]
    policies: [scripted]
    models: ["literal:"]
    strategies: [full]
    options: {monitor: vlm}
