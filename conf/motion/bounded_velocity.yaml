# Bounded velocity motion model (Ramanan et al. 2007; thesis eq. 3.2.5): potential 1 when the part centre
# moved by at most v_max pixels since the previous frame, epsilon outside (unnormalised, as the thesis).
model: bounded_velocity
# Pixels per frame at the processing scale (processing.person_height, ~120 px). The thesis used v_max = 8
# for its experiments (6.2.2) and found it activity specific: lower for slow balance-beam sequences,
# larger for jumps.
v_max: 8.0
# Potential outside v_max, in (0, 1]. The thesis uses a small number instead of 0 (C++ DBL_EPSILON,
# 2.2e-16) so that a too small v_max never discards every candidate; 1e-3 (log = -6.9) lets a candidate
# outside v_max still win when its image evidence is clearly better.
epsilon: 1.0e-3
# One parameter set for all parts (as the thesis); override per part type (torso, head, upper_arm,
# lower_arm, upper_leg, lower_leg) or class (arm, leg), type before class, e.g.
# per_part: {lower_arm: {v_max: 14.0}}  (thesis future work item 3).
per_part: {}
# Arms and legs: v_max, sigma_x and sigma_y times limb_scale (before per_part, whose values are absolute).
# A limb's centre moves faster than the torso: the swinging foot and hand travel at up to twice the body's
# speed, so one shared bound either lets the torso jump to a distractor or rejects the swinging limbs
# (measured in README, Temporal). 1 = the thesis's one set for all parts.
limb_scale: 2.0
# Where the previous frame's placements are compared: none (at the previous placement, the thesis) or
# torso_velocity (moved by the torso's last displacement: a constant-velocity prediction of the whole body).
# Measured on synthetic fast walks with torso-coloured arms (mode_parent, seeds 0/1): no gain (0.758-0.774 /
# 0.387-0.392 against 0.764-0.774 / 0.39-0.392 without), so off.
predict: none
