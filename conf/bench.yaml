# torchpose bench [sizes=...] [frames=N] [repeats=N] [device=cpu|cuda] [output=PATH.json]: speed of the tracker
# against a straightforward OpenCV/numpy baseline of its hot stages, on synthetic clips (torchpose/bench/run.py).
defaults:
  - common
  - _self_

# Frame sizes [height, width]; the person is person_fraction x height tall (120 px at 240 rows) and frames are
# processed at their input size (processing scale 1.0).
sizes: [[240, 320], [480, 640]]
# Clip length: 250 frames = 10 s at 25 fps, so that model building (build.max_frames = 48 searched frames) is
# amortised over the clip as on a real video; frames=16 is the worst case (every frame searched).
frames: 250
# Medians over this many repeats of every timing (each timing is already a mean over the clip's frames;
# repeats=3 takes three times as long: about 45 min on a 2-core CPU).
repeats: 1
person_fraction: 0.5
# ... but at least this tall (px): model building finds no stylised pose in a 30 px person (60x80 frames).
min_person_height: 48.0
# One untimed short run before the first size (imports, FFT plans, caches).
warmup: true
# Also time the baseline's hot stages (false: torchpose only).
baseline: true
# torch and OpenCV threads (null = their defaults); 1 is steadier on a CPU shared with other jobs.
threads: null
# Write the rows as JSON here as well (null = print only).
output: null
hydra:
  job:
    name: bench
