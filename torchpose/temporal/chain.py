"""Exact inference over a chain in time with an "absent" state: one part's candidates in every frame of a video,
linked frame to frame by its motion potential (the video-level inference of ``variant=video``).

Each frame gives the linked part's candidates their evidence (``unary``, e.g. their single-frame posterior), and
this module runs the chain over time exactly, with the same dense log-space products as the tree's messages.

States of frame ``t``: its ``K`` candidates (``0 .. K-1``, padded ones have ``unary = -inf``) and **absent**
(index ``K``; returned as ``-1`` by :func:`chain_best` and :func:`chain_samples`). The log score of a path
``x_0 .. x_{T-1}`` is::

    sum_t e_t(x_t) + sum_{t>0} log psi_t(x_{t-1}, x_t),   e_t(k) = unary[t, k],  e_t(absent) = absent[t]

with ``log psi_t(j, k) = transition[t-1, j, k]`` between candidates, ``-leave`` from a candidate to absent,
``-enter`` from absent to a candidate and 0 from absent to absent. The clip's ends are free: a path present in
frame 0 pays no ``enter`` and one present in the last frame no ``leave`` (the person may be there before and
after the clip). A track thus starts when the person enters and ends when they leave, and a frame with no
candidate is absent.

``transition`` is either a tensor ``(T-1, K, K)`` indexed ``[t-1, previous candidate, current candidate]`` or a
callable ``t -> (K, K)`` for ``t = 1 .. T-1``, so that a long video never holds every frame pair at once: the
forward and backward passes ask for each pair when they need it (memory ``O(T K)``, not ``O(T K^2)``).

Everything is in log space and differentiable with respect to ``unary``, ``transition``, ``absent``, ``enter``
and ``leave`` (:func:`chain_marginals`); the Python loops run over frames, never over candidates.

References:
    L. R. Rabiner. A tutorial on hidden Markov models and selected applications in speech recognition.
    Proc. IEEE 77(2), 1989.
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import Tensor

from torchpose.model.inference import logsumexp_safe

__all__ = ["ChainMarginals", "Transition", "chain_best", "chain_marginals", "chain_samples", "path_score"]

#: ``(T-1, K, K)`` log potentials ``[t-1, previous, current]`` or a callable ``t -> (K, K)``.
Transition = Tensor | Callable[[int], Tensor]


class ChainMarginals(NamedTuple):
    """Result of :func:`chain_marginals`.

    Attributes:
        log_partition: ``()`` the log of the sum over all paths of ``exp(score)``.
        marginals: ``(T, K + 1)`` log posterior of every state per frame (column ``K``: absent); each row's
            ``logsumexp`` is 0.
    """

    log_partition: Tensor
    marginals: Tensor


def _check(unary: Tensor, absent: Tensor | float, transition: Transition) -> tuple[Tensor, Tensor]:
    if unary.dim() != 2:
        raise ValueError(f"unary must be (T, K), got {tuple(unary.shape)}")
    T, K = unary.shape
    if T == 0:
        raise ValueError("the chain needs at least one frame")
    a = torch.as_tensor(absent, dtype=unary.dtype, device=unary.device)
    a = a.expand(T) if a.dim() == 0 else a
    if tuple(a.shape) != (T,):
        raise ValueError(f"absent must be a number or (T,) = ({T},), got {tuple(a.shape)}")
    if isinstance(transition, Tensor) and tuple(transition.shape) != (T - 1, K, K):
        raise ValueError(f"transition must be (T-1, K, K) = ({T - 1}, {K}, {K}), got {tuple(transition.shape)}")
    return unary, a


def _step(transition: Transition, t: int, K: int, enter, leave, like: Tensor) -> Tensor:
    """``(K + 1, K + 1)`` log potentials from frame ``t - 1`` (rows) to frame ``t`` (columns), absent last."""
    m = transition[t - 1] if isinstance(transition, Tensor) else transition(t)
    if tuple(m.shape) != (K, K):
        raise ValueError(f"transition({t}) must be ({K}, {K}), got {tuple(m.shape)}")
    m = m.to(like)
    e = torch.as_tensor(enter, dtype=like.dtype, device=like.device)
    lv = torch.as_tensor(leave, dtype=like.dtype, device=like.device)
    top = torch.cat([m, (-lv).expand(K, 1)], 1)
    bottom = torch.cat([(-e).expand(1, K), torch.zeros(1, 1, dtype=like.dtype, device=like.device)], 1)
    return torch.cat([top, bottom], 0)


def _emission(unary: Tensor, a: Tensor) -> Tensor:
    """``(T, K + 1)`` the states' log evidence, absent last."""
    return torch.cat([unary, a[:, None]], 1)


def _start(e0: Tensor, enter) -> Tensor:
    """The first frame's scores: its evidence (the clip's start is free, no ``enter``)."""
    return e0


def chain_marginals(
    unary: Tensor, transition: Transition, absent: Tensor | float, enter: Tensor | float, leave: Tensor | float
) -> ChainMarginals:
    """Forward-backward (sum-product) over the chain: the log partition and every frame's state marginals.

    Args:
        unary: ``(T, K)`` log evidence of each frame's candidates (``-inf`` for padded ones).
        transition: ``(T-1, K, K)`` or ``t -> (K, K)`` (see the module notes).
        absent: the absent state's log evidence, a number or ``(T,)``.
        enter, leave: the costs (positive = a penalty) of a track starting and ending.

    Returns:
        :class:`ChainMarginals` ``(log_partition (), marginals (T, K + 1))``.

    Example:
        >>> u = torch.tensor([[0.0], [0.0]])
        >>> m = chain_marginals(u, torch.zeros(1, 1, 1), absent=0.0, enter=0.0, leave=0.0)
        >>> round(float(m.log_partition.exp()), 4)  # 4 paths, each of score 0
        4.0
    """
    unary, a = _check(unary, absent, transition)
    T, K = unary.shape
    e = _emission(unary, a)
    alphas = [_start(e[0], enter)]
    for t in range(1, T):
        step = _step(transition, t, K, enter, leave, unary)
        alphas.append(e[t] + logsumexp_safe(alphas[-1][:, None] + step, 0))
    log_z = logsumexp_safe(alphas[-1], 0)
    betas = [torch.zeros_like(alphas[-1])]
    for t in range(T - 1, 0, -1):
        step = _step(transition, t, K, enter, leave, unary)
        betas.append(logsumexp_safe(step + (e[t] + betas[-1])[None, :], 1))
    betas.reverse()
    marg = torch.stack(alphas) + torch.stack(betas)
    ok = torch.isfinite(log_z)
    marg = marg - torch.where(ok, log_z, torch.zeros_like(log_z))
    return ChainMarginals(log_z, marg)


def chain_best(
    unary: Tensor, transition: Transition, absent: Tensor | float, enter: Tensor | float, leave: Tensor | float
) -> tuple[Tensor, Tensor]:
    """The best path (max-product, Viterbi): ``(path (T,) int64, score ())``, ``-1`` where absent.

    Same arguments as :func:`chain_marginals`. Ties go to the lowest index (absent last).

    Example:
        >>> u = torch.tensor([[0.0, -1.0], [-1.0, 0.0]])
        >>> tr = torch.tensor([[[0.0, -5.0], [-5.0, 0.0]]])  # staying on a candidate is free, switching costs 5
        >>> path, score = chain_best(u, tr, absent=-10.0, enter=0.0, leave=0.0)
        >>> path.tolist(), float(score)
        ([0, 0], -1.0)
    """
    unary, a = _check(unary, absent, transition)
    T, K = unary.shape
    e = _emission(unary, a)
    delta = _start(e[0], enter)
    back = []
    for t in range(1, T):
        step = _step(transition, t, K, enter, leave, unary)
        v, i = (delta[:, None] + step).max(0)
        back.append(i)
        delta = e[t] + v
    score, last = delta.max(0)
    path = [int(last)]
    if back:  # one copy to the host, then the backtrack on plain integers
        for row in reversed(torch.stack(back).tolist()):
            path.append(row[path[-1]])
    path.reverse()
    out = torch.tensor(path, dtype=torch.long, device=unary.device)
    return torch.where(out == K, torch.full_like(out, -1), out), score


def chain_samples(
    unary: Tensor,
    transition: Transition,
    absent: Tensor | float,
    enter: Tensor | float,
    leave: Tensor | float,
    num_samples: int,
    generator: torch.Generator | None = None,
) -> Tensor:
    """``num_samples`` paths drawn from the chain's posterior (forward filtering, backward sampling):
    ``(S, T)`` int64, ``-1`` where absent. Same arguments as :func:`chain_marginals`."""
    unary, a = _check(unary, absent, transition)
    T, K = unary.shape
    e = _emission(unary, a)
    alphas = [_start(e[0], enter)]
    for t in range(1, T):
        step = _step(transition, t, K, enter, leave, unary)
        alphas.append(e[t] + logsumexp_safe(alphas[-1][:, None] + step, 0))

    def draw(logits: Tensor) -> Tensor:  # (S, K + 1) -> (S,)
        p = torch.softmax(logits.double(), -1)
        p = torch.nan_to_num(p, nan=0.0)
        return torch.multinomial(p, 1, generator=generator).squeeze(1)

    if not bool(torch.isfinite(logsumexp_safe(alphas[-1], 0))):
        raise ValueError("no path of the chain has a finite score (every state of some frame is -inf)")
    S = int(num_samples)
    x = draw(alphas[-1].expand(S, K + 1))
    out = [x]
    for t in range(T - 1, 0, -1):
        step = _step(transition, t, K, enter, leave, unary)  # (K + 1, K + 1) [prev, cur]
        x = draw(alphas[t - 1][None, :] + step[:, x].T)
        out.append(x)
    out.reverse()
    paths = torch.stack(out, 1)
    return torch.where(paths == K, torch.full_like(paths, -1), paths)


def path_score(path: Tensor, unary: Tensor, transition: Transition, absent: Tensor | float, enter, leave) -> Tensor:
    """The log score of one path ``(T,)`` (``-1`` = absent) under the chain: what :func:`chain_best` maximises
    and :func:`chain_marginals` sums over (a reference for tests and a check of a track)."""
    unary, a = _check(unary, absent, transition)
    T, K = unary.shape
    e = _emission(unary, a)
    x = torch.where(path < 0, torch.full_like(path, K), path)
    s = _start(e[0], enter)[x[0]]
    for t in range(1, T):
        s = s + _step(transition, t, K, enter, leave, unary)[x[t - 1], x[t]] + e[t, x[t]]
    return s
