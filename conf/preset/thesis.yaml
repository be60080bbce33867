# @package _global_
# preset=thesis: the thesis's detection method and constants (chapter 5), on top of preset=hand_set:
# - eq. 5.1.3 as written: log Phi = -cost / (L W k) with the binary indicator Y_i (p > 0.5, eq. 5.1.1),
#   flanks weighted as written (exterior ~2.9x the interior), appearance learned from one frame (hand_set) against
#   the background only, no foreground fusion, no scale search, the potentials at every pixel (detect.stride 1);
# - thresholds: Table 6.1 (video 3 column; torso exp(-3.0));
# - joints: the hard joint gap of 0.25 part lengths with a soft term of weight 1;
# - modes: the torso length as the mean-shift bandwidth for every part (5.3);
# - motion (with motion=...): one parameter set for all parts (6.2.2), so limb_scale 1.
# The thesis gives no value for the annealing constant k. On the synthetic walk (binary maps, flanks as
# written) the best torso costs 200-280 (k = 1), heads ~10, arms 10-25, legs 40-90; k = 100 makes Table 6.1's
# exp(-3) admit only the best few torsos while most leg placements pass exp(-2.5), as in the thesis's table.
defaults:
  - hand_set
  - _self_
build:
  appearance:
    negatives: background
detect:
  units: thesis
  k: 100.0
  binarize: 0.5
  flank_weight: thesis
  fuse_foreground: "off"
  scale_factors: [1.0]
  stride: 1
  bandwidth: 1.0
  bandwidth_unit: torso
  constraints:
    joint_tol: 0.25
    joint_weight: 1.0
  thresholds:
    torso: -3.0
    head: -1.5
    upper_arm: -2.0
    lower_arm: -1.7
    upper_leg: -2.5
    lower_leg: -2.0
motion:
  limb_scale: 1.0
