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
