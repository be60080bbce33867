"""The pipeline's Hydra configs (config groups body, build, detect, motion, variant, preset, hydra/launcher).

A package so that other Hydra apps can add ``pkg://torchpose.conf`` to their ``hydra.searchpath``.
"""
