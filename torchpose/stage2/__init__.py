"""Stage 2, detection (thesis 5.1-5.3): colour part filters over all orientations
(:mod:`~torchpose.stage2.filters`), then per frame the single-arm single-leg pictorial structure, its posterior
samples and their mean-shift modes (:mod:`~torchpose.stage2.detect`: :class:`~torchpose.stage2.detect.Detector`
-> ``Detection``).
"""
