# torchpose export prediction=PATH format=coco|dlc_csv [output=PATH]: a poses.json in another tool's format.
# Keys and defaults: torchpose/core/config.py (ExportConfig).
defaults:
  - export_schema
  - _self_

hydra:
  job:
    name: export
