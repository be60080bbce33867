# @package _global_
# preset=hand_set: the hand-set values that experiments/tune.py started from: single frame, no motion model,
# the appearance of the chosen detection alone, and these thresholds, second-mode fractions and motion
# parameters (with motion=bounded_velocity: the thesis's v_max of 8 pixels per frame).
defaults:
  - override /variant: single_frame
  - override /motion: none
build:
  pool:
    frames: 1
detect:
  thresholds:
    torso: 0.65
    head: 0.7
    upper_arm: 0.75
    lower_arm: 0.75
    upper_leg: 0.75
    lower_leg: 0.75
  second_mode:
    arm: 0.1
    leg: 0.1
  motion_floor: 0.3
motion:
  v_max: 8.0
  epsilon: 1.0e-3
