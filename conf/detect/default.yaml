# Stage 2, detection (thesis 5.1-5.3): colour part filters, the single-arm single-leg pictorial structure,
# posterior samples and their modes. See torchpose/detect.py for the units.
# relative: scores are log Phi divided by the interior filter's weight (-1 = an empty part), scale-free;
# thesis: log Phi of eq. 5.1.3 as written (thresholds = log(thresh_i), Table 6.1).
units: relative
# Annealing: the tree's image likelihood is softmax(score / k) over each frame's candidates.
k: 0.5
# Orientations of the limb filters (12 = 15 degrees apart, thesis 5.1).
num_orient: 12
# Flank weights of the exterior filter: thesis (as written, flanks ~2.9x the interior) or balanced
# (flanks scaled to the interior's total; notes/appearance-upper-bound.md).
flank_weight: balanced
spread: variance
# null = use the probabilities; 0.5 = the thesis's binary indicator Y_i (eq. 5.1.1).
binarize: null
# Candidate thresholds per part type: a candidate needs score >= -threshold (relative units).
# Measured on sports2d_walk_wall (black clothes, white wall): the best torso scores -0.42..-0.55 where the
# person is in view and below -0.9 in the empty scene at the end.
thresholds:
  torso: 0.65
  head: 0.7
  upper_arm: 0.75
  lower_arm: 0.75
  upper_leg: 0.75
  lower_leg: 0.75
# At most this many candidates per frame and part type (both directions of each are kept).
max_candidates: 300
# Posterior samples per frame (thesis 5.2.1: 1000).
num_samples: 1000
# Root posterior as the mixture with and without the arm (thesis 5.2.1 step 6).
mixture: true
# Mean-shift bandwidth: `bandwidth` x the torso length (bandwidth_unit: torso, thesis 5.3) or x each part's
# own length (part: two limbs that share a joint, e.g. the thighs at the hip, are often closer than a torso
# length in end-point space, so a torso-length window swallows the second limb).
bandwidth: 0.3
bandwidth_unit: part
# A first mode needs this fraction of the samples; second modes (the second arm / leg) need these.
first_mode: 0.0
second_mode:
  arm: 0.1
  leg: 0.1
# Temporal variants: the motion prior of each candidate is clamped at log(motion_floor) below the best
# candidate's, so a limb the previous frame missed (or that moved faster than the model expects) can still be
# found on image evidence (0 = the thesis's prior as is: a limb lost once stays suppressed).
motion_floor: 0.3
# Pool the previous, current and next frames' samples into mode finding (Ramanan et al.; future-work 6).
temporal_smoothing: false
# Fuse model building's foreground probability into the part maps (still camera only): off | multiply.
fuse_foreground: multiply
# On a moving camera, also fuse model building's neighbour-registered foreground (build.foreground.moving_camera
# = local) into the part maps (with fuse_foreground=multiply). Measured (README "Moving cameras"): off by default.
fuse_moving_foreground: false
# Per-frame scale search: person-height factors around the learned one (each frame keeps its best).
scale_factors: [0.7, 0.85, 1.0, 1.2, 1.4]
# With several factors: a frame keeps the factor whose evidence less scale_prior * |ln factor| is highest
# (0 = the evidence alone; a prior for the scale that model building learned).
scale_prior: 0.0
# Gated scale search: every frame is detected at factor 1.0, and the other scale_factors are tried only in
# frames whose evidence there (the best sample's mean part score, in detect.units) is below this; null = every
# frame. -1.0 in relative units: the best pose found at the learned size scores no better than empty parts.
scale_search_below: -1.0
# The potentials are computed at every `stride`-th pixel in x and y (1 = every pixel, the thesis); candidates
# are the local maxima on that grid. Exact there (the FFT spectrum folded onto itself): stride 2 computes a
# quarter of the outputs, 2-3x faster, same accuracy measured (README "Strided correlations").
stride: 2
# Frames per batch of the (t, 6, O, H, W) potentials (memory).
frame_chunk: 4
# Kinematic constraints of the general pose (thesis 5.2): hard joints plus soft preferences; degrees.
# joint_tol: the largest joint gap (fraction of the child's length); joint_weight: the soft term
# -w (d / (tol L))^2 at that gap. Candidates are sparse (local maxima per orientation), so a tight hard joint
# (0.25, w 1) loses whole frames where no pair of maxima meets exactly; 0.4 with w 2.56 keeps the same soft
# curve and measured (single frame): sports2d_walk_wall 0.564 -> 0.61 (lower legs 0.585 -> 0.661), synthetic
# fast walk with torso-coloured arms seed 1 0.392 -> 0.745 (seed 0 0.774 -> 0.792), synthetic mixed
# 0.453 -> 0.501, synthetic walk 0.922 -> 0.927. preset=thesis keeps 0.25 / 1.
constraints:
  joint_tol: 0.4
  joint_weight: 2.56
  head_tol: 60
  head_weight: 1.0
  away_weight: 1.0
  lower_leg_away_weight: 1.0
  wrist_radius: 0.5
  wrist_weight: 2.0
