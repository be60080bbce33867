# torchpose build video=PATH output_dir=DIR: stage 1 (model building) alone -> appearance.pt, model_building.json
defaults:
  - common
  - override hydra/launcher: joblib
  - _self_

video: ???
output_dir: ${hydra:runtime.output_dir}
hydra:
  job:
    name: build
