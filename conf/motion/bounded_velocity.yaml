# Bounded velocity (Ramanan et al. 2007; thesis eq. 3.2.5): potential 1 when the part centre moved by at most
# motion.v_max pixels since the previous frame, motion.epsilon outside (unnormalised, as the thesis).
# Its keys (v_max, epsilon, per_part, limb_scale, predict): torchpose/core/config.py (MotionConfig).
model: bounded_velocity
