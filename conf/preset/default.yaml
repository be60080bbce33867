# @package _global_
# preset=default (the default): the setting that experiments/tune.py chose by leave-one-clip-out cross-validation (40 random
# trials over the appearance thresholds, second-mode thresholds and motion parameters; every fold picked the
# same trial, 28). Measured there on 32 frames of each of 12 clips: mean left-out strict PCP 0.288 against the
# hand-set values' 0.258 (experiments/results/tune.md), and on the whole clips 0.282 against 0.243
# (experiments/results/detection.md). Mode_parent with bounded velocity, v_max 26 px per frame.
# preset=hand_set: the group files' values without these overrides; preset=thesis: the thesis's method.
# motion.limb_scale (2, from the motion group) came after the tuning; on the real clips it moves overall PCP
# by at most 0.004 (README, Temporal pictorial structures).
defaults:
  - override /variant: mode_parent
  - override /motion: bounded_velocity
detect:
  thresholds:
    torso: 0.9424
    head: 0.8140
    upper_arm: 0.8198
    lower_arm: 0.5966
    upper_leg: 0.8541
    lower_leg: 0.7816
  second_mode:
    arm: 0.1112
    leg: 0.0810
  motion_floor: 0.5319
motion:
  v_max: 26.334
  epsilon: 0.01
  predict: none
