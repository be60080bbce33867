# @package _global_
# Thesis Table 6.2 (6.1.2): stage-1 chamfer (rectangle template) candidates against the chamfer threshold,
# on frames with a lateral walking pose, at the person height the reference gives. One job = one clip x one
# threshold setting.
study:
  name: table6_2
  kind: chamfer
  # Every build.chamfer.thresholds value (torso, head, arm, leg; largest mean chamfer distance in pixels);
  # null = the config's (build.chamfer.thresholds, torchpose/core/config.py), reported as setting
  # "default".
  threshold: null
  # Frames per clip: the widest strides by the reference (ankles apart), at least min_gap frames apart.
  frames: 5
  min_gap: 5
  # Correct = centre within fraction x the reference part's diagonal (thesis 6.1.2: 0.1; 0.4 as in 6.1.1).
  fractions: [0.1, 0.4]
  parts: [torso, head, upper_arm, lower_arm, upper_leg, lower_leg]
  threads: 1
  synthetic_frames: 48
build:
  chamfer:
    # Count every candidate that passes the threshold (model building samples at most
    # build.chamfer.max_candidates per frame and part).
    max_candidates: 1000000
hydra:
  sweeper:
    params:
      study.threshold: 1.0,1.5,2.0,2.5,3.0,3.5,4.0,4.5,5.0,6.0
      clip: sports2d_walk_wall.mp4,sports2d_run.mp4,haggui_walk1,haggui_walk2,haggui_walk3,davis_parkour,davis_dance_twirl,jhmdb_goalkeeper
