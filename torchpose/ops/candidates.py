"""Body part candidates from score maps: local maxima, a threshold, and at most N per frame
(thesis 4.1.2, "Finding the body part candidates"), dense (:func:`extract_candidates`) or sparse
(:func:`sparse_candidates`: only the pixels that pass the threshold are visited).

:func:`extract_candidates` takes a **higher-is-better** score map (e.g. ``-chamfer_cost / temperature``, a
log-potential) and the angle map of the best orientation at each pixel, and returns
:class:`torchpose.core.types.Candidates`:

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
import torch.nn.functional as F
from torch import Tensor

from torchpose.core.body import PART_TYPES
from torchpose.core.types import Candidates, Rects

__all__ = [
    "local_maxima",
    "extract_candidates",
    "expand_directions",
    "find_peaks",
    "sparse_candidates",
    "sample_peak_blocks",
    "cat_candidates",
]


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
            nb = s[:, r + dy : r + dy + H, r + dx : r + dx + W]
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


def sparse_candidates(
    score: Tensor,
    angles: Tensor,
    threshold: Tensor,
    lengths: Tensor,
    widths: Tensor,
    max_candidates: int,
    generator: torch.Generator | None = None,
    scale: float = 1.0,
    blocks: int = 1,
    stride: int = 1,
) -> dict[str, Candidates] | list[dict[str, Candidates]]:
    """Candidates of every part type and orientation from scores ``scale * score`` ``(t, P, O, H, W)`` (higher
    is better; ``threshold`` ``(P,)``, or ``(t, P)`` per frame, is in the same units as ``scale * score``).

    A candidate is a local maximum in position (3x3, ties broken in raster order as
    :func:`~torchpose.ops.candidates.local_maxima`) within its orientation's map whose score passes the part's
    ``threshold``; at most ``max_candidates`` per frame and part are drawn with replacement from
    ``exp(score)`` (duplicates removed) as :func:`~torchpose.ops.candidates.extract_candidates` does. Only the
    pixels that pass the threshold (a few percent) are visited, so the cost grows with the number of
    plausible placements, not with ``P x O x H x W``.

    ``scale`` (non-zero) lets a caller pass costs as they are (``score = cost``, ``scale = -1 / k``) instead of a
    negated copy of the whole array: only the visited pixels are scaled. ``blocks``: ``P = blocks x 6`` (e.g. the
    part types of several person heights, one contiguous array): the peak search is one pass, and each block is
    sampled as a separate call on it would be (same random stream), giving one dict per block. ``stride``: the
    scores are sampled every ``stride`` pixels (``score[..., y, x]`` is at image pixel ``(stride x, stride y)``),
    so the candidates' centres are in image pixels.

    Returns:
        ``{part_type: Candidates (t, K)}`` with both directions of every rectangle (``K`` = twice the count), or a
        list of ``blocks`` such dicts when ``blocks > 1``.
    """
    t, P, O, H, W = score.shape
    n = len(PART_TYPES)
    if int(blocks) < 1 or P != int(blocks) * n:
        raise ValueError(f"sparse_candidates: score must have blocks x {n} = {int(blocks) * n} parts, got {P}")
    out = sample_peak_blocks(
        find_peaks(score, threshold, scale),
        int(blocks),
        (t, O, H, W),
        angles,
        lengths,
        widths,
        max_candidates,
        generator,
        score.dtype,
        stride,
    )
    return out if blocks > 1 else out[0]


def sample_peak_blocks(
    peaks, blocks: int, shape, angles, lengths, widths, max_candidates, generator, dtype, stride: int = 1
) -> list[dict[str, Candidates]]:
    """:func:`find_peaks`'s ``(frame, part, orientation, y, x, score)`` over ``blocks x 6`` parts -> one dict of
    sampled candidates per block, each sampled as a call on that block alone would be (same random stream).
    ``shape`` = ``(t, O, H, W)``; ``lengths``, ``widths`` ``(blocks x 6,)``."""
    ti, pi, oi, yi, xi, s = peaks
    t, O, H, W = shape
    n = len(PART_TYPES)
    out = []
    for bi in range(blocks):
        m = (pi // n) == bi if blocks > 1 else slice(None)
        out.append(
            _sample_peaks(
                ti[m],
                pi[m] - bi * n,
                oi[m],
                yi[m],
                xi[m],
                s[m],
                (t, n, O, H, W),
                angles,
                lengths[bi * n : (bi + 1) * n],
                widths[bi * n : (bi + 1) * n],
                max_candidates,
                generator,
                dtype,
                stride,
            )
        )
    return out


def find_peaks(score: Tensor, threshold: Tensor, scale: float = 1.0) -> tuple[Tensor, ...]:
    """The local maxima of :func:`sparse_candidates` in ``scale * score`` ``(t, P, O, H, W)`` that pass
    ``threshold`` ``(P,)`` (or ``(t, P)``: one per frame and part): ``(frame, part, orientation, y, x, scale *
    score)`` index and value tensors, in the flat order of ``score``.

    ``score`` may be a view with gaps between its rows and planes (e.g. the crop of a padded FFT output,
    :meth:`~torchpose.ops.chamfer.ChamferMatcher.orientation_costs`): it is read in place, never copied; other
    layouts are made contiguous first."""
    t, P, O, H, W = score.shape
    scale = float(scale)
    if scale == 0 or not math.isfinite(scale):
        raise ValueError(f"find_peaks: scale must be finite and non-zero, got {scale}")
    # scale * v >= thr  <=>  v >= thr / scale (scale > 0), v <= thr / scale (scale < 0); s below is in score units
    thr_raw = threshold.to(score) / scale
    per_frame = thr_raw.dim() == 2  # (t, P): a threshold per frame and part
    if score.numel() == 0:
        z = torch.zeros(0, dtype=torch.long, device=score.device)
        return z, z, z, z, z, score.new_zeros(0)
    st = _row_major_strides(score)
    if st is None:
        score = score.contiguous()
        st = _row_major_strides(score)
    span = 1 + sum((n - 1) * k for n, k in zip(score.shape, st))
    flat = score.as_strided((span,), (1,), score.storage_offset())  # the storage under score, gaps included
    # Rows first: only the image rows whose best value passes the threshold are compared pixel by pixel
    # (a row reduction reads the array once, 4x faster than the broadcast compare; on stage-2 potentials
    # about 1 row in 8 passes). Rows holding a NaN are kept, so a NaN is compared as in the full scan.
    best = score.amax(-1) if scale > 0 else score.amin(-1)  # (t, P, O, H)
    row_thr = thr_raw.view(t, P, 1, 1) if per_frame else thr_raw.view(1, P, 1, 1)
    keep = (best >= row_thr) if scale > 0 else (best <= row_thr)
    r = (keep | best.isnan()).nonzero()  # (rows, 4), in flat order
    roff = (r * torch.tensor(st[:4], device=r.device)).sum(
        1
    )  # storage offset of each kept row (no integer matmul on CUDA)
    # the row offsets are multiples of st[3] (the outer strides are), so the kept rows are copied whole
    rows = score.as_strided(((span + st[3] - 1) // st[3], W), (st[3], 1), score.storage_offset())
    sel = rows.index_select(0, roff // st[3])  # (rows, W)
    rt = thr_raw[r[:, 0], r[:, 1], None] if per_frame else thr_raw[r[:, 1], None]
    ok = (sel >= rt) if scale > 0 else (sel <= rt)
    ri, xs = ok.nonzero(as_tuple=True)
    lin = roff[ri] + xs  # storage offsets, increasing in the flat order of score
    s = flat[lin] * scale
    yi = (lin % st[2]) // st[3]
    xi = lin % st[3]
    # The 8 neighbours in two rounds (left/right/up/down, then the diagonals), dropping the pixels that
    # fail after each round: most threshold-passing pixels lose to a horizontal or vertical neighbour, so
    # the diagonals are read for a fraction of them (same peaks; 1.4x faster on stage-1 costs).
    last = span - 1
    for offsets in (((0, -1), (0, 1), (-1, 0), (1, 0)), ((-1, -1), (-1, 1), (1, -1), (1, 1))):
        peak = torch.ones_like(s, dtype=torch.bool)
        for dy, dx in offsets:
            inside = ((yi + dy) >= 0) & ((yi + dy) < H) & ((xi + dx) >= 0) & ((xi + dx) < W)
            ns = flat[(lin + (dy * st[3] + dx)).clamp_(0, last)] * scale
            better = (s > ns) if (dy < 0 or (dy == 0 and dx < 0)) else (s >= ns)
            peak &= better | ~inside
        keep = peak.nonzero().squeeze(1)
        lin, s, yi, xi = lin[keep], s[keep], yi[keep], xi[keep]
    oi = (lin % st[1]) // st[2]
    pi = (lin % st[0]) // st[1]
    return lin // st[0], pi, oi, yi, xi, s


def _row_major_strides(x: Tensor) -> list[int] | None:
    """Strides of ``x`` ``(t, P, O, H, W)`` as a row-major layout with gaps, so that index ``i`` of a storage
    offset ``lin`` is ``(lin % st[i - 1]) // st[i]``: unit stride along ``W``, each non-singleton dim's stride a
    multiple of the next one's and at least its extent; singleton dims take the stride of the next dim out
    (index always 0; the outermost one a stride beyond the storage). None if ``x`` is not such a layout."""
    size, st = list(x.shape), list(x.stride())
    if size[-1] > 1 and st[-1] != 1:
        return None
    span = 1 + sum((n - 1) * k for n, k in zip(size, st))
    inner = [i for i in range(5) if size[i] > 1]
    for a, b in zip(inner, inner[1:]):
        if st[a] % st[b] or st[a] < size[b] * st[b]:
            return None
    out = [1] * 5
    for i in range(5):
        if size[i] > 1:
            out[i] = st[i]
        else:
            out[i] = out[i - 1] if i else span
    out[4] = 1
    return out


def _sample_peaks(
    ti, pi, oi, yi, xi, s, shape, angles, lengths, widths, max_candidates, generator, dtype, stride: int = 1
) -> dict[str, Candidates]:
    """The peaks of one block (frame ``ti``, part ``pi`` < 6, orientation, y, x, score ``s``, on a grid of
    ``stride`` pixels) -> sampled candidates, centres ``stride x (x, y)``."""
    t, P, O, H, W = shape
    device = s.device
    # pad the peaks of each (frame, part) group into one row, then sample rows as extract_candidates does
    g = ti * P + pi
    G = t * P
    order = torch.argsort(g, stable=True)
    g, ti, pi, oi, yi, xi, s = g[order], ti[order], pi[order], oi[order], yi[order], xi[order], s[order]
    counts = torch.bincount(g, minlength=G)
    M = max(int(counts.max()) if counts.numel() else 0, 1)
    start = torch.cumsum(counts, 0) - counts
    pos = torch.arange(g.numel(), device=device) - start[g]
    rows = torch.full((G, M), -math.inf, dtype=dtype, device=device)
    rows[g, pos] = s
    lin = torch.zeros((G, M), dtype=torch.long, device=device)
    lin[g, pos] = (oi * H + yi) * W + xi
    c = extract_candidates(
        rows[:, None, :],
        torch.zeros_like(rows)[:, None, :],
        1.0,
        1.0,
        max_candidates=max_candidates,
        sample=True,
        generator=generator,
        radius=0,
        trim=False,
    )
    K = c.shape[1]
    j = c.rects.center[..., 0].long().clamp(0, M - 1)  # position within the row
    li = lin.gather(1, j)
    o = li // (H * W)
    y = (li // W) % H
    x = li % W
    ang = angles.to(device=device, dtype=dtype)[o]
    valid = c.valid.reshape(t, P, K)
    out = {}
    z = torch.zeros((), dtype=dtype, device=device)
    for n, tname in enumerate(PART_TYPES):
        sl = slice(n, None, P)
        v = valid[:, n]
        centre = torch.stack([x[sl], y[sl]], -1).to(dtype)
        if stride != 1:
            centre = centre * stride
        centre = torch.where(v[..., None], centre, z)
        rects = Rects(
            centre,
            torch.where(v, ang[sl], z),
            torch.where(v, lengths[n].to(dtype), z),
            torch.where(v, widths[n].to(dtype), z),
        )
        kk = max(int(v.sum(1).max()) if v.numel() else 0, 1)
        cand = Candidates(rects[:, :kk], c.logscore[sl][:, :kk], v[:, :kk])
        out[tname] = expand_directions(cand)
    return out


def cat_candidates(items: list[Candidates]) -> Candidates:
    """Concatenate per-chunk candidates over frames, padding ``K`` to the largest."""
    K = max(c.shape[1] for c in items)
    padded = []
    for c in items:
        p = K - c.shape[1]
        if p:
            r = c.rects
            pad2 = lambda x, v=0.0: F.pad(x, (0, p), value=v)
            c = Candidates(
                Rects(F.pad(r.center, (0, 0, 0, p)), pad2(r.angle), pad2(r.length), pad2(r.width)),
                pad2(c.logscore, -math.inf),
                F.pad(c.valid, (0, p), value=False),
            )
        padded.append(c)
    return Candidates(
        Rects.cat([c.rects for c in padded], 0),
        torch.cat([c.logscore for c in padded]),
        torch.cat([c.valid for c in padded]),
    )
