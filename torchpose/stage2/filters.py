"""Colour-based part potentials of the detection stage (thesis 5.1, eqs. 5.1.2-5.1.7).

Each part type ``i`` has a probability map ``I_i = P(part i | colour)``
(:func:`torchpose.model.appearance.part_probability_maps`, eq. 5.1.1). A candidate ``x_i = (x, y, theta)`` is scored
by an **interior** filter ``H_i1`` acting on ``1 - I_i``
(part pixels missing inside the part) and an **exterior** filter ``H_i2`` acting on ``I_i`` (part pixels in the
two flanking rectangles), both rotated to ``theta``:

.. math::

    \\Phi_i(x_i) = \\exp\\Big(-\\frac{[(1 - I_i) \\star H_{i1}(\\theta)](x, y) + [I_i \\star H_{i2}(\\theta)](x, y)}
                                  {\\mathrm{length}_i \\cdot \\mathrm{width}_i \\cdot k}\\Big)           \\quad (5.1.3)

    \\Phi_{head}(x) = \\exp\\Big(-\\frac{[(1 - I_{head}) \\star f_1](x, y) + [I_{head} \\star f_2](x, y)}
                                  {k}\\Big)                                               \\quad (5.1.7)

**Limb filters** (torso, arms, legs; 5.1.2), on an odd canvas, long axis along ``+x`` at angle 0:

* interior ``H1 = A g`` on the part's ``length x width`` rectangle, zero ("black") on the two flanking rectangles,
  with ``g = exp(-[along^2 / (2 s_l) + across^2 / (2 s_w)])`` centred on the part, ``A = length * width``,
  ``s_l = 0.2 length^2``, ``s_w = 0.2 width^2``;
* exterior ``H2``: zero on the part, "white" on the two flanking rectangles of the part's size (one on either side
  across its width, touching its long sides, as :func:`torchpose.ops.raster.flank_rects`).

**Head filters** (5.1.4-5.1.6), one orientation (thesis: "a square ... parameterised with a single orientation
theta = 0"; the filter is rotation invariant anyway), on a ``(4 w + 1)^2`` canvas (``x_0 = y_0 = (4 w + 1) / 2``,
its centre), ``w = `` head width: ``f = A_1 G_1 - A_2 G_2`` (a difference of Gaussians), ``A_1 = 1``,
``A_2 = 0.5``, ``s_1 = 0.25 w^2``, ``s_2 = 0.5 w^2``, ``f_1 = max(f, 0)``, ``f_2 = max(-f, 0)``.

Readings of the thesis's text (documented choices, each switchable):

1. **Spreads are variances** (``spread="variance"``, default). The thesis writes the exponent as
   ``(x - x_0) / (2 sigma_x^2)`` with ``sigma_x = 0.2 width^2``; the missing square on ``x - x_0`` is a typo, and
   ``0.2 width^2`` has units of pixels^2, so it is the variance: std ``= sqrt(0.2) width ~ 0.45 width``. The
   head's constants confirm it: with variances ``A_1 s_1 = A_2 s_2`` (``1 x 0.25 = 0.5 x 0.5``), so the
   difference of Gaussians integrates to zero (interior and exterior balanced, a Mexican hat whose zero crossing
   is at ``r = w sqrt(ln 2) ~ 0.83 w``). ``spread="std"`` reads the constants as standard deviations
   (``0.2 width`` etc.) instead.
2. **The head's f has A_2 with a minus sign.** With ``A_1, A_2 > 0`` added, ``f > 0`` everywhere and ``f_2`` would
   be identically zero, while Figure 5.4(g) shows a non-empty exterior filter.
3. **"White" flanks have the interior's amplitude** (``flank_weight="thesis"``): both filters are drawn at the same
   amplitude ``A = length * width`` (Figures 5.2(b), (g)), so after the division by ``length * width`` an interior
   pixel weighs ``g <= 1`` and a flank pixel weighs 1: the flanks' total (``2 L W``) is ~2.9x the interior's
   (``~0.68 L W``). (Reading "white" as 1 while the Gaussian peaks at ``L W`` would make the exterior filter
   negligible, ~0.5% of the interior for a torso, contrary to its stated purpose; pass per-type floats to
   ``flank_weight`` to try it.) ``flank_weight="balanced"``
   scales each exterior filter so that its total weight equals
   its interior filter's total: same-coloured neighbours (leg beside leg, arm on the torso) fill a part's flanks
   and, weighted as written, bury correct limbs. For the head, "balanced" scales ``f_2`` to ``sum f_1`` (a small
   correction of the canvas truncation: the DoG is balanced by construction).
4. **The image is background outside its borders**: ``I = 0`` off the image (``1 - I = 1``), so an interior
   reaching past the border is penalised and flanks past the border are not.

**One filter plus a constant.** Both terms are linear in ``I`` (``I`` zero-padded):
``(1 - I) * H1 = sum(H1) - I * H1``, so

.. math::

    \\log \\Phi_i = -\\frac{(1 - I) \\star H_1 + I \\star H_2}{n_i k} = I \\star K_i - c_i, \\qquad
    K_i = \\frac{H_1 - H_2}{n_i k}, \\quad c_i = \\frac{\\sum H_1}{n_i k}

with ``n_i = length_i * width_i`` for limbs and ``n_head = 1``; filters are stored already divided by ``n_i``
(limb interior peak 1, flank weight 1 under "thesis"). One correlation of the six maps with the 72 kernels
``K`` (6 types x 12 orientations, kernel ``f`` reading map ``f // 12``) by FFT with cached spectra
(:class:`torchpose.ops.conv.FilterBank`), minus the constants, gives every potential.

**Sign convention and thresholds.** :func:`part_potentials` returns **log-potentials** ``log Phi_i`` (higher is
better, ``<= 0`` for ``I`` in ``[0, 1]``, 0 for a perfect match). The thesis keeps candidates with
``Phi_i >= thresh_i`` (Table 6.1: ``thresh_i = exp(-3.0)`` for torsos, ``exp(-1.0 .. -5.0)`` for other parts);
that is ``log Phi_i >= log(thresh_i)``, so pass ``thresholds = -3.0`` etc. to :func:`candidates_from_potentials`
(equivalently, a limb's cost ``[(1 - I) * H1 + I * H2] / (L W)`` must be at most ``3 k``). The image likelihood of
eq. 5.2.1 over a frame's candidates is then ``softmax(log Phi)`` (the annealing ``k`` is already inside
``Phi``; the thesis's ``exp(-Phi / k)`` there reuses the letter for the cost).

The head's potential is defined at orientation 0 only: ``pot[:, 1, 0]`` holds it and ``pot[:, 1, 1:]`` is
``-inf`` (no candidate); its other 11 correlations are never run (the bank's ``used``, filled with ``-inf``).

The thesis gives no value for ``k`` (default 1.0) and uses a binary ``I`` (``Y_i``, pixels with likelihood above
0.5, eq. 5.1.1): pass ``binarize=0.5`` for that; the default keeps the probabilities. For scale: with ``k = 1``
the costs are in (Gaussian-weighted) pixels, so a 36 x 18 torso whose every pixel reads ``p = 0.9`` scores about
``-0.1 x 0.68 x 648 = -44``; Table 6.1's thresholds (``-1 .. -5``) presume a binary, clean ``I`` or ``k >> 1``.

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    P. F. Felzenszwalb, D. P. Huttenlocher. Pictorial Structures for Object Recognition. IJCV 61(1), 2005.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from torchpose.core.body import PART_TYPES, PARTS, Body
from torchpose.core.config import DetectConfig
from torchpose.core.types import Candidates, Rects
from torchpose.ops.candidates import sparse_candidates
from torchpose.ops.conv import FilterBank, fold_spectrum
from torchpose.ops.templates import canvas_size, orientations, rect_filled, rotate_bank

__all__ = [
    "LIMB_VARIANCE",
    "HEAD_AMPLITUDES",
    "HEAD_VARIANCES",
    "HEAD_ANGLE",
    "type_sizes",
    "limb_filters",
    "head_filters",
    "PartFilterBank",
    "part_filter_bank",
    "PartFilters",
    "part_potentials",
    "candidates_from_potentials",
]

#: Spread of the limb Gaussian (eq. 5.1.2) per unit size squared: ``s_x = 0.2 width^2``, ``s_y = 0.2 length^2``.
LIMB_VARIANCE: float = 0.2
#: ``(A_1, A_2)`` of the head's difference of Gaussians (eq. 5.1.4); ``A_2`` enters with a minus sign.
HEAD_AMPLITUDES: tuple[float, float] = (1.0, 0.5)
#: ``(s_1, s_2)`` of the head's Gaussians per unit width squared (eq. 5.1.4).
HEAD_VARIANCES: tuple[float, float] = (0.25, 0.5)
#: Angle given to head candidates (radians): upright, neck below the head top (types.Rects convention). The
#: thesis's head is an unoriented square ("single orientation 0"); see :func:`candidates_from_potentials`.
HEAD_ANGLE: float = -math.pi / 2

_HEAD = PART_TYPES.index("head")
#: index in PARTS of the first part of each type (sizes are per type)
_TYPE_PART = {t: PARTS.index(t if t in ("torso", "head") else f"{t}_1") for t in PART_TYPES}
_SPREADS = ("variance", "std")


def type_sizes(body: Body) -> tuple[Tensor, Tensor]:
    """``(lengths (6,), widths (6,))`` of the part types in :data:`~torchpose.core.body.PART_TYPES` order
    (``body.length[i]``, ``body.width[i]`` of torso, head, upper_arm_1, lower_arm_1, upper_leg_1, lower_leg_1)."""
    if not isinstance(body, Body):
        raise TypeError(f"body must be a torchpose.core.body.Body, got {type(body).__name__}")
    idx = torch.tensor([_TYPE_PART[t] for t in PART_TYPES])
    return body.length[idx].float(), body.width[idx].float()


def _variance(c: float, size: float, spread: str) -> float:
    if spread not in _SPREADS:
        raise ValueError(f"spread must be one of {_SPREADS}, got {spread!r}")
    return c * size * size if spread == "variance" else (c * size) ** 2


def _subpixel_coords(size: int, samples: int, device, dtype) -> Tensor:
    """``(size * samples,)`` sub-point coordinates relative to the canvas centre (pixel-major)."""
    offs = (torch.arange(samples, device=device, dtype=dtype) + 0.5) / samples - 0.5
    pix = torch.arange(size, device=device, dtype=dtype) - (size - 1) / 2.0
    return (pix[:, None] + offs[None, :]).reshape(-1)


def limb_filters(
    length: float,
    width: float,
    size: int | None = None,
    spread: str = DetectConfig.spread,
    samples: int = 4,
    device=None,
    dtype=torch.float32,
) -> tuple[Tensor, Tensor]:
    """Unrotated interior and exterior filters of one limb (eq. 5.1.2), divided by ``A = length * width``.

    Long axis along ``+x``, centred on an odd ``(size, size)`` canvas; each pixel is the mean over
    ``samples x samples`` sub-points (area coverage of the rectangles, Gaussian averaged over the pixel).

    Args:
        length, width: the part's size in pixels.
        size: odd canvas side; default :func:`~torchpose.ops.templates.canvas_size` of the ``length x 3 width``
            part-plus-flanks rectangle (room for every rotation).
        spread: ``"variance"`` (``s = 0.2 size^2`` is the variance, default) or ``"std"`` (``0.2 size`` the std).
        samples: sub-points per pixel per axis.

    Returns:
        ``(interior, exterior)``, each ``(size, size)``: ``interior = g`` on the part (peak 1 at the centre),
        zero on the flanks; ``exterior = 1`` on the two flanks (``width/2 < |across| <= 3 width/2``,
        ``|along| <= length/2``), zero on the part. ``exterior.sum() ~ 2 length width``.

    Example:
        >>> inner, outer = limb_filters(20, 8)
        >>> inner.shape, round(float(outer.sum()))
        (torch.Size([35, 35]), 320)
    """
    length, width = float(length), float(width)
    if not (length > 0 and width > 0):
        raise ValueError(f"limb_filters: length and width must be > 0, got {length}, {width}")
    if size is None:
        size = canvas_size(length, 3.0 * width)
    size = int(size)
    if size <= 0 or size % 2 == 0:
        raise ValueError(f"limb_filters: size must be a positive odd integer, got {size}")
    s = int(samples)
    c = _subpixel_coords(size, s, device, dtype)
    u, v = c[None, :], c[:, None]  # along (x, columns), across (y, rows)
    var_l, var_w = _variance(LIMB_VARIANCE, length, spread), _variance(LIMB_VARIANCE, width, spread)
    inside = (u.abs() <= 0.5 * length) & (v.abs() <= 0.5 * width)
    g = torch.exp(-(u * u) / (2.0 * var_l) - (v * v) / (2.0 * var_w)) * inside.to(dtype)
    interior = g.reshape(size, s, size, s).mean(dim=(1, 3))
    exterior = rect_filled(length, 3.0 * width, size=size, samples=s, device=device, dtype=dtype) - rect_filled(
        length, width, size=size, samples=s, device=device, dtype=dtype
    )
    return interior, exterior.clamp_(min=0.0)


def head_filters(
    width: float, size: int | None = None, spread: str = DetectConfig.spread, device=None, dtype=torch.float32
) -> tuple[Tensor, Tensor]:
    """The head's interior ``f_1`` and exterior ``f_2`` (eqs. 5.1.4-5.1.6), sampled at pixel centres.

    Args:
        width: the head's width ``w`` in pixels.
        size: odd canvas side; default ``2 round(2 w) + 1`` (the thesis's ``4 w + 1``, centre ``(4 w + 1) / 2``).
        spread: see :func:`limb_filters`.

    Returns:
        ``(f1, f2)``, each ``(size, size)``, ``f = A_1 G_1 - A_2 G_2``, ``f1 = max(f, 0)`` (peak
        ``A_1 - A_2 = 0.5`` at the centre), ``f2 = max(-f, 0)``; disjoint supports.

    Example:
        >>> f1, f2 = head_filters(10)
        >>> f1.shape, float(f1.max())
        (torch.Size([41, 41]), 0.5)
    """
    w = float(width)
    if not w > 0:
        raise ValueError(f"head_filters: width must be > 0, got {width}")
    if size is None:
        size = 2 * int(round(2.0 * w)) + 1
    size = int(size)
    if size <= 0 or size % 2 == 0:
        raise ValueError(f"head_filters: size must be a positive odd integer, got {size}")
    c = torch.arange(size, device=device, dtype=dtype) - (size - 1) / 2.0
    r2 = c[None, :] ** 2 + c[:, None] ** 2
    (a1, a2), (c1, c2) = HEAD_AMPLITUDES, HEAD_VARIANCES
    f = a1 * torch.exp(-r2 / (2.0 * _variance(c1, w, spread))) - a2 * torch.exp(-r2 / (2.0 * _variance(c2, w, spread)))
    return f.clamp(min=0.0), (-f).clamp(min=0.0)


def _pad_to(x: Tensor, size: int) -> Tensor:
    p = (size - x.shape[-1]) // 2
    return F.pad(x, (p, p, p, p)) if p > 0 else x


@dataclass(frozen=True)
class PartFilterBank:
    """Interior and exterior filters of the six part types at ``O`` orientations, on one odd canvas.

    Filters are stored divided by the normaliser ``n_i`` of eqs. 5.1.3 / 5.1.7 (``length * width`` for limbs,
    1 for the head) but not by ``k``. The head's row repeats its one (rotation-invariant) filter ``O`` times.

    Attributes:
        interior: ``(6, O, k, k)`` ``H_1 / n_i`` (acts on ``1 - I``).
        exterior: ``(6, O, k, k)`` ``H_2 / n_i`` (acts on ``I``), weighted by ``flank_weight``.
        angles: ``(O,)`` radians, ``templates.orientations(O)`` (``pi / 2`` = vertical long axis, y down).
        lengths, widths: ``(6,)`` part type sizes (pixels).
        k: annealing constant of eqs. 5.1.3 / 5.1.7.
    """

    interior: Tensor
    exterior: Tensor
    angles: Tensor
    lengths: Tensor
    widths: Tensor
    k: float

    @property
    def combined(self) -> Tensor:
        """``(6, O, k, k)`` ``K = (H_1 - H_2) / (n_i k)``: ``log Phi = I * K - constant``."""
        return (self.interior - self.exterior) / self.k

    @property
    def constant(self) -> Tensor:
        """``(6, O)`` ``c = sum(H_1) / (n_i k)``."""
        return self.interior.sum(dim=(-2, -1)) / self.k


def _check_flank_weight(flank_weight) -> str | Tensor:
    """``"thesis"`` / ``"balanced"`` or a float64 tensor of 1 or 6 weights; raises ValueError otherwise."""
    if isinstance(flank_weight, str):
        if flank_weight in ("thesis", "balanced"):
            return flank_weight
        raise ValueError(f"flank_weight must be 'thesis', 'balanced', a number or 6 numbers, got {flank_weight!r}")
    try:
        w = torch.as_tensor(flank_weight, dtype=torch.float64).reshape(-1)
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(
            f"flank_weight must be 'thesis', 'balanced', a number or 6 numbers, got {flank_weight!r}"
        ) from err
    if w.numel() not in (1, len(PART_TYPES)) or not bool(torch.isfinite(w).all() & (w >= 0).all()):
        raise ValueError(
            f"flank_weight must be 'thesis', 'balanced' or 1 or 6 finite numbers >= 0, got {flank_weight!r}"
        )
    return w


def _flank_scale(flank_weight: str | Tensor, interior: Tensor, exterior: Tensor) -> Tensor:
    """Exterior filters ``(6, O, k, k)`` reweighted as the checked ``flank_weight`` says."""
    if isinstance(flank_weight, str):
        if flank_weight == "thesis":
            return exterior
        tot_i = interior.sum(dim=(-2, -1), keepdim=True)
        tot_e = exterior.sum(dim=(-2, -1), keepdim=True)
        return exterior * (tot_i / tot_e.clamp(min=torch.finfo(exterior.dtype).tiny))
    return exterior * flank_weight.to(device=exterior.device, dtype=exterior.dtype).reshape(-1, 1, 1, 1)


def part_filter_bank(
    body: Body,
    num_orient: int = DetectConfig.num_orient,
    flank_weight: str | float | Sequence[float] = DetectConfig.flank_weight,
    k: float = 1.0,
    spread: str = DetectConfig.spread,
    supersample: int = 4,
    device=None,
    dtype=torch.float32,
) -> PartFilterBank:
    """The rotated interior/exterior filters of every part type of ``body`` (thesis 5.1).

    Args:
        body: part sizes (``body.length[i]``, ``body.width[i]`` per type, see :func:`type_sizes`).
        num_orient: orientations over a half turn (thesis: 12, ``theta = a 15 deg``, ``a = 1 .. 12``; the same set
            as ``0, 15, .., 165`` modulo the half turn, which is what :func:`~torchpose.ops.templates.orientations`
        gives). flank_weight: ``"thesis"`` (flank pixels weigh as the interior's peak; see the module docstring),
            ``"balanced"`` (each exterior filter's total = its interior's total, per orientation), or a number /
            6 numbers (per type in PART_TYPES order) multiplying the thesis's exterior (``1.0`` = thesis).
        k: annealing constant (> 0; the thesis gives no value).
        spread: ``"variance"`` (default) or ``"std"``, see :func:`limb_filters`.
        supersample: rotation supersampling of :func:`~torchpose.ops.templates.rotate_bank`.

    Returns:
        :class:`PartFilterBank`; the five limb types' filters rotated in one kornia call.
    """
    if not float(k) > 0 or not math.isfinite(float(k)):
        raise ValueError(f"k must be a finite number > 0, got {k}")
    if spread not in _SPREADS:
        raise ValueError(f"spread must be one of {_SPREADS}, got {spread!r}")
    flank_weight = _check_flank_weight(flank_weight)
    lengths, widths = type_sizes(body)
    angles = orientations(int(num_orient), device=device, dtype=dtype)
    limbs = [n for n in range(len(PART_TYPES)) if n != _HEAD]
    sizes = [canvas_size(float(lengths[n]), 3.0 * float(widths[n])) for n in limbs]
    f1, f2 = head_filters(float(widths[_HEAD]), spread=spread, device=device, dtype=dtype)
    size = max(sizes + [f1.shape[-1]])
    bases = []
    for n in limbs:
        inner, outer = limb_filters(
            float(lengths[n]), float(widths[n]), size=size, spread=spread, device=device, dtype=dtype
        )
        bases += [inner, outer]
    rot = rotate_bank(torch.stack(bases), angles, supersample=supersample)  # (2 x 5, O, k, k)
    rot = rot.clamp_(min=0.0).reshape(len(limbs), 2, -1, size, size)
    O = angles.shape[0]
    interior = torch.empty(len(PART_TYPES), O, size, size, device=rot.device, dtype=dtype)
    exterior = torch.empty_like(interior)
    interior[limbs], exterior[limbs] = rot[:, 0], rot[:, 1]
    interior[_HEAD] = _pad_to(f1, size).expand(O, size, size)
    exterior[_HEAD] = _pad_to(f2, size).expand(O, size, size)
    exterior = _flank_scale(flank_weight, interior, exterior)
    return PartFilterBank(
        interior,
        exterior,
        angles,
        lengths.to(device=rot.device, dtype=dtype),
        widths.to(device=rot.device, dtype=dtype),
        float(k),
    )


class PartFilters:
    """The potentials of eqs. 5.1.3 / 5.1.7 for one body and one image size (filters and FFT spectra built once).

    Args:
        body: part sizes.
        image_size: ``(H, W)`` of the probability maps.
        num_orient, flank_weight, k, spread, supersample: see :func:`part_filter_bank`.
        binarize: ``None`` (use the probabilities, default) or a threshold: ``I = (p > binarize)``
            (the thesis's binary indicator, eq. 5.1.1: 0.5).
        method: :class:`~torchpose.ops.conv.FilterBank` method (``"auto"`` picks the FFT for these kernel sizes).
        stride: compute the potentials at every ``stride``-th pixel only (exact there; ``detect.stride``).
        max_elements: FFT chunking budget of :class:`~torchpose.ops.conv.FilterBank` (elements per batch of
            spectra products; larger batches need more memory, smaller ones more calls).
        device, dtype: where the filters and spectra live.

    Attributes:
        bank: :class:`PartFilterBank`; angles: ``(O,)``; image_size; conv: the :class:`~torchpose.ops.conv.FilterBank`
        of the 72 combined kernels.

    Example:
        >>> from torchpose.core.body import Body
        >>> pf = PartFilters(Body.from_height(60.0), (48, 64))
        >>> pf(torch.rand(2, 6, 48, 64)).shape
        torch.Size([2, 6, 12, 48, 64])
    """

    def __init__(
        self,
        body: Body,
        image_size: tuple[int, int],
        num_orient: int = DetectConfig.num_orient,
        flank_weight: str | float | Sequence[float] = DetectConfig.flank_weight,
        k: float = 1.0,
        spread: str = DetectConfig.spread,
        binarize: float | None = None,
        supersample: int = 4,
        method: str = "auto",
        max_elements: int = 1 << 19,
        device=None,
        dtype=torch.float32,
        stride: int = 1,
    ):
        if binarize is not None and not 0.0 <= float(binarize) < 1.0:
            raise ValueError(f"binarize must be None or a threshold in [0, 1), got {binarize}")
        H, W = (int(v) for v in image_size)
        self.image_size = (H, W)
        self.binarize = None if binarize is None else float(binarize)
        self.bank = part_filter_bank(body, num_orient, flank_weight, k, spread, supersample, device, dtype)
        self.angles = self.bank.angles
        self.num_orient = int(self.angles.shape[0])
        comb = self.bank.combined
        self.constant = self.bank.constant  # (6, O)
        # the head is defined at orientation 0 only: its other 11 correlations are never run (-inf there)
        used = [1 if i == _HEAD else self.num_orient for i in range(len(PART_TYPES))]
        self.conv = FilterBank(
            comb.reshape(-1, *comb.shape[-2:]),
            (H, W),
            channels=len(PART_TYPES),
            method=method,
            max_elements=max_elements,
            used=used,
            fill=-math.inf,
            stride=stride,
        )
        self.stride = self.conv.stride
        self.out_size = self.conv.out_size

    def __call__(self, prob_maps: Tensor, divide: Tensor | None = None) -> Tensor:
        """Log-potentials ``(T, 6, O, H, W)`` of ``prob_maps`` ``(T, 6, H, W)`` (``(T, 6, O, ceil(H / s),
        ceil(W / s))`` with ``stride`` s); see :func:`part_potentials`."""
        return part_potentials(prob_maps, self, divide)


def _fft_autograd(images: Tensor, conv: FilterBank) -> Tensor:
    """The FFT correlation of :class:`~torchpose.ops.conv.FilterBank` (same cached spectra) without ``out=`` buffers,
    so autograd can differentiate it: ``(T, C, H, W)`` -> ``(T, F, H, W)`` (``F / C`` kernels per channel)."""
    T, C, H, W = images.shape
    P, Q = conv.fft_shape
    st = conv.stride
    Ps, Qs = P // st, Q // st
    Ho, Wo = conv.out_size
    ctype = torch.complex128 if images.dtype == torch.float64 else torch.complex64
    S = conv.spectra.to(device=images.device, dtype=ctype).reshape(C, -1, st * st, Ps, Qs // 2 + 1)
    X = torch.fft.rfft2(images, s=(P, Q))  # (T, C, P, Q/2+1)
    if st > 1:  # the aliases of the folded spectrum (FilterBank's strided path)
        X = fold_spectrum(X, conv.fold)
    X = X.reshape(T, C, 1, st * st, Ps, Qs // 2 + 1)
    r = torch.fft.irfft2((X * S[None]).sum(3), s=(Ps, Qs))[..., :Ho, :Wo]
    return r.reshape(T, -1, Ho, Wo)


def part_potentials(prob_maps: Tensor, bank: PartFilters, divide: Tensor | None = None) -> Tensor:
    """Log-potentials ``log Phi`` of every part type, orientation, pixel and frame (eqs. 5.1.3, 5.1.7).

    ``log Phi[t, i, o, y, x] = (I_i * K_io)(x, y) - c_io`` (see the module docstring): one FFT correlation of the
    six maps with the 72 kernels of ``bank`` (spectra cached), batched over types x orientations x frames.

    Args:
        prob_maps: ``(T, 6, H, W)`` part-type probabilities in ``[0, 1]`` (PART_TYPES order), ``(H, W)`` =
            ``bank.image_size``. Off the image, ``I = 0``.
        bank: :class:`PartFilters` built for this image size.
        divide: ``(6, O)`` (optional): the potentials divided by it (``log Phi / divide``, e.g. the detector's
            relative units), applied as the correlation is copied out of its inverse FFTs.

    Differentiable in ``prob_maps`` (when it requires grad, the FFT runs without preallocated buffers).

    Returns:
        ``(T, 6, O, H, W)`` (``bank.out_size`` = ``(ceil(H / s), ceil(W / s))`` for a bank of ``stride`` s: the
        values at pixels ``(s y, s x)``), higher is better, ``0`` = perfect match; candidates of type ``i`` pass the
        thesis's threshold ``Phi >= thresh_i`` where ``log Phi >= log(thresh_i)``. The head (index 1) is defined at
        orientation 0 only; ``[:, 1, 1:]`` is ``-inf``.
    """
    if not isinstance(bank, PartFilters):
        raise TypeError(f"part_potentials: bank must be a PartFilters, got {type(bank).__name__}")
    if not isinstance(prob_maps, Tensor) or prob_maps.dim() != 4 or prob_maps.shape[1] != len(PART_TYPES):
        raise ValueError(
            f"part_potentials: prob_maps must be (T, 6, H, W), got {getattr(prob_maps, 'shape', type(prob_maps))}"
        )
    if not prob_maps.is_floating_point():
        raise TypeError(f"part_potentials: prob_maps must be floating point, got {prob_maps.dtype}")
    T, P, H, W = prob_maps.shape
    if (H, W) != bank.image_size:
        raise ValueError(f"part_potentials: bank built for {bank.image_size} maps, got {(H, W)}")
    I = prob_maps if bank.binarize is None else (prob_maps > bank.binarize).to(prob_maps.dtype)
    O = bank.num_orient
    H, W = bank.out_size
    if I.requires_grad and bank.conv.method == "fft":  # FilterBank's FFT path writes into buffers: no autograd
        out = _fft_autograd(I, bank.conv).view(T, P, O, H, W)
        out = out - bank.constant.to(out)[None, :, :, None, None]
        if divide is not None:
            out = out / divide.to(out)[None, :, :, None, None]
    else:  # minus the constant (and the divisor) as each chunk leaves the inverse FFTs: no passes over the output
        c = bank.constant.to(device=I.device, dtype=I.dtype).reshape(-1)
        out = bank.conv(I, shift=c, divide=None if divide is None else divide.reshape(-1)).view(T, P, O, H, W)
    if out.requires_grad:
        mask = torch.zeros(P, O, 1, 1, dtype=torch.bool, device=out.device)
        mask[_HEAD, 1:] = True
        return out.masked_fill(mask, -math.inf)
    out[:, _HEAD, 1:] = -math.inf
    return out


def candidates_from_potentials(
    pot: Tensor,
    angles: Tensor,
    body: Body,
    thresholds: Tensor | Sequence[float],
    max_candidates: int,
    generator: torch.Generator | None = None,
    head_angle: float = HEAD_ANGLE,
    stride: int = 1,
) -> dict[str, Candidates]:
    """Candidates of every part type from :func:`part_potentials` (thesis 5.1: ``Phi_i >= thresh_i``).

    Uses :func:`torchpose.ops.candidates.sparse_candidates`: local maxima in position within each orientation's map,
    at or above the type's threshold, at most ``max_candidates`` per frame and type, drawn with replacement from
    ``exp(log Phi)`` (duplicates removed) when more survive; ``logscore = log Phi``.

    The head keeps the thesis's single orientation: only ``pot[:, 1, 0]`` is searched (other orientations are
    masked, by a copy of ``pot`` if they are not already ``-inf``), each head candidate appears once (no reversed
    duplicate) and gets ``angle = head_angle`` (upright by default: the thesis's square head has no axis; use the
    kinematic potentials with ``head_oriented=False``). Limb candidates come in both directions (``K`` twice the
    count; see :func:`torchpose.ops.candidates.expand_directions`).

    Args:
        pot: ``(T, 6, O, H, W)`` log-potentials.
        angles: ``(O,)`` radians (``PartFilters.angles``).
        body: part sizes of the rectangles (:func:`type_sizes`).
        thresholds: ``(6,)`` log-thresholds ``log(thresh_i)`` in PART_TYPES order (Table 6.1's ``exp(-3.0)`` is
            ``-3.0``), or ``(T, 6)``: one per frame.
        max_candidates: at most this many per frame and type (before the limbs' direction doubling).
        generator: random generator of the sampling.
        head_angle: angle of head candidates (radians).
        stride: ``pot`` is sampled every ``stride`` pixels (:class:`PartFilters` ``stride``); the candidates'
            centres are in image pixels.

    Returns:
        ``{part_type: Candidates (T, K)}``.
    """
    if not isinstance(pot, Tensor) or pot.dim() != 5 or pot.shape[1] != len(PART_TYPES):
        raise ValueError(
            f"candidates_from_potentials: pot must be (T, 6, O, H, W), got {getattr(pot, 'shape', type(pot))}"
        )
    T, P, O, H, W = pot.shape
    angles = torch.as_tensor(angles, device=pot.device, dtype=pot.dtype).reshape(-1)
    if angles.shape[0] != O:
        raise ValueError(f"candidates_from_potentials: {O} orientations but {angles.shape[0]} angles")
    thr = torch.as_tensor(thresholds, device=pot.device, dtype=pot.dtype)
    thr = thr if thr.dim() == 2 else thr.reshape(-1)
    if tuple(thr.shape) not in ((P,), (T, P)):
        raise ValueError(f"candidates_from_potentials: thresholds must be (6,) or (T, 6), got {tuple(thr.shape)}")
    if int(max_candidates) < 1:
        raise ValueError(f"candidates_from_potentials: max_candidates must be >= 1, got {max_candidates}")
    if O > 1 and not bool(torch.isneginf(pot[:, _HEAD, 1:]).all()):
        pot = pot.clone()
        pot[:, _HEAD, 1:] = -math.inf
    lengths, widths = type_sizes(body)
    out = sparse_candidates(
        pot, angles, thr, lengths.to(pot), widths.to(pot), int(max_candidates), generator, stride=int(stride)
    )
    head = out["head"]
    K = head.shape[1] // 2  # sparse_candidates appends the reversed copies after the first K
    r = head.rects[:, :K]
    v = head.valid[:, :K]
    ang = torch.where(v, torch.full_like(r.angle, float(head_angle)), torch.zeros_like(r.angle))
    out["head"] = Candidates(Rects(r.center, ang, r.length, r.width), head.logscore[:, :K], v)
    return out
