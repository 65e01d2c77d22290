# A quick end-to-end check of the harness: the reference controller (no model), 2 episodes on
# target-reach and two more motion tasks when they are registered (others are skipped).
#   recovlm bench smoke --out runs/smoke && recovlm report runs/smoke
name: smoke
description: "reference controller, 2 episodes per task"
episodes: 2
seed: 0
groups:
  - name: reference
    tasks: [target-reach, rotation, lego-assembly]
    policies: [reference]
