"""Training the learned pieces on clips with reference poses: :mod:`torchpose.train.partmaps` (the learned part
maps)."""
