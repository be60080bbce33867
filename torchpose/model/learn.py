"""Learned potentials: the kinematic (pairwise) terms of the single-arm single-leg tree and the motion model,
fitted by gradient descent on the log-likelihood of reference poses.

**The learned kinematic potential** (:func:`learned_pairwise`, a smooth replacement of
:func:`torchpose.model.potentials.general_pairwise`, which is left unchanged). For an edge child ``c`` -> parent ``p``,
with ``d`` the offset of the child's proximal end from its hinge point on the parent (``Body.hinge``), written in
the parent's frame and divided by the child's length -- ``a`` along the parent's axis, ``q`` across it -- and
``dtheta = angle_c - angle_p``::

    log psi = log N(a; mu_a, s_a^2) + log N(q; 0, s_q^2)
              + log(1/2 exp(kappa cos(dtheta - mu)) + 1/2 exp(kappa cos(dtheta + mu))) - log(2 pi I0(kappa))

No hard cut-offs (the hand-set model's joint tolerance and head window are ``-inf`` outside; a reference pose
outside them would have likelihood 0 and an infinite NLL), finite everywhere, differentiable in every
parameter. The across-axis mean is 0 and the angle term is symmetric in ``dtheta`` (a mixture at ``+-mu``): a
person facing left is the mirror image of one facing right, which flips the sign of ``q`` and of every relative
angle, and the tracker must not prefer one facing direction. (``mu = 0`` is a saddle of the symmetric
mixture: start it away from 0.) The von Mises term replaces the hand-set model's angle preferences (head
alignment, "away from the torso", wrist-shoulder: at a fixed joint the wrist-shoulder distance is a function
of the elbow angle). Head candidates all have the same angle (:data:`torchpose.stage2.filters.HEAD_ANGLE`), so the
head edge's angle term acts on the torso's orientation.

**The likelihood** (:func:`tree_log_likelihood`): per frame, ``log p(x) = sum_i u_i(x_i) + sum_edges
log psi(x_c, x_p) - log Z`` with ``log Z`` from the upward (leaf to root) log-space messages without the
per-message normalisation of :func:`torchpose.model.inference.upward_messages` (:func:`log_partition`; autograd goes
through ``logsumexp``). The reference pose is appended to the candidates (:func:`reference_rects`) and scored
side-agnostically: the tree's one arm may be the reference's left or right arm, its leg the left or right leg,
so ``log p(x_ref) = logsumexp`` over the (up to 4) side combinations of the reference's visible limbs.

A second target, :func:`set_log_likelihood`, asks for what detection needs instead: ``log p(x_i in S_i for
every node)``, ``S_i`` the node's candidates that match the reference (:func:`correct_candidates`, PCP with the
direction kept), i.e. the probability that a sample of the tree is correct in every part, over the candidates
alone. (With the reference appended, the fit can raise ``p(x_ref)`` by making the geometry strict -- the
reference is the one configuration whose joints meet as the data say -- which no detected candidate set can
use.)

**The learned motion model** (:class:`LearnedMotion`): ``sigma_x``, ``sigma_y``, ``kappa`` of the
``gaussian_von_mises`` model of :mod:`torchpose.model.motion` per part type, fitted on consecutive reference frames
by :func:`motion_log_likelihood`: ``log p(x_ref,t | x_ref,t-1)`` normalised over the frame-``t`` candidates of the
part type (plus the reference), i.e. ``log_softmax`` of :func:`torchpose.model.motion.motion_log_potential`.

Shapes: ``B`` frames, ``K`` candidates of a node (padded ones have unary ``-inf``), edges keyed by the child
part index as in :mod:`torchpose.model.inference`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import torch
from torch import Tensor, nn

from torchpose.core.body import PART_TYPES, PARTS, Body, Tree, part_type
from torchpose.core.config import MotionConfig
from torchpose.core.types import Rects
from torchpose.model.inference import logsumexp_safe
from torchpose.model.motion import MotionParams, motion_log_potential

__all__ = [
    "LearnedKinematics",
    "LearnedMotion",
    "edge_features",
    "learned_edge",
    "learned_pairwise",
    "log_partition",
    "configuration_score",
    "tree_log_likelihood",
    "set_log_likelihood",
    "correct_candidates",
    "motion_log_likelihood",
    "reference_rects",
    "potential_at",
    "fit",
]

_LOG_2PI = math.log(2.0 * math.pi)
#: Part index of each tree node's side-1 and side-2 reference part (torso and head have one).
SIDES: dict[str, tuple[int, ...]] = {
    "torso": (0,),
    "head": (1,),
    "upper_arm": (2, 4),
    "lower_arm": (3, 5),
    "upper_leg": (6, 8),
    "lower_leg": (7, 9),
}


# ----------------------------------------------------------------------------------------------------------
# the learned kinematic potential
# ----------------------------------------------------------------------------------------------------------
def edge_features(child: Rects, parent: Rects, hinge: float | Tensor) -> Tensor:
    """``(B, Kc, Kp, 3)``: ``(a, q, dtheta)`` of every child-parent pair -- the offset of the child's proximal
    end from the hinge point on the parent along (``a``) and across (``q``) the parent's axis, both divided by
    the child's length, and the relative angle ``child.angle - parent.angle``."""
    e = parent.ends()  # (B, Kp, 2, 2)
    h = torch.as_tensor(hinge, dtype=e.dtype, device=e.device)
    jp = e[..., 0, :] + h * (e[..., 1, :] - e[..., 0, :])  # (B, Kp, 2)
    prox = child.ends()[..., 0, :]  # (B, Kc, 2)
    d = prox[:, :, None, :] - jp[:, None, :, :]  # (B, Kc, Kp, 2)
    u = parent.direction[:, None, :, :]  # (B, 1, Kp, 2)
    L = child.length[:, :, None].clamp_min(1e-6)
    a = (d * u).sum(-1) / L
    q = (d[..., 1] * u[..., 0] - d[..., 0] * u[..., 1]) / L
    dth = child.angle[:, :, None] - parent.angle[:, None, :]
    return torch.stack([a, q, dth.expand_as(a)], -1)


def learned_edge(feat: Tensor, along_mean: Tensor, log_sigma: Tensor, angle_mean: Tensor, log_kappa: Tensor) -> Tensor:
    """The learned log-potential of one edge from :func:`edge_features` ``(..., 3)`` -> ``(...)`` (see the module
    notes). ``log_sigma``: ``(2,)`` log standard deviations of ``a`` and ``q``; ``log_kappa``: log concentration."""
    a, q, dth = feat.unbind(-1)
    s = log_sigma.exp()
    gauss = -0.5 * (((a - along_mean) / s[0]) ** 2 + (q / s[1]) ** 2) - log_sigma.sum() - _LOG_2PI
    k = log_kappa.exp()
    vm = torch.logaddexp(k * torch.cos(dth - angle_mean), k * torch.cos(dth + angle_mean)) - math.log(2.0)
    log_i0 = torch.log(torch.special.i0e(k)) + k
    return gauss + vm - _LOG_2PI - log_i0


class LearnedKinematics(nn.Module):
    """The parameters of :func:`learned_pairwise` for every edge of ``tree``.

    Parameters (one row per non-root node, in ``tree.nodes[1:]`` order): ``along_mean`` ``(E,)``,
    ``log_sigma`` ``(E, 2)``, ``angle_mean`` ``(E,)``, ``log_kappa`` ``(E,)``. The initial values are close to the
    hand-set model (``joint_weight = 1`` at ``joint_tol = 0.25``: ``s = 0.25 / sqrt 2``; ``kappa = 1``).
    """

    def __init__(
        self,
        tree: Tree,
        sigma: float = 0.25 / math.sqrt(2.0),
        angle_mean: float = 0.3,
        kappa: float = 1.0,
        dtype: torch.dtype = torch.float32,
    ):
        super().__init__()
        self.tree = tree
        self.edges = tuple(tree.nodes[1:])
        E = len(self.edges)
        self.along_mean = nn.Parameter(torch.zeros(E, dtype=dtype))
        self.log_sigma = nn.Parameter(torch.full((E, 2), math.log(sigma), dtype=dtype))
        self.angle_mean = nn.Parameter(torch.full((E,), float(angle_mean), dtype=dtype))
        self.log_kappa = nn.Parameter(torch.full((E,), math.log(kappa), dtype=dtype))

    def edge_params(self, child: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        i = self.edges.index(child)
        return self.along_mean[i], self.log_sigma[i], self.angle_mean[i], self.log_kappa[i]

    def table(self) -> list[dict[str, Any]]:
        """One row per edge: ``child``, ``parent``, ``along_mean``, ``sigma_along``, ``sigma_across``,
        ``angle_mean_deg`` (``|mu|``), ``kappa``."""
        parent = dict(zip(self.tree.nodes, self.tree.parent))
        rows = []
        for i, c in enumerate(self.edges):
            am, ls = self.along_mean.detach(), self.log_sigma.detach()
            mu, lk = self.angle_mean.detach(), self.log_kappa.detach()
            rows.append(
                {
                    "child": PARTS[c],
                    "parent": PARTS[parent[c]],
                    "along_mean": round(float(am[i]), 4),
                    "sigma_along": round(float(ls[i, 0].exp()), 4),
                    "sigma_across": round(float(ls[i, 1].exp()), 4),
                    "angle_mean_deg": round(abs(math.degrees(float(mu[i]))), 2),
                    "kappa": round(float(lk[i].exp()), 4),
                }
            )
        return rows


def learned_pairwise(
    body: Body, cand: Mapping[int, Rects], params: LearnedKinematics, tree: Tree | None = None
) -> dict[int, Tensor]:
    """``{child: (B, K_child, K_parent)}`` learned log-potentials of every edge of ``tree`` (default
    ``params.tree``), the layout of :func:`torchpose.model.potentials.general_pairwise`."""
    tree = tree or params.tree
    out = {}
    for c, p in zip(tree.nodes[1:], tree.parent[1:]):
        feat = edge_features(cand[c], cand[p], body.hinge[c])
        out[c] = learned_edge(feat, *[t.to(feat.dtype) for t in params.edge_params(c)])
    return out


# ----------------------------------------------------------------------------------------------------------
# the tree's likelihood
# ----------------------------------------------------------------------------------------------------------
def log_partition(tree: Tree, unary: Mapping[int, Tensor], pairwise: Mapping[int, Tensor]) -> Tensor:
    """``(B,)`` ``log Z = log sum_x exp(sum_i u_i(x_i) + sum_edges psi(x_c, x_p))`` by the upward log-space
    messages ``m_j(x_p) = logsumexp_{x_j} [u_j(x_j) + psi_j(x_j, x_p) + sum_{k in C(j)} m_k(x_j)]``, unnormalised
    and unclamped (exact; differentiable). ``-inf`` where no configuration is valid."""
    children: dict[int, list[int]] = {n: [] for n in tree.nodes}
    for n, p in zip(tree.nodes[1:], tree.parent[1:]):
        children[p].append(n)
    msgs: dict[int, Tensor] = {}

    def collected(j):
        a = unary[j]
        for c in children[j]:
            a = a + msgs[c]
        return a

    for j in reversed(tree.nodes[1:]):
        msgs[j] = logsumexp_safe(collected(j)[:, :, None] + pairwise[j], dim=1, clamp=None)
    return logsumexp_safe(collected(tree.root), dim=1, clamp=None)


def configuration_score(tree: Tree, unary: Mapping[int, Tensor], pairwise: Mapping[int, Tensor], x: Tensor) -> Tensor:
    """``sum_i u_i(x_i) + sum_edges psi(x_c, x_p)`` of configurations ``x`` int64 ``(B, M, N)`` (candidate index
    per node, ``tree.nodes`` order) -> ``(B, M)``."""
    pos = {n: i for i, n in enumerate(tree.nodes)}
    B, M, _ = x.shape
    bi = torch.arange(B, device=x.device)[:, None].expand(B, M)
    s = 0.0
    for n in tree.nodes:
        s = s + unary[n][bi, x[..., pos[n]]]
    for c, p in zip(tree.nodes[1:], tree.parent[1:]):
        s = s + pairwise[c][bi, x[..., pos[c]], x[..., pos[p]]]
    return s


def tree_log_likelihood(tree: Tree, unary: Mapping[int, Tensor], pairwise: Mapping[int, Tensor], x: Tensor) -> Tensor:
    """``(B,)`` ``log p(x in X) = logsumexp_m score(x_m) - log Z`` for the ``M`` configurations ``x`` ``(B, M, N)``
    of each frame (several: the side combinations of one reference pose; a configuration through a ``-inf``
    unary counts for nothing). ``-inf`` where every configuration is invalid."""
    num = logsumexp_safe(configuration_score(tree, unary, pairwise, x), dim=1, clamp=None)
    return num - log_partition(tree, unary, pairwise)


def set_log_likelihood(
    tree: Tree, unary: Mapping[int, Tensor], pairwise: Mapping[int, Tensor], mask: Mapping[int, Tensor]
) -> Tensor:
    """``(B,)`` ``log p(x_i in S_i for every node i)`` with ``S_i`` the candidates where ``mask[i]`` ``(B, K_i)`` is
    True: ``log Z`` of the unary restricted to the sets minus ``log Z`` (e.g. the probability that a sample of
    the tree has every part correct). ``-inf`` where a set is empty."""
    masked = {n: unary[n].masked_fill(~mask[n], -math.inf) for n in tree.nodes}
    return log_partition(tree, masked, pairwise) - log_partition(tree, unary, pairwise)


def correct_candidates(rects: Rects, ref_ends: Tensor, ref_ok: Tensor, thresh: float = 0.5) -> tuple[Tensor, Tensor]:
    """Which candidates match a reference part (PCP, direction kept): both ends within ``thresh`` x the reference
    stick's length of the reference ends, proximal to proximal.

    Args:
        rects: ``(B, K)`` candidates.
        ref_ends: ``(B, R, 2, 2)`` the ``R`` reference parts a candidate may match (e.g. left and right arm).
        ref_ok: ``(B, R)`` which of them the reference sees.

    Returns:
        ``(correct (B, K) bool, error (B, K))``: ``error`` = the smallest over visible ``R`` of the larger end
        distance divided by the reference length (``inf`` where none is visible).
    """
    e = rects.ends()[:, :, None]  # (B, K, 1, 2, 2)
    r = ref_ends[:, None]  # (B, 1, R, 2, 2)
    L = torch.linalg.vector_norm(ref_ends[..., 1, :] - ref_ends[..., 0, :], dim=-1).clamp_min(1e-6)  # (B, R)
    d = torch.linalg.vector_norm(e - r, dim=-1).amax(-1) / L[:, None]  # (B, K, R)
    d = d.masked_fill(~ref_ok[:, None], math.inf)
    err = d.amin(-1)
    return err <= thresh, err


# ----------------------------------------------------------------------------------------------------------
# the learned motion model
# ----------------------------------------------------------------------------------------------------------
class LearnedMotion(nn.Module):
    """``log sigma_x``, ``log sigma_y``, ``log kappa`` of the ``gaussian_von_mises`` motion model per part type
    (:data:`PART_TYPES` order), initialised at the ``motion`` config's shared values (every type alike: the
    learned values are each type's own, so no ``limb_scale`` applies to them)."""

    def __init__(
        self, sigma: float = MotionConfig.sigma_x, kappa: float = MotionConfig.kappa, dtype: torch.dtype = torch.float32
    ):
        super().__init__()
        P = len(PART_TYPES)
        self.log_sigma = nn.Parameter(torch.full((P, 2), math.log(sigma), dtype=dtype))
        self.log_kappa = nn.Parameter(torch.full((P,), math.log(kappa), dtype=dtype))

    def params(self, ptype: str) -> MotionParams:
        """The (differentiable) :class:`~torchpose.model.motion.MotionParams` of one part type."""
        i = PART_TYPES.index(part_type(ptype))
        s = self.log_sigma[i].exp()
        return MotionParams(
            "gaussian_von_mises", sigma_x=s[0], sigma_y=s[1], kappa=self.log_kappa[i].exp(), limb_scale=1.0
        )

    def config(self, scale: float = 1.0) -> dict[str, Any]:
        """A ``motion`` config (``per_part`` per type, whose values are absolute: the shared values and
        ``limb_scale`` do not apply to them) with plain floats; ``scale`` multiplies the sigmas (pixels of the fit ->
        pixels of the processing scale). ``motion_params(config(1.0))`` gives the model :meth:`params` fits."""
        per = {}
        for i, t in enumerate(PART_TYPES):
            s = self.log_sigma[i].detach().exp() * scale
            per[t] = {
                "sigma_x": round(float(s[0]), 3),
                "sigma_y": round(float(s[1]), 3),
                "kappa": round(float(self.log_kappa[i].detach().exp()), 4),
            }
        return {"model": "gaussian_von_mises", "limb_scale": 1.0, "per_part": per}


def motion_log_likelihood(
    prev: Rects, cur: Rects, cur_logw: Tensor, target: Tensor, params: MotionParams, ptype: str
) -> Tensor:
    """``(B,)`` ``log p(x_t = cur[target] | x_{t-1} = prev)`` normalised over the valid ``cur`` candidates.

    Args:
        prev: ``(B, 1)`` the previous frame's placement.
        cur: ``(B, K)`` the current frame's candidates (the reference among them, at ``target``).
        cur_logw: ``(B, K)`` 0 for valid candidates, ``-inf`` for padding.
        target: int64 ``(B,)``.
    """
    lp = motion_log_potential(prev, cur, params, ptype)[..., 0] + cur_logw  # (B, K)
    z = logsumexp_safe(lp, dim=1, clamp=None)
    return lp.gather(1, target[:, None]).squeeze(1) - z


# ----------------------------------------------------------------------------------------------------------
# reference poses as candidates
# ----------------------------------------------------------------------------------------------------------
def reference_rects(ends: Tensor, body: Body, length: str = "body", head_angle: float | None = None) -> Rects:
    """Reference sticks ``(B, 10, 2, 2)`` (proximal end first, processing pixels) as rectangles ``(B, 10)``:
    centre and angle from the stick, width from the body; ``length`` ``"body"`` (the candidates' length,
    default) or ``"stick"``. With the body's length a reference part has the size every candidate has (the
    detector's filters have one size per part type), so its joint offsets are those a candidate at the right
    place and angle has; with the stick's the joints of a reference pose meet exactly, which no candidate can,
    and learned joint tolerances come out too tight for detection. ``head_angle``: the head's angle (the
    detector's head candidates all have :data:`torchpose.stage2.filters.HEAD_ANGLE`; ``None`` keeps the stick's)."""
    d = ends[..., 1, :] - ends[..., 0, :]
    centre = ends.mean(-2)
    angle = torch.atan2(d[..., 1], d[..., 0])
    B = ends.shape[0]
    if length == "body":
        L = body.length.to(ends)[None].expand(B, -1)
    elif length == "stick":
        L = torch.linalg.vector_norm(d, dim=-1)
    else:
        raise ValueError(f"length must be 'body' or 'stick', got {length!r}")
    if head_angle is not None:
        angle = angle.clone()
        angle[:, 1] = float(head_angle)
    return Rects(centre, angle, L.contiguous(), body.width.to(ends)[None].expand(B, -1).contiguous())


def potential_at(pot: Tensor, ptype: int, rects: Rects, angles: Tensor, stride: int = 1) -> Tensor:
    """``(B, R)`` the potential ``pot`` ``(B, 6, O, H, W)`` of part type index ``ptype`` at ``rects`` ``(B, R)``:
    the nearest pixel of the centre and the nearest orientation modulo pi (orientation 0 for the head, whose
    filter has one orientation). ``stride``: ``pot`` is sampled every ``stride`` pixels (``detect.stride``), so
    the nearest sampled pixel is read."""
    B, _, O, H, W = pot.shape
    x = (rects.center[..., 0] / stride).round().long().clamp(0, W - 1)
    y = (rects.center[..., 1] / stride).round().long().clamp(0, H - 1)
    if PART_TYPES[ptype] == "head":
        o = torch.zeros_like(x)
    else:
        diff = torch.remainder(rects.angle[..., None] - angles.to(rects.angle), math.pi)  # (B, R, O)
        diff = torch.minimum(diff, math.pi - diff)
        o = diff.argmin(-1)
    b = torch.arange(B, device=pot.device)[:, None].expand_as(x)
    return pot[b, ptype, o, y, x]


# ----------------------------------------------------------------------------------------------------------
# fitting
# ----------------------------------------------------------------------------------------------------------
def fit(
    loss: Callable[[], Tensor], params: list[Tensor], steps: int = 50, method: str = "lbfgs", lr: float = 0.05
) -> list[float]:
    """Minimise ``loss()`` over ``params`` by L-BFGS (strong Wolfe line search; ``steps`` iterations) or Adam
    (``steps`` steps of ``lr``). Returns the loss after each step."""
    hist: list[float] = []
    if method == "lbfgs":
        opt = torch.optim.LBFGS(
            params,
            lr=1.0,
            max_iter=steps,
            line_search_fn="strong_wolfe",
            tolerance_grad=1e-6,
            tolerance_change=1e-9,
            history_size=20,
        )

        def closure():
            opt.zero_grad()
            v = loss()
            v.backward()
            hist.append(float(v.detach()))
            return v

        opt.step(closure)
        return hist
    if method == "adam":
        opt = torch.optim.Adam(params, lr=lr)
        for _ in range(steps):
            opt.zero_grad()
            v = loss()
            v.backward()
            opt.step()
            hist.append(float(v.detach()))
        return hist
    raise ValueError(f"method must be lbfgs or adam, got {method!r}")
