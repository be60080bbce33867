# torchpose tune tune.clips=[...] tune.truth=FOLDER output_dir=DIR: search detection and temporal parameters on
# labelled clips (Optuna), resumable; writes DIR/preset/<tune.name>.yaml, trials.csv, trials.png (torchpose/tune.py).
# Keys, defaults and the search space (tune.space): torchpose/core/config.py (TuneCommandConfig, TuneConfig).
defaults:
  - tune_schema
  - common
  - _self_

hydra:
  job:
    name: tune
