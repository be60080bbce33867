"""Scores of a track against references: PCP (strict, loose, side-agnostic), PCK, candidate precision, box and
silhouette scores.

Everything here is batched tensor code over frames (the only Python loops run over the 10 parts, the two
limb groups or chunks of frames). Inputs are shape-checked on entry and results live on the input's device.

**Sticks.** A pose is compared as *sticks*: ``ends`` ``(T, 10, 2, 2)`` (part, end, xy) in the order of
:data:`torchpose.core.body.PARTS` and a flag ``(T, 10)`` bool (``present`` for a prediction, ``visible`` for a
reference). A rectangle's stick is its long axis (:meth:`torchpose.core.types.Rects.ends`). In references
``_1`` is the person's left and ``_2`` the right; a tracker does not know left from right, so its limbs are
matched to sides per frame (side-agnostic PCP, below).

**PCP** (Ferrari et al. 2008). With reference stick ``(r0, r1)`` of length ``L = |r1 - r0|`` and predicted
stick ``(p0, p1)``:

* strict: correct when ``|p0 - r0| <= t L`` and ``|p1 - r1| <= t L``, or the same with the predicted ends
  swapped (``|p1 - r0|``, ``|p0 - r1|``), ``t = thresh`` (0.5);
* loose: correct when ``min(|p0 - r0| + |p1 - r1|, |p1 - r0| + |p0 - r1|) / 2 <= t L``.

A missing predicted part is incorrect; a reference part that is not visible is left out (not *counted*).
**Side-agnostic** (``../shared/data/README.md``): per frame the two arms are compared either as they are or
with arm 1 and arm 2 swapped as whole chains (upper and lower arm together), and the assignment with more
correct parts is kept (the unswapped one on ties); the legs likewise, independently of the arms. Each
criterion (strict, loose) picks its own assignment.

References:
    V. Ferrari, M. Marin-Jimenez, A. Zisserman. Progressive Search Space Reduction for Human Pose
    Estimation. CVPR 2008 (PCP).
    Y. Yang, D. Ramanan. Articulated Human Detection with Flexible Mixtures of Parts. PAMI 35(12), 2013 (PCK).
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    Thesis (the spec of this project), section 6.1.1: candidate search precision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch
from torch import Tensor

from torchpose.core.body import PART_TYPES, PARTNER, PARTS, check_sticks, part_type
from torchpose.core.config import EvaluateConfig
from torchpose.core.errors import InputError
from torchpose.core.types import Rects, Track

#: PARTS indices of the two arm chains (upper_arm_1, lower_arm_1, upper_arm_2, lower_arm_2) and the legs.
ARMS: tuple[int, ...] = (2, 3, 4, 5)
LEGS: tuple[int, ...] = (6, 7, 8, 9)
#: PARTS indices of each part type (both sides pooled).
TYPE_PARTS: dict[str, tuple[int, ...]] = {
    t: tuple(i for i, p in enumerate(PARTS) if part_type(p) == t) for t in PART_TYPES
}


# -- helpers -------------------------------------------------------------------------------------------------


def _ratio(num: int, den: int) -> float:
    return float(num) / float(den) if den > 0 else float("nan")


def _json_num(x: float) -> float | None:
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else float(x)


def sticks_from_track(track: Track) -> tuple[Tensor, Tensor]:
    """The sticks of a :class:`~torchpose.core.types.Track`: the long axes of its rectangles.

    Returns:
        ``ends`` ``(T, P, 2, 2)`` (proximal end first) and ``present`` ``(T, P)`` bool.
    """
    return track.rects.ends(), track.present.bool()


def stick_match(
    pred_ends: Tensor, ref_ends: Tensor, strict: bool = True, thresh: float = EvaluateConfig.pcp_threshold
) -> Tensor:
    """Whether predicted sticks match reference sticks by PCP's rule, ignoring presence and visibility.

    Args:
        pred_ends: ``(..., 2, 2)`` predicted sticks.
        ref_ends: ``(..., 2, 2)`` reference sticks (same shape).
        strict: both ends within ``thresh * L`` (strict PCP) or their mean error within it (loose PCP).
        thresh: fraction of the reference stick length ``L``.

    Returns:
        ``(...)`` bool; either order of the predicted ends is accepted. Non-finite ends never match.
    """
    if pred_ends.shape != ref_ends.shape or pred_ends.shape[-2:] != (2, 2):
        raise ValueError(
            f"stick_match needs two (..., 2, 2) tensors of one shape, got "
            f"{tuple(pred_ends.shape)} and {tuple(ref_ends.shape)}"
        )
    tol = thresh * torch.linalg.vector_norm(ref_ends[..., 1, :] - ref_ends[..., 0, :], dim=-1)
    same = torch.linalg.vector_norm(pred_ends - ref_ends, dim=-1)  # (..., 2): |p0-r0|, |p1-r1|
    cross = torch.linalg.vector_norm(pred_ends.flip(-2) - ref_ends, dim=-1)  # |p1-r0|, |p0-r1|
    if strict:
        return (same <= tol[..., None]).all(-1) | (cross <= tol[..., None]).all(-1)
    return torch.minimum(same.mean(-1), cross.mean(-1)) <= tol


# -- PCP -----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PCPResult:
    """Per-part PCP outcome over ``T`` frames.

    Attributes:
        correct: ``(T, 10)`` bool, the part is correct (after the side assignment).
        counted: ``(T, 10)`` bool, the reference part is visible (in the denominator).
        swapped_arms: ``(T,)`` bool, frames where prediction arm 1 was matched to the reference's arm 2.
        swapped_legs: ``(T,)`` bool, the same for legs.
        rates: ``{part type: rate}`` over :data:`~torchpose.core.body.PART_TYPES`, both sides pooled (NaN if
            nothing counted).
        overall: rate over all counted parts.
        num_correct, num_counted: ``{part type or "overall": count}``.
        strict, thresh, side_agnostic: the settings used.
    """

    correct: Tensor
    counted: Tensor
    swapped_arms: Tensor
    swapped_legs: Tensor
    rates: dict[str, float]
    overall: float
    num_correct: dict[str, int]
    num_counted: dict[str, int]
    strict: bool = True
    thresh: float = EvaluateConfig.pcp_threshold
    side_agnostic: bool = True

    @property
    def num_frames(self) -> int:
        return int(self.correct.shape[0])

    @property
    def name(self) -> str:
        return f"{'strict' if self.strict else 'loose'} PCP@{self.thresh:g}" + (
            ", side-agnostic" if self.side_agnostic else ""
        )

    def table(self) -> str:
        """A plain-text table: one row per part type and one for all parts."""
        lines = [f"{self.name}, {self.num_frames} frames", f"{'part':<10} {'correct':>8} {'counted':>8} {'PCP':>7}"]
        for t in (*PART_TYPES, "overall"):
            rate = self.rates[t] if t != "overall" else self.overall
            r = f"{rate:7.3f}" if math.isfinite(rate) else f"{'-':>7}"
            lines.append(f"{t:<10} {self.num_correct[t]:>8d} {self.num_counted[t]:>8d} {r}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (undefined rates become ``None``)."""
        return {
            "criterion": "strict" if self.strict else "loose",
            "thresh": float(self.thresh),
            "side_agnostic": bool(self.side_agnostic),
            "frames": self.num_frames,
            "rates": {**{t: _json_num(v) for t, v in self.rates.items()}, "overall": _json_num(self.overall)},
            "correct": dict(self.num_correct),
            "counted": dict(self.num_counted),
            "swapped_arms": int(self.swapped_arms.sum()),
            "swapped_legs": int(self.swapped_legs.sum()),
        }


def pcp(
    pred_ends: Tensor,
    pred_present: Tensor,
    ref_ends: Tensor,
    ref_visible: Tensor,
    strict: bool = True,
    thresh: float = EvaluateConfig.pcp_threshold,
    side_agnostic: bool = True,
) -> PCPResult:
    """Percentage of correct parts of predicted sticks against reference sticks, frame by frame.

    Args:
        pred_ends: ``(T, 10, 2, 2)`` predicted sticks (PARTS order; limbs ``_1``/``_2`` in any side order).
        pred_present: ``(T, 10)`` bool, False where the prediction has no such part (incorrect).
        ref_ends: ``(T, 10, 2, 2)`` reference sticks (``_1`` = left, ``_2`` = right).
        ref_visible: ``(T, 10)`` bool, False where the reference part is unknown (not counted).
        strict: strict or loose PCP (see the module docstring).
        thresh: fraction of the reference stick's length (0.5 in Ferrari et al.).
        side_agnostic: choose per frame, separately for arms and legs, whether to swap the prediction's two
            limb chains, keeping the assignment with more correct parts.

    Returns:
        :class:`PCPResult`.

    Example:
        >>> ends = torch.zeros(1, 10, 2, 2); ends[..., 1, 1] = 10.0
        >>> ok = torch.ones(1, 10, dtype=torch.bool)
        >>> pcp(ends, ok, ends, ok).overall
        1.0
    """
    check_sticks("pred_ends", pred_ends, pred_present, "pred_present")
    check_sticks("ref_ends", ref_ends, ref_visible, "ref_visible")
    if pred_ends.shape != ref_ends.shape:
        raise ValueError(f"pred_ends {tuple(pred_ends.shape)} and ref_ends {tuple(ref_ends.shape)} differ in frames")
    if not thresh > 0:
        raise ValueError(f"thresh must be > 0, got {thresh}")
    dtype = torch.promote_types(pred_ends.dtype, ref_ends.dtype)
    if not dtype.is_floating_point:
        dtype = torch.float32
    pred_ends, ref_ends = pred_ends.to(ref_ends.device, dtype), ref_ends.to(dtype)
    pred_present = pred_present.bool().to(ref_ends.device)
    counted = ref_visible.bool()
    T = ref_ends.shape[0]

    direct = stick_match(pred_ends, ref_ends, strict, thresh) & pred_present & counted
    correct = direct
    no_swap = torch.zeros(T, dtype=torch.bool, device=ref_ends.device)
    swaps = [no_swap, no_swap]
    if side_agnostic:
        perm = torch.tensor(PARTNER, device=ref_ends.device)
        swapped = stick_match(pred_ends[:, perm], ref_ends, strict, thresh) & pred_present[:, perm] & counted
        correct = direct.clone()
        for k, group in enumerate((ARMS, LEGS)):
            g = torch.tensor(group, device=ref_ends.device)
            use = swapped[:, g].sum(1) > direct[:, g].sum(1)  # ties keep the prediction's own order
            correct[:, g] = torch.where(use[:, None], swapped[:, g], direct[:, g])
            swaps[k] = use

    return _pcp_result(correct, counted, swaps[0], swaps[1], strict, thresh, side_agnostic)


def _pcp_result(correct, counted, swapped_arms, swapped_legs, strict, thresh, side_agnostic) -> PCPResult:
    per_part_correct = correct.sum(0).tolist()
    per_part_counted = counted.sum(0).tolist()
    num_correct = {t: int(sum(per_part_correct[i] for i in idx)) for t, idx in TYPE_PARTS.items()}
    num_counted = {t: int(sum(per_part_counted[i] for i in idx)) for t, idx in TYPE_PARTS.items()}
    num_correct["overall"] = int(sum(per_part_correct))
    num_counted["overall"] = int(sum(per_part_counted))
    rates = {t: _ratio(num_correct[t], num_counted[t]) for t in PART_TYPES}
    return PCPResult(
        correct=correct,
        counted=counted,
        swapped_arms=swapped_arms,
        swapped_legs=swapped_legs,
        rates=rates,
        overall=_ratio(num_correct["overall"], num_counted["overall"]),
        num_correct=num_correct,
        num_counted=num_counted,
        strict=bool(strict),
        thresh=float(thresh),
        side_agnostic=bool(side_agnostic),
    )


def pcp_one_arm(
    pred_ends: Tensor,
    pred_present: Tensor,
    ref_ends: Tensor,
    ref_visible: Tensor,
    strict: bool = True,
    thresh: float = EvaluateConfig.pcp_threshold,
) -> PCPResult:
    """PCP of a pose that models ONE arm (the stylised walking pose of model building, thesis 4.2).

    The prediction's arm ``_1`` (upper and lower) is scored against whichever reference arm gives more
    correct parts in each frame; the other reference arm is not counted. Legs are side-agnostic as in
    :func:`pcp`. Returned ``correct``/``counted`` are in the prediction's slots (reference arm in slot ``_1``).
    """
    a1, a2 = list(ARMS[:2]), list(ARMS[2:])
    variants = []
    for side in (a1, a2):
        e, v = ref_ends.clone(), ref_visible.clone().bool()
        e[:, a1], v[:, a1] = ref_ends[:, side], ref_visible[:, side].bool()
        v[:, a2] = False
        variants.append(pcp(pred_ends, pred_present, e, v, strict, thresh, side_agnostic=True))
    r0, r1 = variants
    c0, c1 = r0.correct[:, a1].sum(1), r1.correct[:, a1].sum(1)
    n0, n1 = r0.counted[:, a1].sum(1), r1.counted[:, a1].sum(1)
    # more correct wins; on a tie, the reference arm with more visible parts (never favour a hidden arm)
    pick = ((c1 > c0) | ((c1 == c0) & (n1 > n0)))[:, None]
    correct = torch.where(pick, r1.correct, r0.correct)
    counted = torch.where(pick, r1.counted, r0.counted)
    return _pcp_result(correct, counted, pick[:, 0], r0.swapped_legs, strict, thresh, True)


# -- PCK -----------------------------------------------------------------------------------------------------


class PCKResult(NamedTuple):
    """``rate`` (float, NaN if nothing counted), ``correct`` ``(..., J)`` bool, ``counted`` ``(..., J)`` bool."""

    rate: float
    correct: Tensor
    counted: Tensor


def torso_scale(ends: Tensor, visible: Tensor) -> Tensor:
    """``(T,)`` torso stick length per frame (NaN where the torso is not visible): a PCK scale."""
    check_sticks("ends", ends, visible, "visible")
    length = torch.linalg.vector_norm(ends[:, 0, 1] - ends[:, 0, 0], dim=-1)
    return torch.where(visible[:, 0].bool(), length, torch.full_like(length, float("nan")))


def pck(
    pred_joints: Tensor,
    ref_joints: Tensor,
    ref_visible: Tensor,
    alpha: float,
    ref_scale: Tensor | float,
    pred_visible: Tensor | None = None,
) -> PCKResult:
    """Percentage of correct keypoints: a joint is correct when within ``alpha * ref_scale`` of the reference.

    Args:
        pred_joints: ``(..., J, 2)`` predicted joints.
        ref_joints: ``(..., J, 2)`` reference joints.
        ref_visible: ``(..., J)`` bool, reference joints that count.
        alpha: fraction of the scale (e.g. 0.2 of the torso length, or 0.5 of the head size for PCKh).
        ref_scale: ``(...)`` per-frame scale (e.g. :func:`torso_scale`) or one number; joints of frames whose
            scale is not finite and positive are not counted.
        pred_visible: ``(..., J)`` bool, False for missing predicted joints (incorrect); default all present.

    Returns:
        :class:`PCKResult`.
    """
    if pred_joints.shape != ref_joints.shape or pred_joints.shape[-1:] != (2,) or pred_joints.ndim < 2:
        raise ValueError(
            f"pred_joints and ref_joints must have one shape (..., J, 2), got "
            f"{tuple(pred_joints.shape)} and {tuple(ref_joints.shape)}"
        )
    if tuple(ref_visible.shape) != tuple(ref_joints.shape[:-1]):
        raise ValueError(f"ref_visible must have shape {tuple(ref_joints.shape[:-1])}, got {tuple(ref_visible.shape)}")
    if pred_visible is not None and tuple(pred_visible.shape) != tuple(ref_joints.shape[:-1]):
        raise ValueError(
            f"pred_visible must have shape {tuple(ref_joints.shape[:-1])}, got {tuple(pred_visible.shape)}"
        )
    if not alpha > 0:
        raise ValueError(f"alpha must be > 0, got {alpha}")
    ref = ref_joints if ref_joints.is_floating_point() else ref_joints.float()
    scale = torch.as_tensor(ref_scale, dtype=ref.dtype, device=ref.device)
    batch = ref.shape[:-2]
    if scale.ndim and tuple(scale.shape) != tuple(batch):
        raise ValueError(f"ref_scale must be a number or have shape {tuple(batch)}, got {tuple(scale.shape)}")
    scale = scale.expand(batch)
    good_scale = torch.isfinite(scale) & (scale > 0)
    counted = ref_visible.bool() & good_scale[..., None]
    dist = torch.linalg.vector_norm(pred_joints.to(ref.dtype) - ref, dim=-1)
    correct = (dist <= alpha * scale[..., None]) & counted
    if pred_visible is not None:
        correct = correct & pred_visible.bool()
    return PCKResult(_ratio(int(correct.sum()), int(counted.sum())), correct, counted)


# -- candidates, boxes, silhouettes ----------------------------------------------------------------------------


class CandidatePrecision(NamedTuple):
    """``precision`` (NaN when no candidate is counted), ``num_correct``, ``num_total``."""

    precision: float
    num_correct: int
    num_total: int


def candidate_correct(
    cand_rects: Rects,
    valid: Tensor,
    true_rects: Rects,
    fraction: float = 0.4,
    true_present: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Which candidates are correct by the thesis's rule (see :func:`candidate_precision`).

    Returns:
        ``correct`` ``(..., K)`` bool and ``counted`` ``(..., K)`` bool (valid candidates where the truth is known).
    """
    batch = tuple(true_rects.shape)
    if tuple(cand_rects.shape[:-1]) != batch or cand_rects.center.ndim < 2:
        raise ValueError(f"cand_rects must have shape {batch} + (K,), got {tuple(cand_rects.shape)}")
    if tuple(valid.shape) != tuple(cand_rects.shape):
        raise ValueError(f"valid must have shape {tuple(cand_rects.shape)}, got {tuple(valid.shape)}")
    if not fraction > 0:
        raise ValueError(f"fraction must be > 0, got {fraction}")
    counted = valid.bool()
    if true_present is not None:
        if tuple(true_present.shape) != batch:
            raise ValueError(f"true_present must have shape {batch}, got {tuple(true_present.shape)}")
        counted = counted & true_present.bool()[..., None]
    center = cand_rects.center
    diag = torch.sqrt(true_rects.length**2 + true_rects.width**2).to(center)
    dist = torch.linalg.vector_norm(center - true_rects.center[..., None, :].to(center), dim=-1)
    return (dist < fraction * diag[..., None]) & counted, counted


def candidate_precision(
    cand_rects: Rects,
    valid: Tensor,
    true_rects: Rects,
    fraction: float = 0.4,
    true_present: Tensor | None = None,
) -> CandidatePrecision:
    """Search precision of part candidates (thesis, section 6.1.1).

    A candidate is *correct* when its centre deviates less than ``fraction`` times the part's diagonal
    length ``sqrt(L^2 + W^2)`` (``L``, ``W`` of the true rectangle) from the true centre. The thesis uses
    ``fraction = 0.4`` for candidate search and 0.1 for the detections that appearance is learnt from.

    Args:
        cand_rects: :class:`Rects` ``(..., K)`` candidates of one part (e.g. ``Candidates.rects`` ``(T, K)``).
        valid: ``(..., K)`` bool, real candidates (False for padding).
        true_rects: :class:`Rects` ``(...)`` the true part.
        fraction: allowed centre deviation as a fraction of the diagonal.
        true_present: ``(...)`` bool, where the truth is known; candidates elsewhere are not counted.

    Returns:
        :class:`CandidatePrecision` ``(precision, num_correct, num_total)``, ``precision = num_correct /
        num_total``. :func:`candidate_correct` gives the per-candidate flags.
    """
    correct, counted = candidate_correct(cand_rects, valid, true_rects, fraction, true_present)
    nc, nt = int(correct.sum()), int(counted.sum())
    return CandidatePrecision(_ratio(nc, nt), nc, nt)


class BoxHits(NamedTuple):
    """``rate`` (NaN without any box), ``hit`` ``(T,)`` bool, ``counted`` ``(T,)`` bool (frames with a box)."""

    rate: float
    hit: Tensor
    counted: Tensor


def box_hit_rate(torso_centers: Tensor, present: Tensor, boxes: Tensor, box_valid: Tensor) -> BoxHits:
    """Fraction of frames with a box whose predicted torso centre lies inside the box (edges included).

    Args:
        torso_centers: ``(T, 2)`` predicted torso centres (``track.rects.center[:, 0]``).
        present: ``(T,)`` bool, whether the torso was found (a missing torso is a miss).
        boxes: ``(T, 4)`` ``(x0, y0, x1, y1)`` boxes.
        box_valid: ``(T,)`` bool, frames that have a box (the others are not counted).

    Returns:
        :class:`BoxHits`.
    """
    T = torso_centers.shape[0] if torso_centers.ndim == 2 else -1
    if torso_centers.ndim != 2 or torso_centers.shape[1] != 2:
        raise ValueError(f"torso_centers must have shape (T, 2), got {tuple(torso_centers.shape)}")
    if tuple(boxes.shape) != (T, 4):
        raise ValueError(f"boxes must have shape ({T}, 4), got {tuple(boxes.shape)}")
    for name, t in (("present", present), ("box_valid", box_valid)):
        if tuple(t.shape) != (T,):
            raise ValueError(f"{name} must have shape ({T},), got {tuple(t.shape)}")
    c = torso_centers if torso_centers.is_floating_point() else torso_centers.float()
    b = boxes.to(c.device, c.dtype)
    inside = (c[:, 0] >= b[:, 0]) & (c[:, 0] <= b[:, 2]) & (c[:, 1] >= b[:, 1]) & (c[:, 1] <= b[:, 3])
    counted = box_valid.bool()
    hit = inside & present.bool() & counted
    return BoxHits(_ratio(int(hit.sum()), int(counted.sum())), hit, counted)


class MaskCoverage(NamedTuple):
    """``per_frame`` ``(T,)`` fraction of the puppet's pixels inside the silhouette (NaN where the puppet
    has no pixel), ``mean`` of the defined frames (NaN if none), ``area`` ``(T,)`` puppet pixels,
    ``inside`` ``(T,)`` puppet pixels in the silhouette."""

    per_frame: Tensor
    mean: float
    area: Tensor
    inside: Tensor


def rasterize_rects(rects: Rects, present: Tensor, height: int, width: int) -> Tensor:
    """Union of rectangles on the pixel grid (pixel centres at integer coordinates).

    A pixel is inside when its centre passes the point-in-rectangle test of
    :meth:`torchpose.core.types.Rects.contains` (edges included).

    Args:
        rects: :class:`Rects` ``(T, P)``.
        present: ``(T, P)`` bool, parts to draw.
        height, width: the grid.

    Returns:
        ``(T, H, W)`` bool.
    """
    if len(rects.shape) != 2 or tuple(present.shape) != tuple(rects.shape):
        raise ValueError(
            f"rects must have shape (T, P) and present the same, got {tuple(rects.shape)} and {tuple(present.shape)}"
        )
    dev, dt = rects.center.device, rects.center.dtype
    ys = torch.arange(height, device=dev, dtype=dt)
    xs = torch.arange(width, device=dev, dtype=dt)
    u = rects.direction
    out = torch.zeros(rects.shape[0], height, width, dtype=torch.bool, device=dev)
    for p in range(rects.shape[1]):
        dx = xs[None, :] - rects.center[:, p, 0, None]  # (T, W)
        dy = ys[None, :] - rects.center[:, p, 1, None]  # (T, H)
        ux, uy = u[:, p, 0, None, None], u[:, p, 1, None, None]
        along = dx[:, None, :] * ux + dy[:, :, None] * uy
        across = dy[:, :, None] * ux - dx[:, None, :] * uy
        inside = (along.abs() <= 0.5 * rects.length[:, p, None, None]) & (
            across.abs() <= 0.5 * rects.width[:, p, None, None]
        )
        out |= inside & present[:, p, None, None].bool()
    return out


def _rect_pixel_ids(rects: Rects, present: Tensor, height: int, width: int, chunk_pixels: int) -> Tensor:
    """Linear ids ``t * H * W + y * W + x`` of the pixels inside each present rectangle ``(T,)``.

    Each rectangle is tested only inside its bounding box (one window size per chunk of frames), so the cost
    follows the rectangles' areas rather than ``T x H x W``.
    """
    dev, dt = rects.center.device, rects.center.dtype
    T = rects.shape[0]
    corners = rects.corners()  # (T, 4, 2)
    lo, hi = corners.amin(1).floor(), corners.amax(1).ceil()
    x0 = lo[:, 0].clamp(0, width).long()
    y0 = lo[:, 1].clamp(0, height).long()
    x1 = torch.where(present, hi[:, 0].clamp(-1, width - 1).long(), x0 - 1)  # empty box where absent
    y1 = torch.where(present, hi[:, 1].clamp(-1, height - 1).long(), y0 - 1)
    bw_all, bh_all = (x1 - x0 + 1).clamp_min(0), (y1 - y0 + 1).clamp_min(0)
    if T == 0 or int((bw_all * bh_all).max()) == 0:
        return torch.zeros(0, dtype=torch.int64, device=dev)
    step = max(1, int(chunk_pixels) // int((bw_all * bh_all).max()))
    u = rects.direction
    out = []
    for t0 in range(0, T, step):
        sl = slice(t0, min(T, t0 + step))
        bw, bh = int(bw_all[sl].max()), int(bh_all[sl].max())
        if bw == 0 or bh == 0:
            continue
        xs = x0[sl, None] + torch.arange(bw, device=dev)  # (t, bw)
        ys = y0[sl, None] + torch.arange(bh, device=dev)  # (t, bh)
        dx = (xs.to(dt) - rects.center[sl, 0, None])[:, None, :]
        dy = (ys.to(dt) - rects.center[sl, 1, None])[:, :, None]
        ux, uy = u[sl, 0, None, None], u[sl, 1, None, None]
        ok = ((dx * ux + dy * uy).abs() <= 0.5 * rects.length[sl, None, None]) & (
            (dy * ux - dx * uy).abs() <= 0.5 * rects.width[sl, None, None]
        )
        ok &= (xs <= x1[sl, None])[:, None, :] & (ys <= y1[sl, None])[:, :, None]
        k, i, j = ok.nonzero(as_tuple=True)
        out.append((k + t0) * (height * width) + ys[k, i] * width + xs[k, j])
    return torch.cat(out) if out else torch.zeros(0, dtype=torch.int64, device=dev)


def mask_coverage(track_rects: Rects, present: Tensor, masks: Tensor, chunk_pixels: int = 1 << 22) -> MaskCoverage:
    """Fraction of the puppet's rasterised area that lies inside the person's silhouette.

    The puppet is the union of the present rectangles, rasterised by the point-in-rectangle test of
    :func:`rasterize_rects` (pixel centres, edges included, clipped to the image). Each rectangle is tested
    only inside its bounding box (about ``chunk_pixels`` pixels at once); the union is taken over the pixel
    ids, and the silhouette is read at those pixels.

    Args:
        track_rects: :class:`Rects` ``(T, P)`` (``track.rects``), in the masks' pixel coordinates.
        present: ``(T, P)`` bool.
        masks: ``(T, H, W)`` silhouettes, bool or integer (non-zero = person); may stay on the CPU.
        chunk_pixels: pixels tested at once (bounds memory).

    Returns:
        :class:`MaskCoverage`.
    """
    if masks.ndim != 3:
        raise ValueError(f"masks must have shape (T, H, W), got {tuple(masks.shape)}")
    T, H, W = masks.shape
    if len(track_rects.shape) != 2 or track_rects.shape[0] != T or tuple(present.shape) != tuple(track_rects.shape):
        raise ValueError(
            f"track_rects and present must have shape ({T}, P) for {T} masks, got "
            f"{tuple(track_rects.shape)} and {tuple(present.shape)}"
        )
    dev = track_rects.center.device
    present = present.to(dev).bool()
    ids = torch.cat(
        [_rect_pixel_ids(track_rects[:, p], present[:, p], H, W, chunk_pixels) for p in range(track_rects.shape[1])]
        or [torch.zeros(0, dtype=torch.int64, device=dev)]
    )
    ids = torch.unique(ids)  # the union of the parts
    frame = ids // (H * W)
    in_mask = masks.reshape(-1)[ids.to(masks.device)].to(dev) != 0
    area = torch.bincount(frame, minlength=T)[:T]
    inside = torch.bincount(frame[in_mask], minlength=T)[:T]
    per_frame = torch.where(
        area > 0,
        inside.double() / area.clamp_min(1).double(),
        torch.full(area.shape, float("nan"), dtype=torch.float64, device=dev),
    )
    defined = area > 0
    mean = float(per_frame[defined].mean()) if bool(defined.any()) else float("nan")
    return MaskCoverage(per_frame, mean, area, inside)


# -- evaluation of a poses file -------------------------------------------------------------------------------


def _sticks_of(obj: Any, what: str) -> tuple[Tensor, Tensor, Tensor]:
    """(ends, flags, index) of a PosesFile, a Track or anything with ``ends``/``visible``/``index``."""
    track = getattr(obj, "track", obj)
    if isinstance(track, Track):
        ends, present = sticks_from_track(track)
        return ends, present, track.index
    if all(hasattr(obj, a) for a in ("ends", "visible", "index")):
        return obj.ends, obj.visible.bool(), obj.index
    raise TypeError(
        f"{what} must be a PosesFile, a Track or reference sticks (ends/visible/index), got {type(obj).__name__}"
    )


def _people_of(obj: Any, what: str) -> list[tuple[int, tuple[Tensor, Tensor, Tensor]]]:
    """``[(id, (ends, flags, index))]`` of every person of ``obj``: a PosesFile's
    :meth:`~torchpose.io.poses.PosesFile.all_people` (primary first), a sequence of ``(id, person)`` pairs, or
    one person (id 0)."""
    if hasattr(obj, "all_people") and isinstance(getattr(obj, "track", None), Track):
        people = obj.all_people()
        primary = obj.primary_id
        people.sort(key=lambda kt: kt[0] != primary)  # the primary first: it wins ties
        return [(int(k), _sticks_of(t, what)) for k, t in people]
    if isinstance(obj, (list, tuple)) and obj and all(isinstance(e, tuple) and len(e) == 2 for e in obj):
        return [(int(k), _sticks_of(o, what)) for k, o in obj]
    return [(0, _sticks_of(obj, what))]


def _overall(m: dict[str, Any], key: str) -> float:
    v = m[key]["overall"]
    return float(v) if v is not None else float("nan")


def align_frames(
    pred_ends: Tensor, pred_present: Tensor, pred_index: Tensor, ref_index: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """The prediction's sticks at the reference's frame indices.

    Args:
        pred_ends: ``(M, 10, 2, 2)``, pred_present ``(M, 10)``, pred_index ``(M,)`` (unique).
        ref_index: ``(N,)`` frame indices wanted.

    Returns:
        ``ends`` ``(N, 10, 2, 2)``, ``present`` ``(N, 10)`` (all False for frames the prediction lacks) and
        ``found`` ``(N,)`` bool.
    """
    dev = pred_ends.device
    ref_index = ref_index.to(dev)
    pidx = pred_index.to(dev, torch.int64)
    if pidx.numel() != torch.unique(pidx).numel():
        raise InputError("the prediction has duplicate frame indices")
    N = ref_index.shape[0]
    if pidx.numel() == 0:
        return (
            torch.zeros(N, *pred_ends.shape[1:], dtype=pred_ends.dtype, device=dev),
            torch.zeros(N, pred_present.shape[1], dtype=torch.bool, device=dev),
            torch.zeros(N, dtype=torch.bool, device=dev),
        )
    order = torch.argsort(pidx)
    sorted_idx = pidx[order]
    pos = torch.searchsorted(sorted_idx, ref_index.to(torch.int64)).clamp(max=pidx.numel() - 1)
    found = sorted_idx[pos] == ref_index
    src = order[pos]
    return pred_ends[src], pred_present[src].bool() & found[:, None], found


def _evaluate_one(pred_sticks, ref_sticks, thresh: float, side_agnostic: bool) -> dict[str, Any]:
    """:func:`evaluate`'s dict for one predicted person against one truth person."""
    ref_ends, ref_vis, ref_index = ref_sticks
    pred_ends, pred_present, pred_index = pred_sticks
    if torch.unique(ref_index).numel() != ref_index.numel():
        raise InputError("the truth has duplicate frame indices")
    pred_ends = pred_ends.to(ref_ends.device)
    ends, present, found = align_frames(pred_ends, pred_present.to(ref_ends.device), pred_index, ref_index)
    out: dict[str, Any] = {
        "frames": int(ref_index.numel()),
        "frames_matched": int(found.sum()),
        "thresh": float(thresh),
        "side_agnostic": bool(side_agnostic),
    }
    correct = {}
    for strict in (True, False):
        r = pcp(ends, present, ref_ends, ref_vis, strict=strict, thresh=thresh, side_agnostic=side_agnostic)
        key = "strict" if strict else "loose"
        out[key] = {**{t: _json_num(v) for t, v in r.rates.items()}, "overall": _json_num(r.overall)}
        correct[key] = dict(r.num_correct)
        counts = dict(r.num_counted)
    out["counts"] = counts
    out["correct"] = correct
    return out


def _match_score(m: dict[str, Any]) -> tuple[float, float]:
    """How well a pair matches: strict overall PCP, then loose (undefined counts as 0)."""
    return tuple(0.0 if math.isnan(v) else v for v in (_overall(m, "strict"), _overall(m, "loose")))


def _assign(score: list[list[tuple[float, float]]]) -> list[int | None]:
    """For each truth row, the column (predicted person) of a one-to-one assignment maximising the summed
    strict overall PCP (loose PCP breaks ties); ``None`` for truth people left without a prediction."""
    import numpy as np
    from scipy.optimize import linear_sum_assignment

    # strict counts first; loose, weighted far below any difference of strict rates, only breaks ties
    gain = np.array([[s + 1e-9 * lo for s, lo in row] for row in score])
    rows, cols = linear_sum_assignment(gain, maximize=True)
    out: list[int | None] = [None] * len(score)
    for r, c in zip(rows.tolist(), cols.tolist()):
        out[r] = c
    return out


def _mean_metrics(per: list[dict[str, Any]]) -> dict[str, Any]:
    """The mean over truth people of their rates (those defined), counts and correct parts summed."""
    out = {k: per[0][k] for k in ("frames", "thresh", "side_agnostic")}
    out["frames_matched"] = max(m["frames_matched"] for m in per)
    for key in ("strict", "loose"):
        out[key] = {}
        for t in (*PART_TYPES, "overall"):
            vals = [m[key][t] for m in per if m[key][t] is not None]
            out[key][t] = _json_num(sum(vals) / len(vals)) if vals else None
    out["counts"] = {t: sum(m["counts"][t] for m in per) for t in per[0]["counts"]}
    out["correct"] = {
        key: {t: sum(m["correct"][key][t] for m in per) for t in per[0]["correct"][key]} for key in ("strict", "loose")
    }
    return out


def _person_summary(m: dict[str, Any]) -> dict[str, Any]:
    return {
        "overall": m["strict"]["overall"],
        "loose_overall": m["loose"]["overall"],
        "frames_matched": m["frames_matched"],
    }


def evaluate(
    pred: Any, truth: Any, thresh: float = EvaluateConfig.pcp_threshold, side_agnostic: bool = True
) -> dict[str, Any]:
    """Strict and loose PCP of a prediction against a truth, frames matched by their ``index``, predicted people
    matched to the truth's people.

    Every truth frame is scored; a frame missing from the prediction counts all its visible parts as
    incorrect; prediction frames without truth are ignored.

    People: each side is a PosesFile's :meth:`~torchpose.io.poses.PosesFile.all_people` (one person for a
    file without ``people``, a Track or reference sticks). Against **one** truth person every predicted person
    is scored and the best (highest strict overall PCP, then loose; the primary person on ties) is the match:
    the top-level metrics are the matched person's. Against **several** truth people, predicted people are
    assigned one-to-one maximising the summed strict overall PCP (``scipy.optimize.linear_sum_assignment``; a
    truth person left without a prediction scores against nothing, every visible part incorrect), and the
    top-level rates are the **mean over the truth people** of their rates (counts and correct parts summed).

    Args:
        pred: a :class:`~torchpose.io.poses.PosesFile` (or a :class:`~torchpose.core.types.Track`).
        truth: a PosesFile with ``_left``/``_right`` limbs, a Track, reference sticks (an object with
            ``ends`` ``(T, 10, 2, 2)``, ``visible`` ``(T, 10)`` and ``index`` ``(T,)``, e.g.
            :class:`torchpose.eval.datasets.Reference`), or a sequence of ``(id, any of these)`` truth people
            (:func:`torchpose.eval.datasets.load_references`).
        thresh: PCP threshold (fraction of the reference stick length).
        side_agnostic: see :func:`pcp`.

    Returns:
        JSON-ready dict: ``frames`` (truth frames), ``frames_matched`` (of those, frames the prediction has),
        ``thresh``, ``side_agnostic``, ``strict`` and ``loose`` (``{part type: rate, "overall": rate}``,
        ``None`` where nothing was counted), ``counts`` (counted reference parts per type and overall),
        ``correct`` (``{"strict": {...}, "loose": {...}}`` correct parts per type and overall), and
        ``people``: per predicted person ``{"id", "overall" (strict), "loose_overall", "frames_matched",
        "matched_truth"}`` (the truth person's id it is matched to, or ``None``). With one truth person,
        ``matched_person`` (the matched predicted id); with several, ``aggregate: "mean"`` and
        ``truth_people``: per truth person ``{"id", "matched_person" (or None), "strict", "loose", "counts",
        "correct", "frames_matched"}``.
    """
    truths = _people_of(truth, "truth")
    preds = _people_of(pred, "pred")
    table = [[_evaluate_one(ps, rs, thresh, side_agnostic) for _, ps in preds] for _, rs in truths]
    score = [[_match_score(m) for m in row] for row in table]
    if len(truths) == 1:
        best = max(range(len(preds)), key=lambda j: (score[0][j], -j))
        assign = [best]
    else:
        assign = _assign(score)
    row_of = {j: i for i, j in enumerate(assign) if j is not None}
    people = []
    for j, (k, _) in enumerate(preds):
        # its scores against the truth person it is matched to, else against the one it matches best
        m = table[row_of[j]][j] if j in row_of else _best_row(table, j)
        people.append({"id": k, **_person_summary(m), "matched_truth": truths[row_of[j]][0] if j in row_of else None})
    if len(truths) == 1:
        out = dict(table[0][assign[0]])
        out["matched_person"] = preds[assign[0]][0]
        out["people"] = people
        return out
    per = []
    for i, (tid, (ref_ends, ref_vis, ref_index)) in enumerate(truths):
        j = assign[i]
        if j is None:
            empty = (ref_ends, torch.zeros_like(ref_vis, dtype=torch.bool), ref_index)
            m = _evaluate_one(empty, truths[i][1], thresh, side_agnostic)
            m["frames_matched"] = 0
        else:
            m = table[i][j]
        per.append({"id": tid, "matched_person": None if j is None else preds[j][0], **m})
    out = _mean_metrics(per)
    out["aggregate"] = "mean"
    out["truth_people"] = [
        {k: m[k] for k in ("id", "matched_person", "strict", "loose", "counts", "correct", "frames_matched")}
        for m in per
    ]
    out["people"] = people
    return out


def _best_row(table: list[list[dict[str, Any]]], j: int) -> dict[str, Any]:
    """Predicted person ``j``'s scores against the truth person it matches best (for one left unassigned)."""
    return max((row[j] for row in table), key=_match_score)


def people_lines(metrics: dict[str, Any]) -> list[str]:
    """Lines saying which predicted person was matched to which truth person (empty for one on each side)."""
    people = metrics.get("people") or []
    truth_people = metrics.get("truth_people")

    def pc(v):
        return f"{v:.3f}" if isinstance(v, (int, float)) and math.isfinite(v) else "-"

    if truth_people:
        lines = [f"mean over {len(truth_people)} truth people (predicted people matched one-to-one):"]
        for t in truth_people:
            who = f"predicted #{t['matched_person']}" if t["matched_person"] is not None else "no predicted person"
            lines.append(
                f"  truth #{t['id']} <- {who}: strict {pc(t['strict']['overall'])}, loose {pc(t['loose']['overall'])}"
            )
        return lines
    if len(people) > 1 or (people and people[0]["id"] != 0):
        others = ", ".join(f"#{p['id']} {pc(p['overall'])}" for p in people)
        return [f"matched predicted person #{metrics.get('matched_person')} of {len(people)} (strict: {others})"]
    return []


def evaluation_table(metrics: dict[str, Any]) -> str:
    """Plain-text table of :func:`evaluate`'s result: strict and loose PCP per part type, and which predicted
    person was matched (:func:`people_lines`)."""

    def fmt(v):
        return f"{v:10.3f}" if isinstance(v, (int, float)) and math.isfinite(v) else f"{'-':>10}"

    lines = [
        f"PCP@{metrics.get('thresh', 0.5):g}{' side-agnostic' if metrics.get('side_agnostic', True) else ''}, "
        f"{metrics.get('frames', 0)} frames ({metrics.get('frames_matched', 0)} predicted)",
        *people_lines(metrics),
        f"{'part':<10} {'strict':>10} {'loose':>10} {'counted':>8}",
    ]
    for t in (*PART_TYPES, "overall"):
        lines.append(
            f"{t:<10} {fmt(metrics['strict'].get(t))} {fmt(metrics['loose'].get(t))} "
            f"{metrics.get('counts', {}).get(t, 0):>8}"
        )
    return "\n".join(lines)
