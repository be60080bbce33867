# torchpose demo: render the built-in synthetic clip, track it, evaluate against its exact truth.
# Keys and defaults: torchpose/core/config.py (DemoConfig).
defaults:
  - demo_schema
  - common
  - override hydra/launcher: joblib
  - _self_

hydra:
  job:
    name: demo
  # a --multirun writes summary.csv, summary.md and summary.png into the sweep folder (torchpose/io/summary.py)
  callbacks:
    summary:
      _target_: torchpose.io.summary.SweepSummary
