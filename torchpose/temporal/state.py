"""What the temporal variants carry from one frame to the next: the modes and samples of a frame
(:class:`TemporalState`), their constant-velocity prediction, and the floor of a motion prior."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from torchpose.core.body import PARTS, part_type
from torchpose.core.types import Rects, Track
from torchpose.stage2.detect import Detection

__all__ = ["TemporalState", "floored", "predicted", "state_of"]


@dataclass
class TemporalState:
    """What the next frame's motion prior needs from a frame (batch of 1): its modes (Algorithm 1) and its
    samples' rectangles, presence and log image likelihoods per tree node (Algorithm 2)."""

    modes: Track
    sample_rects: dict[int, Rects]
    sample_present: dict[int, Tensor]
    sample_logw: dict[int, Tensor]
    #: ``(1, 2)`` the torso centre's displacement into this frame (``motion.predict=torso_velocity``), or None.
    velocity: Tensor | None = None


def state_of(det: Detection, tree) -> TemporalState:
    """The :class:`TemporalState` of a one-frame detection: its modes, and its samples per tree node."""
    rects, present, logw = {}, {}, {}
    for j, n in enumerate(tree.nodes):
        idx = det.samples[:, :, j]  # (1, S)
        c = det.candidates[part_type(PARTS[n])]
        g = idx.clamp(min=0)
        r = c.rects
        rects[n] = Rects(
            r.center.gather(1, g[..., None].expand(-1, -1, 2)),
            r.angle.gather(1, g),
            r.length.gather(1, g),
            r.width.gather(1, g),
        )
        present[n] = idx >= 0
        logw[n] = torch.where(idx >= 0, det.unary[n].gather(1, g), torch.full_like(g, -math.inf, dtype=r.angle.dtype))
    return TemporalState(det.track, rects, present, logw)


def predicted(state: TemporalState) -> TemporalState:
    """The previous frame's modes and samples moved by its torso velocity (constant-velocity prediction of
    the whole body; ``motion.predict=torso_velocity``); unchanged when the velocity is unknown (the frame
    before had no torso)."""
    if state.velocity is None:
        return state
    v = state.velocity  # (1, 2)
    m = state.modes
    modes = Track(
        Rects(m.rects.center + v[:, None], m.rects.angle, m.rects.length, m.rects.width), m.score, m.present, m.index
    )
    rects = {n: Rects(r.center + v[:, None], r.angle, r.length, r.width) for n, r in state.sample_rects.items()}
    return TemporalState(modes, rects, state.sample_present, state.sample_logw, state.velocity)


def floored(prior: Tensor, floor: float) -> Tensor:
    """A motion log-prior ``(B, K)`` made robust: shifted so each row's best candidate has 0 (the posterior is
    unchanged by a per-row constant) and clamped below at ``log(floor)``, so a limb that the previous frame
    missed, or that moved faster than the motion model expects, can still be found on image evidence alone
    (with the thesis's rules a limb lost once is suppressed in every later frame). ``floor = 0``: unchanged."""
    prior = torch.nan_to_num(prior, nan=0.0, neginf=-1e4)
    if floor <= 0:
        return prior
    top = prior.amax(dim=1, keepdim=True)
    return (prior - top).clamp_min(math.log(floor))
