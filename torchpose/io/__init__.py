"""Input and output: videos and frame folders in, overlays out (:mod:`~torchpose.io.video`), ``poses.json``
(:mod:`~torchpose.io.poses`), other tools' formats (:mod:`~torchpose.io.export`: COCO results, DeepLabCut CSV),
and atomic writes (:mod:`~torchpose.io.atomic`).
"""
