"""A straightforward OpenCV/numpy implementation of torchpose's three hot stages: the reference of the benchmark.

Each function does the same maths as its torchpose counterpart, written the way one would without batching:
one ``cv2`` call per map and kernel, one numpy reduction per parent candidate. ``tests/test_bench.py`` checks
that each equals torchpose's output on random inputs, so the timings of :mod:`torchpose.bench.run` compare
equal work.

1. **Chamfer cost maps** (:func:`chamfer_costs`, = ``torchpose.ops.chamfer.ChamferMatcher(edges, reduce=False).cost``):
   for each template orientation ``o`` the edge pixels whose orientation bin is the one nearest the template's
   normal (``angle + pi/2``), its ``tolerance_bins`` neighbours and the opposite bins
   (:func:`select_bins`); ``cv2.distanceTransform`` (``DIST_L2``, ``DIST_MASK_PRECISE``: exact) of each
   orientation's map, truncated at ``max_distance``; then ``cv2.filter2D`` of the map with each part's rotated
   outline (the matcher's own ``templates``, ``(N, O, k, k)``), divided by the template's mass. Template points
   off the image count as ``max_distance``: correlate ``d - fill`` with zero padding (``BORDER_CONSTANT``) and add
   ``fill`` back after the division, exactly as the matcher does.
2. **Part log-potentials** (:func:`part_potentials`, = ``torchpose.stage2.filters.part_potentials``):
   ``log Phi[t, i, o] = cv2.filter2D(I[t, i], K[i, o], BORDER_CONSTANT) - c[i, o]`` with
   ``K = PartFilters.bank.combined`` and ``c = PartFilters.bank.constant`` (``I = 0`` off the image); the head is
   defined at orientation 0 only (``[:, 1, 1:] = -inf``), so its 11 other orientations are not computed (61
   ``filter2D`` calls per frame, not 72: favourable to the baseline).
3. **Tree messages** (:func:`upward_messages`, = ``torchpose.model.inference.upward_messages``): leaf to root, for every
   frame and every parent candidate ``x_p`` one ``logsumexp`` over the child's candidates of
   ``u_j + psi_j(., x_p) + sum of the child's own incoming messages``, then each message normalised over the
   parent's candidates. All ``-inf`` rows stay all ``-inf``.

``cv2.filter2D`` is a correlation (no kernel flip) anchored at the kernel's centre for odd kernels (the default
``anchor=(-1, -1)``), the same convention as :mod:`torchpose.ops.conv`; every kernel here is odd. For large kernels
OpenCV itself switches to a DFT, so the baseline is not a naive spatial loop.

Arrays are numpy; :func:`chamfer_costs_like`, :func:`part_potentials_like` and :func:`messages_like` take
torchpose objects / tensors (moved to the CPU first) and return numpy arrays.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import cv2
import numpy as np

from torchpose.core.config import ChamferConfig, EdgesConfig

__all__ = [
    "select_bins",
    "orientation_distance_maps",
    "chamfer_costs",
    "chamfer_costs_like",
    "part_potentials",
    "part_potentials_like",
    "logsumexp",
    "upward_messages",
    "messages_like",
]

HEAD = 1  # index of the head in torchpose.core.body.PART_TYPES


def _np(x) -> np.ndarray:
    """A tensor (any device) or array as a numpy array."""
    if hasattr(x, "detach"):
        return x.detach().cpu().numpy()
    return np.asarray(x)


# -- 1. chamfer ----------------------------------------------------------------------------------------------
def select_bins(
    angles, num_bins: int = EdgesConfig.num_bins, tolerance_bins: int = ChamferConfig.tolerance_bins
) -> list[np.ndarray]:
    """Per template angle (radians, long axis) the edge orientation bins it keeps: the bin nearest
    ``angle + pi/2``, ``tolerance_bins`` on each side, and the same bins turned by a half turn.

    Returns:
        ``O`` int arrays of ``2 (2 tolerance_bins + 1)`` bins each.
    """
    out = []
    step = 2.0 * math.pi / num_bins
    for a in np.asarray(angles, dtype=np.float64).reshape(-1):
        # round half to even, as torch.round does
        centre = int(np.round((float(a) + math.pi / 2) / step))
        bins = [(centre + d) % num_bins for d in range(-tolerance_bins, tolerance_bins + 1)]
        bins += [(b + num_bins // 2) % num_bins for b in bins]
        out.append(np.array(sorted(set(bins)), dtype=np.int64))
    return out


def orientation_distance_maps(
    bins: np.ndarray,
    angles,
    num_bins: int = EdgesConfig.num_bins,
    tolerance_bins: int = ChamferConfig.tolerance_bins,
    max_distance: float | None = ChamferConfig.max_distance,
) -> np.ndarray:
    """``(T, O, H, W)`` float32: per frame and template orientation, the exact Euclidean distance of every pixel
    to the nearest edge pixel of a kept bin (``bins`` ``(T, H, W)``, ``-1`` = no edge), truncated at
    ``max_distance`` (``None``: at ``hypot(H, W)``)."""
    bins = np.asarray(bins)
    T, H, W = bins.shape
    cap = float(max_distance) if max_distance is not None else math.hypot(H, W)
    sel = select_bins(angles, num_bins, tolerance_bins)
    out = np.empty((T, len(sel), H, W), dtype=np.float32)
    for t in range(T):
        for o, keep in enumerate(sel):
            mask = np.isin(bins[t], keep)
            # cv2 measures the distance to the nearest ZERO pixel: edges are 0, everything else 1
            src = np.where(mask, 0, 1).astype(np.uint8)
            d = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            np.minimum(d, cap, out=out[t, o])
    return out


def chamfer_costs(
    bins: np.ndarray,
    templates: np.ndarray,
    angles,
    num_bins: int = EdgesConfig.num_bins,
    tolerance_bins: int = ChamferConfig.tolerance_bins,
    max_distance: float | None = ChamferConfig.max_distance,
    short_templates: np.ndarray | None = None,
    active: np.ndarray | None = None,
) -> np.ndarray:
    """Chamfer costs ``(T, N, O, H, W)`` of ``N`` rotated outline templates ``(N, O, k, k)`` (odd ``k``).

    ``cost[t, n, o] = filter2D(d[t, o] - fill, templates[n, o]) / mass[n, o] + fill`` with ``d`` the distance
    maps of :func:`orientation_distance_maps`, ``fill = max_distance`` (``hypot(H, W)`` when ``None``) and
    ``mass = templates.sum((-1, -2))``. With ``short_templates`` the short sides are matched against the
    distance maps of the perpendicular orientation (``angle + pi/2``) and their mass is added. ``active``
    ``(N, O)`` bool: only those pairs are filtered, the others are ``+inf`` (as ``ChamferMatcher(active=...)``).
    """
    bins = np.asarray(bins)
    T, H, W = bins.shape
    templates = np.asarray(templates, dtype=np.float32)
    N, O = templates.shape[:2]
    angles = np.asarray(angles, dtype=np.float64).reshape(-1)
    fill = float(max_distance) if max_distance is not None else math.hypot(H, W)
    mass = templates.sum(axis=(-1, -2), dtype=np.float64)
    dist = orientation_distance_maps(bins, angles, num_bins, tolerance_bins, max_distance) - np.float32(fill)
    dist_short = None
    if short_templates is not None:
        short_templates = np.asarray(short_templates, dtype=np.float32)
        mass = mass + short_templates.sum(axis=(-1, -2), dtype=np.float64)
        dist_short = orientation_distance_maps(
            bins, angles + math.pi / 2, num_bins, tolerance_bins, max_distance
        ) - np.float32(fill)
    out = np.empty((T, N, O, H, W), dtype=np.float32)
    for t in range(T):
        for n in range(N):
            for o in range(O):
                if active is not None and not active[n, o]:
                    out[t, n, o] = np.inf
                    continue
                r = cv2.filter2D(dist[t, o], -1, templates[n, o], borderType=cv2.BORDER_CONSTANT)
                if dist_short is not None:
                    r = r + cv2.filter2D(dist_short[t, o], -1, short_templates[n, o], borderType=cv2.BORDER_CONSTANT)
                out[t, n, o] = r / np.float32(mass[n, o]) + np.float32(fill)
    return out


def chamfer_args(matcher, edges) -> tuple[tuple, np.ndarray | None]:
    """The positional arguments of :func:`chamfer_costs` and its ``active`` mask for a
    ``torchpose.ops.chamfer.ChamferMatcher`` on ``torchpose.ops.edges.Edges`` (numpy copies)."""
    short = None if matcher.short_templates is None else _np(matcher.short_templates)
    active = None if matcher.active is None else _np(matcher.active)
    args = (
        _np(edges.bins),
        _np(matcher.templates),
        _np(matcher.angles),
        int(edges.num_bins),
        matcher.tolerance_bins,
        matcher.max_distance,
        short,
    )
    return args, active


def chamfer_costs_like(matcher, edges) -> np.ndarray:
    """:func:`chamfer_costs` with the templates and settings of a ``torchpose.ops.chamfer.ChamferMatcher`` on
    ``torchpose.ops.edges.Edges``: equals ``matcher(edges, reduce=False).cost``."""
    args, active = chamfer_args(matcher, edges)
    return chamfer_costs(*args, active=active)


# -- 2. part potentials --------------------------------------------------------------------------------------
def part_potentials(
    prob: np.ndarray,
    combined: np.ndarray,
    constant: np.ndarray,
    binarize: float | None = None,
    head: int = HEAD,
    divide: np.ndarray | None = None,
) -> np.ndarray:
    """Log-potentials ``(T, P, O, H, W)`` of probability maps ``(T, P, H, W)``.

    ``out[t, i, o] = filter2D(I[t, i], combined[i, o], BORDER_CONSTANT) - constant[i, o]`` with ``I = prob``
    (or ``prob > binarize``), divided by ``divide[i, o]`` if given; the ``head`` type keeps orientation 0 only
    (others ``-inf``, not computed).
    """
    prob = np.asarray(prob, dtype=np.float32)
    combined = np.asarray(combined, dtype=np.float32)
    constant = np.asarray(constant, dtype=np.float32)
    T, P, H, W = prob.shape
    O = combined.shape[1]
    I = prob if binarize is None else (prob > binarize).astype(np.float32)
    out = np.empty((T, P, O, H, W), dtype=np.float32)
    for t in range(T):
        for i in range(P):
            for o in range(O):
                if i == head and o > 0:
                    out[t, i, o] = -np.inf
                    continue
                r = cv2.filter2D(I[t, i], -1, combined[i, o], borderType=cv2.BORDER_CONSTANT)
                np.subtract(r, constant[i, o], out=out[t, i, o])
                if divide is not None:
                    np.divide(out[t, i, o], divide[i, o], out=out[t, i, o])
    return out


def part_potentials_like(filters, prob, divide=None) -> np.ndarray:
    """:func:`part_potentials` with the kernels of a ``torchpose.stage2.filters.PartFilters``: equals
    ``filters(prob, divide)``."""
    return part_potentials(
        _np(prob),
        _np(filters.bank.combined),
        _np(filters.constant),
        filters.binarize,
        divide=None if divide is None else np.asarray(_np(divide), dtype=np.float32),
    )


# -- 3. tree messages ----------------------------------------------------------------------------------------
def logsumexp(v: np.ndarray) -> float:
    """``log(sum(exp(v)))`` of a 1-D array; ``-inf`` when it is empty or all ``-inf``."""
    if v.size == 0:
        return -math.inf
    m = float(v.max())
    if not math.isfinite(m):
        return -math.inf
    return m + math.log(float(np.exp(v - m).sum()))


def upward_messages(
    tree,
    unary: Mapping[int, np.ndarray],
    pairwise: Mapping[int, np.ndarray],
    extra_unary: Mapping[int, np.ndarray] | None = None,
) -> dict[int, np.ndarray]:
    """Leaf-to-root log-messages ``{child: (B, K_parent)}``, each normalised over the parent's candidates.

    ``m_j(x_p) = logsumexp_{x_j} [u_j(x_j) (+ extra_j) + psi_j(x_j, x_p) + sum_{c in C(j)} m_c(x_j)]``, one
    ``logsumexp`` per frame and parent candidate (Python loops over frames and parent candidates).

    Args:
        tree: ``torchpose.core.body.Tree`` (``nodes`` root first, ``parent``).
        unary: ``{part: (B, K_part)}``; pairwise: ``{child: (B, K_child, K_parent)}``; extra_unary: optional
            ``{part: (B, K_part)}`` added to the unary.
    """
    nodes, parents = list(tree.nodes), list(tree.parent)
    children: dict[int, list[int]] = {n: [] for n in nodes}
    for n, p in zip(nodes[1:], parents[1:]):
        children[p].append(n)
    parent_of = dict(zip(nodes, parents))
    messages: dict[int, np.ndarray] = {}
    for j in reversed(nodes[1:]):
        a = np.array(unary[j], copy=True)
        if extra_unary is not None and j in extra_unary:
            a = a + np.asarray(extra_unary[j])
        for c in children[j]:
            a = a + messages[c]
        pw = np.asarray(pairwise[j])  # (B, Kj, Kp)
        B, Kp = pw.shape[0], np.asarray(unary[parent_of[j]]).shape[1]
        m = np.empty((B, Kp), dtype=a.dtype)
        for b in range(B):
            cols = np.ascontiguousarray(pw[b].T)  # (Kp, Kj): row x_p = psi_j(., x_p)
            for xp in range(Kp):
                m[b, xp] = logsumexp(a[b] + cols[xp])
            z = logsumexp(m[b])
            if math.isfinite(z):
                m[b] -= z
        messages[j] = m
    return messages


def messages_like(tree, unary, pairwise, extra_unary=None) -> dict[int, np.ndarray]:
    """:func:`upward_messages` on torch tensors (the arguments of ``torchpose.model.inference.upward_messages``)."""
    conv = lambda d: None if d is None else {k: _np(v) for k, v in d.items()}
    return upward_messages(tree, conv(unary), conv(pairwise), conv(extra_unary))
