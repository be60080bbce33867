# Single-frame pictorial structure (thesis 5.2.1): every frame on its own, no motion prior.
name: single_frame
