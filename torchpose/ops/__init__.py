"""Batched tensor primitives that know nothing of the stages: FFT filter banks and strided correlation
(:mod:`~torchpose.ops.conv`), rotated rectangle templates (:mod:`~torchpose.ops.templates`, kornia), rasterised
rectangles and flanks (:mod:`~torchpose.ops.raster`), oriented edges (:mod:`~torchpose.ops.edges`), distance
transforms and chamfer costs (:mod:`~torchpose.ops.chamfer`), and peak finding into part candidates
(:mod:`~torchpose.ops.candidates`). Every op runs over all orientations and frames at once, on the CPU or CUDA.
"""
