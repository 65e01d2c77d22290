# The search space of `recovlm optimize`: every knob is a part of recovlm.prompting.Strategy.
# Typed knobs are searched by Optuna's TPE sampler; `text:` names the free-text parts that gepa
# evolves after it. Override with `recovlm optimize ... --space FILE` (same layout).
#
# A knob is either `choices: [...]` (categorical) or `low:`/`high:` (numeric; `int: true` for
# integers, `log: true` for a log scale, `step:` for a grid).
start: full            # the starting prompt: enqueued as trial 0, and the baseline of the report
knobs:
  # visual: which key visual elements, their look, overlays, a crop, image size
  visual_elements: {choices: [true, false]}
  marker_scale: {low: 0.5, high: 4.0, step: 0.25}
  marker_color: {choices: [default, yellow]}
  marker_opacity: {low: 0.4, high: 1.0, step: 0.1}
  box_thickness: {low: 1, high: 4, int: true}
  box_labels: {choices: [true, false]}
  view_labels: {choices: [true, false]}
  action_arrows: {choices: [false, true]}
  grid: {choices: [0, 4, 8]}
  image_size: {choices: [0, 480, 320]}
  crop: {choices: [none, elements]}           # a crop around the named things, or the frame
  crop_margin: {low: 0.05, high: 0.3, step: 0.05}
  # text: wording, decompositions, the summary turn, a reasoning field
  position_wording: {choices: [relative, absolute]}
  decompose_detector_corrector: {choices: [true, false]}
  decompose_axes: {choices: [true, false]}
  summary_wording: {choices: [default, brief]}
  analysis_field: {choices: [false, true]}
  # model: sampling and image detail (a backend ignores what it does not support)
  temperature: {choices: [-1.0, 0.0, 0.7]}
  image_detail: {choices: [default, low, high]}
text:
  evolve: [instructions]
