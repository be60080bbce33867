# @package _global_
# Thesis Table 6.1 (6.1.1): stage-2 (colour) candidate search precision per part type against the
# candidate threshold. One job = one clip x one threshold setting x one appearance source.
study:
  name: table6_1
  kind: appearance
  # build: the stage-1 appearance model and part sizes (what the tracker uses; cached per clip);
  # reference: an oracle fitted on the MediaPipe reference pose of one frame, part sizes from the reference.
  appearance: build
  # Every part type's detect.thresholds value (relative units, candidate needs score >= -threshold);
  # null = the config's per-part thresholds (detect.thresholds, torchpose/core/config.py), reported as
  # setting "default".
  threshold: null
  # Frames per clip, spread over the frames where the reference sees the torso.
  frames: 10
  # Correct = centre within fraction x the reference part's diagonal (thesis 6.1.1: 0.4); the first is
  # the one of the summary table and the plot.
  fractions: [0.4]
  parts: [torso, head, upper_arm, lower_arm, upper_leg, lower_leg]
  threads: 1
  synthetic_frames: 48
# Count every candidate that passes the threshold (the tracker keeps at most detect.max_candidates per frame
# and type).
detect:
  max_candidates: 1000000
hydra:
  sweeper:
    params:
      # threshold varies slowest and clip fastest, so the first jobs build different clips' models
      study.appearance: build,reference
      study.threshold: null,0.4,0.5,0.6,0.7,0.8,0.9,1.0
      clip: sports2d_walk_wall.mp4,sports2d_run.mp4,haggui_walk1,haggui_walk2,haggui_walk3,davis_parkour,davis_dance_twirl,jhmdb_goalkeeper
