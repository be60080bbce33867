"""Chamfer matching of rotated rectangle outlines against orientation-selected edges (thesis 4.1.2).

For each template orientation ``theta`` (the direction of the rectangle's long axis):

1. keep the edge pixels whose gradient direction is perpendicular to the long axis (edges parallel to the long
   sides): the orientation bin nearest to ``theta + pi/2``, its ``tolerance_bins`` neighbours on each side, and
   the opposite bins (``+ num_bins / 2``, the other contrast polarity). With 24 bins and tolerance 1 that is
   every gradient within 22.5 degrees of the normal, of either polarity;
2. the exact Euclidean distance transform of the kept pixels (distance of every pixel to the nearest kept edge
   pixel), truncated at ``max_distance``;
3. correlate it with the rotated outline template and divide by the template's mass: the chamfer cost, the
   (weighted) mean distance of the template's points to the nearest edge of matching orientation
   (:func:`torchpose.ops.conv.correlate`; template points outside the image count as ``max_distance``).

Rectangles are symmetric under a half turn, so ``num_orient`` orientations over 180 degrees (default 12, the
15-degree steps of the 24 edge bins) cover every distinct cost. A cost at orientation ``theta`` holds for the
rectangle at ``theta + pi`` too: :func:`rects_from_index` returns angle ``theta``, and
:func:`torchpose.ops.candidates.expand_directions` adds the reversed rectangles when the proximal/distal direction
matters (the tree inference tries both).

References:
    H. G. Barrow, J. M. Tenenbaum, R. C. Bolles, H. C. Wolf. Parametric correspondence and chamfer matching.
    IJCAI 1977.
    P. F. Felzenszwalb, D. P. Huttenlocher. Distance Transforms of Sampled Functions. Theory of Computing 8, 2012.
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    A. Thayananthan, B. Stenger, P. H. S. Torr, R. Cipolla. Shape context and chamfer matching in cluttered
    scenes. CVPR 2003.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from torchpose.core.config import ChamferConfig, EdgesConfig
from torchpose.core.types import Rects, TensorData
from torchpose.ops.conv import FilterBank, out_size
from torchpose.ops.edges import Edges
from torchpose.ops.templates import canvas_size, orientations, rect_outline, rotate_bank

__all__ = [
    "select_bins",
    "orientation_masks",
    "distance_transform",
    "orientation_distance_maps",
    "ChamferResult",
    "ChamferMatcher",
    "chamfer_cost",
    "rects_from_index",
    "DEFAULT_MAX_DISTANCE",
]

#: Default truncation of the distance transforms, pixels (``build.chamfer.max_distance``).
DEFAULT_MAX_DISTANCE = ChamferConfig.max_distance
_EXACT_SQRT = 1024.0  # _edt_cv2 recomputes distances below this from their (integer) squares

_BACKENDS = ("auto", "cv2", "torch")


def select_bins(
    template_angles: Tensor, num_bins: int = EdgesConfig.num_bins, tolerance_bins: int = ChamferConfig.tolerance_bins
) -> Tensor:
    """Which edge orientation bins each template orientation keeps.

    Args:
        template_angles: ``(O,)`` long-axis directions, radians.
        num_bins: edge bins over the full turn (even), centred on ``k * 2 pi / num_bins``.
        tolerance_bins: neighbours kept on each side of the bin nearest the long axis' normal.

    Returns:
        ``(O, num_bins)`` bool: the bin nearest ``angle + pi/2``, ``tolerance_bins`` on each side, and the same
        bins turned by a half turn.

    Example:
        >>> select_bins(torch.tensor([0.0])).nonzero()[:, 1].tolist()   # normal at 90 degrees = bin 6
        [5, 6, 7, 17, 18, 19]
    """
    num_bins, tol = int(num_bins), int(tolerance_bins)
    if num_bins < 2 or num_bins % 2:
        raise ValueError(f"chamfer: num_bins must be even and >= 2, got {num_bins}")
    if tol < 0 or 2 * tol + 1 > num_bins // 2:
        raise ValueError(f"chamfer: tolerance_bins must be in [0, {(num_bins // 2 - 1) // 2}], got {tolerance_bins}")
    a = torch.as_tensor(template_angles, dtype=torch.float64).reshape(-1).cpu()
    centre = torch.round((a + math.pi / 2) / (2 * math.pi / num_bins)).to(torch.int64)  # (O,)
    offs = torch.arange(-tol, tol + 1)
    idx = torch.cat([centre[:, None] + offs, centre[:, None] + offs + num_bins // 2], dim=1) % num_bins
    sel = torch.zeros(a.numel(), num_bins, dtype=torch.bool)
    sel.scatter_(1, idx, True)
    return sel


def orientation_masks(
    edges: Edges, template_angles: Tensor, tolerance_bins: int = ChamferConfig.tolerance_bins
) -> Tensor:
    """``(T, O, H, W)`` bool: the edge pixels each template orientation keeps (see :func:`select_bins`)."""
    _check_edges(edges)
    sel = select_bins(template_angles, edges.num_bins, tolerance_bins).to(edges.bins.device)
    lut = torch.cat([sel, sel.new_zeros(sel.shape[0], 1)], dim=1)  # column num_bins: "not an edge"
    b = torch.where(edges.bins < 0, torch.full_like(edges.bins, edges.num_bins), edges.bins)
    return lut[:, b].transpose(0, 1)


def _check_edges(edges: Edges) -> None:
    if not isinstance(edges, Edges):
        raise TypeError(f"chamfer: expected torchpose.ops.edges.Edges, got {type(edges).__name__}")
    if edges.bins.dim() != 3:
        raise ValueError(f"chamfer: edges must be (T, H, W), got {tuple(edges.bins.shape)}")


def _edt_cv2(features: Tensor, cap: float | None = None) -> Tensor:
    """``cv2.distanceTransform`` of each map (distance to the nearest True pixel), correctly rounded, and
    truncated at ``cap`` when given."""
    import cv2
    import numpy as np

    B, H, W = features.shape
    src = (~features).to(torch.uint8).cpu().numpy()  # cv2 measures the distance to the nearest ZERO pixel
    out = np.empty((B, H, W), dtype=np.float32)
    for b in range(B):  # one exact (Felzenszwalb-Huttenlocher) transform per map, straight into the output
        cv2.distanceTransform(src[b], cv2.DIST_L2, cv2.DIST_MASK_PRECISE, dst=out[b])
    # cv2's square root is off by one ulp at some pixels, and at which ones depends on where the buffer lies
    # in memory (OpenCV 4.14 and 5.1 alike: the same map differs from call to call, and the chosen frame of
    # stage 1 with it). The squared distance is an integer: round it and take numpy's IEEE square root
    # (torch's vectorised float32 sqrt is not correctly rounded everywhere: sqrt(34)). Exact while
    # d^2 < 2^20 (float32 keeps the rounding error far below 0.5); beyond that cv2's value is kept. One
    # pass over all maps at once, in place.
    if cap is not None and cap <= _EXACT_SQRT:  # every distance beyond _EXACT_SQRT is truncated anyway
        np.multiply(out, out, out=out)
        np.rint(out, out=out)
        np.sqrt(out, out=out)
        np.minimum(out, np.float32(cap), out=out)
        return torch.from_numpy(out)
    sq = np.sqrt(np.rint(out * out))
    d = np.where(out < _EXACT_SQRT, sq, out)
    if cap is not None:
        np.minimum(d, np.float32(cap), out=d)
    return torch.from_numpy(d)


def _edt_torch(features: Tensor, reach: int, dtype: torch.dtype, max_elements: int = 1 << 22) -> Tensor:
    """Exact squared-distance EDT within ``reach`` rows: row distances by cummax/cummin index propagation, then
    ``min_dy (g(y + dy)^2 + dy^2)`` over ``|dy| <= reach`` (separable; Python loop over ``dy`` only)."""
    B, H, W = features.shape
    out = torch.empty(B, H, W, dtype=dtype, device=features.device)
    big = reach + 1  # row distances beyond the reach are all alike
    x = torch.arange(W, device=features.device)
    chunk = max(1, max_elements // max(1, H * W))
    for b0 in range(0, B, chunk):
        f = features[b0 : b0 + chunk]
        last = torch.where(f, x, torch.full_like(x, -(W + big))).cummax(dim=-1).values
        first = torch.where(f, x, torch.full_like(x, 2 * W + big)).flip(-1).cummin(dim=-1).values.flip(-1)
        g = torch.minimum(x - last, first - x).clamp_(max=big).to(dtype)
        g2 = g * g
        d = g2.clone()
        for dy in range(1, min(reach, H - 1) + 1):
            c = float(dy * dy)
            torch.minimum(d[:, dy:], g2[:, :-dy] + c, out=d[:, dy:])
            torch.minimum(d[:, :-dy], g2[:, dy:] + c, out=d[:, :-dy])
        out[b0 : b0 + chunk] = d.sqrt_()
    return out


def distance_transform(
    features: Tensor,
    max_distance: float | None = DEFAULT_MAX_DISTANCE,
    backend: str = "auto",
    dtype: torch.dtype = torch.float32,
) -> Tensor:
    """Exact Euclidean distance of every pixel to the nearest ``True`` pixel, truncated at ``max_distance``.

    Args:
        features: ``(..., H, W)`` bool.
        max_distance: truncation (pixels); ``None`` = untruncated. Maps without any feature are filled with
            ``max_distance`` (or ``hypot(H, W)`` when ``None``).
        backend: ``"cv2"`` (``cv2.distanceTransform``, DIST_L2 + DIST_MASK_PRECISE, one call per map; exact and
            fast on CPU), ``"torch"`` (batched separable EDT, cost ~ ``max_distance`` shifted minima; for CUDA),
            or ``"auto"`` (cv2 for CPU tensors, torch otherwise).
        dtype: output floating dtype.

    Returns:
        ``(..., H, W)`` distances on the device of ``features``.
    """
    if backend not in _BACKENDS:
        raise ValueError(f"distance_transform: backend must be one of {_BACKENDS}, got {backend!r}")
    if features.dim() < 2:
        raise ValueError(f"distance_transform: need (..., H, W), got {tuple(features.shape)}")
    if features.dtype != torch.bool:
        raise TypeError(f"distance_transform: features must be bool, got {features.dtype}")
    if max_distance is not None and not max_distance > 0:
        raise ValueError(f"distance_transform: max_distance must be > 0 or None, got {max_distance}")
    *lead, H, W = features.shape
    cap = float(max_distance) if max_distance is not None else math.hypot(H, W)
    flat = features.reshape(-1, H, W)
    if flat.shape[0] == 0:
        return torch.empty(features.shape, dtype=dtype, device=features.device)
    if backend == "auto":
        backend = "cv2" if features.device.type == "cpu" else "torch"
    if backend == "cv2":  # truncated inside, in its rounding pass
        d = _edt_cv2(flat, cap).to(device=features.device, dtype=dtype)
    else:
        reach = int(math.ceil(max_distance)) if max_distance is not None else H + W
        d = _edt_torch(flat, reach, dtype).clamp_(max=cap)
    return d.reshape(features.shape)


def orientation_distance_maps(
    edges: Edges,
    template_angles: Tensor,
    tolerance_bins: int = ChamferConfig.tolerance_bins,
    max_distance: float | None = DEFAULT_MAX_DISTANCE,
    backend: str = "auto",
) -> Tensor:
    """Distance transforms of the orientation-selected edges of every frame, one per template orientation.

    Args:
        edges: :class:`~torchpose.ops.edges.Edges` ``(T, H, W)``.
        template_angles: ``(O,)`` long-axis directions of the templates, radians.
        tolerance_bins: neighbouring bins kept on each side (see :func:`select_bins`).
        max_distance: truncation in pixels (``None``: exact everywhere; see :func:`distance_transform`).
        backend: ``"auto"`` | ``"cv2"`` | ``"torch"``.

    Returns:
        ``(T, O, H, W)`` float32 (the dtype of ``edges.magnitude`` if floating): distance of each pixel to the
        nearest edge pixel parallel to the long sides of template ``o``.
    """
    kept = orientation_masks(edges, template_angles, tolerance_bins)
    dtype = edges.magnitude.dtype if edges.magnitude.is_floating_point() else torch.float32
    return distance_transform(kept, max_distance, backend, dtype=dtype)


@dataclass(frozen=True)
class ChamferResult(TensorData):
    """Chamfer costs of ``N`` part templates (lower is better).

    Attributes:
        cost: ``(T, N, O, H, W)`` per orientation, or ``(T, N, H, W)`` the best (lowest) over orientations.
        index: ``(T, N, H, W)`` int64 orientation index of the best cost, or ``None`` for per-orientation costs.
        angles: ``(O,)`` template angles, radians (over a half turn; ``theta + pi`` is the same rectangle).
    """

    cost: Tensor
    index: Tensor | None
    angles: Tensor

    @property
    def angle(self) -> Tensor:
        """``(T, N, H, W)`` radians of the best orientation (reduced results only)."""
        if self.index is None:
            raise ValueError("ChamferResult.angle needs a result reduced over orientations (reduce=True)")
        return self.angles[self.index]


class ChamferMatcher:
    """Rotated outline templates of ``N`` parts with their filter spectra, built once for one image size.

    Args:
        lengths, widths: ``(N,)`` part sizes in pixels.
        image_size: ``(H, W)``.
        num_orient: orientations over a half turn (``orientations(num_orient)``).
        tolerance_bins: edge bins kept on each side of the normal's bin.
        max_distance: distance truncation (pixels); template points off the image count as this distance.
            ``None`` = untruncated (off-image points then count ``hypot(H, W)``).
        thickness: outline band width (pixels), see :func:`torchpose.ops.templates.rect_outline`.
        short_sides: also match the short sides, against the edges of the perpendicular orientation.
        active: optional ``(N, O)`` bool, the (template, orientation) pairs to compute; the others cost ``+inf``
            and their correlations are never run (e.g. model building's torso, which must be near vertical).
        supersample: rotation supersampling of the templates.
        method: correlation method (``"auto"`` | ``"fft"`` | ``"direct"``).
        backend: distance transform backend (``"auto"`` | ``"cv2"`` | ``"torch"``).
        device, dtype: of the templates and spectra (use the edges' device).
        stride: the costs at every ``stride``-th pixel only, ``(..., ceil(H / s), ceil(W / s))`` (exact there: the
            distance maps stay full size, the correlation's spectrum is folded;
            :class:`~torchpose.ops.conv.FilterBank`).

    Attributes:
        templates: ``(N, O, k, k)`` the long-side outlines (plus the short sides' in ``short_templates``).
        mass: ``(N, O)`` total template weight per part and orientation.
        angles: ``(O,)``.

    Example:
        >>> from torchpose.ops.edges import oriented_edges
        >>> img = torch.zeros(1, 1, 48, 64); img[..., 20:28, 12:52] = 1.0
        >>> m = ChamferMatcher([40.0], [8.0], (48, 64), num_orient=12)
        >>> r = m(oriented_edges(img))
        >>> r.cost.shape, int(r.index[0, 0, 23, 31])
        (torch.Size([1, 1, 48, 64]), 0)
    """

    def __init__(
        self,
        lengths: Sequence[float] | Tensor,
        widths: Sequence[float] | Tensor,
        image_size: tuple[int, int],
        num_orient: int = ChamferConfig.num_orient,
        tolerance_bins: int = ChamferConfig.tolerance_bins,
        max_distance: float | None = DEFAULT_MAX_DISTANCE,
        thickness: float = 1.0,
        short_sides: bool = ChamferConfig.short_sides,
        supersample: int = 4,
        method: str = "auto",
        backend: str = "auto",
        device=None,
        dtype=torch.float32,
        active: Tensor | None = None,
        stride: int = ChamferConfig.stride,
    ):
        L = [float(v) for v in torch.as_tensor(lengths, dtype=torch.float64).reshape(-1).tolist()]
        Wd = [float(v) for v in torch.as_tensor(widths, dtype=torch.float64).reshape(-1).tolist()]
        if not L or len(L) != len(Wd):
            raise ValueError(f"chamfer: need as many lengths as widths (> 0), got {len(L)} and {len(Wd)}")
        if backend not in _BACKENDS:
            raise ValueError(f"chamfer: backend must be one of {_BACKENDS}, got {backend!r}")
        if max_distance is not None and not max_distance > 0:
            raise ValueError(f"chamfer: max_distance must be > 0 or None, got {max_distance}")
        H, W = (int(v) for v in image_size)
        self.image_size = (H, W)
        self.stride = int(stride)
        if self.stride < 1:
            raise ValueError(f"chamfer: stride must be >= 1, got {stride}")
        self.out_size = out_size((H, W), self.stride)
        self.tolerance_bins = int(tolerance_bins)
        self.max_distance = None if max_distance is None else float(max_distance)
        self.fill = self.max_distance if max_distance is not None else math.hypot(H, W)
        self.short_sides = bool(short_sides)
        self.backend = backend
        self.angles = orientations(int(num_orient), half_turn=True, device=device, dtype=dtype)
        size = max(canvas_size(l, w, 1.0 + 0.5 * thickness) for l, w in zip(L, Wd))
        long_ = torch.stack(
            [rect_outline(l, w, thickness, False, size, device=device, dtype=dtype) for l, w in zip(L, Wd)]
        )
        self.templates = rotate_bank(long_, self.angles, supersample=supersample)  # (N, O, k, k)
        N, O, k = self.templates.shape[0], self.templates.shape[1], self.templates.shape[-1]
        self.short_templates = None
        mass = self.templates.sum(dim=(-1, -2))
        if self.short_sides:
            full = torch.stack(
                [rect_outline(l, w, thickness, True, size, device=device, dtype=dtype) for l, w in zip(L, Wd)]
            )
            self.short_templates = rotate_bank((full - long_).clamp_min(0), self.angles, supersample=supersample)
            mass = mass + self.short_templates.sum(dim=(-1, -2))
        self.mass = mass  # (N, O)
        # Filter f = o * N + n reads the distance map of orientation o (and of o + 90 degrees for short sides).
        # The kernels are divided by their mass, so the correlation is the mean distance itself, and the banks
        # pad the distance maps with `fill` (a template partly outside the image reads `fill` there).
        inv = (1.0 / mass).transpose(0, 1).reshape(O * N, 1, 1)
        kern = self.templates.transpose(0, 1).reshape(O * N, k, k) * inv
        channels = O
        if self.short_sides:
            short = self.short_templates.transpose(0, 1).reshape(O * N, k, k) * inv
            kern = torch.stack([kern, short], dim=1)  # (O N, 2, k, k): channel pair (2 o, 2 o + 1)
            channels = 2 * O
        self.active = None
        if active is not None:
            active = torch.as_tensor(active, dtype=torch.bool, device=self.templates.device)
            if active.shape != (N, O):
                raise ValueError(f"chamfer: active must be (parts, orientations) = {(N, O)}, got {tuple(active.shape)}")
            if not bool(active.all()):
                self.active = active
        self._kern, self._channels, self._method = kern, channels, method
        self.banks = None
        if self.active is None:
            self.bank = FilterBank(
                kern, (H, W), channels=channels, method=method, stride=self.stride, pad_value=self.fill
            )
        else:
            self._make_banks()

    def _make_banks(self) -> None:
        """One bank per orientation with only its active templates (searches limited to where a part can be)."""
        N, O = self.mass.shape
        kern = self._kern.reshape(O, N, *self._kern.shape[1:])
        self.banks = []
        for o in range(O):
            idx = torch.arange(N, device=kern.device) if self.active is None else self.active[:, o].nonzero().squeeze(1)
            bank = (
                FilterBank(
                    kern[o, idx],
                    self.image_size,
                    channels=self._channels // O,
                    method=self._method,
                    stride=self.stride,
                    pad_value=self.fill,
                )
                if idx.numel()
                else None
            )
            self.banks.append((idx, bank))

    def orientation_costs(self, edges: Edges):
        """Chamfer costs one orientation at a time, never the whole ``(T, N, O, H, W)`` array (model building's
        candidate search runs on each as it comes): yields ``(o, idx, cost)`` with ``idx`` ``(n_o,)`` the
        templates active at orientation ``o`` and ``cost`` ``(T, n_o, H, W)``, equal to
        ``self(edges, reduce=False).cost[:, idx, o]``; orientations without an active template are skipped.
        On the FFT path ``cost`` is a view into the inverse transforms' padded output (rows of ``Q / stride`` >
        ``W`` entries, not contiguous), so no copy is made; a new buffer for every orientation."""
        _check_edges(edges)
        if tuple(edges.bins.shape[-2:]) != self.image_size:
            raise ValueError(
                f"chamfer: matcher built for {self.image_size} images, got edges of {tuple(edges.bins.shape[-2:])}"
            )
        yield from self._stream(self.distance_maps(edges))

    def _stream(self, dist: Tensor):
        """``(o, idx, cost (T, n_o, H, W))`` (``out_size`` with a stride) per orientation from the distance maps."""
        if self.banks is None:
            self._make_banks()
        O = self.mass.shape[1]
        C = dist.shape[1] // O  # distance maps per orientation (2 with short sides)
        for o, (idx, bank) in enumerate(self.banks):
            if bank is not None:
                yield o, idx, bank(dist[:, o * C : (o + 1) * C], crop=False)  # (T, n_o, H, W)

    @property
    def num_parts(self) -> int:
        return int(self.templates.shape[0])

    def distance_maps(self, edges: Edges) -> Tensor:
        """``(T, O, H, W)`` (or ``(T, 2 O, H, W)`` interleaved long/short with ``short_sides``) distance maps."""
        angles = self.angles
        if self.short_sides:
            angles = torch.stack([angles, angles + math.pi / 2], dim=1).reshape(-1)
        return orientation_distance_maps(edges, angles, self.tolerance_bins, self.max_distance, self.backend)

    def __call__(
        self, edges: Edges, reduce: bool = True, frame_chunk: int = ChamferConfig.frame_chunk
    ) -> ChamferResult:
        """Chamfer costs of every part template at every pixel.

        Args:
            edges: :class:`~torchpose.ops.edges.Edges` ``(T, H, W)`` of the matcher's image size.
            reduce: return the best cost over orientations and its index instead of all ``O``.
            frame_chunk: frames per correlation call (bounds the ``(t, O N, H, W)`` temporaries).

        Returns:
            :class:`ChamferResult`: ``cost`` ``(T, N, H, W)`` + ``index`` (reduce) or ``(T, N, O, H, W)``.
        """
        _check_edges(edges)
        T, H, W = edges.bins.shape
        if (H, W) != self.image_size:
            raise ValueError(f"chamfer: matcher built for {self.image_size} images, got edges of {(H, W)}")
        dist = self.distance_maps(edges)  # the banks pad it with fill
        N, O = self.mass.shape
        H, W = self.out_size
        costs, index = [], []
        step = T if not reduce else max(1, int(frame_chunk))
        for t0 in range(0, T, max(1, step)):
            if self.active is None:
                c = self.bank(dist[t0 : t0 + step]).view(-1, O, N, H, W)  # (t, O, N, H, W)
            else:  # inactive (part, orientation) pairs cost +inf: never a candidate, never the best orientation
                d = dist[t0 : t0 + step]
                c = d.new_full((d.shape[0], O, N, H, W), math.inf)
                for o, idx, cost in self._stream(d):
                    c[:, o, idx] = cost
            if reduce:
                best, idx = c.min(dim=1)
                costs.append(best)
                index.append(idx)
            else:
                costs.append(c.permute(0, 2, 1, 3, 4))
        if T == 0:
            shape = (0, N, H, W) if reduce else (0, N, O, H, W)
            cost = dist.new_zeros(shape)
            return ChamferResult(cost, cost.long() if reduce else None, self.angles)
        cost = torch.cat(costs)
        return ChamferResult(cost, torch.cat(index) if reduce else None, self.angles.to(cost.device))


def chamfer_cost(
    edges: Edges,
    lengths: Sequence[float] | Tensor,
    widths: Sequence[float] | Tensor,
    num_orient: int = ChamferConfig.num_orient,
    tolerance_bins: int = ChamferConfig.tolerance_bins,
    max_distance: float | None = DEFAULT_MAX_DISTANCE,
    reduce: bool = True,
    **kwargs,
) -> ChamferResult:
    """Chamfer costs of ``N`` rectangle outlines at ``num_orient`` orientations (one-shot :class:`ChamferMatcher`).

    Args:
        edges: :class:`~torchpose.ops.edges.Edges` ``(T, H, W)``.
        lengths, widths: ``(N,)`` part sizes in pixels.
        num_orient: orientations over a half turn.
        tolerance_bins, max_distance: see :class:`ChamferMatcher`; other keywords are passed to it.
        reduce: best over orientations (``cost``, ``index`` ``(T, N, H, W)``) or all (``cost`` ``(T, N, O, H, W)``).

    Returns:
        :class:`ChamferResult`; ``cost`` = mean distance (pixels) of template points to the nearest edge of
        matching orientation, lower is better.
    """
    _check_edges(edges)
    kwargs.setdefault("device", edges.bins.device)
    if edges.magnitude.is_floating_point():
        kwargs.setdefault("dtype", edges.magnitude.dtype)
    m = ChamferMatcher(
        lengths, widths, tuple(edges.bins.shape[-2:]), num_orient, tolerance_bins, max_distance, **kwargs
    )
    return m(edges, reduce=reduce)


def rects_from_index(
    x: Tensor, y: Tensor, orient_index: Tensor, angles: Tensor, length: Tensor | float, width: Tensor | float
) -> Rects:
    """Rectangles centred at pixels ``(x, y)`` with angle ``angles[orient_index]`` (``(...)`` each).

    The angle is the template's, in ``[0, pi)``; ``angle + pi`` is the same rectangle with its ends swapped
    (see :func:`torchpose.ops.candidates.expand_directions`).
    """
    angles = torch.as_tensor(angles)
    dtype = angles.dtype if angles.is_floating_point() else torch.float32
    centre = torch.stack([torch.as_tensor(x), torch.as_tensor(y)], dim=-1).to(dtype=dtype, device=angles.device)
    ang = angles[torch.as_tensor(orient_index, device=angles.device).long()]
    return Rects(
        center=centre,
        angle=ang,
        length=torch.as_tensor(length, dtype=dtype, device=angles.device),
        width=torch.as_tensor(width, dtype=dtype, device=angles.device),
    )
