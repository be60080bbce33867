"""Rasterising oriented rectangles: pixel masks and the flanking rectangles of a part.

A pixel belongs to a rectangle when its centre lies inside it (boundary included), with the convention of
:mod:`torchpose.core.types`: pixel ``(row i, column j)`` has its centre at ``(x, y) = (j, i)``. This is the same test as
:meth:`torchpose.core.types.Rects.contains`, evaluated only inside each rectangle's bounding box, so the cost grows with
the rectangles' areas, not with ``N x H x W``.

The flanking rectangles (thesis 4.3.3, Figure 4.19; also the exterior filter of 5.1) are the two rectangles of
the same size and orientation that touch a part along its long sides.

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchpose.core.types import Rects

__all__ = ["rect_masks", "flank_rects"]


def rect_masks(rects: Rects, height: int, width: int) -> Tensor:
    """Boolean masks of the pixels whose centre lies inside each rectangle.

    Args:
        rects: :class:`Rects` of batch shape ``(...)`` (any float dtype, any device).
        height: image height ``H`` in pixels.
        width: image width ``W`` in pixels.

    Returns:
        ``(..., H, W)`` bool on ``rects``' device; ``mask[..., i, j]`` is True when the point ``(x=j, y=i)`` is
        inside the rectangle (``|along| <= length/2`` and ``|across| <= width/2``). Parts of a rectangle outside
        the image are clipped.

    Only each rectangle's bounding box is tested (one batched test over a window the size of the largest box), so
    10 body parts on a 480x640 image cost a few thousand point tests each.

    Example:
        >>> r = Rects(torch.tensor([10.0, 10.0]), torch.tensor(0.0), torch.tensor(4.0), torch.tensor(2.0))
        >>> int(rect_masks(r, 20, 20).sum())  # x in 8..12, y in 9..11
        15
    """
    if not isinstance(rects, Rects):
        raise TypeError(f"rects must be a Rects, got {type(rects).__name__}")
    height, width = int(height), int(width)
    if height <= 0 or width <= 0:
        raise ValueError(f"height and width must be > 0, got {height} x {width}")
    batch = rects.shape
    device = rects.center.device
    flat = Rects(
        rects.center.reshape(-1, 2),
        rects.angle.reshape(-1),
        rects.length.reshape(-1),
        rects.width.reshape(-1),
    )
    n = flat.center.shape[0]
    out = torch.zeros(n, height, width, dtype=torch.bool, device=device)
    if n == 0:
        return out.reshape(*batch, height, width)
    corners = flat.corners()  # (N, 4, 2)
    lo = torch.floor(corners.amin(1))
    hi = torch.ceil(corners.amax(1))
    x0 = lo[:, 0].clamp(0, width).long()
    y0 = lo[:, 1].clamp(0, height).long()
    x1 = hi[:, 0].clamp(-1, width - 1).long()
    y1 = hi[:, 1].clamp(-1, height - 1).long()
    bw = int((x1 - x0 + 1).clamp(min=0).max())
    bh = int((y1 - y0 + 1).clamp(min=0).max())
    if bw == 0 or bh == 0:
        return out.reshape(*batch, height, width)
    xs = x0[:, None] + torch.arange(bw, device=device)  # (N, bw)
    ys = y0[:, None] + torch.arange(bh, device=device)  # (N, bh)
    dt = flat.center.dtype
    rx = xs.to(dt) - flat.center[:, 0:1]  # (N, bw)
    ry = ys.to(dt) - flat.center[:, 1:2]  # (N, bh)
    u = flat.direction  # (N, 2)
    ux, uy = u[:, 0, None, None], u[:, 1, None, None]
    rx, ry = rx[:, None, :], ry[:, :, None]  # (N, 1, bw), (N, bh, 1)
    along = rx * ux + ry * uy  # (N, bh, bw)
    across = rx * -uy + ry * ux
    inside = (along.abs() <= 0.5 * flat.length[:, None, None]) & (across.abs() <= 0.5 * flat.width[:, None, None])
    inside &= (xs <= x1[:, None])[:, None, :] & (ys <= y1[:, None])[:, :, None]
    k, i, j = inside.nonzero(as_tuple=True)
    out[k, ys[k, i], xs[k, j]] = True
    return out.reshape(*batch, height, width)


def flank_rects(rects: Rects) -> Rects:
    """The two flanking rectangles of each rectangle, one on either side across its width.

    Each flank has the rectangle's length, width and angle and is displaced by one ``width`` along the normal
    ``n = (-sin angle, cos angle)``: flank 0 at ``center - width * n`` (the "left" side of
    :meth:`Rects.corners`), flank 1 at ``center + width * n``. The flanks touch the rectangle along its long sides.

    Args:
        rects: :class:`Rects` of batch shape ``(...)``.

    Returns:
        :class:`Rects` of batch shape ``(..., 2)``.

    Example:
        >>> r = Rects(torch.tensor([10.0, 20.0]), torch.tensor(0.0), torch.tensor(8.0), torch.tensor(4.0))
        >>> flank_rects(r).center.tolist()
        [[10.0, 16.0], [10.0, 24.0]]
    """
    if not isinstance(rects, Rects):
        raise TypeError(f"rects must be a Rects, got {type(rects).__name__}")
    u = rects.direction
    n = torch.stack([-u[..., 1], u[..., 0]], dim=-1)
    off = rects.width[..., None] * n  # (..., 2)
    center = torch.stack([rects.center - off, rects.center + off], dim=-2)  # (..., 2, 2)
    rep = lambda t: torch.stack([t, t], dim=-1)  # noqa: E731
    return Rects(center, rep(rects.angle), rep(rects.length), rep(rects.width))
