# Two-frame pictorial structure, Algorithm 1 (thesis 5.2.2): the previous frame's modes are observed parents
# (the motion prior at the previous mode).
name: mode_parent
