# Two-frame pictorial structure, Algorithm 2 (thesis 5.2.2): the motion prior is averaged over the previous
# frame's samples, weighted by their image likelihood.
name: sample_marginal
