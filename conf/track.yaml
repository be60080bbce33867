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
# Batch runs (video=FOLDER of video files and/or clip sub-folders of frames): each input is tracked into
# output_dir/<name>-<8-hex config hash>/ (torchpose/batch.py). resume: skip an input whose done.json matches
# the config hash and the input's size and mtime (false = track every input again).
batch:
  resume: true
