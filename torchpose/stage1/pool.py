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
from torchpose.model.appearance import PART_TYPE_INDEX, AppearanceModel, colour_features
from torchpose.ops.raster import rect_masks

__all__ = ["PartPixels", "agreement", "part_agreement", "part_pixels"]


class PartPixels:
    """The colour features of each present part's pixels of one pose in one frame, gathered once so that
    :func:`part_agreement` under many models costs one small matrix product each.

    Attributes:
        space: the colour space of the features.
        features: ``(N, F)`` :func:`~torchpose.model.appearance.colour_features` of every part pixel (a pixel of two
            parts counts for both).
        part: ``(N,)`` int64 which part (``PARTS`` order) each row belongs to.
    """

    def __init__(self, features: Tensor, part: Tensor, space: str):
        self.features, self.part, self.space = features, part, space


def part_pixels(frame: Tensor, pose: Pose, space: str) -> PartPixels:
    """:class:`PartPixels` of ``pose`` in ``frame`` ``(3, H, W)`` (colour ``space``: the models' own)."""
    _, H, W = frame.shape
    masks = rect_masks(pose.rects.to(device=frame.device, dtype=frame.dtype), H, W)
    masks = masks & pose.present.to(frame.device)[:, None, None]  # (10, H, W)
    part, y, x = masks.nonzero(as_tuple=True)
    return PartPixels(colour_features(frame[:, y, x].T, space), part, space)


def part_agreement(frame: Tensor | PartPixels, pose: Pose | None, model: AppearanceModel) -> Tensor:
    """``(10,)`` for each present part of ``pose`` with pixels in ``frame`` ``(3, H, W)`` (or the
    :class:`PartPixels` gathered from them, ``pose`` then unused), the mean probability of its own type under
    ``model`` over its pixels; NaN for the others."""
    px = frame if isinstance(frame, PartPixels) else part_pixels(frame, pose, model.space)
    if px.space != model.space:
        raise ValueError(f"part pixels in {px.space!r}, model in {model.space!r}")
    X = px.features
    w = model.weights.to(device=X.device, dtype=X.dtype)  # (6, F)
    own = w[torch.as_tensor(PART_TYPE_INDEX, device=X.device)[px.part]]  # (N, F)
    prob = torch.sigmoid((X * own).sum(1))
    n = torch.zeros(10, dtype=X.dtype, device=X.device).index_add_(0, px.part, torch.ones_like(prob))
    s = torch.zeros_like(n).index_add_(0, px.part, prob)
    return torch.where(n > 0, s / n.clamp_min(1), torch.full_like(s, float("nan")))


def agreement(frame: Tensor, pose: Pose, model: AppearanceModel) -> float:
    """The mean of :func:`part_agreement` over the parts that have one; 0 when none has."""
    a = part_agreement(frame, pose, model)
    ok = ~torch.isnan(a)
    return float(a[ok].mean()) if bool(ok.any()) else 0.0
