"""Body part candidates from score maps: local maxima, a threshold, and at most N per frame
(thesis 4.1.2, "Finding the body part candidates").

:func:`extract_candidates` takes a **higher-is-better** score map (e.g. ``-chamfer_cost / temperature``, a
log-potential) and the angle map of the best orientation at each pixel, and returns
:class:`torchpose.types.Candidates`:

1. non-maximum suppression: keep the local maxima of the score in a ``(2 r + 1)^2`` window
   (:func:`local_maxima`);
2. the threshold: keep maxima with ``score >= threshold`` (the caller passes the per-class threshold: torso,
   arms, legs);
3. at most ``max_candidates`` per frame: frames with no more maxima keep all of them; otherwise
   ``sample=True`` draws ``max_candidates`` times **with replacement** from the discrete distribution
   ``p ~ exp(score)`` over the surviving maxima (the sampling of the thesis, by inverse CDF) and keeps each
   drawn location once (duplicates removed, so fewer than ``max_candidates`` may remain), or
   ``sample=False`` keeps the ``max_candidates`` best.

Candidates are sorted by score (best first) within each frame; frames with fewer candidates are padded with
``valid = False`` and ``logscore = -inf`` (and zero rectangles). The candidate dimension ``K`` is the largest
count over the frames (``trim=True``) or ``max_candidates``.

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .types import Candidates, Rects

__all__ = ["local_maxima", "extract_candidates", "expand_directions"]


def local_maxima(score: Tensor, radius: int = 1) -> Tensor:
    """Local maxima of ``score`` ``(..., H, W)`` in a ``(2 radius + 1)^2`` window, by shifted ``torch.maximum``.

    A pixel is a maximum when it is ``>`` every window neighbour that comes before it in raster order and
    ``>=`` every later one, so a plateau yields (typically) one maximum, its first pixel in raster order.
    Pixels off the image count as ``-inf``; non-finite scores (``-inf``, NaN) are never maxima.

    Returns:
        ``(..., H, W)`` bool.

    Example:
        >>> s = torch.tensor([[0., 1., 0.], [0., 0., 0.], [2., 2., 0.]])
        >>> local_maxima(s).int().tolist()
        [[0, 1, 0], [0, 0, 0], [1, 0, 0]]
    """
    if score.dim() < 2:
        raise ValueError(f"local_maxima: need (..., H, W), got {tuple(score.shape)}")
    r = int(radius)
    if r < 1:
        raise ValueError(f"local_maxima: radius must be >= 1, got {radius}")
    H, W = score.shape[-2:]
    s = torch.nn.functional.pad(score.reshape(-1, 1, H, W), (r, r, r, r), value=-math.inf)[:, 0]
    before = torch.full_like(score.reshape(-1, H, W), -math.inf)
    after = before.clone()
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dy == 0 and dx == 0:
                continue
            nb = s[:, r + dy:r + dy + H, r + dx:r + dx + W]
            if dy < 0 or (dy == 0 and dx < 0):
                torch.maximum(before, nb, out=before)
            else:
                torch.maximum(after, nb, out=after)
    x = score.reshape(-1, H, W)
    peak = (x > before) & (x >= after) & torch.isfinite(x)
    return peak.reshape(score.shape)


def extract_candidates(
    score: Tensor,
    angle: Tensor,
    length: float | Tensor,
    width: float | Tensor,
    threshold: float = -math.inf,
    max_candidates: int = 1000,
    sample: bool = True,
    generator: torch.Generator | None = None,
    radius: int = 1,
    trim: bool = True,
) -> Candidates:
    """Candidates of one part from its score map (see the module docstring).

    Args:
        score: ``(T, H, W)`` higher-is-better (a log-potential: sampling uses ``p ~ exp(score)``).
        angle: ``(T, H, W)`` radians, the rectangle angle at each pixel (e.g. ``ChamferResult.angle[:, n]``).
        length, width: the part's size in pixels (scalars or broadcastable to ``(T, K)``).
        threshold: minimum score of a candidate.
        max_candidates: ``N``, at most this many per frame.
        sample: draw ``N`` with replacement from ``exp(score)`` when a frame has more than ``N`` maxima
            (duplicates removed), else the top ``N``.
        generator: random generator of the sampling (deterministic with a seeded one), on the score's device.
        radius: local-maximum window radius (0 disables non-maximum suppression).
        trim: ``K`` = the largest per-frame count (``True``) or exactly ``max_candidates``.

    Returns:
        :class:`Candidates` ``(T, K)``; ``rects.center`` are pixel coordinates ``(x, y)``.

    Example:
        >>> s = torch.full((1, 5, 5), -10.0); s[0, 1, 3] = -1.0; s[0, 3, 1] = -2.0
        >>> c = extract_candidates(s, torch.zeros(1, 5, 5), 10.0, 4.0, threshold=-5.0, sample=False)
        >>> c.rects.center[0].tolist(), c.logscore[0].tolist()
        ([[3.0, 1.0], [1.0, 3.0]], [-1.0, -2.0])
    """
    if score.dim() != 3:
        raise ValueError(f"extract_candidates: score must be (T, H, W), got {tuple(score.shape)}")
    if angle.shape != score.shape:
        raise ValueError(f"extract_candidates: angle must match score {tuple(score.shape)}, got {tuple(angle.shape)}")
    if not score.is_floating_point():
        raise TypeError(f"extract_candidates: score must be floating point, got {score.dtype}")
    N = int(max_candidates)
    if N < 1:
        raise ValueError(f"extract_candidates: max_candidates must be >= 1, got {max_candidates}")
    T, H, W = score.shape
    HW = H * W
    N = min(N, HW)
    keep = local_maxima(score, radius) if int(radius) > 0 else torch.isfinite(score)
    keep &= score >= threshold
    masked = torch.where(keep, score, torch.full_like(score, -math.inf)).reshape(T, HW)
    count = keep.reshape(T, HW).sum(dim=1)  # (T,)

    top_val, top_idx = masked.topk(N, dim=1)  # sorted, best first; -inf where fewer than N
    idx, val = top_idx, top_val
    if sample and bool((count > N).any()):
        # Inverse-CDF sampling with replacement (torch.multinomial is slow on CPU), float64 CDF.
        m = masked.amax(dim=1, keepdim=True)
        m = torch.where(torch.isfinite(m), m, torch.zeros_like(m))
        w = torch.exp((masked - m).double())  # 0 off the maxima
        cdf = w.cumsum(dim=1)
        u = torch.rand(T, N, generator=generator, dtype=torch.float64, device=score.device) * cdf[:, -1:]
        draw = torch.searchsorted(cdf, u, right=True).clamp_(max=HW - 1)
        # Remove duplicates: sort the draws, keep the first of each run.
        draw, _ = draw.sort(dim=1)
        dup = torch.zeros_like(draw, dtype=torch.bool)
        dup[:, 1:] = draw[:, 1:] == draw[:, :-1]
        sval = masked.gather(1, draw)
        sval = torch.where(dup, torch.full_like(sval, -math.inf), sval)
        sval, order = sval.sort(dim=1, descending=True)
        sidx = draw.gather(1, order)
        over = (count > N)[:, None]
        idx = torch.where(over, sidx, top_idx)
        val = torch.where(over, sval, top_val)
    valid = torch.isfinite(val)
    K = N
    if trim:
        K = int(valid.sum(dim=1).max()) if T > 0 else 0
        idx, val, valid = idx[:, :K], val[:, :K], valid[:, :K]
    ys = torch.div(idx, W, rounding_mode="floor")
    xs = idx - ys * W
    dtype = score.dtype
    centre = torch.stack([xs, ys], dim=-1).to(dtype)
    ang = angle.reshape(T, HW).gather(1, idx).to(dtype)
    zero = torch.zeros((), dtype=dtype, device=score.device)
    centre = torch.where(valid[..., None], centre, zero)
    ang = torch.where(valid, ang, zero)
    L = torch.as_tensor(length, dtype=dtype, device=score.device).expand(T, K)
    Wd = torch.as_tensor(width, dtype=dtype, device=score.device).expand(T, K)
    L, Wd = torch.where(valid, L, zero), torch.where(valid, Wd, zero)
    logscore = torch.where(valid, val, torch.full_like(val, -math.inf))
    return Candidates(rects=Rects(center=centre, angle=ang, length=L, width=Wd), logscore=logscore, valid=valid)


def expand_directions(cands: Candidates) -> Candidates:
    """Double ``K``: each candidate and the same rectangle with ``angle + pi`` (proximal and distal ends swapped).

    Chamfer costs are symmetric under a half turn; tree inference, where the direction from the parent joint
    matters, needs both. Returns ``(T, 2 K)``: the first ``K`` are the input, the next ``K`` the reversed ones
    (angles wrapped to ``[-pi, pi)``), with the same ``logscore`` and ``valid``.
    """
    r = cands.rects
    flipped = torch.remainder(r.angle + 2 * math.pi, 2 * math.pi) - math.pi  # angle + pi, wrapped
    rev = Rects(center=r.center, angle=flipped, length=r.length, width=r.width)
    return Candidates(
        rects=Rects.cat([r, rev], dim=1),
        logscore=torch.cat([cands.logscore, cands.logscore], dim=1),
        valid=torch.cat([cands.valid, cands.valid], dim=1),
    )
