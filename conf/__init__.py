"""The pipeline's Hydra configs: one primary config per command, and the config groups motion, variant, preset
and hydra/launcher. Every key and its default is in :mod:`torchpose.core.config`, whose command configs are
stored in Hydra's ConfigStore on import of this package (``<command>_schema``, the first entry of each primary
config's defaults list).

A package so that other Hydra apps can add ``pkg://torchpose.conf`` to their ``hydra.searchpath``.
"""

from torchpose.core.config import register

register()
