# torchpose bench [sizes=...] [frames=N] [repeats=N] [device=cpu|cuda] [output=PATH.json]: the tracker's speed
# against a straightforward OpenCV/numpy baseline of its hot stages (torchpose/bench/run.py).
# Keys and defaults: torchpose/core/config.py (BenchConfig).
defaults:
  - bench_schema
  - common
  - _self_

hydra:
  job:
    name: bench
