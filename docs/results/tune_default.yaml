# @package _global_
# preset=tuned: written by torchpose tune, trial 45 of 80 (mean strict PCP 0.3606 on davis_dance_twirl, davis_parkour, haggui_walk1, haggui_walk2, haggui_walk3, jhmdb_goalkeeper, sports2d_run, sports2d_walk_wall, synthetic_walk, synthetic_mixed, synthetic_walk_puppet; sampler tpe, seed 0).
# torchpose track +preset=/work/tuneout/default/preset/tuned.yaml ...,
# or copied into a config folder's preset/: preset=tuned.
defaults:
- override /variant: mode_parent
- override /motion: bounded_velocity
- _self_
detect:
  thresholds:
    torso: 0.8667
    head: 0.843
    upper_arm: 0.8104
    lower_arm: 0.9118
    upper_leg: 0.8204
    lower_leg: 0.6837
  second_mode:
    arm: 0.05372
    leg: 0.04245
  k: 1.775
  motion_floor: 0.3799
motion:
  v_max: 10.81
  epsilon: 0.0002153
