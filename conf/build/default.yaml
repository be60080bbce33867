# Stage 1, model building (thesis chapter 4): find the stylised (lateral walking) pose, pick the best
# frame, learn the appearance. Every value here can be swept with --multirun.
enabled: true
# Frames searched: every `frame_stride`-th frame; null = automatic, so that at most `max_frames` are searched.
frame_stride: null
max_frames: 48
# Automatic scale (future-work item 4): person heights tried, as factors of body.person_height; the
# best-scoring one is kept. [1.0] = use body.person_height as given.
scale_factors: [0.75, 0.87, 1.0, 1.15, 1.3]
# How the (frame, height) is chosen among the found stylised poses: frame_score (the best frame score over
# all heights: the thesis's 4.3.3), rank_sum (beyond the thesis: the smallest sum of its rank by frame score
# and its rank by the pose's image likelihood; chosen pose right more often on the synthetic clips, less often
# on the real ones, so not the default: README "Choosing the frame"), consensus (the median height of the 5
# best-scoring frame-heights, then the best frame at it; measured: walk_wall 0.875, sports2d_run 0.625, but
# haggui_walk1 0.0 instead of 0.625, so not the default) or chamfer (the height whose found poses have the
# lowest median chamfer distance, then the best frame score at that height; measured worse: small templates
# fit edges more easily, walk_wall 0.25, sports2d_run 0.125).
scale_by: frame_score
edges:
  sigma: 1.0          # Gaussian derivative scale (pixels)
  elongation: 3.0     # along-edge / across-edge sigma ratio of the elongated derivative filters
  threshold: 0.08     # gradient magnitude threshold after NMS, in contrast units (a step of contrast c reads c)
  num_bins: 24        # orientation bins over 360 degrees
chamfer:
  num_orient: 12      # template orientations over a half turn (15 degrees apart)
  tolerance_bins: 1   # neighbouring orientation bins kept on each side
  max_distance: 16.0  # distance transform truncation (pixels)
  short_sides: false  # also match the rectangles' short sides (helps on clean synthetic edges, hurts on real joints)
  # Candidate threshold per part class: largest mean chamfer distance (pixels) of a candidate.
  thresholds: {torso: 4.0, head: 4.0, arm: 4.0, leg: 4.0}
  max_candidates: 200 # per part and frame, sampled with replacement from the score distribution
  # Candidates from every orientation's cost map (non-maximum suppression in position per orientation),
  # rather than only the best orientation per pixel (the thesis's step 3).
  per_orientation: true
  frame_chunk: 4      # frames per correlation call when keeping every orientation (memory bound)
  # Chamfer costs at every `stride`-th pixel in x and y (1 = every pixel, the thesis); candidates are the local
  # maxima on that grid. Exact there (the distance maps stay full size). 2 is about 2x faster but changes which
  # frame wins (sports2d_walk_wall's chosen legs go wrong): README "Strided correlations".
  stride: 1
  # With stride > 1: the `refine_frames` frames whose strided search scored best (frame score at any height)
  # are searched again at stride 1, and the frame is chosen among those (0 = choose from the strided search).
  refine_frames: 4
  # Skip the (part, orientation) pairs that the strict constraints rule out for every pose (torso within
  # constraints.torso_tol of vertical, head within torso_tol + head_tol, legs within upper/lower_leg_max of
  # straight down): 54 of 72 correlations per height, same poses possible.
  prune_orientations: true
# Annealing constant k of eq. 4.2.1 (pixels of chamfer distance): P(I|x) ~ exp(-cost / k).
k: 1.0
num_samples: 2000
# Strict kinematic constraints of the walking pose (degrees; fractions of part lengths).
constraints:
  joint_tol: 0.35
  torso_tol: 20.0
  head_tol: 30.0
  elbow_tol: 45.0
  # Left/right split of the upper legs: absolute (each on its side of the vertical, within side_margin
  # degrees) as the thesis's step 5, and relative (upper_leg_1 at least leg_order degrees further left).
  side_margin: 60.0
  leg_order: 10.0
  upper_leg_max: 60.0
  lower_leg_max: 75.0
  same_side_tol: 30.0
  knee_sep: 0.25
  ankle_sep: 0.5
# Ramanan et al.'s colour-similarity constraint between the two legs (off, as the thesis mostly ran it).
leg_colour_similarity: false
leg_colour_max_distance: 0.25   # largest RGB distance (0..sqrt 3) between the mean colours of the two legs
# Frame choice (4.3.3): misclassified pixels of each part against its flanks. true = the misclassified
# fraction of all tested pixels; false = the raw count (the thesis; biased across person heights);
# part_mean = the mean of the parts' fractions (measured worse: walk_wall 0.25, haggui_walk1 0.0).
score_normalised: true
# Appearance models (4.3.1-4.3.2).
appearance:
  space: rgb                 # rgb (thesis), lab or chroma
  negatives: background+parts  # background (thesis) or background+parts (other parts are negatives too)
  max_negatives: 50000
# Background model (beyond the thesis): edges weighted by the foreground probability where the camera is still.
foreground:
  enabled: true
  num_frames: 15
  moving_threshold: 0.15   # median fraction of changed pixels above which the camera counts as moving
  align: false             # register frames by a translation first (hand-held drift), see foreground.py
  max_shift: 0.1           # largest translation alignment absorbs, fraction of the frame side
  # Where the camera moves (the clip-wide model switches itself off): local = each searched frame's foreground
  # against the median of its neighbours (these frame offsets), registered onto it by homographies
  # (foreground.local_foreground); off = no foreground weighting on a moving camera (the thesis).
  moving_camera: local
  local_offsets: [-24, -16, -8, 8, 16, 24]
  local_radius: 2          # misregistration (parallax) tolerance, processing pixels
  local_sigma: 0.15        # colour distance ([0, 1] units, L2 over RGB) that reads as changed
  local_min_inliers: 40    # RANSAC inliers a neighbour's homography needs to be used
