"""Scoring and test material: PCP and PCK against ground truth (:mod:`~torchpose.eval.metrics`), the loaders of
references and datasets into sticks (:mod:`~torchpose.eval.datasets`), and synthetic clips of a puppet with its
exact truth (:mod:`~torchpose.eval.synth`).
"""
