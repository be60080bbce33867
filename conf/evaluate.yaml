# torchpose evaluate prediction=PATH truth=PATH: per-part PCP of a poses.json against a truth file.
# Keys and defaults: torchpose/core/config.py (EvaluateConfig).
defaults:
  - evaluate_schema
  - _self_

hydra:
  job:
    name: evaluate
