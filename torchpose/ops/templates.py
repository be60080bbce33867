"""Rotated filter banks: rectangle templates rendered on odd canvases and rotated in one batched call.

Conventions:

* A template is a ``(k, k)`` canvas (``k`` odd) whose centre pixel ``((k - 1) / 2, (k - 1) / 2)`` is the
  template's centre. Its long axis at angle 0 lies along ``+x``.
* An angle ``theta`` (radians) turns the long axis to the direction ``(cos theta, sin theta)`` in image
  coordinates (``y`` down), i.e. positive angles turn **clockwise on screen**, as in
  :class:`torchpose.core.types.Rects`. (kornia's :func:`kornia.geometry.rotate` turns counter-clockwise on screen for
  positive degrees; we pass
  ``-degrees(theta)``.)
* Rectangles are symmetric under a half turn, so ``theta`` and ``theta + pi`` give the same template;
  :func:`orientations` defaults to ``num`` angles over a half turn.

Rendering is by area coverage (each pixel is the fraction of ``samples x samples`` sub-pixel points inside the
shape), and :func:`rotate_bank` can rotate at ``supersample`` times the resolution and average-pool back:
bilinear rotation of 1-px outlines otherwise loses up to ~40% of their mass at diagonal angles.

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    P. F. Felzenszwalb, D. P. Huttenlocher. Pictorial Structures for Object Recognition. IJCV 61(1), 2005.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from torchpose.core.config import ChamferConfig

__all__ = ["orientations", "canvas_size", "rect_outline", "rect_filled", "rotate_bank", "rect_bank"]


def orientations(num: int, half_turn: bool = True, device=None, dtype=torch.float32) -> Tensor:
    """``num`` equally spaced angles ``k * pi / num`` (``half_turn``) or ``k * 2 pi / num``, radians.

    Args:
        num: number of orientations (> 0).
        half_turn: cover ``[0, pi)`` (enough for rectangles, which are symmetric under a half turn)
            instead of ``[0, 2 pi)``.

    Returns:
        ``(num,)`` angles.

    Example:
        >>> [round(math.degrees(a)) for a in orientations(4).tolist()]
        [0, 45, 90, 135]
    """
    if int(num) <= 0:
        raise ValueError(f"orientations: num must be > 0, got {num}")
    span = math.pi if half_turn else 2.0 * math.pi
    return torch.arange(int(num), device=device, dtype=dtype) * (span / int(num))


def canvas_size(length: float, width: float, margin: float = 1.0) -> int:
    """The smallest odd canvas side that holds a ``length x width`` rectangle (plus ``margin`` on every side)
    at any rotation: ``odd(ceil(hypot(length, width) + 2 margin))``."""
    k = int(math.ceil(math.hypot(float(length), float(width)) + 2.0 * float(margin)))
    return k + 1 - k % 2


def _subpixel_grid(size: int, samples: int, device, dtype) -> tuple[Tensor, Tensor]:
    """Coordinates ``(u, v)`` relative to the canvas centre of ``samples^2`` sub-points per pixel:
    two tensors ``(size, samples, size, samples)``."""
    c = (size - 1) / 2.0
    offs = (torch.arange(samples, device=device, dtype=dtype) + 0.5) / samples - 0.5
    pix = torch.arange(size, device=device, dtype=dtype) - c
    coord = pix[:, None] + offs[None, :]  # (size, samples)
    v = coord[:, :, None, None].expand(size, samples, size, samples)  # rows (y)
    u = coord[None, None, :, :].expand(size, samples, size, samples)  # columns (x)
    return u, v


def _check_size(length: float, width: float, size: int | None, margin: float) -> int:
    if not (float(length) > 0 and float(width) > 0):
        raise ValueError(f"template length and width must be > 0, got {length}, {width}")
    if size is None:
        return canvas_size(length, width, margin)
    size = int(size)
    if size <= 0 or size % 2 == 0:
        raise ValueError(f"template canvas size must be a positive odd integer, got {size}")
    return size


def rect_filled(
    length: float,
    width: float,
    size: int | None = None,
    samples: int = 4,
    device=None,
    dtype=torch.float32,
) -> Tensor:
    """A filled ``length x width`` rectangle centred on a ``(size, size)`` canvas, long axis along ``+x``.

    Each pixel holds the fraction of its area inside the rectangle (``samples x samples`` sub-points), so
    the template's mass is ``~ length * width``.

    Args:
        length, width: pixels.
        size: odd canvas side; default :func:`canvas_size` (room for every rotation).
        samples: sub-points per pixel per axis (anti-aliasing).

    Returns:
        ``(size, size)`` template.
    """
    size = _check_size(length, width, size, 1.0)
    u, v = _subpixel_grid(size, int(samples), device, dtype)
    inside = (u.abs() <= 0.5 * length) & (v.abs() <= 0.5 * width)
    return inside.to(dtype).mean(dim=(1, 3))


def rect_outline(
    length: float,
    width: float,
    thickness: float = 1.0,
    short_sides: bool = ChamferConfig.short_sides,
    size: int | None = None,
    samples: int = 4,
    device=None,
    dtype=torch.float32,
) -> Tensor:
    """The outline of a ``length x width`` rectangle, long axis along ``+x``, centred on a ``(size, size)`` canvas.

    The outline is a band of ``thickness`` pixels centred on the rectangle's boundary: the two **long sides**
    (``|v| - width / 2`` within ``thickness / 2``, ``|u| <= length / 2``) and, with ``short_sides``, the two
    short sides (``|u| - length / 2`` within ``thickness / 2``, ``|v| <= width / 2``). The default omits the
    short sides: limbs meet their neighbours at the joints, where there is no edge to match
    (the chamfer matcher of :mod:`torchpose.ops.chamfer` pairs short sides with edges of the other orientation).
    Pixels hold area coverage (``samples x samples`` sub-points), so the mass is ``~ 2 length thickness``.

    Args:
        length, width: pixels (of the rectangle, not of the band).
        thickness: band width in pixels.
        short_sides: include the two short sides.
        size: odd canvas side; default :func:`canvas_size` with room for the band.
        samples: sub-points per pixel per axis.

    Returns:
        ``(size, size)`` template.

    Example:
        >>> t = rect_outline(20, 8)
        >>> t.shape, round(float(t.sum()))
        (torch.Size([25, 25]), 40)
    """
    if not float(thickness) > 0:
        raise ValueError(f"rect_outline: thickness must be > 0, got {thickness}")
    size = _check_size(length, width, size, 1.0 + 0.5 * float(thickness))
    u, v = _subpixel_grid(size, int(samples), device, dtype)
    ht = 0.5 * float(thickness)
    band = ((v.abs() - 0.5 * width).abs() <= ht) & (u.abs() <= 0.5 * length)
    if short_sides:
        band = band | (((u.abs() - 0.5 * length).abs() <= ht) & (v.abs() <= 0.5 * width))
    return band.to(dtype).mean(dim=(1, 3))


def rotate_bank(kernels: Tensor, angles: Tensor, supersample: int = 4, mode: str = "bilinear") -> Tensor:
    """Rotate each of ``N`` square kernels to each of ``O`` angles in ONE :func:`kornia.geometry.rotate` call
    (the kernels are the channels of one image per angle, so one sampling grid serves all ``N``).

    Args:
        kernels: ``(N, k, k)`` (or ``(k, k)``) templates, ``k`` odd, centre ``((k - 1) / 2, (k - 1) / 2)``.
        angles: ``(O,)`` radians, our convention: the template's ``+x`` axis goes to ``(cos a, sin a)`` with
            ``y`` down (clockwise on screen).
        supersample: if > 1, each kernel is upsampled by pixel replication to ``(s k, s k)``, rotated there
            and average-pooled back (preserves the mass of thin outlines to a few percent; the centre maps to
            the same point). 1 rotates at the kernel's own resolution.
        mode: interpolation of the rotation, ``"bilinear"`` or ``"nearest"``.

    Returns:
        ``(N, O, k, k)`` rotated kernels (``(O, k, k)`` for a 2-D input), same device and dtype.

    Example:
        >>> bank = rotate_bank(rect_outline(20, 8), orientations(12))
        >>> bank.shape
        torch.Size([12, 25, 25])
    """
    import kornia

    squeeze = kernels.dim() == 2
    if squeeze:
        kernels = kernels[None]
    if kernels.dim() != 3 or kernels.shape[-1] != kernels.shape[-2]:
        raise ValueError(f"rotate_bank: kernels must be (N, k, k) square, got {tuple(kernels.shape)}")
    k = kernels.shape[-1]
    if k % 2 == 0:
        raise ValueError(f"rotate_bank: use odd canvases (rotation centre (k-1)/2), got k={k}")
    if not kernels.is_floating_point():
        raise TypeError(f"rotate_bank: kernels must be floating point, got {kernels.dtype}")
    angles = torch.as_tensor(angles, device=kernels.device, dtype=kernels.dtype).reshape(-1)
    s = int(supersample)
    if s < 1:
        raise ValueError(f"rotate_bank: supersample must be >= 1, got {supersample}")
    N, O = kernels.shape[0], angles.shape[0]
    x = kernels
    if s > 1:
        x = x.repeat_interleave(s, dim=-1).repeat_interleave(s, dim=-2)
    K = x.shape[-1]
    # The N kernels are the channels of one image per angle: one sampling grid per angle, not per kernel
    # (grid_sample applies a grid to every channel alike, so the result is the same as N x O images).
    x = x[None].expand(O, N, K, K)
    deg = -angles * (180.0 / math.pi)  # kornia: positive = counter-clockwise on screen
    centre = torch.full((O, 2), (K - 1) / 2.0, device=x.device, dtype=x.dtype)
    y = kornia.geometry.rotate(x, deg, center=centre, mode=mode, padding_mode="zeros", align_corners=True)
    if s > 1:
        y = F.avg_pool2d(y, kernel_size=s, stride=s)
    y = y.transpose(0, 1).contiguous()  # (N, O, k, k)
    return y[0] if squeeze else y


def rect_bank(
    lengths: Sequence[float] | Tensor,
    widths: Sequence[float] | Tensor,
    angles: Tensor,
    kind: str = "outline",
    size: int | None = None,
    supersample: int = 4,
    device=None,
    dtype=torch.float32,
    **kwargs,
) -> Tensor:
    """Rectangle templates of ``N`` sizes on one common odd canvas, rotated to ``O`` angles.

    Args:
        lengths, widths: ``(N,)`` pixels.
        angles: ``(O,)`` radians (see :func:`rotate_bank`).
        kind: ``"outline"`` (:func:`rect_outline`, extra ``kwargs`` passed on) or ``"filled"`` (:func:`rect_filled`).
        size: odd canvas side; default the largest :func:`canvas_size` needed.
        supersample: see :func:`rotate_bank`.

    Returns:
        ``(N, O, k, k)`` templates.
    """
    if kind not in ("outline", "filled"):
        raise ValueError(f"rect_bank: kind must be 'outline' or 'filled', got {kind!r}")
    lengths = [float(v) for v in torch.as_tensor(lengths).reshape(-1).tolist()]
    widths = [float(v) for v in torch.as_tensor(widths).reshape(-1).tolist()]
    if len(lengths) != len(widths) or not lengths:
        raise ValueError(f"rect_bank: need as many lengths as widths (>0), got {len(lengths)} and {len(widths)}")
    if size is None:
        margin = 1.0 + 0.5 * float(kwargs.get("thickness", 1.0)) if kind == "outline" else 1.0
        size = max(canvas_size(l, w, margin) for l, w in zip(lengths, widths))
    render = rect_outline if kind == "outline" else rect_filled
    base = torch.stack([render(l, w, size=size, device=device, dtype=dtype, **kwargs) for l, w in zip(lengths, widths)])
    return rotate_bank(base, torch.as_tensor(angles, device=base.device, dtype=dtype), supersample=supersample)
