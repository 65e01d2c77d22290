# The sweep that pins behaviour across refactors (tests/eval/test_same_episodes.py): the
# smoke sweep's reference cells, the paper loop and the original prompt answered by the literal
# answerer, and a task-level cell. Small enough to run in seconds.
name: pin
episodes: 2
seed: 0
groups:
  - name: reference
    tasks: [target-reach, rotation, lego-assembly]
    policies: [reference]
  - name: literal
    tasks: [grasp-2d]
    policies: [vlm]
    strategies: [full, original]
    models: ["literal:"]
    episodes: 1
  - name: suite
    tasks: [lego-pick]
    policies: [reference]
    episodes: 1
    options: {structure_sets: [single], failures: [pick_multiple, none]}
