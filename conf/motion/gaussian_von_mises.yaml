# Gaussian process noise on the centre and von Mises noise on the angle (Brubaker et al. 2010; thesis
# eqs. 3.2.6-3.2.9): log N(dx; 0, sigma_x^2) + log N(dy; 0, sigma_y^2) + kappa cos(dtheta) - log(2 pi I0(kappa)).
# Its keys (sigma_x, sigma_y, kappa, per_part, limb_scale, predict): torchpose/core/config.py (MotionConfig).
model: gaussian_von_mises
