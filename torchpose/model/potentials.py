"""Kinematic log-potentials between candidate sets of connected parts, batched and differentiable.

Every function maps child candidates :class:`~torchpose.core.types.Rects` ``(B, K_c)`` and parent candidates
``(B, K_p)`` to a **log-potential** ``(B, K_c, K_p)`` indexed ``[frame, child, parent]`` -- the layout that
:func:`torchpose.model.inference.upward_messages` takes.

Sign convention: these are *scores* (log-potentials, higher is better), ``log Psi`` in the notation of
thesis eq. 3.2.3, not the costs ``Psi`` of eq. 4.2.1 (``P ∝ exp(-Psi / k)``). A hard constraint gives ``0``
where satisfied and ``-inf`` (``float("-inf")``, used consistently; never a large finite number) where
violated; soft preferences add finite terms (<= 0 for penalties, >= 0 for preferences, all bounded). To
anneal or normalise them as the thesis does, call
``torchpose.model.inference.normalise_potentials(psi, k, kind="score", event_dims=2)``; the inference code
handles all ``-inf`` rows without NaN.

Angles follow :mod:`torchpose.core.types`: ``angle`` points from a part's proximal end (at the parent joint) to
its distal end, image coordinates with ``y`` down, so "straight down" is ``+pi/2``: an upright torso (neck
above pelvis) has ``+pi/2``, an upright head (neck -> head top) ``-pi/2``, hanging legs ``+pi/2``.

Differentiability: the soft terms are smooth functions of the rectangles' ``center``, ``angle`` and
``length`` and of the (float or tensor) weights in the parameter dataclasses, so gradients flow to both;
hard constraints are piecewise constant (zero gradient).

The thesis gives no numbers for its kinematic constraints; every default is a choice, documented with its
config key (:mod:`torchpose.core.config`), sized for candidates on a pixel grid with 15 degree orientation steps
(thesis 5.1).

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    P. F. Felzenszwalb, D. P. Huttenlocher. Pictorial Structures for Object Recognition. IJCV 61(1), 2005.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import torch
from torch import Tensor

from torchpose.core.body import PARTS, Body, Tree, part_type
from torchpose.core.config import GeneralConstraints, StylisedConstraints
from torchpose.core.types import Rects

__all__ = [
    "StylisedParams",
    "GeneralParams",
    "wrap_angle",
    "joint_potential",
    "angle_window",
    "torso_upright",
    "away_preference",
    "wrist_shoulder_penalty",
    "distal_separation",
    "stylised_edge",
    "stylised_pairwise",
    "stylised_sibling",
    "general_edge",
    "general_pairwise",
]

_I = {name: i for i, name in enumerate(PARTS)}


#: The defaults of the strict (stage 1) and general (stage 2) constraints: the ``build.constraints`` and
#: ``detect.constraints`` configs (degrees there, radians here).
_S, _G = StylisedConstraints(), GeneralConstraints()


@dataclass(frozen=True)
class StylisedParams:
    """Strict constraints of the lateral walking pose (thesis 4.2). Angles in radians; lengths as fractions.
    The defaults are those of the ``build.constraints`` config (:class:`~torchpose.core.config.StylisedConstraints`);
    :meth:`from_config` converts a config.

    Attributes:
        joint_tol: hard limit on the gap between a child's proximal end and its hinge point on the parent,
            as a fraction of the child's length (a 15 degree orientation error of a limb moves its far end by
            0.26 of its length, so a parent one orientation step off still meets its child at 0.25 or more).
        joint_weight: soft quadratic joint term ``-w (d / (tol L))^2`` (equals ``-w`` at the hard limit);
            0 = hard constraint only, as the thesis's strict model.
        torso_tol: "the torso must be vertical such that the head is above it": ``|torso angle - pi/2|``
            at most this.
        head_tol: head axis (neck -> head top) within this of the torso axis reversed.
        head_oriented: False for square, unoriented head candidates (thesis 5.1: the head has the single
            orientation 0): the head's centre must then lie ``L_head / 2`` above the neck along the torso
            axis, and the head's angle is ignored.
        elbow_tol: "the bent in the elbow must be close to 180 degrees": upper and lower arm directions
            differ by at most this.
        upper_leg_max: "the legs must be below the torso": upper legs within this of straight down.
        lower_leg_max: lower legs within this of straight down.
        side_margin: "separate left upper legs and right upper legs based on orientation" (step 5): with
            ``s = angle - pi/2`` (> 0: pointing down and to the image left), ``upper_leg_1`` needs
            ``s >= -side_margin`` and ``upper_leg_2`` ``s <= side_margin`` (0: exactly vertical legs may be
            either).
        same_side_tol: "lower legs on the same side as their upper leg" (step 7): a lower leg may cross the
            vertical to the other side by at most this.
        knee_sep: sibling term, "rul far from lul": distal ends (knees) of the two upper legs at least
            this fraction of the upper leg length apart.
        ankle_sep: sibling term, "lower end points of the two lower legs must be away from each other":
            ankles at least this fraction of the lower leg length apart.
    """

    joint_tol: float = _S.joint_tol
    joint_weight: float | Tensor = 0.0
    torso_tol: float = math.radians(_S.torso_tol)
    head_tol: float = math.radians(_S.head_tol)
    head_oriented: bool = True
    elbow_tol: float = math.radians(_S.elbow_tol)
    upper_leg_max: float = math.radians(_S.upper_leg_max)
    lower_leg_max: float = math.radians(_S.lower_leg_max)
    side_margin: float = math.radians(_S.side_margin)
    same_side_tol: float = math.radians(_S.same_side_tol)
    knee_sep: float = _S.knee_sep
    ankle_sep: float = _S.ankle_sep

    @staticmethod
    def from_config(c: StylisedConstraints) -> "StylisedParams":
        """From the ``build.constraints`` config (degrees -> radians; ``leg_order`` is the stylised detector's)."""
        deg = lambda k: math.radians(float(getattr(c, k)))
        return StylisedParams(
            joint_tol=float(c.joint_tol),
            torso_tol=deg("torso_tol"),
            head_tol=deg("head_tol"),
            elbow_tol=deg("elbow_tol"),
            upper_leg_max=deg("upper_leg_max"),
            lower_leg_max=deg("lower_leg_max"),
            same_side_tol=deg("same_side_tol"),
            knee_sep=float(c.knee_sep),
            ankle_sep=float(c.ankle_sep),
            side_margin=deg("side_margin"),
        )


@dataclass(frozen=True)
class GeneralParams:
    """Constraints of the general pose (thesis 5.2): hard connections plus soft preferences. Angles in radians.
    The defaults are those of the ``detect.constraints`` config (:class:`~torchpose.core.config.GeneralConstraints`);
    :meth:`from_config` converts a config.

    Attributes:
        joint_tol: hard limit on the joint gap, fraction of the child's length (as :class:`StylisedParams`).
        joint_weight: soft quadratic joint term ``-w (d / (tol L))^2``; ``-w`` at the limit.
        head_tol: hard limit on the head axis vs. the torso axis reversed.
        head_weight: soft head alignment ``w (cos(delta) - 1)``.
        head_oriented: see :class:`StylisedParams`.
        away_weight: "the upper arm/leg position should preferably be far away from the torso": preference
            ``w (1 - cos(delta)) / 2`` in ``[0, w]``, ``delta`` the angle between the child's direction and
            the direction from its hinge into the parent (towards the parent's centre).
        lower_leg_away_weight: the same for "the lower leg position should preferably be far away from the
            upper leg".
        wrist_radius: "shoulder and wrist should not overlap": radius, fraction of the upper arm length.
        wrist_weight: penalty ``-w max(0, 1 - d^2 / r^2)`` for wrist-shoulder distance ``d`` (``-w`` when the
            wrist sits on the shoulder, 0 beyond ``r``).
    """

    joint_tol: float = _G.joint_tol
    joint_weight: float | Tensor = _G.joint_weight
    head_tol: float = math.radians(_G.head_tol)
    head_weight: float | Tensor = _G.head_weight
    head_oriented: bool = True
    away_weight: float | Tensor = _G.away_weight
    lower_leg_away_weight: float | Tensor = _G.lower_leg_away_weight
    wrist_radius: float = _G.wrist_radius
    wrist_weight: float | Tensor = _G.wrist_weight

    @staticmethod
    def from_config(c: GeneralConstraints) -> "GeneralParams":
        """From the ``detect.constraints`` config (degrees -> radians)."""
        return GeneralParams(
            joint_tol=float(c.joint_tol),
            joint_weight=float(c.joint_weight),
            head_tol=math.radians(float(c.head_tol)),
            head_weight=float(c.head_weight),
            away_weight=float(c.away_weight),
            lower_leg_away_weight=float(c.lower_leg_away_weight),
            wrist_radius=float(c.wrist_radius),
            wrist_weight=float(c.wrist_weight),
        )


# ----------------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------------
def _check_rects(r: Rects, name: str) -> None:
    if not isinstance(r, Rects):
        raise TypeError(f"{name} must be Rects, got {type(r).__name__}")
    if len(r.shape) != 2:
        raise ValueError(f"{name} must have shape (B, K), got {tuple(r.shape)}")


def _check_pair(child: Rects, parent: Rects) -> None:
    _check_rects(child, "child")
    _check_rects(parent, "parent")
    if child.shape[0] != parent.shape[0]:
        raise ValueError(f"child and parent batch sizes differ: {child.shape[0]} vs {parent.shape[0]}")


def _t(x, like: Tensor) -> Tensor:
    return torch.as_tensor(x, dtype=like.dtype, device=like.device)


def _finish(ok: Tensor | None, soft: Tensor | None, shape, like: Tensor) -> Tensor:
    """``soft`` (0 if None) where ``ok``, ``-inf`` elsewhere, as a new tensor of ``shape``."""
    val = soft if soft is not None else torch.zeros((), dtype=like.dtype, device=like.device)
    if ok is None:
        return val.expand(shape).contiguous()
    neg = torch.full((), float("-inf"), dtype=like.dtype, device=like.device)
    return torch.where(ok.expand(shape), val, neg)


def _add(a: Tensor | None, b: Tensor | None) -> Tensor | None:
    if a is None:
        return b
    if b is None:
        return a
    return a + b


def wrap_angle(a: Tensor) -> Tensor:
    """Angles to ``[-pi, pi)``."""
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


def _hinge_point(parent: Rects, hinge: float | Tensor) -> Tensor:
    """``(B, K_p, 2)`` point at fraction ``hinge`` along the parent's axis (0 proximal, 1 distal)."""
    e = parent.ends()
    h = _t(hinge, e)
    return e[..., 0, :] + h * (e[..., 1, :] - e[..., 0, :])


def _pair_d2(a: Tensor, b: Tensor, a_ok: Tensor | None = None, b_ok: Tensor | None = None) -> Tensor:
    """Squared distances between points ``a`` ``(B, Ka, 2)`` and ``b`` ``(B, Kb, 2)`` -> ``(B, Ka, Kb)``.

    One batched matrix product of the augmented vectors ``[a, |a|^2, 1]`` and ``[-2 b, 1, |b|^2]`` (one pass
    over the output instead of five), after centring both sets on ``b``'s mean; clamped at 0. In float32 the
    absolute error is ~0.1 px^2 for points spread over a 1280 px image (a distance error of ~0.01 px at a
    5 px tolerance), negligible for pixel-grid candidates. Points with ``a_ok`` / ``b_ok`` False (``(B, Ka)`` /
    ``(B, Kb)``) get a huge distance (1e30), which is how child-only and parent-only hard constraints are
    folded into a joint test at no extra pass.
    """
    c = b.detach().mean(dim=1, keepdim=True) if b.shape[1] else torch.zeros_like(b[:, :1])
    a, b = a - c, b - c
    na, nb = (a * a).sum(-1, keepdim=True), (b * b).sum(-1, keepdim=True)
    big = torch.full((), 1e30, dtype=a.dtype, device=a.device)
    if a_ok is not None:
        na = torch.where(a_ok[..., None], na, big)
    if b_ok is not None:
        nb = torch.where(b_ok[..., None], nb, big)
    A = torch.cat([a, na, torch.ones_like(na)], dim=-1)
    Bm = torch.cat([-2.0 * b, torch.ones_like(nb), nb], dim=-1)
    return torch.bmm(A, Bm.transpose(1, 2)).clamp_(min=0.0)


def _joint_terms(
    child: Rects,
    parent: Rects,
    hinge,
    tol: float,
    weight,
    virtual_proximal: Tensor | None = None,
    child_ok: Tensor | None = None,
    parent_ok: Tensor | None = None,
):
    """Hard mask and soft term of the joint constraint, both ``(B, Kc, Kp)``; ``child_ok`` ``(B, Kc)`` and
    ``parent_ok`` ``(B, Kp)`` further hard conditions on single candidates."""
    jp = _hinge_point(parent, hinge)  # (B, Kp, 2)
    if virtual_proximal is None:
        d2 = _pair_d2(child.ends()[..., 0, :], jp, child_ok, parent_ok)
    else:  # (B, Kc, Kp, 2)
        dx = virtual_proximal[..., 0] - jp[:, None, :, 0]
        dy = virtual_proximal[..., 1] - jp[:, None, :, 1]
        d2 = dx * dx + dy * dy
        if child_ok is not None:
            d2 = torch.where(child_ok[:, :, None], d2, torch.full_like(d2, 1e30))
        if parent_ok is not None:
            d2 = torch.where(parent_ok[:, None, :], d2, torch.full_like(d2, 1e30))
    r2 = (_t(tol, d2) * child.length[:, :, None]) ** 2
    ok = d2 <= r2
    soft = None
    if not (isinstance(weight, (int, float)) and weight == 0):
        soft = -_t(weight, d2) * d2 / r2.clamp(min=torch.finfo(d2.dtype).tiny)
    return ok, soft


def joint_potential(
    child: Rects, parent: Rects, hinge: float | Tensor, tol: float = 0.25, weight: float | Tensor = 0.0
) -> Tensor:
    """Joint-distance log-potential: the child's proximal end must lie within ``tol * child.length`` of its
    hinge point ``ends[0] + hinge * (ends[1] - ends[0])`` on the parent (thesis 3.2, Fig. 3.3).

    Args:
        child: ``(B, Kc)`` child candidates.
        parent: ``(B, Kp)`` parent candidates.
        hinge: where the child attaches along the parent's axis (``Body.hinge[child_part]``).
        tol: hard limit as a fraction of the child's length.
        weight: optional soft quadratic term ``-weight * (d / (tol * L))^2``.

    Returns:
        ``(B, Kc, Kp)``: 0 (or the soft term) where connected, ``-inf`` elsewhere.

    Example:
        >>> up = torch.tensor([[math.pi / 2]])
        >>> torso = Rects(torch.tensor([[[0.0, 15.0]]]), up, torch.tensor(30.0), torch.tensor(15.0))
        >>> centres = torch.tensor([[[0.0, 42.0], [50.0, 42.0]]])  # hip at (0, 30); the second leg is off
        >>> leg = Rects(centres, up.expand(1, 2), torch.tensor(24.0), torch.tensor(8.0))
        >>> joint_potential(leg, torso, hinge=1.0)
        tensor([[[0.],
                 [-inf]]])
    """
    _check_pair(child, parent)
    ok, soft = _joint_terms(child, parent, hinge, tol, weight)
    return _finish(ok, soft, ok.shape, child.center)


def angle_window(angle: Tensor, target: Tensor | float, tol: float) -> Tensor:
    """Bool: ``|wrap(angle - target)| <= tol`` (broadcasting), tested as ``cos(angle - target) >= cos(tol)``."""
    return torch.cos(angle - target) >= math.cos(tol) - 1e-9


def torso_upright(torso: Rects, tol: float = StylisedParams.torso_tol) -> Tensor:
    """``(B, K)`` log-potential, 0 where the torso axis is within ``tol`` of straight down (neck on top,
    angle ``+pi/2``), ``-inf`` elsewhere (thesis 4.2, constraint 1)."""
    _check_rects(torso, "torso")
    ok = angle_window(torso.angle, math.pi / 2, tol)
    return _finish(ok, None, ok.shape, torso.center)


def away_preference(
    child: Rects, parent: Rects, hinge: float | Tensor, weight: float | Tensor = _G.away_weight
) -> Tensor:
    """``(B, Kc, Kp)`` soft preference ``weight * (1 - cos(delta)) / 2`` for a child pointing away from its
    parent (thesis 5.2, preferences 1 and 3); ``delta`` is the angle between the child's direction and the
    direction from the hinge point to the parent's centre (so a leg continuing the torso, or a lower leg
    continuing the thigh, scores ``weight``; one folded back onto its parent scores 0). A hinge at the parent's
    centre has no inward direction and scores ``weight / 2``."""
    _check_pair(child, parent)
    jp = _hinge_point(parent, hinge)
    v = parent.center - jp  # (B, Kp, 2)
    n = torch.sqrt((v * v).sum(-1, keepdim=True) + torch.finfo(v.dtype).tiny)
    v = torch.where(n > 1e-6, v / n, torch.zeros_like(v))
    u = child.direction  # (B, Kc, 2)
    dot = torch.bmm(u, v.transpose(1, 2))  # (B, Kc, Kp) cos(delta)
    return _t(weight, dot) * (1.0 - dot) * 0.5


def wrist_shoulder_penalty(
    lower_arm: Rects, upper_arm: Rects, radius: float = _G.wrist_radius, weight: float | Tensor = _G.wrist_weight
) -> Tensor:
    """``(B, Kc, Kp)`` penalty ``-weight * max(0, 1 - d^2 / r^2)``, ``d`` the distance between the lower arm's
    distal end (wrist) and the upper arm's proximal end (shoulder), ``r = radius * upper arm length``
    (thesis 5.2, preference 2: "shoulder and wrist should not overlap")."""
    _check_pair(lower_arm, upper_arm)
    d2 = _pair_d2(lower_arm.ends()[..., 1, :], upper_arm.ends()[..., 0, :])
    r2 = (_t(radius, d2) * upper_arm.length[:, None, :]) ** 2
    return -_t(weight, d2) * torch.clamp(1.0 - d2 / r2.clamp(min=torch.finfo(d2.dtype).tiny), min=0.0)


def distal_separation(a: Rects, b: Rects, min_frac: float) -> Tensor:
    """Sibling log-potential ``(B, Kb, Ka)`` for sampling part ``b`` given part ``a`` (the layout of
    ``sibling_pairwise`` in :func:`torchpose.model.inference.sample_tree`): 0 where the distal ends are at least
    ``min_frac * b.length`` apart, ``-inf`` elsewhere (thesis 4.2, constraint 4)."""
    _check_pair(b, a)
    d2 = _pair_d2(b.ends()[..., 1, :], a.ends()[..., 1, :])
    ok = d2 >= (_t(min_frac, d2) * b.length[:, :, None]) ** 2
    return _finish(ok, None, ok.shape, b.center)


def _head_terms(head: Rects, torso: Rects, hinge, joint_tol, joint_weight, head_tol, oriented: bool, parent_ok=None):
    tdir = torso.direction  # (B, Kp, 2), neck -> pelvis
    if oriented:
        ok, soft = _joint_terms(head, torso, hinge, joint_tol, joint_weight, parent_ok=parent_ok)
        cosd = -torch.bmm(head.direction, tdir.transpose(1, 2))  # cos(head angle - (torso angle + pi))
        ok = ok & (cosd >= math.cos(head_tol) - 1e-9)
        return ok, soft, cosd
    virtual = head.center[:, :, None, :] + 0.5 * head.length[:, :, None, None] * tdir[:, None, :, :]
    ok, soft = _joint_terms(head, torso, hinge, joint_tol, joint_weight, virtual_proximal=virtual, parent_ok=parent_ok)
    return ok, soft, None


def _side(angle: Tensor) -> Tensor:
    """Signed deviation from straight down, ``wrap(angle - pi/2)``: > 0 points to the image left."""
    return wrap_angle(angle - math.pi / 2)


# ----------------------------------------------------------------------------------------------------------
# stylised (model building, thesis 4.2)
# ----------------------------------------------------------------------------------------------------------
def stylised_edge(
    body: Body, child_part: int, parent_part: int, child: Rects, parent: Rects, params: StylisedParams | None = None
) -> Tensor:
    """Log-potential ``(B, Kc, Kp)`` of one edge of the stylised (lateral walking) tree.

    Terms by the child's part type: every edge has the hard joint constraint; ``head`` the head axis
    opposite the torso's; ``lower_arm`` the nearly straight elbow; ``upper_leg_1`` / ``upper_leg_2`` the
    downward window and the left / right split; ``lower_leg_*`` the downward window and the same side as
    its upper leg. Edges whose parent is the torso also carry :func:`torso_upright` on the parent axis (a
    0 / ``-inf`` mask, so applying it on several edges equals applying it once).
    """
    _check_pair(child, parent)
    p = params or StylisedParams()
    ct, pt = part_type(PARTS[child_part]), part_type(PARTS[parent_part])
    hinge = float(body.hinge[child_part])
    # conditions on single candidates are folded into the joint test (no extra pass over the pairs)
    parent_ok = angle_window(parent.angle, math.pi / 2, p.torso_tol) if pt == "torso" else None
    child_ok = None
    if ct == "upper_leg":
        s = _side(child.angle)  # (B, Kc)
        child_ok = s.abs() <= p.upper_leg_max + 1e-9
        if child_part == _I["upper_leg_1"]:
            child_ok = child_ok & (s >= -p.side_margin - 1e-9)
        elif child_part == _I["upper_leg_2"]:
            child_ok = child_ok & (s <= p.side_margin + 1e-9)
    elif ct == "lower_leg":
        child_ok = _side(child.angle).abs() <= p.lower_leg_max + 1e-9
    if ct == "head":
        ok, soft, _ = _head_terms(
            child, parent, hinge, p.joint_tol, p.joint_weight, p.head_tol, p.head_oriented, parent_ok
        )
    else:
        ok, soft = _joint_terms(
            child, parent, hinge, p.joint_tol, p.joint_weight, child_ok=child_ok, parent_ok=parent_ok
        )
    if ct == "lower_arm":
        ok = ok & (torch.bmm(child.direction, parent.direction.transpose(1, 2)) >= math.cos(p.elbow_tol) - 1e-9)
    elif ct == "lower_leg" and pt == "upper_leg":
        sp = _side(parent.angle)[:, None, :]  # (B, 1, Kp)
        sc = _side(child.angle)[:, :, None]  # (B, Kc, 1)
        # parent pointing left (sp > 0): child not more than same_side_tol to the right; and vice versa
        ok = ok & ~((sp > 0) & (sc < -p.same_side_tol - 1e-9)) & ~((sp < 0) & (sc > p.same_side_tol + 1e-9))
    return _finish(ok, soft, ok.shape, child.center)


def _edges(tree: Tree) -> list[tuple[int, int]]:
    return list(zip(tree.nodes[1:], tree.parent[1:]))


def _check_cand(cand: Mapping[int, Rects], parts: Iterable[int]) -> None:
    B = None
    for n in parts:
        if n not in cand:
            raise ValueError(f"cand has no candidates for part {n} ({PARTS[n]})")
        _check_rects(cand[n], f"cand[{n}]")
        if B is None:
            B = cand[n].shape[0]
        elif cand[n].shape[0] != B:
            raise ValueError(f"cand[{n}] has batch {cand[n].shape[0]}, expected {B}")


def stylised_pairwise(
    body: Body, cand: Mapping[int, Rects], params: StylisedParams | None = None, tree: Tree | None = None
) -> dict[int, Tensor]:
    """Log kinematic potentials of every edge of the stylised tree (thesis 4.2, step 2).

    Args:
        body: the body model (hinges; ``body.trees["stylised"]`` unless ``tree`` is given).
        cand: ``{part: Rects (B, K_part)}`` candidates of every node of the tree.
        params: :class:`StylisedParams`.
        tree: the tree (default ``body.trees["stylised"]``).

    Returns:
        ``{child: (B, K_child, K_parent)}`` for :func:`torchpose.model.inference.upward_messages`.
    """
    tree = tree or body.trees["stylised"]
    _check_cand(cand, tree.nodes)
    return {c: stylised_edge(body, c, p, cand[c], cand[p], params) for c, p in _edges(tree)}


def stylised_sibling(
    body: Body,
    cand: Mapping[int, Rects],
    params: StylisedParams | None = None,
    pairs: Iterable[tuple[int, int]] | None = None,
) -> dict[tuple[int, int], Tensor]:
    """Sibling log-potentials between the two legs, applied when sampling (thesis 4.2 step 7 and constraint 4):
    ``(upper_leg_1, upper_leg_2)`` knees apart by ``knee_sep`` and ``(lower_leg_1, lower_leg_2)`` ankles apart
    by ``ankle_sep`` (fractions of the second part's length), each ``(B, K_b, K_a)``.

    Args:
        body: the body model (unused beyond the part layout; kept for a uniform signature).
        cand: ``{part: Rects (B, K)}`` holding the parts named in ``pairs``.
        params: :class:`StylisedParams`.
        pairs: ``(a, b)`` part pairs (default both leg pairs).

    Returns:
        ``{(a, b): (B, K_b, K_a)}`` for ``sibling_pairwise`` of :func:`torchpose.model.inference.sample_tree`.
    """
    p = params or StylisedParams()
    if pairs is None:
        pairs = [(_I["upper_leg_1"], _I["upper_leg_2"]), (_I["lower_leg_1"], _I["lower_leg_2"])]
    out = {}
    for a, b in pairs:
        _check_cand(cand, (a, b))
        frac = p.knee_sep if part_type(PARTS[b]) == "upper_leg" else p.ankle_sep
        out[(a, b)] = distal_separation(cand[a], cand[b], frac)
    return out


# ----------------------------------------------------------------------------------------------------------
# general (detection, thesis 5.2)
# ----------------------------------------------------------------------------------------------------------
def general_edge(
    body: Body, child_part: int, parent_part: int, child: Rects, parent: Rects, params: GeneralParams | None = None
) -> Tensor:
    """Log-potential ``(B, Kc, Kp)`` of one edge of the general (single arm, single leg) tree.

    Every edge: the hard joint constraint plus the soft joint term. ``head``: axis within ``head_tol`` of the
    torso's reversed plus ``head_weight (cos(delta) - 1)``. ``upper_arm`` / ``upper_leg`` on the torso:
    :func:`away_preference` (``away_weight``). ``lower_leg``: :func:`away_preference`
    (``lower_leg_away_weight``). ``lower_arm``: :func:`wrist_shoulder_penalty`.
    """
    _check_pair(child, parent)
    p = params or GeneralParams()
    ct, pt = part_type(PARTS[child_part]), part_type(PARTS[parent_part])
    hinge = float(body.hinge[child_part])
    if ct == "head":
        ok, soft, cosd = _head_terms(child, parent, hinge, p.joint_tol, p.joint_weight, p.head_tol, p.head_oriented)
        if cosd is not None and not (isinstance(p.head_weight, (int, float)) and p.head_weight == 0):
            soft = _add(soft, _t(p.head_weight, cosd) * (cosd - 1.0))
    else:
        ok, soft = _joint_terms(child, parent, hinge, p.joint_tol, p.joint_weight)
    if ct in ("upper_arm", "upper_leg") and pt == "torso":
        soft = _add(soft, away_preference(child, parent, hinge, p.away_weight))
    elif ct == "lower_leg":
        soft = _add(soft, away_preference(child, parent, hinge, p.lower_leg_away_weight))
    elif ct == "lower_arm":
        soft = _add(soft, wrist_shoulder_penalty(child, parent, p.wrist_radius, p.wrist_weight))
    return _finish(ok, soft, ok.shape, child.center)


def general_pairwise(
    body: Body, cand: Mapping[int, Rects], params: GeneralParams | None = None, tree: Tree | None = None
) -> dict[int, Tensor]:
    """Log kinematic potentials of every edge of the general tree (thesis 5.2, step 2 of 5.2.1).

    Args:
        body: the body model (hinges; ``body.trees["single"]`` unless ``tree`` is given).
        cand: ``{part: Rects (B, K_part)}`` candidates of every node of the tree.
        params: :class:`GeneralParams`.
        tree: the tree (default ``body.trees["single"]``; any tree over the 10 parts works).

    Returns:
        ``{child: (B, K_child, K_parent)}``.
    """
    tree = tree or body.trees["single"]
    _check_cand(cand, tree.nodes)
    return {c: general_edge(body, c, p, cand[c], cand[p], params) for c, p in _edges(tree)}
