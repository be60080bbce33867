# @package _global_
# preset=default: the defaults of torchpose/core/config.py as they are: mode_parent with bounded velocity,
# and the thresholds, second-mode fractions, motion floor and motion parameters that experiments/tune.py
# chose by leave-one-clip-out cross-validation (docs/results.md).
