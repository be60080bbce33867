"""The probabilistic model: per-part colour appearance (IRLS logistic fits, :mod:`~torchpose.model.appearance`),
the foreground probability (:mod:`~torchpose.model.foreground`), kinematic log-potentials
(:mod:`~torchpose.model.potentials`), tree messages, log-partition and sampling as dense log-space products
(:mod:`~torchpose.model.inference`), mean-shift modes (:mod:`~torchpose.model.modes`), the motion models
(:mod:`~torchpose.model.motion`) and learnable versions of the pairwise terms (:mod:`~torchpose.model.learn`).
"""
