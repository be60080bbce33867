"""Benchmarks: torchpose against a straightforward OpenCV/numpy implementation of the same maths.

* :mod:`torchpose.bench.baseline` -- the reference implementation of the three hot stages (chamfer cost maps,
  stage-2 part log-potentials, tree messages), one ``cv2`` call / numpy loop at a time;
* :mod:`torchpose.bench.run` -- ``torchpose bench``: times model building, detection and the whole track on
  synthetic clips of several sizes, for torchpose and for the baseline.
"""
