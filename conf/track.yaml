# torchpose track video=PATH output_dir=DIR: model building, then detection on every frame.
# Keys and defaults: torchpose/core/config.py (TrackConfig).
defaults:
  - track_schema
  - common
  - override hydra/launcher: joblib
  - _self_

hydra:
  job:
    name: track
  # a --multirun writes summary.csv, summary.md and summary.png into the sweep folder (torchpose/io/summary.py)
  callbacks:
    summary:
      _target_: torchpose.io.summary.SweepSummary
