# No motion model: log P(x_t | x_{t-1}) = 0 (the temporal variants reduce to the single-frame algorithm).
model: none
