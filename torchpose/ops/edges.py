"""Oriented edges: elongated Gaussian derivatives per colour channel, max over channels, non-maximum
suppression along the gradient, a threshold, and orientation bins (thesis section 4.1.2, after Martin 2003).

Pipeline of :func:`oriented_edges` for frames ``(T, C, H, W)``:

1. ``x`` and ``y`` derivatives of each channel with elongated Gaussian derivative filters: the ``x`` filter
   differentiates a Gaussian of scale ``sigma`` along ``x`` and smooths with ``elongation * sigma`` along ``y``
   (along the edge); the ``y`` filter is its transpose. Separable, replicate padding at the image border.
2. Gradient magnitude and direction per channel. The derivative taps are normalised so that an ideal
   vertical or horizontal step of contrast ``c`` gives magnitude ``c`` (independent of ``sigma``): thresholds
   are in units of intensity contrast. Elongated x/y filters are biased for oblique edges (with
   ``elongation = 3`` a 45-degree step reads ~2x weaker and a 30-degree normal reads ~21 degrees); with
   ``correct=True`` (default) the exact inverse of that bias for a straight step edge is applied per pixel,
   which makes magnitude and direction isotropic (to a few percent / degrees). ``correct=False`` gives the
   raw ``sqrt(gx^2 + gy^2)`` and ``atan2(gy, gx)`` of the thesis / Martin's ``gmDetect``.
3. The maximum magnitude over channels, and the direction of that channel.
4. Non-maximum suppression along the gradient direction: a pixel is kept when its magnitude is ``>=`` the
   neighbour ahead and ``>`` the neighbour behind (the strict side breaks the tie of a 2-px plateau, so ideal
   steps give 1-px edges, on the darker side; ties within a relative 1e-5). ``interpolate=True`` (default, as in
   Martin's ``nonmax``) linearly interpolates the two pixels of the 8-neighbourhood straddling the gradient direction;
   ``False`` compares with the nearest of
   the 8 neighbours. Neighbours outside the image count as 0.
5. ``weight`` (e.g. a foreground probability ``(T, H, W)``) multiplies the magnitude after NMS; then the
   threshold, absolute (default; contrast units) or ``relative`` to each frame's largest weighted magnitude.
6. Orientation bins over the full turn of the gradient direction (polarity kept: dark-to-bright), ``num_bins``
   (24) bins **centred** on ``k * 360 / num_bins`` degrees (bin 0 = ``[-7.5, 7.5)`` degrees for 24 bins), so
   template angles on multiples of the bin width fall on bin centres. The chamfer matcher selects a bin and
   its opposite (``+ num_bins / 2``), which makes its selection polarity-free.

References:
    D. R. Martin. An Empirical Approach to Grouping and Segmentation. PhD thesis, UC Berkeley, 2003
    (``gmDetect`` / ``nonmax``).
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    L. Kitchen, A. Rosenfeld. Gray-level corner detection. Pattern Recognition Letters 1(2), 1982.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from torchpose.core.config import EdgesConfig
from torchpose.core.types import TensorData

__all__ = [
    "Edges",
    "oriented_edges",
    "derivative_kernels",
    "image_gradients",
    "gradient_polar",
    "nonmax_suppression",
    "orientation_bins",
]


@dataclass(frozen=True)
class Edges(TensorData):
    """Oriented edges of ``T`` frames.

    Attributes:
        magnitude: ``(T, H, W)`` gradient magnitude of the strongest channel (weighted by ``weight`` if given),
            at every pixel (before non-maximum suppression and threshold); contrast units.
        orientation: ``(T, H, W)`` gradient direction of that channel, radians in ``(-pi, pi]`` (towards the
            brighter side; image coordinates, ``y`` down).
        bins: ``(T, H, W)`` int64 orientation bin in ``[0, num_bins)`` at edge pixels, ``-1`` elsewhere.
        mask: ``(T, H, W)`` bool, the edge pixels (kept by NMS and above the threshold).
        num_bins: number of orientation bins over the full turn.
    """

    magnitude: Tensor
    orientation: Tensor
    bins: Tensor
    mask: Tensor
    num_bins: int = EdgesConfig.num_bins

    @property
    def shape(self) -> torch.Size:
        return self.mask.shape


def derivative_kernels(
    sigma: float, elongation: float = EdgesConfig.elongation, device=None, dtype=torch.float32
) -> tuple[Tensor, Tensor]:
    """1-D taps of the elongated derivative filter, both of one odd length ``2 R + 1``.

    Returns:
        ``(deriv, smooth)``: ``deriv[j] ~ j exp(-j^2 / 2 sigma^2)`` normalised so its positive half sums to 1
        (a unit step between pixels reads 1 on both sides), and ``smooth`` a Gaussian of scale
        ``elongation * sigma`` summing to 1; ``R = ceil(3 max(sigma, elongation sigma))``.
    """
    if not (sigma > 0 and elongation > 0):
        raise ValueError(f"edges: sigma and elongation must be > 0, got {sigma}, {elongation}")
    R = int(math.ceil(3.0 * max(sigma, elongation * sigma)))
    j = torch.arange(-R, R + 1, device=device, dtype=torch.float64)
    d = j * torch.exp(-(j**2) / (2.0 * sigma**2))
    d = d / d[j > 0].sum()
    s = torch.exp(-(j**2) / (2.0 * (elongation * sigma) ** 2))
    s = s / s.sum()
    return d.to(dtype), s.to(dtype)


#: frame pixels that the per-frame CPU steps (:func:`oriented_edges`, the foreground probability) take at once
FRAME_BLOCK_PIXELS = 1 << 18
#: pixels of the padded planes that :func:`image_gradients` filters at once on the CPU (about 1.2 MiB of float32)
_PLANE_BUDGET = 1 << 18


def frames_per_block(num_frames: int, height: int, width: int, device) -> int:
    """How many whole ``height x width`` frames a per-frame step takes at once: about
    :data:`FRAME_BLOCK_PIXELS` pixels on the CPU (at least one frame), so its temporaries stay in the cache;
    all ``num_frames`` elsewhere."""
    if torch.device(device).type != "cpu":
        return max(1, int(num_frames))
    return max(1, FRAME_BLOCK_PIXELS // max(1, int(height) * int(width)))


def image_gradients(
    frames: Tensor, sigma: float = EdgesConfig.sigma, elongation: float = EdgesConfig.elongation
) -> tuple[Tensor, Tensor]:
    """Elongated Gaussian ``x`` and ``y`` derivatives of every channel.

    Args:
        frames: ``(T, C, H, W)`` floating point.

    Returns:
        ``(gx, gy)``, each ``(T, C, H, W)``: ``gx > 0`` where intensity grows to the right, ``gy > 0`` downwards.
    """
    T, C, H, W = frames.shape
    d, s = derivative_kernels(sigma, elongation, device=frames.device, dtype=frames.dtype)
    L = d.numel()
    R = L // 2
    x = F.pad(frames.reshape(T * C, 1, H, W), (R, R, R, R), mode="replicate")[:, 0]  # (TC, H + 2R, W + 2R)
    # Separable, as sums of shifted slices (L multiply-adds per pass): 3.5x faster on the CPU than conv2d
    # with (1, L) and (L, 1) kernels, the same values to float rounding. A few planes at a time, so that the
    # 4 L passes over them stay in the cache (2.5x faster at 480x640 than all planes at once, same values).
    dx, sx = d.tolist(), s.tolist()
    gx = x.new_zeros(T * C, H, W)
    gy = x.new_zeros(T * C, H, W)
    step = max(1, _PLANE_BUDGET // x[0].numel()) if x.device.type == "cpu" else T * C
    along_x = x.new_empty(2, min(step, T * C), H + 2 * R, W)  # [derivative, smoothing] along x
    for p0 in range(0, T * C, step):
        xp = x[p0 : p0 + step]
        ax = along_x[:, : xp.shape[0]].zero_()
        for j in range(L):
            sl = xp[:, :, j : j + W]
            ax[0].add_(sl, alpha=dx[j])
            ax[1].add_(sl, alpha=sx[j])
        ox, oy = gx[p0 : p0 + step], gy[p0 : p0 + step]
        for j in range(L):  # then smoothing (for gx) / derivative (for gy) along y
            ox.add_(ax[0, :, j : j + H], alpha=sx[j])
            oy.add_(ax[1, :, j : j + H], alpha=dx[j])
    return gx.reshape(T, C, H, W), gy.reshape(T, C, H, W)


def gradient_polar(gx: Tensor, gy: Tensor, elongation: float = 1.0) -> tuple[Tensor, Tensor]:
    """Magnitude and direction of gradients measured by elongated x/y filters, with their bias undone.

    For a straight step of contrast ``c`` with unit normal ``n``, filters elongated by ``e`` read
    ``gx = c n_x / sqrt(n_x^2 + e^2 n_y^2)`` and ``gy = c n_y / sqrt(e^2 n_x^2 + n_y^2)``. This inverts that
    (closed form of a quadratic in ``n_y^2 / n_x^2``); ``elongation = 1`` is plain ``hypot`` / ``atan2``.

    Returns:
        ``(magnitude, direction)`` of the shapes of ``gx``; direction in ``(-pi, pi]``.
    """
    e2 = float(elongation) ** 2
    if e2 == 1.0:
        return torch.hypot(gx, gy), torch.atan2(gy, gx)
    A, B = gx * gx, gy * gy
    D = torch.sqrt((A - B) ** 2 + (4.0 * e2 * e2) * A * B)
    y_major = B >= A
    p = torch.where(y_major, 2.0 * e2 * A, (A - B) + D)  # ~ n_x^2
    q = torch.where(y_major, (B - A) + D, 2.0 * e2 * B)  # ~ n_y^2
    flat = (p + q) <= 0  # no gradient at all: direction 0, magnitude 0 (avoids 0 / 0)
    tot = torch.where(flat, torch.ones_like(p), p + q)
    u = torch.where(flat, torch.ones_like(p), p / tot)
    v = torch.where(flat, torch.zeros_like(q), q / tot)
    nx = torch.sqrt(u).copysign(gx)
    ny = torch.sqrt(v).copysign(gy)
    gain = u / (u + e2 * v) + v / (e2 * u + v)  # (gx^2 + gy^2) / c^2
    mag = torch.sqrt((A + B) / gain)
    return mag, torch.atan2(ny, nx)


#: Magnitudes at or below this (float rounding on flat regions) are never edges, whatever the threshold.
_MIN_MAGNITUDE = 1e-6
#: Relative tolerance under which NMS treats two magnitudes as tied.
_TIE_RTOL = 1e-5


def _neighbour_index(ox: Tensor, oy: Tensor) -> Tensor:
    return (oy + 1) * 3 + (ox + 1)


def nonmax_suppression(magnitude: Tensor, orientation: Tensor, interpolate: bool = True) -> Tensor:
    """Keep the pixels whose magnitude is a maximum along the gradient direction.

    Args:
        magnitude: ``(T, H, W)`` non-negative.
        orientation: ``(T, H, W)`` gradient direction, radians (``(cos, sin)`` in image coordinates, ``y`` down).
        interpolate: interpolate the two 8-neighbours straddling the direction (Martin 2003) instead of taking
            the nearest 8-neighbour.

    Returns:
        ``(T, H, W)`` bool: ``magnitude > 0``, ``>=`` the value ahead and ``>`` the value behind (outside = 0),
        values within a relative ``1e-5`` counting as ties (rounding in the interpolation must not split a
        plateau into two edges).
    """
    if magnitude.dim() != 3 or orientation.shape != magnitude.shape:
        raise ValueError(
            f"nonmax_suppression: need magnitude and orientation (T, H, W), got {tuple(magnitude.shape)}, "
            f"{tuple(orientation.shape)}"
        )
    T, H, W = magnitude.shape
    p = F.pad(magnitude, (1, 1, 1, 1))
    # nbrs[:, (oy + 1) * 3 + (ox + 1)] = magnitude at (x + ox, y + oy)
    nbrs = torch.stack(
        [p[:, 1 + oy : 1 + oy + H, 1 + ox : 1 + ox + W] for oy in (-1, 0, 1) for ox in (-1, 0, 1)], dim=1
    )
    c, s = torch.cos(orientation), torch.sin(orientation)

    def at(ox: Tensor, oy: Tensor) -> Tensor:
        return nbrs.gather(1, _neighbour_index(ox, oy)[:, None]).squeeze(1)

    if interpolate:
        one = torch.ones_like(c, dtype=torch.int64)
        sx = torch.where(c >= 0, one, -one)
        sy = torch.where(s >= 0, one, -one)
        ax, ay = c.abs(), s.abs()
        x_major = ax >= ay
        w = torch.where(x_major, ay / ax.clamp_min(1e-12), ax / ay.clamp_min(1e-12))
        zero = torch.zeros_like(sx)
        axis_x, axis_y = torch.where(x_major, sx, zero), torch.where(x_major, zero, sy)
        ahead = (1 - w) * at(axis_x, axis_y) + w * at(sx, sy)
        behind = (1 - w) * at(-axis_x, -axis_y) + w * at(-sx, -sy)
    else:
        k = torch.round(orientation / (math.pi / 4)).to(torch.int64) % 8
        ox = torch.round(torch.cos(k * (math.pi / 4))).to(torch.int64)
        oy = torch.round(torch.sin(k * (math.pi / 4))).to(torch.int64)
        ahead, behind = at(ox, oy), at(-ox, -oy)
    tol = _TIE_RTOL * magnitude
    return (magnitude > 0) & (magnitude >= ahead - tol) & (magnitude > behind + tol)


def orientation_bins(orientation: Tensor, num_bins: int = EdgesConfig.num_bins) -> Tensor:
    """Bin index in ``[0, num_bins)`` of directions (radians), bins centred on ``k * 2 pi / num_bins``."""
    width = 2.0 * math.pi / num_bins
    return torch.round(orientation / width).to(torch.int64) % num_bins


def oriented_edges(
    frames: Tensor,
    sigma: float = EdgesConfig.sigma,
    elongation: float = EdgesConfig.elongation,
    threshold: float = EdgesConfig.threshold,
    num_bins: int = EdgesConfig.num_bins,
    weight: Tensor | None = None,
    relative: bool = False,
    correct: bool = True,
    interpolate: bool = True,
) -> Edges:
    """Edges labelled with orientation bins (thesis 4.1.2, "Edges and orientation cues").

    Args:
        frames: ``(T, 3, H, W)`` colour or ``(T, 1, H, W)`` grey (any ``C >= 1``), floating point in ``[0, 1]``.
        sigma: derivative scale in pixels (across the edge).
        elongation: smoothing scale along the edge, in units of ``sigma`` (3 as in Martin 2003).
        threshold: minimum (weighted) magnitude of an edge pixel: contrast units (an ideal step of contrast
            ``c`` reads ``c``) or, with ``relative``, a fraction of each frame's largest weighted magnitude.
            Magnitudes ``<= 1e-6`` (rounding noise of flat regions) never count.
        num_bins: orientation bins over the full turn (even; 24 as in the thesis).
        weight: optional ``(T, H, W)`` factor (e.g. foreground probability) applied to the magnitude after NMS.
        relative: threshold relative to each frame's maximum instead of absolute.
        correct: undo the anisotropy of the elongated x/y filters (see the module docstring).
        interpolate: interpolated NMS (Martin 2003) instead of nearest-neighbour NMS.

    Returns:
        :class:`Edges` with ``(T, H, W)`` fields.

    Example:
        >>> img = torch.zeros(1, 1, 32, 32); img[..., 16:, :] = 1.0   # bright lower half
        >>> e = oriented_edges(img)
        >>> int(e.mask[0, :, 10].nonzero()[0]), int(e.bins[0, 15, 10])   # row 15, gradient down = bin 6
        (15, 6)
    """
    if not isinstance(frames, Tensor) or frames.dim() != 4 or frames.shape[1] < 1:
        raise ValueError(f"oriented_edges: frames must be (T, C, H, W), got {getattr(frames, 'shape', type(frames))}")
    if not frames.is_floating_point():
        raise TypeError(f"oriented_edges: frames must be floating point in [0, 1], got {frames.dtype}")
    if int(num_bins) < 2 or int(num_bins) % 2:
        raise ValueError(f"oriented_edges: num_bins must be even and >= 2, got {num_bins}")
    if threshold < 0:
        raise ValueError(f"oriented_edges: threshold must be >= 0, got {threshold}")
    T, C, H, W = frames.shape
    if weight is not None and tuple(weight.shape) != (T, H, W):
        raise ValueError(f"oriented_edges: weight must be (T, H, W) = {(T, H, W)}, got {tuple(weight.shape)}")
    step = frames_per_block(T, H, W, frames.device)
    if step < T:  # every step is per frame: a few frames at a time keep the temporaries in the cache
        parts = [
            oriented_edges(
                frames[t0 : t0 + step],
                sigma,
                elongation,
                threshold,
                num_bins,
                None if weight is None else weight[t0 : t0 + step],
                relative,
                correct,
                interpolate,
            )
            for t0 in range(0, T, step)
        ]
        return Edges(
            *(torch.cat([getattr(e, k) for e in parts]) for k in ("magnitude", "orientation", "bins", "mask")),
            num_bins=int(num_bins),
        )
    gx, gy = image_gradients(frames, sigma, elongation)
    mag, ori = gradient_polar(gx, gy, elongation if correct else 1.0)  # (T, C, H, W)
    mag, best = mag.max(dim=1)
    ori = ori.gather(1, best[:, None]).squeeze(1)
    keep = nonmax_suppression(mag, ori, interpolate=interpolate)
    if weight is not None:
        mag = mag * weight.to(mag)
    if relative:
        thr = threshold * mag.flatten(1).amax(dim=1).view(T, 1, 1)
    else:
        thr = torch.as_tensor(threshold, dtype=mag.dtype, device=mag.device)
    mask = keep & (mag >= thr) & (mag > _MIN_MAGNITUDE)
    bins = torch.where(mask, orientation_bins(ori, int(num_bins)), torch.full_like(best, -1))
    return Edges(magnitude=mag, orientation=ori, bins=bins, mask=mask, num_bins=int(num_bins))
