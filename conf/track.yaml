# torchpose track video=PATH output_dir=DIR: model building, then detection on every frame.
defaults:
  - common
  - override hydra/launcher: joblib
  - _self_

video: ???
output_dir: ${hydra:runtime.output_dir}
# Write overlay.mp4 beside poses.json.
overlay: true
hydra:
  job:
    name: track
