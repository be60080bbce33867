"""Stage 1, model building (thesis chapter 4), in the order it runs: the searched frames and the foreground
weighting of their edges (:mod:`~torchpose.stage1.background`), the stylised detector, a strict pictorial
structure on chamfer-matched templates (:mod:`~torchpose.stage1.stylised`), the choice of the (frame, person
height) by the frame score (:mod:`~torchpose.stage1.frames`), and the appearance learned there
(:mod:`~torchpose.stage1.build`: :func:`~torchpose.stage1.build.build_model` -> ``BuildResult``).
"""
