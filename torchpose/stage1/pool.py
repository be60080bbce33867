"""Appearance pooled over several stylised detections of the person (beyond the thesis, which learns from one
frame): the chosen detection and the best-scoring others at its height that its colour models recognise
(``build.pool``).

A detection ``j`` *agrees* with the chosen one when the chosen detection's colour models give ``j``'s part pixels a
mean probability of their own part type of at least ``build.pool.agree`` (:func:`agreement`): a detection of
another person, or of clutter, has parts whose colours the models do not call theirs. Of a member, only the parts
that agree on their own (:func:`part_agreement`) teach their type; its other parts count as absent. The members'
pixels are learned together (:func:`~torchpose.model.appearance.fit_appearance_pooled`), each frame weighted by
its frame score (``1 -`` the misclassified fraction, thesis 4.3.3).
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchpose.core.types import Pose
from torchpose.model.appearance import PART_TYPE_INDEX, AppearanceModel, part_probability_maps
from torchpose.ops.raster import rect_masks

__all__ = ["agreement", "part_agreement", "pool_candidates"]


def part_agreement(frame: Tensor, pose: Pose, model: AppearanceModel) -> Tensor:
    """``(10,)`` for each present part of ``pose`` with pixels in ``frame`` ``(3, H, W)``, the mean probability of
    its own type under ``model`` over its pixels; NaN for the others."""
    _, H, W = frame.shape
    prob = part_probability_maps(frame[None], model)[0]  # (6, H, W)
    masks = rect_masks(pose.rects.to(device=frame.device, dtype=frame.dtype), H, W)
    masks = masks & pose.present.to(frame.device)[:, None, None]  # (10, H, W)
    own = prob[list(PART_TYPE_INDEX)]  # (10, H, W)
    n = masks.flatten(1).sum(1)
    s = (own * masks).flatten(1).sum(1)
    return torch.where(n > 0, s / n.clamp_min(1), torch.full_like(s, float("nan")))


def agreement(frame: Tensor, pose: Pose, model: AppearanceModel) -> float:
    """The mean of :func:`part_agreement` over the parts that have one; 0 when none has."""
    a = part_agreement(frame, pose, model)
    ok = ~torch.isnan(a)
    return float(a[ok].mean()) if bool(ok.any()) else 0.0


def pool_candidates(rows: list[dict], chosen: dict, key: str) -> list[dict]:
    """The frame-score rows that may join the chosen detection's pool: found, at its person height, from another
    frame, best frame score (``key``, lower is better) first."""
    same = [
        r
        for r in rows
        if r["found"] and r["person_height"] == chosen["person_height"] and r["index"] != chosen["index"]
    ]
    return sorted(same, key=lambda r: (r[key], r["index"]))
