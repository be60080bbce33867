"""Modes of the sampled part placements: flat-kernel mean shift, first and second modes (thesis 5.3, 5.3.1).

The samples of a part drawn from the tree posterior (:func:`torchpose.model.inference.sample_tree`) form an empirical
density; each detected part is a mode of it (Ramanan et al. 2007, following Comaniciu & Meer 2002).

**Feature space.** A sampled rectangle is the 4-vector of its two axis ends ``(x0, y0, x1, y1)``: the proximal
end (at the parent joint, ``Rects.ends()[..., 0, :]``) first, then the distal end. The order of the ends is
part of the feature, so a limb and the same limb pointing the other way are ``2 * length`` apart, not
equal: orientation is kept without any angle wrap-around, and the Euclidean metric on end points weighs
position and orientation in pixels. (Head candidates with the single orientation 0, thesis 5.1, simply
all share one direction.)

**Kernel.** The profile ``g`` of thesis eq. 5.3.7 is uniform: every sample within Euclidean distance ``h`` (the
bandwidth, the torso length in the thesis) of the window centre counts fully, others not at all, and the
window moves to the (count-weighted) mean of the samples inside it until it moves by at most ``tol``.
With a flat kernel the window set stops changing after finitely many steps, so the iteration terminates
exactly. A window containing no sample (possible only for an explicit start far from the data) stays put.

**Efficiency.** Posterior samples repeat a few candidates many times (1000 samples typically hit a few
dozen distinct candidates), so :func:`find_modes` runs mean shift on the *distinct* sampled rectangles
weighted by how often each was drawn, which gives exactly the windows and means of the dense problem
(``K`` distinct points instead of ``S`` samples: ``(B, K, K)`` distances per iteration instead of
``(B, S, S)``). Start points are the distinct samples themselves (which, like the thesis's tessellation of the
feature space by windows, reach every mode of the sample set).

**First and second modes** (thesis 5.3): the first mode of a part is the converged window with the largest
kernel mass (number of samples within ``h`` of it). For arms and legs the second limb is the highest-mass
mode of the samples that do *not* belong to the first mode, i.e. that lie farther than ``h`` from it; it is
accepted when "a certain fraction of the total number of samples lay next to this second mode": its
support, the number of those remaining samples within ``h`` of it divided by the total number of samples,
must reach ``second_mode_fraction`` (one threshold for arms and one for legs in the thesis, 6.x parameter
lists).

**Temporal smoothing** (thesis 5.2.1, after Ramanan et al.): the samples of the previous, current and next
frames are pooled before mode finding (:func:`pool_samples`, :func:`pool_neighbours`, or ``pool=True`` in
:func:`modes_from_samples`).

Numerics: squared distances are expanded as ``|y|^2 + |x|^2 - 2 y.x`` on coordinates centred on each row's
mean (float32 keeps ~1e-2 px^2 accuracy at image scale, against ``h^2 ~ 10^3``); nothing here is
differentiable (it runs under ``torch.no_grad``).

Cost: posteriors are peaked, so 1000 samples of a part hold a few dozen to a few hundred distinct placements,
and mean shift runs over the distinct ones, weighted by their counts (``ids``), not over every sample; a flat
posterior (most samples distinct) is the worst case, no better than the dense problem.

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    D. Comaniciu, P. Meer. Mean Shift: A Robust Approach Toward Feature Space Analysis. PAMI 24(5), 2002.
    P. F. Felzenszwalb, D. P. Huttenlocher. Pictorial Structures for Object Recognition. IJCV 61(1), 2005.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import torch
from torch import Tensor

from torchpose.core.body import PART_CLASS, PARTNER, PARTS, Tree, part_type
from torchpose.core.config import DetectConfig
from torchpose.core.types import Rects, Track

__all__ = [
    "ModeResult",
    "PooledSamples",
    "mean_shift",
    "find_modes",
    "pool_samples",
    "pool_neighbours",
    "modes_from_samples",
    "rect_features",
]

_LIMB_TYPES = ("upper_arm", "lower_arm", "upper_leg", "lower_leg")


# ----------------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------------
def rect_features(rects: Rects) -> Tensor:
    """The mean-shift feature of rectangles ``(...)``: their axis ends ``(..., 4)`` = ``(x0, y0, x1, y1)``,
    proximal end first (see the module notes)."""
    e = rects.ends()
    return e.reshape(e.shape[:-2] + (4,))


def _bandwidth(bandwidth: Tensor | float, B: int, like: Tensor) -> Tensor:
    h = torch.as_tensor(bandwidth, dtype=like.dtype, device=like.device)
    if h.dim() == 0:
        h = h.expand(B)
    if h.shape != (B,):
        raise ValueError(f"bandwidth must be a float or have shape (B,) = ({B},), got {tuple(h.shape)}")
    if not bool((h > 0).all()) or not bool(torch.isfinite(h).all()):
        raise ValueError("bandwidth must be finite and > 0")
    return h


def _sqdist(y: Tensor, x: Tensor, xx: Tensor | None = None) -> Tensor:
    """Squared Euclidean distances ``(B, Q, M)`` between ``y`` ``(B, Q, D)`` and ``x`` ``(B, M, D)``."""
    if xx is None:
        xx = (x * x).sum(-1)
    d2 = torch.baddbmm((y * y).sum(-1)[:, :, None] + xx[:, None, :], y, x.transpose(1, 2), alpha=-2.0)
    return d2.clamp_(min=0.0)


def _centre(points: Tensor, weights: Tensor) -> Tensor:
    """``(B, 1, D)`` weighted mean of each row (0 where all weights are 0)."""
    w = weights.sum(-1).clamp(min=torch.finfo(points.dtype).tiny)
    return ((weights[:, :, None] * points).sum(1) / w[:, None])[:, None, :]


#: Rows are processed in chunks of at most this many (start, point) pairs: huge (B, Q, M) temporaries cost
#: more in page faults than they save in call overhead (see the CPU notes).
CHUNK_ELEMENTS: int = 1 << 22

#: Mean shift packs the still-moving starts of each row to the front only when a row has at least this many
#: (start, point) pairs: below it the sort, gathers and scatters of the packing cost more than the steps on
#: settled starts they save (a 1000-sample tree on a clean clip has about 20 distinct samples per part:
#: 1.4-1.8 ms per call without packing against 2.0-2.3 ms with it; with 200 samples packing is 1.4x faster).
#: Settled starts never move either way, so the result is the same.
PACK_MIN_PAIRS: int = 1 << 13


def _run_mean_shift(
    x: Tensor, w: Tensor, h2: Tensor, y: Tensor, max_iter: int, tol: float, active: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """:func:`_mean_shift_rows` over chunks of rows (see :data:`CHUNK_ELEMENTS`)."""
    B, Q, _ = y.shape
    step = max(1, CHUNK_ELEMENTS // max(1, Q * x.shape[1]))
    if step >= B:
        return _mean_shift_rows(x, w, h2, y, max_iter, tol, active)
    outs = [
        _mean_shift_rows(
            x[i : i + step],
            w[i : i + step],
            h2[i : i + step],
            y[i : i + step],
            max_iter,
            tol,
            None if active is None else active[i : i + step],
        )
        for i in range(0, B, step)
    ]
    return torch.cat([o[0] for o in outs]), torch.cat([o[1] for o in outs])


def _mean_shift_rows(
    x: Tensor, w: Tensor, h2: Tensor, y: Tensor, max_iter: int, tol: float, active: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Flat-kernel mean shift on centred data. ``x`` ``(B, M, D)``, ``w`` ``(B, M)``, ``h2`` ``(B, 1, 1)``,
    starts ``y`` ``(B, Q, D)``, ``active`` ``(B, Q)`` the starts to move (default all). Returns the converged
    ``y`` and the kernel mass at it ``(B, Q)``.

    Each step works only on the still-moving starts, packed to the front of each row (most starts settle
    within two or three steps, so later steps cost a small fraction of the first), when a row has at least
    :data:`PACK_MIN_PAIRS` (start, point) pairs; smaller rows step every start, the settled ones masked."""
    B, Q, D = y.shape
    xx = (x * x).sum(-1)
    xt = x.transpose(1, 2)
    y = y.clone()
    active = torch.ones(B, Q, dtype=torch.bool, device=y.device) if active is None else active.clone()
    tol2 = float(tol) ** 2
    tiny = torch.finfo(x.dtype).tiny
    rows = torch.arange(B, device=y.device)[:, None]
    wq, zero = w[:, None, :], torch.zeros((), dtype=x.dtype, device=x.device)
    pack = Q * x.shape[1] >= PACK_MIN_PAIRS
    for _ in range(max_iter):
        if pack:
            qa = int(active.sum(1).max()) if Q else 0
        else:
            qa = Q if Q and bool(active.any()) else 0
        if qa == 0:
            break
        if qa < Q:  # pack the moving starts of each row to the front
            sel = torch.sort((~active).to(torch.uint8), dim=1, stable=True).indices[:, :qa]
            ys, act = y[rows, sel], active[rows, sel]
        else:
            sel, ys, act = None, y, active
        d2 = torch.baddbmm((ys * ys).sum(-1)[:, :, None] + xx[:, None, :], ys, xt, alpha=-2.0)
        win = torch.where(d2 <= h2, wq, zero)  # (B, qa, M) weights inside the windows
        den = win.sum(-1)
        new = torch.bmm(win, x).div_(den.clamp(min=tiny)[:, :, None])
        move = act & (den > 0)
        step2 = ((new - ys) ** 2).sum(-1)
        ys = torch.where(move[:, :, None], new, ys)
        act = move & (step2 > tol2)
        if sel is None:
            y, active = ys, act
        else:
            y[rows, sel] = ys
            active[rows, sel] = act
    mass = torch.where(_sqdist(y, x, xx) <= h2, wq, zero).sum(-1)
    return y, mass


# ----------------------------------------------------------------------------------------------------------
# mean shift
# ----------------------------------------------------------------------------------------------------------
def mean_shift(
    points: Tensor,
    weights: Tensor | None = None,
    bandwidth: Tensor | float = 1.0,
    max_iter: int = 50,
    tol: float = 1e-3,
    start: Tensor | None = None,
    *,
    return_mass: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """Batched mean shift with a uniform (flat) kernel of radius ``bandwidth`` (thesis 5.3.1, eq. 5.3.7 with a
    uniform profile ``g``; Comaniciu & Meer 2002).

    Every start point ``y`` is moved repeatedly to ``sum_i w_i x_i [|x_i - y| <= h] / sum_i w_i [|x_i - y| <= h]``
    until it moves by at most ``tol`` (then it is frozen) or ``max_iter`` steps have run. A window holding no
    weight leaves its point where it is. Points of weight 0 are ignored (padding).

    For rectangles use :func:`rect_features` (axis ends, ``D = 4``, direction matters). For many repeated
    points, pass the distinct points with their multiplicities as ``weights``: the result is the same as on
    the repeated points, at ``(K / M)^2`` of the cost.

    Args:
        points: ``(B, M, D)`` data points.
        weights: ``(B, M)`` non-negative weights (e.g. sample counts), or ``None`` for all 1.
        bandwidth: kernel radius ``h``, a float or ``(B,)``, > 0 (in the units of ``points``).
        max_iter: at most this many mean-shift steps.
        tol: a point whose step is at most ``tol`` (same units as ``points``) has converged.
        start: ``(B, Q, D)`` start points; default the data points themselves (``Q = M``).
        return_mass: also return the kernel mass (sum of the weights within ``h``) at each converged point.

    Returns:
        ``modes`` ``(B, Q, D)``: where each start point converged; with ``return_mass``, ``(modes, mass (B, Q))``.

    Example:
        >>> x = torch.tensor([[[0.0], [1.0], [2.0], [10.0]]])
        >>> mean_shift(x, bandwidth=1.5).squeeze(-1)
        tensor([[ 1.,  1.,  1., 10.]])
    """
    if not isinstance(points, Tensor) or points.dim() != 3 or not points.is_floating_point():
        raise ValueError(f"points must be a floating point tensor (B, M, D), got {getattr(points, 'shape', points)}")
    B, M, D = points.shape
    if weights is None:
        weights = torch.ones(B, M, dtype=points.dtype, device=points.device)
    if weights.shape != (B, M):
        raise ValueError(f"weights must have shape (B, M) = ({B}, {M}), got {tuple(weights.shape)}")
    if bool((weights < 0).any()):
        raise ValueError("weights must be non-negative")
    if start is not None and (start.dim() != 3 or start.shape[0] != B or start.shape[2] != D):
        raise ValueError(f"start must have shape (B, Q, D) = ({B}, Q, {D}), got {tuple(start.shape)}")
    if not isinstance(max_iter, int) or max_iter < 0:
        raise ValueError(f"max_iter must be an int >= 0, got {max_iter}")
    if not tol >= 0:
        raise ValueError(f"tol must be >= 0, got {tol}")
    h = _bandwidth(bandwidth, B, points)
    with torch.no_grad():
        x, w = points.detach(), weights.detach().to(points.dtype)
        y = x if start is None else start.detach().to(points.dtype)
        if M == 0 or y.shape[1] == 0:
            modes, mass = y.clone(), torch.zeros(y.shape[:2], dtype=x.dtype, device=x.device)
        else:
            c = _centre(x, w)
            modes, mass = _run_mean_shift(x - c, w, (h * h)[:, None, None], y - c, max_iter, tol)
            modes = modes + c
    return (modes, mass) if return_mass else modes


# ----------------------------------------------------------------------------------------------------------
# distinct samples
# ----------------------------------------------------------------------------------------------------------
def _distinct(feats: Tensor, present: Tensor, ids: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
    """The distinct present samples of each row.

    Args:
        feats: ``(B, S, D)``; present: ``(B, S)`` bool; ids: optional ``(B, S)`` int64 identities (equal ids
            must mean equal features), else the features themselves are compared exactly.

    Returns:
        ``(points (B, K, D), counts (B, K), first (B, K))``: the distinct samples padded to the largest
        row (padding has count 0 and ``first = -1``), their multiplicities and the first sample index
        (into ``S``) of each. ``K >= 1``.
    """
    B, S, D = feats.shape
    dev = feats.device
    flat = present.reshape(-1).nonzero().squeeze(-1)  # (R,) rows b * S + s of the present samples
    if flat.numel() == 0:
        return (
            torch.zeros(B, 1, D, dtype=feats.dtype, device=dev),
            torch.zeros(B, 1, dtype=feats.dtype, device=dev),
            torch.full((B, 1), -1, dtype=torch.int64, device=dev),
        )
    b = flat // S
    if ids is not None:
        idv = ids.reshape(-1)[flat]
        span = int(idv.max()) + 1 if idv.numel() else 1
        _, group = torch.unique(b * span + idv, sorted=True, return_inverse=True)
    else:
        # lexicographic order by (frame, feature columns) through stable sorts of the columns, last key first
        f = feats.reshape(-1, D)[flat]
        order = torch.arange(flat.numel(), device=dev)
        for c in range(D - 1, -1, -1):
            order = order[torch.sort(f[order, c], stable=True).indices]
        order = order[torch.sort(b[order], stable=True).indices]
        fs, bs = f[order], b[order]
        new = torch.ones(order.numel(), dtype=torch.bool, device=dev)
        new[1:] = (fs[1:] != fs[:-1]).any(-1) | (bs[1:] != bs[:-1])
        gs = new.cumsum(0) - 1
        group = torch.empty_like(gs).scatter_(0, order, gs)
    G = int(group.max()) + 1
    counts = torch.zeros(G, dtype=feats.dtype, device=dev).index_add_(
        0, group, torch.ones_like(group, dtype=feats.dtype)
    )
    first_flat = torch.full((G,), flat.numel(), dtype=torch.int64, device=dev).scatter_reduce_(
        0, group, torch.arange(flat.numel(), device=dev), reduce="amin"
    )
    gflat = flat[first_flat]  # (G,) b * S + s of each group's first sample
    gb = gflat // S
    per_frame = torch.bincount(gb, minlength=B)
    K = max(int(per_frame.max()), 1)
    start = torch.cumsum(per_frame, 0) - per_frame
    pos = torch.arange(G, device=dev) - start[gb]  # groups are sorted by frame
    points = torch.zeros(B, K, D, dtype=feats.dtype, device=dev)
    points[gb, pos] = feats.reshape(-1, D)[gflat]
    cnt = torch.zeros(B, K, dtype=feats.dtype, device=dev)
    cnt[gb, pos] = counts
    first = torch.full((B, K), -1, dtype=torch.int64, device=dev)
    first[gb, pos] = gflat % S
    return points, cnt, first


# ----------------------------------------------------------------------------------------------------------
# first and second modes
# ----------------------------------------------------------------------------------------------------------
class ModeResult(NamedTuple):
    """Result of :func:`find_modes`, for ``B`` rows; index 0 of the second axis is the first mode, 1 the second.

    Attributes:
        rects: :class:`Rects` ``(B, 2)``: centre and angle from the mode's axis ends; length and width those
            of the representative sample (or the representative sample itself with ``snap=True``). Zeros
            where absent.
        support: ``(B, 2)`` fraction of the total number of samples within ``h`` of the mode (for the
            second mode, counting only the samples outside the first mode's window).
        present: ``(B, 2)`` bool: a first mode exists with support >= ``first_mode_fraction``; a second mode
            was searched, exists and has support >= ``second_mode_fraction``.
        sample: ``(B, 2)`` int64 index (into the ``S`` samples) of the representative sample, the supporting
            sample nearest to the mode; -1 where absent.
        points: ``(B, 2, 4)`` the modes in the feature space of :func:`rect_features` (zeros where absent).
    """

    rects: Rects
    support: Tensor
    present: Tensor
    sample: Tensor
    points: Tensor


def _best_mode(x: Tensor, w: Tensor, h2: Tensor, max_iter: int, tol: float) -> tuple[Tensor, Tensor, Tensor]:
    """Mean shift from every point of positive weight; the converged point of largest mass.
    Returns ``(mode (B, D), mass (B,), representative (B,) index into K, -1 if none)``."""
    modes, mass = _run_mean_shift(x, w, h2, x, max_iter, tol, active=w > 0)
    mass = torch.where(w > 0, mass, torch.full_like(mass, -1.0))
    best_mass, j = mass.max(dim=1)  # ties: first (lowest index)
    mode = torch.gather(modes, 1, j[:, None, None].expand(-1, 1, x.shape[-1])).squeeze(1)
    # representative: nearest positive-weight point inside the mode's window
    d2 = _sqdist(mode[:, None, :], x).squeeze(1)  # (B, K)
    d2 = torch.where((w > 0) & (d2 <= h2[:, 0]), d2, torch.full_like(d2, float("inf")))
    dmin, rep = d2.min(dim=1)
    ok = (best_mass > 0) & torch.isfinite(dmin)
    return mode, best_mass.clamp(min=0.0), torch.where(ok, rep, torch.full_like(rep, -1))


def find_modes(
    samples: Rects,
    present: Tensor,
    bandwidth: Tensor | float,
    second_mode_fraction: float | Tensor | None = None,
    *,
    first_mode_fraction: float = DetectConfig.first_mode,
    num_samples: int | Tensor | None = None,
    ids: Tensor | None = None,
    snap: bool = False,
    max_iter: int = 50,
    tol: float = 1e-3,
) -> ModeResult:
    """First and (optionally) second mode of the sampled placements of one part, for ``B`` rows at once
    (thesis 5.3; rows may be frames, or frames x parts stacked).

    1. The distinct present samples, weighted by their counts, are the data of a flat-kernel
       :func:`mean_shift` of radius ``h = bandwidth`` in the end-point feature space (:func:`rect_features`),
       started from every distinct sample.
    2. **First mode**: the converged point whose window holds the most samples (ties: the first in the
       internal order). Support = that number / ``num_samples``.
    3. **Second mode** (rows with a finite ``second_mode_fraction``): the samples farther than ``h`` from the
       first mode are mean-shifted on their own and the best converged point taken as in 2. Support = the
       number of *those* samples within ``h`` of it / ``num_samples``; accepted when support >=
       ``second_mode_fraction`` (thesis: "a certain fraction of the total number of samples lay next to this
       second mode"). The second mode is not otherwise constrained (e.g. to lie farther than ``h`` from the first).

    Args:
        samples: :class:`Rects` ``(B, S)`` sampled placements; entries that are not ``present`` are ignored
            (whatever they hold).
        present: ``(B, S)`` bool, False for absent samples (index -1 in the sampler's output, or padding).
        bandwidth: ``h``, a float or ``(B,)`` (the torso length in the thesis).
        second_mode_fraction: threshold of the second mode: a float for every row, ``(B,)`` per row (``inf``
            for rows that must not get one, e.g. torso and head), or ``None`` for no second modes at all.
        first_mode_fraction: the first mode is present only with at least this support (0: whenever any
            sample is present, as in the thesis).
        num_samples: the total number of samples the supports are fractions of: an int or ``(B,)``; default
            ``S`` (every sample drawn counts, including those where the part is absent). Pass
            ``present.sum(1)`` for fractions of the samples holding the part.
        ids: optional ``(B, S)`` int64 sample identities (e.g. candidate indices), >= 0 where present, such
            that equal ids in a row mean equal rectangles; used to find the distinct samples faster than
            comparing coordinates (without them, samples with bit-identical ends are merged).
        snap: return the representative sample's rectangle instead of the mode's centre and angle.
        max_iter, tol: of :func:`mean_shift` (``tol`` in pixels).

    Returns:
        :class:`ModeResult` (``rects`` ``(B, 2)``, ``support``, ``present``, ``sample`` ``(B, 2)``).

    Example:
        >>> centre = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [100.0, 0.0]]])
        >>> r = Rects(centre, torch.zeros(1, 3), torch.tensor(10.0), torch.tensor(4.0))
        >>> m = find_modes(r, torch.ones(1, 3, dtype=torch.bool), 20.0, 0.3)
        >>> m.rects.center[0].round(decimals=3).tolist(), (m.support[0] * 3).round().tolist()
        ([[0.5, 0.0], [100.0, 0.0]], [2.0, 1.0])
        >>> m.present[0].tolist(), m.rects.length[0].tolist()
        ([True, True], [10.0, 10.0])
    """
    if not isinstance(samples, Rects) or len(samples.shape) != 2:
        raise ValueError(f"samples must be Rects of shape (B, S), got {getattr(samples, 'shape', type(samples))}")
    B, S = samples.shape
    if present.shape != (B, S) or present.dtype != torch.bool:
        raise ValueError(
            f"present must be a bool tensor (B, S) = ({B}, {S}), got {present.dtype} {tuple(present.shape)}"
        )
    if ids is not None and (ids.shape != (B, S) or ids.is_floating_point()):
        raise ValueError(f"ids must be an integer tensor (B, S) = ({B}, {S}), got {ids.dtype} {tuple(ids.shape)}")
    feats = rect_features(samples)
    dt, dev = feats.dtype, feats.device
    h = _bandwidth(bandwidth, B, feats)
    if num_samples is None:
        num_samples = S
    total = torch.as_tensor(num_samples, dtype=dt, device=dev)
    total = total.expand(B) if total.dim() == 0 else total
    if total.shape != (B,):
        raise ValueError(f"num_samples must be an int or have shape (B,) = ({B},), got {tuple(total.shape)}")
    frac2 = None
    if second_mode_fraction is not None:
        frac2 = torch.as_tensor(second_mode_fraction, dtype=dt, device=dev)
        frac2 = frac2.expand(B) if frac2.dim() == 0 else frac2
        if frac2.shape != (B,):
            raise ValueError(f"second_mode_fraction must be a float or (B,) = ({B},), got {tuple(frac2.shape)}")
        if bool(torch.isnan(frac2).any()):
            raise ValueError("second_mode_fraction must not be NaN")
    if not isinstance(max_iter, int) or max_iter < 0:
        raise ValueError(f"max_iter must be an int >= 0, got {max_iter}")
    if ids is not None and bool((ids[present] < 0).any()):
        raise ValueError("ids must be >= 0 wherever present is True")
    with torch.no_grad():
        present = present & torch.isfinite(feats).all(-1)  # non-finite samples count as absent
        pts, cnt, first = _distinct(feats.detach(), present, ids)
        c = _centre(pts, cnt)
        x = pts - c
        h2 = (h * h)[:, None, None]
        safe_total = total.clamp(min=torch.finfo(dt).tiny)

        mode1, mass1, rep1 = _best_mode(x, cnt, h2, max_iter, tol)
        sup1 = mass1 / safe_total
        pres1 = (rep1 >= 0) & (sup1 >= first_mode_fraction)
        modes = [mode1, torch.zeros_like(mode1)]
        sups = [sup1, torch.zeros_like(sup1)]
        press = [pres1, torch.zeros_like(pres1)]
        reps = [rep1, torch.full_like(rep1, -1)]
        if frac2 is not None:
            rows = (pres1 & torch.isfinite(frac2)).nonzero().squeeze(-1)
            if rows.numel():
                xr, hr = x[rows], h2[rows]
                outside = _sqdist(mode1[rows, None, :], xr).squeeze(1) > hr[:, 0]
                w2 = cnt[rows] * outside.to(dt)
                mode2, mass2, rep2 = _best_mode(xr, w2, hr, max_iter, tol)
                sup2 = mass2 / safe_total[rows]
                ok2 = (rep2 >= 0) & (sup2 >= frac2[rows])
                modes[1] = modes[1].index_copy(0, rows, mode2)
                sups[1] = sups[1].index_copy(0, rows, sup2)
                press[1] = press[1].index_copy(0, rows, ok2)
                reps[1] = reps[1].index_copy(0, rows, torch.where(ok2, rep2, torch.full_like(rep2, -1)))
        mode = torch.stack(modes, 1) + c  # (B, 2, 4)
        pres = torch.stack(press, 1)
        rep = torch.stack(reps, 1)  # into K
        sample = torch.where(pres, torch.gather(first, 1, rep.clamp(min=0)), torch.full_like(rep, -1))
        support = torch.where(pres, torch.stack(sups, 1), torch.zeros_like(mode[..., 0]))
        bidx = torch.arange(B, device=dev)[:, None]
        srep = samples[bidx, sample.clamp(min=0)]  # Rects (B, 2)
        if snap:
            out = Rects(srep.center.detach(), srep.angle.detach(), srep.length.detach(), srep.width.detach())
        else:
            e = mode.view(B, 2, 2, 2)
            d = e[:, :, 1] - e[:, :, 0]
            out = Rects(
                0.5 * (e[:, :, 0] + e[:, :, 1]),
                torch.atan2(d[..., 1], d[..., 0]),
                srep.length.detach(),
                srep.width.detach(),
            )
        z = ~pres
        out = Rects(
            out.center.masked_fill(z[..., None], 0.0),
            out.angle.masked_fill(z, 0.0),
            out.length.masked_fill(z, 0.0),
            out.width.masked_fill(z, 0.0),
        )
        return ModeResult(out, support, pres, sample, mode.masked_fill(z[..., None], 0.0))


# ----------------------------------------------------------------------------------------------------------
# temporal pooling
# ----------------------------------------------------------------------------------------------------------
class PooledSamples(NamedTuple):
    """Samples of several frames pooled per frame (see :func:`pool_samples`).

    Attributes:
        rects: :class:`Rects` ``(B, S')``; present: ``(B, S')`` bool; num_samples: ``(B,)`` number of real
            (non-padding) sample slots, the natural denominator of the supports; ids: ``(B, S')`` int64 or
            ``None``, made distinct across the pooled frames.
    """

    rects: Rects
    present: Tensor
    num_samples: Tensor
    ids: Tensor | None = None


def _as_set(s, name: str):
    if s is None:
        return None
    if not isinstance(s, (tuple, list)) or len(s) not in (2, 3):
        raise ValueError(f"{name} must be (rects, present) or (rects, present, ids), or None")
    r, p = s[0], s[1]
    ids = s[2] if len(s) == 3 else None
    if not isinstance(r, Rects) or len(r.shape) != 2 or p.shape != r.shape or p.dtype != torch.bool:
        raise ValueError(f"{name} must hold Rects (B, S) and a bool present mask of the same shape")
    if ids is not None and ids.shape != r.shape:
        raise ValueError(f"{name} ids must have shape {tuple(r.shape)}")
    return r, p, ids


def pool_samples(prev, cur, next) -> PooledSamples:  # noqa: A002 (thesis wording)
    """Temporal smoothing of Ramanan et al. (thesis 5.2.1, 7 item 6): the samples of the previous, current and
    next frame, concatenated along the sample axis, as the input of mode finding for the current frame.

    Pooling triples the mass of placements that persist across the three frames relative to placements
    seen in one frame only, so the modes follow the parts that move little and ignore one-frame outliers;
    pass the returned ``num_samples`` to :func:`find_modes` so that the second-mode threshold stays a
    fraction of all pooled samples.

    Args:
        prev, cur, next: each ``(rects Rects (B, S_i), present (B, S_i) bool)`` or with a third entry
            ``ids (B, S_i)`` int64 (candidate indices into that frame's own candidate set); ``prev`` and
            ``next`` may be ``None`` (no such frame: nothing is added).

    Returns:
        :class:`PooledSamples` of ``S' = S_prev + S_cur + S_next`` samples (in that order); ``ids``, if all
        given sets have them, are made distinct between the frames (``3 * id + source``).
    """
    sets = [_as_set(prev, "prev"), _as_set(cur, "cur"), _as_set(next, "next")]
    if sets[1] is None:
        raise ValueError("cur must be given")
    B = sets[1][0].shape[0]
    used = [(k, s) for k, s in enumerate(sets) if s is not None]
    for _, s in used:
        if s[0].shape[0] != B:
            raise ValueError(f"pooled sample sets disagree on B: {s[0].shape[0]} vs {B}")
    rects = Rects.cat([s[0] for _, s in used], dim=1)
    present = torch.cat([s[1] for _, s in used], dim=1)
    ids = None
    if all(s[2] is not None for _, s in used):
        ids = torch.cat([3 * s[2].long() + k for k, s in used], dim=1)
    total = torch.full((B,), float(present.shape[1]), dtype=rects.center.dtype, device=present.device)
    return PooledSamples(rects, present, total, ids)


def pool_neighbours(rects: Rects, present: Tensor, ids: Tensor | None = None) -> PooledSamples:
    """:func:`pool_samples` for every frame of a chunk at once: row ``t`` of the result holds the samples of
    frames ``t-1, t, t+1`` (``3 S`` slots; at the chunk's first and last frame the missing neighbour's slots
    are padding, ``present`` False, and ``num_samples`` is ``2 S``; ``S`` for a single frame).

    Args:
        rects: :class:`Rects` ``(T, S)`` samples of ``T`` consecutive frames; present: ``(T, S)`` bool;
            ids: optional ``(T, S)`` int64 candidate indices into each frame's own set.

    Returns:
        :class:`PooledSamples` ``(T, 3 S)``, the slots ordered previous, current, next.
    """
    if (
        not isinstance(rects, Rects)
        or len(rects.shape) != 2
        or present.shape != rects.shape
        or present.dtype != torch.bool
    ):
        raise ValueError("rects must be Rects (T, S) and present a bool (T, S)")
    if ids is not None and ids.shape != rects.shape:
        raise ValueError(f"ids must have shape {tuple(rects.shape)}")
    T, S = rects.shape
    dev = present.device

    def shift(t: Tensor, by: int, fill) -> Tensor:  # row i takes row i + by
        out = torch.full_like(t, fill)
        if T > abs(by):
            if by > 0:
                out[:-by] = t[by:]
            else:
                out[-by:] = t[:by]
        return out

    def shift_rects(r: Rects, by: int) -> Rects:
        c = r.center.movedim(-1, 0)
        return Rects(
            torch.stack([shift(c[0], by, 0.0), shift(c[1], by, 0.0)], -1),
            shift(r.angle, by, 0.0),
            shift(r.length, by, 0.0),
            shift(r.width, by, 0.0),
        )

    out_r = Rects.cat([shift_rects(rects, -1), rects, shift_rects(rects, 1)], dim=1)
    out_p = torch.cat([shift(present, -1, False), present, shift(present, 1, False)], dim=1)
    out_ids = None
    if ids is not None:
        i = ids.long()
        out_ids = torch.cat([3 * shift(i, -1, 0), 3 * i + 1, 3 * shift(i, 1, 0) + 2], dim=1)
    frames = (
        1 + (torch.arange(T, device=dev) > 0).to(torch.int64) + (torch.arange(T, device=dev) < T - 1).to(torch.int64)
    )
    return PooledSamples(out_r, out_p, (frames * S).to(rects.center.dtype), out_ids)


# ----------------------------------------------------------------------------------------------------------
# from tree samples to a track
# ----------------------------------------------------------------------------------------------------------
def _gather_rects(r: Rects, idx: Tensor) -> Rects:
    """``r`` ``(B, K)`` at indices ``idx`` ``(B, S)`` (clamped to >= 0): Rects ``(B, S)``."""
    B = idx.shape[0]
    if r.shape[1] == 0:
        z = torch.zeros(idx.shape, dtype=r.center.dtype, device=r.center.device)
        return Rects(torch.zeros(idx.shape + (2,), dtype=z.dtype, device=z.device), z, z, z)
    i = idx.clamp(min=0, max=r.shape[1] - 1)
    return r[torch.arange(B, device=idx.device)[:, None], i]


def _fraction_for(name: str, fractions: Mapping[str, float]) -> float:
    t = part_type(name)
    for key in (t, PART_CLASS[t]):
        if key in fractions:
            return float(fractions[key])
    raise ValueError(f"second_mode_fractions has no threshold for {name}: give one under {t!r} or {PART_CLASS[t]!r}")


def modes_from_samples(
    tree: Tree,
    samples: Tensor,
    cand_rects: Mapping[int | str, Rects],
    bandwidth: Tensor | float,
    second_mode_fractions: Mapping[str, float],
    *,
    pool: bool = False,
    first_mode_fraction: float = DetectConfig.first_mode,
    index: Tensor | None = None,
    snap: bool = False,
    max_iter: int = 50,
    tol: float = 1e-3,
) -> Track:
    """Per-frame poses of all 10 parts from the samples of a tree (thesis 5.3): one mode per sampled part,
    plus, for a limb whose partner is not in the tree (the single-arm, single-leg tree samples only the
    ``_1`` limbs), a second mode that becomes the partner (``upper_arm_1``'s second mode is ``upper_arm_2``).

    **Chains.** Modes are found per part independently (thesis Fig. 5.11), so which lower-limb mode belongs
    to which upper-limb mode is decided afterwards: for every tree edge whose parent and child both get two
    mode slots, the child's two modes are swapped when that leaves fewer child modes under an absent parent
    slot or, as many, reduces the total joint gap ``sum_s |distal end of parent mode s - proximal end of
    child mode s|`` (over the slots where both are present). Parents are settled before children (tree
    order), so a swapped upper limb carries its lower limb along. Thus a single lower mode attaches to the
    nearer of two upper modes, a single upper mode keeps the nearer of two lower modes as ``lower_*_1``,
    and a lower mode never moves under an absent upper one while a present one is free.

    All parts of all frames are mode-searched in one batched :func:`find_modes` call (rows = parts x frames).

    Args:
        tree: the tree the samples were drawn on; ``samples[..., i]`` is the part ``tree.nodes[i]``.
        samples: int64 ``(B, S, N)`` candidate indices from :func:`torchpose.model.inference.sample_tree`, -1 for
            an absent part.
        cand_rects: ``{part: Rects (B, K_part)}`` the candidate rectangles of every tree node, keyed by
            :data:`~torchpose.core.body.PARTS` index or name.
        bandwidth: ``h``, a float or ``(B,)`` per frame (the torso length in the thesis), or a mapping
            ``{part: float | (B,)}`` (PARTS index or name) with one bandwidth per tree node.
        second_mode_fractions: second-mode thresholds keyed by part type (``"upper_arm"``, ...) or class
            (``"arm"``, ``"leg"``, as the thesis's two thresholds); needed for every limb that gets a
            second mode.
        pool: pool each frame's samples with those of its neighbours within the batch (rows of ``samples``
            are consecutive frames; :func:`pool_neighbours`), supports relative to the pooled count.
        first_mode_fraction: see :func:`find_modes`.
        index: ``(B,)`` int64 frame indices for the track (default ``0..B-1``).
        snap, max_iter, tol: see :func:`find_modes`.

    Returns:
        :class:`~torchpose.core.types.Track` ``(B, 10)`` in the order of :data:`~torchpose.core.body.PARTS`; ``score``
        is the support fraction of each mode, parts without a mode are absent.
    """
    if samples.dim() != 3 or samples.shape[-1] != len(tree.nodes) or samples.is_floating_point():
        raise ValueError(f"samples must be an int tensor (B, S, {len(tree.nodes)}), got {tuple(samples.shape)}")
    B, S, N = samples.shape
    rects_by: dict[int, Rects] = {}
    for k, r in cand_rects.items():
        p = PARTS.index(k) if isinstance(k, str) else int(k)
        rects_by[p] = r
    for n in tree.nodes:
        if n not in rects_by:
            raise ValueError(f"cand_rects has no entry for tree node {PARTS[n]}")
        if len(rects_by[n].shape) != 2 or rects_by[n].shape[0] != B:
            raise ValueError(
                f"cand_rects[{PARTS[n]}] must be Rects (B, K) with B = {B}, got {tuple(rects_by[n].shape)}"
            )
    if index is None:
        index = torch.arange(B, device=samples.device)
    if index.shape != (B,):
        raise ValueError(f"index must have shape ({B},), got {tuple(index.shape)}")
    dt = rects_by[tree.nodes[0]].center.dtype
    dev = samples.device
    like = torch.empty(0, dtype=dt, device=dev)
    if isinstance(bandwidth, Mapping):  # one bandwidth per part (keyed by PARTS index or name)
        by = {(PARTS.index(k) if isinstance(k, str) else int(k)): v for k, v in bandwidth.items()}
        missing = [PARTS[n] for n in tree.nodes if n not in by]
        if missing:
            raise ValueError(f"bandwidth has no entry for {', '.join(missing)}")
        h_rows = torch.cat([_bandwidth(by[n], B, like) for n in tree.nodes])
    else:
        h_rows = _bandwidth(bandwidth, B, like).repeat(N)
    in_tree = set(tree.nodes)
    second = {
        n: (part_type(PARTS[n]) in _LIMB_TYPES and PARTNER[n] != n and PARTNER[n] not in in_tree) for n in tree.nodes
    }
    rs, ps, ids, tots, fr = [], [], [], [], []
    for i, n in enumerate(tree.nodes):
        idx = samples[:, :, i]
        r, p = _gather_rects(rects_by[n], idx), idx >= 0
        tot = torch.full((B,), float(S), dtype=dt, device=dev)
        if pool:
            r, p, tot, idx = pool_neighbours(r, p, idx)
        rs.append(r)
        ps.append(p)
        tots.append(tot)
        # ids distinct across parts are not needed (rows are separate), but within a row equal ids = equal rects
        ids.append(idx.clamp(min=0))
        f = _fraction_for(PARTS[n], second_mode_fractions) if second[n] else math.inf
        fr.append(torch.full((B,), f, dtype=dt, device=dev))
    res = find_modes(
        Rects.cat(rs, 0),
        torch.cat(ps, 0),
        h_rows,
        torch.cat(fr, 0) if any(second.values()) else None,
        first_mode_fraction=first_mode_fraction,
        num_samples=torch.cat(tots, 0),
        ids=torch.cat(ids, 0),
        snap=snap,
        max_iter=max_iter,
        tol=tol,
    )
    # per tree node: (B, 2) slots
    slot = {
        n: (res.rects[i * B : (i + 1) * B], res.support[i * B : (i + 1) * B], res.present[i * B : (i + 1) * B])
        for i, n in enumerate(tree.nodes)
    }
    parent_of = dict(zip(tree.nodes, tree.parent))
    for n in tree.nodes:  # topological: parents are final before their children
        p = parent_of[n]
        if p < 0 or not (second[n] and second[p]):
            continue
        (pr, _, pp), (cr, cs, cp) = slot[p], slot[n]
        distal = pr.ends()[:, :, 1]  # (B, 2, 2)
        prox = cr.ends()[:, :, 0]
        gap = torch.linalg.vector_norm(distal[:, :, None, :] - prox[:, None, :, :], dim=-1)  # (B, s_parent, s_child)
        gap = gap * (pp[:, :, None] & cp[:, None, :]).to(gap.dtype)
        # present child modes under an absent parent slot, for the identity and the swapped assignment
        lone_id = (cp & ~pp).sum(1)
        lone_sw = (cp.flip(1) & ~pp).sum(1)
        g_id, g_sw = gap[:, 0, 0] + gap[:, 1, 1], gap[:, 0, 1] + gap[:, 1, 0]
        swap = (lone_sw < lone_id) | ((lone_sw == lone_id) & (g_sw < g_id))  # (B,)
        perm = torch.stack([swap.long(), 1 - swap.long()], 1)  # child slot s takes mode perm[s]
        bi = torch.arange(B, device=dev)[:, None]
        slot[n] = (cr[bi, perm], torch.gather(cs, 1, perm), torch.gather(cp, 1, perm))
    P = len(PARTS)
    zero = torch.zeros(B, P, dtype=dt, device=dev)
    cols: dict[int, tuple[Rects, Tensor, Tensor]] = {}
    for n in tree.nodes:
        r, s, pr = slot[n]
        cols[n] = (r[:, 0], s[:, 0], pr[:, 0])
        if second[n]:
            cols[PARTNER[n]] = (r[:, 1], s[:, 1], pr[:, 1])
    center = torch.zeros(B, P, 2, dtype=dt, device=dev)
    angle, length, width, score = zero.clone(), zero.clone(), zero.clone(), zero.clone()
    present = torch.zeros(B, P, dtype=torch.bool, device=dev)
    for j, (r, s, pr) in cols.items():
        center[:, j], angle[:, j], length[:, j], width[:, j] = r.center, r.angle, r.length, r.width
        score[:, j], present[:, j] = s, pr
    return Track(Rects(center, angle, length, width), score, present, index)
