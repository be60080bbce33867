# torchpose build video=PATH output_dir=DIR: stage 1 (model building) alone -> appearance.pt, model_building.json.
# Keys and defaults: torchpose/core/config.py (BuildCommandConfig).
defaults:
  - build_schema
  - common
  - override hydra/launcher: joblib
  - _self_

hydra:
  job:
    name: build
  # a --multirun writes summary.csv, summary.md and summary.png into the sweep folder (torchpose/io/summary.py)
  callbacks:
    summary:
      _target_: torchpose.io.summary.SweepSummary
