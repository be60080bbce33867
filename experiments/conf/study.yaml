# experiments/study.py: the thesis's Tables 6.1 and 6.2 as Hydra sweeps. Pick the table with study=...:
#   python -m experiments.study --multirun study=table6_1
#   python -m experiments.study --multirun study=table6_2
# study_schema (experiments.study.StudyConfig) holds the keys and defaults: torchpose's pipeline sections (body,
# build, detect, ...; torchpose/core/config.py) and the study's own (clip, reference, results_dir). The group
# options of torchpose's conf/ (pkg://torchpose.conf) come with `common`; every value can be overridden as usual,
# e.g. detect.k=0.3, build.edges.threshold=0.1, clip=sports2d_run.mp4 or results_dir=/tmp/tables.
defaults:
  - study_schema
  - common
  - study: ???
  - override hydra/launcher: joblib
  - _self_

hydra:
  searchpath:
    - pkg://torchpose.conf
  callbacks:
    aggregate:
      _target_: experiments.study.Aggregate
  launcher:
    n_jobs: 2
  sweep:
    dir: multirun/${study.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: ${study.name}
    chdir: false
