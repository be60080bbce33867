# @package _global_
# preset=thesis: the thesis's detection method and constants (chapter 5), without this project's additions.
# - eq. 5.1.3 as written: log Phi = -cost / (L W k) with the binary indicator Y_i (p > 0.5, eq. 5.1.1),
#   flanks weighted as written (exterior ~2.9x the interior), appearance learned against the background only,
#   no foreground fusion, no scale search;
# - thresholds: Table 6.1 (video 3 column; torso exp(-3.0));
# - modes: the torso length as the mean-shift bandwidth for every part (5.3).
# The thesis gives no value for the annealing constant k; k = 20 makes Table 6.1's exp(-3) on a torso admit
# a cost of 60 Gaussian-weighted pixels (about a fifth of a 36 x 18 torso's interior weight of ~440).
build:
  appearance:
    negatives: background
detect:
  units: thesis
  k: 20.0
  binarize: 0.5
  flank_weight: thesis
  fuse_foreground: "off"
  scale_factors: [1.0]
  bandwidth: 1.0
  bandwidth_unit: torso
  thresholds:
    torso: -3.0
    head: -1.5
    upper_arm: -2.0
    lower_arm: -1.7
    upper_leg: -2.5
    lower_leg: -2.0
