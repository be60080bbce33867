# experiments/study.py: the thesis's Tables 6.1 and 6.2 as Hydra sweeps. Pick the table with study=...:
#   python experiments/study.py --multirun study=table6_1
#   python experiments/study.py --multirun study=table6_2
# The pipeline's config (body, build, detect, ...) composes from torchpose's own conf/ (pkg://torchpose.conf);
# every value can be overridden as usual, e.g. detect.k=0.3 or build.edges.threshold=0.1.
defaults:
  - common
  - study: ???
  - override hydra/launcher: joblib
  - _self_

# A clip of ../shared/data/clips, synthetic:<motion>, or a path to a video / frames folder (then reference=PATH
# of its MediaPipe reference or truth json, unless it lies in ../shared/data).
clip: sports2d_walk_wall.mp4
reference: null
# Where the aggregate tables and plots go (null = experiments/results).
results_dir: null

hydra:
  searchpath:
    - pkg://torchpose.conf
  callbacks:
    aggregate:
      _target_: study.Aggregate
  launcher:
    n_jobs: 2
  sweep:
    dir: multirun/${study.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: ${study.name}
    chdir: false
