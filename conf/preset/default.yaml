# @package _global_
# preset=default: the defaults of torchpose/core/config.py as they are: mode_parent with bounded velocity, and the
# thresholds, second-mode fractions, annealing constant, motion floor and motion parameters of the best trial of
# the shipped torchpose tune study (python -m experiments.tune_default; docs/results.md, "The shipped defaults").
