# torchpose demo: render the built-in synthetic clip, track it, evaluate against its exact truth.
defaults:
  - common
  - override hydra/launcher: joblib
  - _self_

output_dir: ${hydra:runtime.output_dir}
synth:
  height: 240
  width: 320
  num_frames: 48
  person_height: 120.0
  motion: walk
  seed: 0
  distractor: none
  # Score only what a camera sees: a part hidden more than half by parts in front is not in the truth.
  min_visible: 0.5
hydra:
  job:
    name: demo
