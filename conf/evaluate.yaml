# torchpose evaluate prediction=PATH truth=PATH: per-part PCP of a poses.json against a truth file
# (a poses.json with _left/_right limbs, or a MediaPipe reference file of ../shared/data/reference).
defaults:
  - _self_

prediction: ???
truth: ???
output_dir: ${hydra:runtime.output_dir}
# PCP threshold (fraction of the reference stick length).
pcp_threshold: 0.5
hydra:
  job:
    name: evaluate
