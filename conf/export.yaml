# torchpose export prediction=PATH format=coco|dlc_csv [output=PATH]: a poses.json in another tool's format.
#   coco:    COCO keypoint results (list of {image_id, category_id, keypoints [x, y, v] x 17, score})
#   dlc_csv: DeepLabCut CSV (scorer / bodyparts / coords header rows; x, y, likelihood per body part)
# See torchpose/export.py for how the puppet's sticks become keypoints.
defaults:
  - _self_

prediction: ???
format: ???
# Output file; null = beside the prediction (poses.json -> poses.coco.json / poses.dlc.csv).
output: null
# COCO: image_id = frame index + image_id_offset; category_id of the person category.
image_id_offset: 0
category_id: 1
# DeepLabCut: the scorer row's value.
scorer: torchpose
hydra:
  job:
    name: export
