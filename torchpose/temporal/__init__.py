"""Inference across frames (thesis 5.2.2): the motion priors of the two-frame pictorial structures
(:mod:`~torchpose.temporal.priors`: Algorithm 1, the previous modes as parents; Algorithm 2, the motion prior
averaged over the previous samples) and stage 2 run frame by frame with them
(:mod:`~torchpose.temporal.sequential`).
"""
