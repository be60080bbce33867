# Settings shared by every command (included by the primary configs demo/track/build/evaluate).
defaults:
  - body: default
  - build: default
  - detect: default
  # Temporal pictorial structures (thesis 5.2.2): motion=none|bounded_velocity|gaussian_von_mises,
  # variant=single_frame|mode_parent|sample_marginal.
  - motion: none
  - variant: single_frame
  # preset=default: the cross-validated setting of experiments/tune.py (conf/preset/default.yaml; it picks
  # variant=mode_parent motion=bounded_velocity); preset=hand_set: the group files' values as they are;
  # preset=thesis: the thesis's method and constants (conf/preset/thesis.yaml)
  - preset: default
  - _self_

# auto = cuda when available, else cpu.
device: auto
# Frames are processed in chunks of this many frames (memory does not grow with the video's length).
chunk_size: 16
# Seed of every random choice (candidate sampling, tree sampling).
seed: 0
# glibc only: large freed blocks stay in the process for the next chunk instead of going back to the kernel
# (no page faults on every new array; about 20 % faster on the CPU, peak RSS about 20 % higher). Process-wide,
# applied by the commands and by Tracker: torchpose/runtime.py.
retain_freed_memory: true
# Processing scale: frames are resized so that the person is about this many pixels tall
# (body.person_height is given at this scale). null = process at the input resolution.
processing:
  person_height: 120.0
  # Largest processing frame side; larger inputs are downscaled further (with a notice).
  max_side: 960
  # Input person height in pixels if known (null = estimate from the frame height: input_height * person_fraction).
  input_person_height: null
  person_fraction: 0.45
