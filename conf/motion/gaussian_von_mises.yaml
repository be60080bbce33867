# Gaussian process noise on the centre and von Mises noise on the angle (Brubaker et al. 2010; thesis
# eqs. 3.2.6-3.2.9): log N(dx; 0, sigma_x^2) + log N(dy; 0, sigma_y^2) + kappa cos(dtheta) - log(2 pi I0(kappa)).
model: gaussian_von_mises
# Standard deviations of the centre displacement, pixels per frame at the processing scale (~120 px person).
# The thesis varied sigma_x = sigma_y between 7 and 14 with similar results (6.2.2); 10 is the middle.
sigma_x: 10.0
sigma_y: 10.0
# von Mises concentration of the angle change (0 = any rotation; the thesis chose values between 1 and 4).
# kappa = 2: the angle change has a circular standard deviation of about 50 degrees.
kappa: 2.0
# Per-part overrides by part type or class (arm, leg), e.g. per_part: {lower_arm: {sigma_x: 14.0, sigma_y: 14.0}}.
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
