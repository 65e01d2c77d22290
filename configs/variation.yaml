# Every motion task and both Lego suites at each scene variation level (recovlm.sim.variation):
# clean is the paper's protocol and today's scenes; mild and hard vary light, camera pose,
# surfaces, distractors, object size where no prompt states it, and the sensor, seeded from
# each episode's seed. Untuned seeds (run seed 2027; Lego trial seeds 40-46).
# Run: recovlm bench variation --out runs/variation   (offline: reference and literal answerer)
name: variation
description: Scene variation levels clean, mild and hard with the offline policies
episodes: 20
seed: 2027
save_frames: false
groups:
  - name: reference
    tasks: [target-reach, lego-assembly, rotation, grasp-1d, grasp-2d, grasp-3d]
    policies: [reference]
    variation: [clean, mild, hard]
  - name: literal
    tasks: [target-reach, lego-assembly, rotation, grasp-1d, grasp-2d, grasp-3d]
    policies: [vlm]
    strategies: [full]
    models: ["literal:"]
    variation: [clean, mild, hard]
  - name: tasklevel
    tasks: [lego-pick, lego-place]
    policies: [reference]
    episodes: 7
    seeds: [40]
    variation: [clean, mild, hard]
