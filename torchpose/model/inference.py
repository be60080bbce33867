"""Exact inference on tree-structured pictorial structures over discrete candidate sets, batched over frames.

Every quantity lives in **log space** and every operation is a dense tensor operation over the candidates
(the only Python loops run over the few edges of the tree). ``B`` frames are processed at once; part ``p``
has ``K_p`` candidates (padded candidates carry a log image likelihood of ``-inf`` and are never chosen).

Inputs shared by the functions below:

* ``tree`` -- a :class:`torchpose.core.body.Tree`; ``tree.nodes`` is the topological order (root first), and the
  last axis of a sample tensor follows that order.
* ``unary`` -- ``{part: (B, K_part)}`` log image likelihoods ``log P(I | P^i, C^i)`` (thesis eq. 3.2.2), for
  every node of the tree; ``-inf`` marks invalid / padded candidates.
* ``pairwise`` -- ``{child: (B, K_child, K_parent)}`` log kinematic potentials ``log P(P^i | P^pi(i))``
  (eq. 3.2.3) for every non-root node, indexed ``[frame, child candidate, parent candidate]``.
* ``extra_unary`` -- optional ``{part: (B, K_part)}`` further log factors on single candidates, added to
  ``unary`` everywhere (messages, root posterior, sampling). This is the hook for the temporal variants of
  thesis 5.2.2: the motion prior of Algorithm 1, ``log P(P_t^i | P_{t-1}^i)`` evaluated at the previous
  frame's mode, or of Algorithm 2, ``log sum_{x_{t-1}} P(P_t^i | P_{t-1}^i) P(I_{t-1} | P_{t-1}^i)``, is a
  per-candidate term of exactly this shape. (Strictly, Algorithm 1 writes the motion term only into the
  sampling step; adding it to the messages as well is the exact posterior of the two-frame model.)

Conventions. "Normalised" means ``logsumexp`` over the candidate axis is 0. A row that is all ``-inf``
(no valid candidate, or no valid configuration) stays all ``-inf``; nothing returns NaN, neither forward
nor backward. Messages, root posteriors and their gradients are differentiable w.r.t. ``unary``,
``pairwise`` and ``extra_unary``; sampling is not.

Numerics: a max-shifted ``exp`` with the shifted exponents clamped at ``-80`` agrees with ``torch.logsumexp`` to
float precision and is several times faster on the CPU (float32 ``exp`` is much slower for arguments below about
-87, where it underflows), so :func:`logsumexp_safe` (used for messages) clamps. The error of the clamp is at
most ``K * exp(-80) ~ 2e-32`` relative.

Sampling draws by inverse CDF (``cumsum`` + ``searchsorted``; ``torch.multinomial`` is far slower here) and
builds one row of logits per *distinct* (frame, parent candidate, sibling candidates) value among the
``S`` samples rather than one per sample: posteriors are peaked, so 2000 samples typically need a few
dozen rows. Few rows are searched as one float64 sequence of offset CDFs; many rows per sample.

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    P. F. Felzenszwalb, D. P. Huttenlocher. Pictorial Structures for Object Recognition. IJCV 61(1), 2005.
    J. S. Yedidia, W. T. Freeman, Y. Weiss. Understanding Belief Propagation and its Generalizations. 2003.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Literal, NamedTuple

import torch
from torch import Tensor

from torchpose.core.body import Tree

__all__ = [
    "EXP_CLAMP",
    "RootPosterior",
    "logsumexp_safe",
    "normalise_log",
    "normalise_potentials",
    "upward_messages",
    "root_log_posterior",
    "sample_tree",
    "best_sample",
    "sample_posterior",
]

#: Shifted exponents below this are clamped before ``exp`` (see the module notes).
EXP_CLAMP: float = -80.0
# probabilities at or below this are the clamped ones (exp(-80) ~ 1.8e-35): set to 0 when sampling
_EXP_FLOOR: float = 1.01 * math.exp(EXP_CLAMP)


# ----------------------------------------------------------------------------------------------------------
# numerics
# ----------------------------------------------------------------------------------------------------------
def logsumexp_safe(
    x: Tensor, dim: int | tuple[int, ...], keepdim: bool = False, clamp: float | None = EXP_CLAMP
) -> Tensor:
    """``log(sum(exp(x)))`` over ``dim`` that returns ``-inf`` (not NaN) for all ``-inf`` slices, with a
    NaN-free gradient (zero there).

    Args:
        x: any shape, floating point; may hold ``-inf``.
        dim: axis or axes to reduce.
        keepdim: keep the reduced axes with size 1.
        clamp: clamp the max-shifted exponents at this value before ``exp`` (speed, see the module notes);
            ``None`` for no clamp.

    Returns:
        ``x`` reduced over ``dim``.

    Example:
        >>> logsumexp_safe(torch.tensor([[0.0, 0.0], [float("-inf"), float("-inf")]]), dim=1)
        tensor([0.6931,   -inf])
    """
    dims = (dim,) if isinstance(dim, int) else tuple(dim)
    if any(x.shape[d] == 0 for d in dims):  # empty candidate set: log(0)
        out = x.sum(dim=dims, keepdim=keepdim) + float("-inf")
        return out
    m = x.detach().amax(dim=dims, keepdim=True)
    finite = torch.isfinite(m)
    m = torch.where(finite, m, torch.zeros_like(m))
    z = x - m
    if torch.is_grad_enabled() and x.requires_grad:
        e = torch.exp(torch.clamp(z, min=clamp) if clamp is not None else z)
    else:  # in place: one temporary of x's size instead of three
        e = (z.clamp_(min=clamp) if clamp is not None else z).exp_()
    s = e.sum(dim=dims, keepdim=True)
    # s >= 1 wherever the slice has a finite max; elsewhere use 1 so that neither log nor its gradient is bad.
    out = torch.where(
        finite, m + torch.log(torch.where(finite, s, torch.ones_like(s))), torch.full_like(s, float("-inf"))
    )
    if not keepdim:
        for d in sorted((d % x.dim() for d in dims), reverse=True):
            out = out.squeeze(d)
    return out


def normalise_log(x: Tensor, dim: int | tuple[int, ...] = -1) -> Tensor:
    """Subtract ``logsumexp`` over ``dim`` (``log_softmax`` over one or several axes); all ``-inf`` slices
    stay all ``-inf``. Shape preserved."""
    z = logsumexp_safe(x, dim, keepdim=True)
    return x - torch.where(torch.isfinite(z), z, torch.zeros_like(z))


def normalise_potentials(
    phi: Tensor, k: float | Tensor = 1.0, *, kind: Literal["cost", "score"] = "cost", event_dims: int = 1
) -> Tensor:
    """Potentials to normalised log-probabilities with the annealing constant ``k`` (thesis eqs. 4.2.1, 5.2.1
    and step 3 of the algorithms of 4.2 and 5.2.1).

    * ``kind="cost"`` -- ``phi`` is a cost (lower is better), as the thesis writes it:
      ``P(x) = exp(-phi(x)/k) / sum_x exp(-phi(x)/k)``, i.e. ``log_softmax(-phi / k)``. Forbidden entries
      are ``+inf``.
    * ``kind="score"`` -- ``phi`` is a log-potential or score (higher is better, what
      :mod:`torchpose.model.potentials` returns): ``log_softmax(phi / k)``. Forbidden entries are ``-inf``.

    The normalisation runs over the last ``event_dims`` axes: ``1`` for a unary ``(B, K)`` (over the
    candidates of one frame); ``2`` for a pairwise ``(B, K_child, K_parent)``, normalised over *all pairs*
    as the thesis writes ``sum_{x_i, x_pi(i)}``. (For tree inference the normalising constant of a pairwise
    cancels; it only matters when potentials of different frames or models are compared.)

    Args:
        phi: ``(..., K)`` or ``(..., K_child, K_parent)`` costs or scores.
        k: annealing temperature > 0; larger ``k`` flattens the distribution (more varied samples).
        kind: ``"cost"`` or ``"score"``.
        event_dims: number of trailing axes normalised together.

    Returns:
        log-probabilities, the shape of ``phi``; an all-forbidden slice is all ``-inf``.

    Example:
        >>> normalise_potentials(torch.tensor([[0.0, 1.0, float("inf")]]), k=1.0).exp()
        tensor([[0.7311, 0.2689, 0.0000]])
    """
    if kind not in ("cost", "score"):
        raise ValueError(f"kind must be 'cost' or 'score', got {kind!r}")
    if not isinstance(event_dims, int) or not 1 <= event_dims <= phi.dim():
        raise ValueError(f"event_dims must be in 1..{phi.dim()}, got {event_dims}")
    if not isinstance(k, Tensor) and not k > 0:
        raise ValueError(f"annealing constant k must be > 0, got {k}")
    x = (-phi if kind == "cost" else phi) / k
    return normalise_log(x, tuple(range(-event_dims, 0)))


# ----------------------------------------------------------------------------------------------------------
# checking
# ----------------------------------------------------------------------------------------------------------
def _check_inputs(
    tree: Tree,
    unary: Mapping[int, Tensor],
    pairwise: Mapping[int, Tensor] | None,
    extra_unary: Mapping[int, Tensor] | None,
) -> int:
    """Shape-check the inputs against the tree; returns B."""
    if len(tree.nodes) == 0 or len(tree.nodes) != len(tree.parent):
        raise ValueError("tree must have nodes and one parent per node")
    seen: set[int] = set()
    for n, p in zip(tree.nodes, tree.parent):
        if p != -1 and p not in seen:
            raise ValueError(f"tree.nodes is not in topological order: node {n} comes before its parent {p}")
        seen.add(n)
    B = None
    for n in tree.nodes:
        if n not in unary:
            raise ValueError(f"unary has no entry for tree node {n}")
        u = unary[n]
        if u.dim() != 2:
            raise ValueError(f"unary[{n}] must have shape (B, K), got {tuple(u.shape)}")
        if not u.is_floating_point():
            raise ValueError(f"unary[{n}] must be floating point, got {u.dtype}")
        if B is None:
            B = u.shape[0]
        elif u.shape[0] != B:
            raise ValueError(f"unary[{n}] has batch {u.shape[0]}, expected {B}")
        if extra_unary is not None and n in extra_unary and extra_unary[n].shape != u.shape:
            raise ValueError(f"extra_unary[{n}] has shape {tuple(extra_unary[n].shape)}, expected {tuple(u.shape)}")
    if extra_unary is not None:
        unknown = set(extra_unary) - set(tree.nodes)
        if unknown:
            raise ValueError(f"extra_unary names parts not in the tree: {sorted(unknown)}")
    if pairwise is not None:
        for n, p in zip(tree.nodes[1:], tree.parent[1:]):
            if n not in pairwise:
                raise ValueError(f"pairwise has no entry for tree node {n} (child of {p})")
            want = (B, unary[n].shape[1], unary[p].shape[1])
            if tuple(pairwise[n].shape) != want:
                raise ValueError(
                    f"pairwise[{n}] must have shape (B, K_child, K_parent) = {want}, got {tuple(pairwise[n].shape)}"
                )
    return int(B)


def _local(part: int, unary: Mapping[int, Tensor], extra_unary: Mapping[int, Tensor] | None) -> Tensor:
    u = unary[part]
    if extra_unary is not None and part in extra_unary:
        u = u + extra_unary[part]
    return u


def _children(tree: Tree) -> dict[int, list[int]]:
    ch: dict[int, list[int]] = {n: [] for n in tree.nodes}
    for n, p in zip(tree.nodes[1:], tree.parent[1:]):
        ch[p].append(n)
    return ch


def _collected(part: int, unary, extra_unary, messages: Mapping[int, Tensor], children) -> Tensor:
    """Local evidence of ``part`` times the messages from its children, ``(B, K_part)``."""
    a = _local(part, unary, extra_unary)
    for c in children[part]:
        a = a + messages[c]
    return a


# ----------------------------------------------------------------------------------------------------------
# messages and the root
# ----------------------------------------------------------------------------------------------------------
def upward_messages(
    tree: Tree,
    unary: Mapping[int, Tensor],
    pairwise: Mapping[int, Tensor],
    extra_unary: Mapping[int, Tensor] | None = None,
) -> dict[int, Tensor]:
    """Leaf-to-root messages of belief propagation (thesis eq. 3.3.2, steps 4-5 of the algorithms of 4.2
    and 5.2.1), in log space:

    ``m_{j->pi(j)}(x_pi) = logsumexp_{x_j} [ u_j(x_j) + psi_j(x_j, x_pi) + sum_{k in C(j)} m_{k->j}(x_j) ]``

    each normalised over the parent's candidates as the thesis does. The constants cancel everywhere
    downstream (root posterior, each mixture component -- normalised over the root on its own -- and the
    sampling conditionals); normalising only keeps the numbers in range.

    Args:
        tree: the tree.
        unary: ``{part: (B, K_part)}`` log image likelihoods.
        pairwise: ``{child: (B, K_child, K_parent)}`` log kinematic potentials.
        extra_unary: optional ``{part: (B, K_part)}`` added to ``unary`` (temporal priors).

    Returns:
        ``{child: (B, K_parent)}`` normalised log-messages into each child's parent; all ``-inf`` where the
        child has no valid candidate compatible with any parent candidate.

    Example:
        >>> from torchpose.core.body import Tree
        >>> t = Tree((0, 1), (-1, 0))
        >>> m = upward_messages(t, {0: torch.zeros(1, 2), 1: torch.zeros(1, 3)}, {1: torch.zeros(1, 3, 2)})
        >>> m[1].exp()
        tensor([[0.5000, 0.5000]])
    """
    _check_inputs(tree, unary, pairwise, extra_unary)
    children = _children(tree)
    messages: dict[int, Tensor] = {}
    for j in reversed(tree.nodes[1:]):
        a = _collected(j, unary, extra_unary, messages, children)  # (B, Kj)
        m = logsumexp_safe(a[:, :, None] + pairwise[j], dim=1)  # (B, Kp)
        messages[j] = normalise_log(m, -1)
    return messages


class RootPosterior(NamedTuple):
    """Result of :func:`root_log_posterior`.

    Attributes:
        logp: ``(B, K_root)`` normalised log posterior of the root candidates (eq. 3.3.1 or the mixture).
        component_logp: ``(B, K_root, M)`` ``log P(component | x_root)`` for a mixture root, else ``None``.
        components: the ``M`` child sets of the mixture (``frozenset`` of part indices), else ``None``.
    """

    logp: Tensor
    component_logp: Tensor | None = None
    components: tuple[frozenset[int], ...] | None = None


def root_log_posterior(
    tree: Tree,
    unary: Mapping[int, Tensor],
    messages: Mapping[int, Tensor],
    mixture: Iterable[Iterable[int]] | None = None,
    extra_unary: Mapping[int, Tensor] | None = None,
) -> RootPosterior:
    """Log posterior of the root candidates.

    Without ``mixture`` (thesis eq. 3.3.1, step 6 of 4.2): ``b(x_r) ∝ u_r(x_r) prod_{c in C(r)} m_c(x_r)``.

    With ``mixture = [S_1, ..., S_M]`` (sets of root children; thesis 5.2.1 step 6 with ``S_1 = {ul, h}``,
    ``S_2 = {ul, h, ua}``): each component ``b_i(x_r) = prod_{c in S_i} m_c(x_r)`` is normalised over
    ``x_r``, then ``b(x_r) ∝ u_r(x_r) sum_i b_i(x_r)``. The joint this represents is a mixture of the
    sub-trees ``{r} ∪ subtrees(S_i)``; a sample drawn from component ``i`` has every part outside it absent.
    ``component_logp[b, x_r, i] = log b_i(x_r) - log sum_j b_j(x_r)`` is the posterior of the component given
    the root, which :func:`sample_tree` uses to pick a component per sample.

    The root's own image likelihood ``u_r`` is included (eq. 3.3.1; step 6 of 4.2 leaves it out -- pass
    zeros for the root to reproduce that).

    Args:
        tree: the tree.
        unary: ``{part: (B, K_part)}`` (only the root's is used).
        messages: from :func:`upward_messages`.
        mixture: optional list of child sets, each a subset of the root's children.
        extra_unary: optional ``{part: (B, K)}`` added to the root's unary (temporal prior).

    Returns:
        :class:`RootPosterior` ``(logp (B, K_r), component_logp (B, K_r, M) | None, components | None)``.
    """
    r = tree.root
    if r not in unary or unary[r].dim() != 2:
        raise ValueError(f"unary must hold the root {r} with shape (B, K)")
    kids = set(tree.children(r))
    for c in kids:
        if c not in messages:
            raise ValueError(f"messages has no entry for root child {c}")
        if messages[c].shape != unary[r].shape:
            raise ValueError(f"messages[{c}] has shape {tuple(messages[c].shape)}, expected {tuple(unary[r].shape)}")
    u = _local(r, unary, extra_unary)
    if mixture is None:
        b = u
        for c in tree.children(r):
            b = b + messages[c]
        return RootPosterior(normalise_log(b, -1))
    comps = tuple(frozenset(int(c) for c in s) for s in mixture)
    if len(comps) == 0:
        raise ValueError("mixture must name at least one component")
    for s in comps:
        if not s <= kids:
            raise ValueError(
                f"mixture component {sorted(s)} names parts that are not children of the root: {sorted(s - kids)}"
            )
    logs = []
    for s in comps:
        b = torch.zeros_like(u)
        for c in sorted(s):
            b = b + messages[c]
        logs.append(normalise_log(b, -1))
    comp = torch.stack(logs, dim=-1)  # (B, Kr, M)
    mix = logsumexp_safe(comp, dim=-1)  # (B, Kr)
    mix_safe = torch.where(torch.isfinite(mix), mix, torch.zeros_like(mix))
    comp_post = comp - mix_safe[..., None]
    return RootPosterior(normalise_log(u + mix, -1), comp_post, comps)


# ----------------------------------------------------------------------------------------------------------
# sampling
# ----------------------------------------------------------------------------------------------------------
def _uniform(n: int, generator, device) -> Tensor:
    """``(n, 1)`` float32 uniforms in ``[0, 1)``. ``generator``: ``None`` (the global one), a ``torch.Generator``,
    or a sequence of ``B`` generators, one per frame: then the ``n = B * S`` draws are frame-major and frame
    ``b``'s ``S`` come from ``generator[b]``, so a frame's samples do not depend on which frames share its batch."""
    if isinstance(generator, (list, tuple)):
        B = len(generator)
        if B == 0 or n % B:
            raise ValueError(f"{n} draws cannot be split over {B} per-frame generators")
        return torch.cat([torch.rand((n // B, 1), generator=g, device=device, dtype=torch.float32) for g in generator])
    return torch.rand((n, 1), generator=generator, device=device, dtype=torch.float32)


def _draw(logits: Tensor, row: Tensor | None, generator: torch.Generator | None) -> Tensor:
    """One draw per entry of ``row`` ``(N,)`` from the categorical distribution ``softmax(logits[row])``
    (``row=None``: one draw per row), ``logits`` ``(R, K)``, by inverse CDF (``cumsum`` + ``searchsorted``).

    Probabilities are ``exp(logits - rowmax)``, with exponents clamped at -80 for speed and everything at or
    below ``exp(-80)`` set to exactly 0, so entries with probability 0 (``-inf``, or more than 80 nats below
    the row's max) are never drawn: ``u`` in ``(0, 1]`` and ``side='left'`` select the first index whose
    unnormalised CDF reaches ``u * total > 0``, whose own probability is then > 0. Rows without any positive
    entry give -1. Returns int64 ``(N,)``.
    """
    R, K = logits.shape
    if K == 0:
        n = R if row is None else row.shape[0]
        return torch.full((n,), -1, dtype=torch.int64, device=logits.device)
    m = logits.amax(dim=-1, keepdim=True)
    ok = torch.isfinite(m)
    p = logits - torch.where(ok, m, torch.zeros_like(m))
    p = torch.nn.functional.threshold_(p.clamp_(min=EXP_CLAMP).exp_(), _EXP_FLOOR, 0.0)
    cdf = torch.cumsum(p, dim=-1)
    n = R if row is None else row.shape[0]
    u = 1.0 - _uniform(n, generator, logits.device)
    if row is not None and 4 * R <= n:
        # few distinct rows: lay the normalised CDFs end to end, row r shifted by r, in one float64
        # sequence and search ``row + u`` in it (no copy of a CDF row per draw). Float64 keeps ~1e-11
        # resolution at offsets up to 1e5; a bad row is all 0 and never matches (its draws get -1).
        seq = (cdf / cdf[:, -1:].clamp(min=torch.finfo(cdf.dtype).tiny)).to(torch.float64)
        seq = (seq + torch.arange(R, device=logits.device, dtype=torch.float64)[:, None]).flatten()
        idx = (
            torch.searchsorted(seq, row.to(torch.float64)[:, None] + u.to(torch.float64), side="left").squeeze(-1)
            - row * K
        )
        return idx.clamp_(min=0, max=K - 1).masked_fill_(~ok.squeeze(-1)[row], -1)
    if row is not None:
        cdf, ok = cdf[row], ok[row]
    v = u.to(cdf.dtype) * cdf[:, -1:]
    idx = torch.searchsorted(cdf, v, side="left").squeeze(-1)
    return idx.clamp_(max=K - 1).masked_fill_(~ok.squeeze(-1), -1)


def sample_tree(
    tree: Tree,
    unary: Mapping[int, Tensor],
    pairwise: Mapping[int, Tensor],
    messages: Mapping[int, Tensor],
    root: RootPosterior | Tensor,
    num_samples: int,
    generator: torch.Generator | None = None,
    *,
    extra_unary: Mapping[int, Tensor] | None = None,
    sibling_pairwise: Mapping[tuple[int, int], Tensor] | None = None,
) -> Tensor:
    """Batched ancestral sampling of whole configurations (thesis 3.3, eq. 3.3.3 and its sampling procedure;
    step 7 of the algorithms of 4.2 and 5.2.1), by inverse CDF (``cumsum`` + ``searchsorted``).

    The root is drawn from ``root.logp``; with a mixture root a component is then drawn from
    ``root.component_logp[x_root]``, and the root's children outside that component (and their subtrees)
    are absent (index -1). Each present child ``i`` is drawn, in the order of ``tree.nodes``, from

    ``log P(x_i | x_pi(i)) = u_i(x_i) + psi_i(x_i, x_pi(i)) + sum_{j in C(i)} m_{j->i}(x_i) [+ sibling]``

    **Sibling coupling** (thesis 4.2 step 7: the right upper leg is drawn "far from" the left one, the lower
    legs apart): ``sibling_pairwise[(a, b)]`` ``(B, K_b, K_a)`` is a log-potential added when drawing part
    ``b`` given the already drawn part ``a`` (``a`` must come before ``b`` in ``tree.nodes``; the term is
    skipped in samples where ``a`` is absent). It is applied **at sampling time only**, as the thesis does,
    not in the messages; so the samples follow the sequential distribution
    ``b(x_r) prod_i q_i(x_i | x_pi(i), x_a)``, each ``q_i`` the conditional above renormalised over ``x_i``
    after the sibling factor, which is *not* the tree posterior times the sibling factor. When no
    candidate of ``b`` survives the coupling, ``b`` (and its subtree) is absent in that sample.

    Args:
        tree: the tree.
        unary: ``{part: (B, K_part)}`` log image likelihoods (the ones given to :func:`upward_messages`).
        pairwise: ``{child: (B, K_child, K_parent)}`` log kinematic potentials.
        messages: from :func:`upward_messages`.
        root: :class:`RootPosterior` from :func:`root_log_posterior`, or a plain ``(B, K_root)`` log posterior.
        num_samples: ``S`` samples per frame.
        generator: optional ``torch.Generator`` (on the tensors' device) for reproducible draws, or a sequence
            of ``B`` generators, one per frame (a frame's samples then do not depend on the other frames of
            the batch: the same frame sampled alone or with others gives the same samples).
        extra_unary: the same optional ``{part: (B, K)}`` as given to the messages (temporal priors).
        sibling_pairwise: optional ``{(part_a, part_b): (B, K_b, K_a)}`` log-potentials.

    Returns:
        int64 ``(B, S, len(tree.nodes))``: candidate index of each node (columns in ``tree.nodes`` order),
        -1 where the part is absent (mixture component without it, no valid candidate in the frame, or
        nothing left after a sibling coupling).
    """
    B = _check_inputs(tree, unary, pairwise, extra_unary)
    if not isinstance(num_samples, int) or num_samples < 1:
        raise ValueError(f"num_samples must be a positive int, got {num_samples}")
    if isinstance(root, Tensor):
        root = RootPosterior(root)
    r = tree.root
    if root.logp.shape != unary[r].shape:
        raise ValueError(f"root log posterior has shape {tuple(root.logp.shape)}, expected {tuple(unary[r].shape)}")
    for n, p in zip(tree.nodes[1:], tree.parent[1:]):
        if n not in messages or tuple(messages[n].shape) != tuple(unary[p].shape):
            raise ValueError(
                f"messages must hold a (B, K_parent) message for every non-root node; bad or missing for {n}"
            )
    pos = {n: i for i, n in enumerate(tree.nodes)}
    parent_of = dict(zip(tree.nodes, tree.parent))
    sib_by_b: dict[int, list[tuple[int, Tensor]]] = {}
    for (a, b), t in (sibling_pairwise or {}).items():
        if a not in pos or b not in pos:
            raise ValueError(f"sibling_pairwise key {(a, b)} names parts not in the tree")
        if pos[a] >= pos[b]:
            raise ValueError(f"sibling_pairwise key {(a, b)}: part {a} must be sampled before part {b} (tree order)")
        want = (B, unary[b].shape[1], unary[a].shape[1])
        if tuple(t.shape) != want:
            raise ValueError(f"sibling_pairwise[{(a, b)}] must have shape (B, K_b, K_a) = {want}, got {tuple(t.shape)}")
        sib_by_b.setdefault(b, []).append((a, t))
    if isinstance(generator, (list, tuple)) and len(generator) != B:
        raise ValueError(f"{len(generator)} per-frame generators for a batch of {B} frames")
    children = _children(tree)
    S = num_samples
    device = root.logp.device
    with torch.no_grad():
        N = B * S
        bidx = torch.arange(B, device=device).repeat_interleave(S)  # (N,) frame of each draw
        out = torch.full((B, S, len(tree.nodes)), -1, dtype=torch.int64, device=device)
        out[:, :, 0] = _draw(root.logp.detach(), bidx, generator).view(B, S)
        present_root_child: dict[int, Tensor] = {}
        if root.component_logp is not None:
            comps = root.components
            if comps is None or root.component_logp.shape != root.logp.shape + (len(comps),):
                raise ValueError("RootPosterior.component_logp must be (B, K_root, M) with M components")
            rs = out[:, :, 0].reshape(N)
            cl = root.component_logp.detach()[bidx, rs.clamp(min=0)]  # (N, M)
            comp = _draw(cl, None, generator)
            comp = comp.masked_fill_(rs < 0, -1)
            for c in children[r]:
                inc = torch.tensor([c in s for s in comps], dtype=torch.bool, device=device)
                present_root_child[c] = (inc[comp.clamp(min=0)] & (comp >= 0)).view(B, S)
        for i in range(1, len(tree.nodes)):
            n, p = tree.nodes[i], parent_of[tree.nodes[i]]
            if unary[p].shape[1] == 0 or unary[n].shape[1] == 0:
                continue  # no candidates: absent everywhere
            ps = out[:, :, pos[p]].reshape(N)
            a = _collected(n, unary, extra_unary, messages, children).detach()  # (B, Kn)
            # one row of logits per distinct (frame, parent, siblings) value instead of one per draw
            key = bidx * unary[p].shape[1] + ps.clamp(min=0)
            sibs = sib_by_b.get(n, [])
            for sa, _ in sibs:
                xs = out[:, :, pos[sa]].reshape(N)
                key = key * (unary[sa].shape[1] + 1) + torch.where(xs < 0, unary[sa].shape[1], xs)
            uniq, inverse = torch.unique(key, return_inverse=True)
            first = torch.empty(uniq.shape[0], dtype=torch.int64, device=device).scatter_(
                0, inverse, torch.arange(N, device=device)
            )
            bu, pu = bidx[first], ps[first].clamp(min=0)
            logits = a[bu] + pairwise[n].detach()[bu, :, pu]  # (U, Kn)
            for sa, table in sibs:
                xu = out[:, :, pos[sa]].reshape(N)[first]
                term = table.detach()[bu, :, xu.clamp(min=0)]
                logits = logits + term.masked_fill_((xu < 0)[:, None], 0.0)
            x = _draw(logits, inverse, generator).view(B, S)
            absent = out[:, :, pos[p]] < 0
            if p == r and n in present_root_child:
                absent = absent | ~present_root_child[n]
            out[:, :, i] = x.masked_fill_(absent, -1)
    return out


def best_sample(
    tree: Tree, samples: Tensor, unary: Mapping[int, Tensor], absent_score: float = 0.0
) -> tuple[Tensor, Tensor]:
    """The sample with the highest score per frame (thesis 4.2: "the score is calculated as the sum of the
    image likelihoods of all body parts").

    Args:
        tree: the tree the samples were drawn on (columns follow ``tree.nodes``).
        samples: int64 ``(B, S, N)`` from :func:`sample_tree`.
        unary: ``{part: (B, K_part)}`` log image likelihoods (normalised, eq. 4.2.1).
        absent_score: what an absent part (-1) contributes.

    Returns:
        ``(best (B, N) int64, score (B,))``; ties go to the first sample. A frame whose samples are all
        absent everywhere scores ``N * absent_score``.
    """
    if samples.dim() != 3 or samples.shape[-1] != len(tree.nodes):
        raise ValueError(f"samples must have shape (B, S, {len(tree.nodes)}), got {tuple(samples.shape)}")
    B, S, N = samples.shape
    score = None
    for i, n in enumerate(tree.nodes):
        u = unary[n].detach()
        if u.shape[0] != B:
            raise ValueError(f"unary[{n}] has batch {u.shape[0]}, samples have {B}")
        x = samples[:, :, i]
        v = torch.gather(u, 1, x.clamp(min=0))
        v = torch.where(x >= 0, v, torch.full_like(v, absent_score))
        score = v if score is None else score + v
    best = score.argmax(dim=1)  # (B,)
    idx = torch.gather(samples, 1, best[:, None, None].expand(-1, 1, N)).squeeze(1)
    return idx, torch.gather(score, 1, best[:, None]).squeeze(1)


def sample_posterior(
    tree: Tree,
    unary: Mapping[int, Tensor],
    pairwise: Mapping[int, Tensor],
    num_samples: int,
    *,
    mixture: Iterable[Iterable[int]] | None = None,
    extra_unary: Mapping[int, Tensor] | None = None,
    sibling_pairwise: Mapping[tuple[int, int], Tensor] | None = None,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, RootPosterior, dict[int, Tensor]]:
    """Messages, root posterior and ``num_samples`` samples in one call.

    Returns:
        ``(samples (B, S, N), root posterior, messages)``.
    """
    msgs = upward_messages(tree, unary, pairwise, extra_unary)
    root = root_log_posterior(tree, unary, msgs, mixture, extra_unary)
    samples = sample_tree(
        tree,
        unary,
        pairwise,
        msgs,
        root,
        num_samples,
        generator,
        extra_unary=extra_unary,
        sibling_pairwise=sibling_pairwise,
    )
    return samples, root, msgs
