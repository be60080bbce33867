# The pipeline's config groups, included by track, build, demo and bench. Every key and its default is in
# torchpose/core/config.py (PipelineConfig); the group options hold only what differs from those defaults.
# `torchpose <command> --cfg job` prints the composed config.
defaults:
  # The motion model of the temporal variants (thesis 5.2.2): none | bounded_velocity | gaussian_von_mises.
  - motion: bounded_velocity
  # single_frame (5.2.1) | mode_parent (Algorithm 1) | sample_marginal (Algorithm 2).
  - variant: mode_parent
  # default (the defaults as they are: the cross-validated setting) | hand_set | thesis.
  - preset: default
