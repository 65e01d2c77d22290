# The paper's whole protocol (the paper's Tables I-III), plus the reference controller on
# every motion task so the sweep also runs offline. Its tasks are the paper's (target-reach
# with the paper's goal box, rotation turning the base, the grasps with the release's drawn
# markers); each model row is asked in the paper's release words where the release has them
# (target-reach: all four rungs; rotation and the grasps: full; the task level: decomposed;
# `wording: paper`) and in recovlm's, beside each other; cells the release has no words for
# are skipped with that reason. Cells whose task or policy is not in this checkout are skipped
# with a reason (see DIR/bench.json).
#   recovlm bench paper --out runs/paper --dry-run          # what the model cells would cost
#   recovlm bench paper --out runs/paper --policies reference
name: paper
description: "Chen et al.: Table I (motion tasks, GPT-4o full vs OpenVLA), Table II (target-reach ablation), Table III (task level)"
episodes: 10          # the paper's 10 random starts per cell
seed: 0
save_frames: true
groups:
  - name: table-I-vlm
    table: I
    tasks: [lego-assembly, rotation, target-reach, grasp-1d, grasp-2d, grasp-3d]
    policies: [vlm]
    strategies: [full]
    wording: [paper, recovlm]
    models: ["openai:gpt-4o"]
  - name: table-I-openvla
    table: I
    tasks: [lego-assembly, rotation, target-reach, grasp-1d, grasp-2d, grasp-3d]
    policies: [openvla]
  - name: table-II
    table: II
    tasks: [target-reach]
    policies: [vlm]
    strategies: [original, relative, decomposed, full]
    wording: [paper, recovlm]
    models: ["openai:gpt-4o"]
  - name: table-III
    table: III
    # episodes = seeds per (failure type, structure set): 5 seeds x 3 structure sets = 15 trials
    # Defaults, as the release ran: each trial's conversation sampled once (repeats: 1; the
    # release sampled each photo case 5 times) at its settings (sampling: release, i.e.
    # no temperature sent, so OpenAI's default 1, and max_tokens 512); A graded from free text
    # by the judge `bench --judge` names, else by the same model, marked self-judged (judge:
    # 'rule' for the offline keyword judge), with the rule judge's agreement beside it.
    episodes: 5
    tasks: [lego-pick, lego-place]
    policies: [vlm]
    strategies: [original, decomposed]
    wording: [paper, recovlm]  # the release's conversation exists for decomposed only
    models: ["openai:gpt-4o"]
  # The ceiling of the words: the literal answerer (answers from the pixels and the prompt's
  # words only, no model, no network) through the same prompts and loop, so the tables show
  # what a perfect perceiver that trusts each prompt reaches beside the geometric ceiling.
  - name: words-ceiling-I
    table: I
    tasks: [lego-assembly, rotation, target-reach, grasp-1d, grasp-2d, grasp-3d]
    policies: [vlm]
    strategies: [full]
    models: ["literal:"]
  # ... and under the release's words, which offer no "aligned": the literal reader moves on
  # every step and oscillates about the goal, as the paper reports of GPT-4o
  - name: words-ceiling-paper
    table: I
    tasks: [target-reach, rotation, grasp-1d, grasp-2d, grasp-3d]
    policies: [vlm]
    strategies: [full]
    wording: [paper]
    models: ["literal:"]
  - name: words-ceiling-II
    table: II
    tasks: [target-reach]
    policies: [vlm]
    strategies: [relative, decomposed]
    wording: [paper, recovlm]
    models: ["literal:"]
  # ... and without the key visual elements, where the words say what each thing looks like
  - name: words-ceiling-decomposed
    tasks: [lego-assembly, rotation, grasp-1d, grasp-2d, grasp-3d]
    policies: [vlm]
    strategies: [decomposed]
    models: ["literal:"]
  - name: reference
    tasks: [lego-assembly, rotation, target-reach, grasp-1d, grasp-2d, grasp-3d]
    policies: [reference]
  - name: reference-task-level
    episodes: 5
    tasks: [lego-pick, lego-place]
    policies: [reference]
