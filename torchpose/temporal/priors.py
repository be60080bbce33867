"""Priors of the two-frame pictorial structures (thesis 5.2.2, Algorithms 1 and 2; 5.4 "Motion model
implementation"): per-candidate log terms ``{part: (B, K)}`` that enter :mod:`torchpose.model.inference` as
``extra_unary``.

Row ``b`` of every input is one frame of the batch; its previous-frame inputs (modes, samples) are those of
the frame before it. Everything is in processing pixels and log space.

* **Algorithm 1** (:func:`mode_parent_prior`): the previous frame's detection (its mode) is an observed parent
  of each part, so a candidate gets ``log P(x_t^i | mode_{t-1}^i)`` (eq. 5.2.2). Torso and head use the
  previous mode of the same part when it is present, else 0. Arms and legs follow the thesis's left/right
  rules (5.4): with no previous limb of that type present the potential is 1 (log 0), with one that one is
  ``x_prev``, with two "calculate for both and choose the highest value", i.e. the max in log space. Tree node
  ``upper_arm_1`` thus may follow either previous upper arm (the single-arm tree of 5.2 has no side).
* **Algorithm 2** (:func:`sample_marginal_prior`): all previously sampled placements are parents, and the prior
  is ``log sum_s w_s P(x_t^i | x_{t-1,s}^i)`` with ``w_s ∝ P(I_{t-1} | x_{t-1,s}^i)`` normalised over the samples
  present (eq. 5.2.3, "averaged over all previously sampled candidates"). Rows without any previous sample
  present get 0 (as rule 1 of Algorithm 1).

  *Left/right in Algorithm 2.* The thesis states the rules for Algorithm 1 only and for Algorithm 2 says "we
  calculate P(P_t|P_{t-1}) for all corresponding previously sampled candidates" and averages. We read
  "corresponding" as "of the same limb type" and **pool** the samples of both limbs of that type when the
  previous frame has samples of both (both are keys of ``prev_rects``, as in the stylised tree's two legs):
  the prior of ``upper_leg_1`` is the weighted average over the samples of ``upper_leg_1`` *and*
  ``upper_leg_2``, the weights normalised over the pooled set. Pooling (a sum) rather than Algorithm 1's max
  keeps Algorithm 2 a marginalisation over the previous placement, whose side is unknown, and is the same
  left/right treatment the single-arm, single-leg tree gets for free: its ``_1`` node's samples already
  fall on either physical limb (that is how its second mode arises, thesis 5.3). When only the node's own
  samples are given, only they are used.

  The sum runs over samples, so a candidate drawn ``n`` times counts ``n`` times. Passing each *distinct*
  previous placement once with ``log w + log n`` gives the same prior with a far smaller ``S`` (posterior
  samples repeat a few dozen candidates); the thesis's sum over "previously sampled candidates" without
  repeats is the same call with ``log w`` alone.

Nothing here loops over candidates or samples: each prior is one dense ``(B, K, S)`` tensor per node (chunked
over rows when large, see :data:`CHUNK_ELEMENTS`). Differentiable w.r.t. tensor motion parameters and the
weights.

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor

from torchpose.core.body import PARTNER, PARTS, Tree, part_type
from torchpose.core.config import VARIANTS
from torchpose.core.errors import ConfigError
from torchpose.core.types import Rects, Track
from torchpose.model.inference import logsumexp_safe
from torchpose.model.motion import MotionParams, motion_log_potential

__all__ = ["VARIANTS", "CHUNK_ELEMENTS", "check_variant", "mode_parent_prior", "sample_marginal_prior"]

#: :func:`sample_marginal_prior` evaluates at most about this many (row, candidate, sample) potentials at once.
CHUNK_ELEMENTS: int = 1 << 23


def check_variant(name: str) -> str:
    """``name`` if it is one of :data:`VARIANTS`, else :class:`ConfigError`."""
    if name not in VARIANTS:
        raise ConfigError(f"variant.name must be one of {', '.join(VARIANTS)}, got {name!r}")
    return name


def _is_limb(n: int) -> bool:
    return PARTNER[n] != n


def _by_index(d: Mapping, what: str) -> dict[int, object]:
    out = {}
    for k, v in d.items():
        if isinstance(k, str):
            if k not in PARTS:
                raise ValueError(f"{what} names unknown part {k!r}")
            k = PARTS.index(k)
        out[int(k)] = v
    return out


def _cands(cand: Mapping, tree: Tree) -> dict[int, Rects]:
    c = _by_index(cand, "cand")
    B = None
    for n in tree.nodes:
        if n not in c:
            raise ValueError(f"cand has no entry for tree node {PARTS[n]}")
        if len(c[n].shape) != 2:
            raise ValueError(f"cand[{PARTS[n]}] must be Rects (B, K), got {tuple(c[n].shape)}")
        if B is None:
            B = c[n].shape[0]
        elif c[n].shape[0] != B:
            raise ValueError(f"cand[{PARTS[n]}] has batch {c[n].shape[0]}, expected {B}")
    return c


def mode_parent_prior(
    prev_modes: Track, cand: Mapping[int | str, Rects], params: MotionParams, tree: Tree
) -> dict[int, Tensor]:
    """Algorithm 1: the motion prior from the previous frame's modes, per candidate of every tree node.

    Args:
        prev_modes: :class:`Track` ``(B, 10)``; row ``b`` holds the modes of the frame before the frame of row
            ``b`` (processing pixels); ``present`` marks the parts found.
        cand: ``{part: Rects (B, K_part)}`` current candidates of every tree node (keyed by PARTS index or
            name).
        params: motion parameters (per-part overrides by part type).
        tree: the tree; a prior is returned for each of its nodes.

    Returns:
        ``{part index: (B, K_part)}`` ``log P(x_t | x_{t-1})``: torso/head at the previous mode of the same
        part (0 where it is absent); a limb node at the better of the previous modes of both limbs of its type
        that are present (the max of the two log potentials), 0 where neither is present.
    """
    c = _cands(cand, tree)
    B = c[tree.root].shape[0]
    if prev_modes.num_parts != len(PARTS) or len(prev_modes) != B:
        raise ValueError(f"prev_modes must be a Track ({B}, {len(PARTS)}), got {tuple(prev_modes.present.shape)}")
    out: dict[int, Tensor] = {}
    for n in tree.nodes:
        prev_idx = [n, PARTNER[n]] if _is_limb(n) else [n]
        prev = prev_modes.rects[:, prev_idx]  # (B, 1 or 2)
        present = prev_modes.present[:, prev_idx].to(c[n].center.device).bool()  # (B, 1 or 2)
        pot = motion_log_potential(prev, c[n], params, part_type(PARTS[n]))  # (B, K, 1 or 2)
        pot = pot.masked_fill(~present[:, None, :], float("-inf"))
        best = pot.amax(dim=-1)  # (B, K); -inf where no previous part is present
        out[n] = torch.where(present.any(-1)[:, None], best, torch.zeros_like(best))
    return out


def _pooled(
    n: int,
    prev_rects: Mapping[int, Rects],
    prev_present: Mapping[int, Tensor],
    prev_logw: Tensor | Mapping[int, Tensor],
) -> tuple[Rects, Tensor, Tensor] | None:
    """The previous samples used for node ``n``: ``(rects (B, S'), present (B, S'), logw (B, S'))``."""
    keys = [n] + ([PARTNER[n]] if _is_limb(n) and PARTNER[n] in prev_rects else [])
    keys = [k for k in keys if k in prev_rects]
    if not keys:
        return None
    rects, pres, logw = [], [], []
    for k in keys:
        r = prev_rects[k]
        if len(r.shape) != 2:
            raise ValueError(f"prev_rects[{PARTS[k]}] must be Rects (B, S), got {tuple(r.shape)}")
        if k not in prev_present or tuple(prev_present[k].shape) != tuple(r.shape):
            raise ValueError(f"prev_present[{PARTS[k]}] must be a bool tensor of shape {tuple(r.shape)}")
        w = prev_logw.get(k) if isinstance(prev_logw, Mapping) else prev_logw
        if w is None or tuple(w.shape) != tuple(r.shape):
            raise ValueError(
                f"prev_logw{'[' + PARTS[k] + ']' if isinstance(prev_logw, Mapping) else ''} must have shape "
                f"{tuple(r.shape)}"
            )
        rects.append(r)
        pres.append(prev_present[k].bool())
        logw.append(w)
    return Rects.cat(rects, 1), torch.cat(pres, 1), torch.cat(logw, 1)


def sample_marginal_prior(
    prev_rects: Mapping[int | str, Rects],
    prev_present: Mapping[int | str, Tensor],
    prev_logw: Tensor | Mapping[int | str, Tensor],
    cand: Mapping[int | str, Rects],
    params: MotionParams,
    tree: Tree,
) -> dict[int, Tensor]:
    """Algorithm 2: the motion prior marginalised over the previous frame's samples, per candidate.

    ``prior(x) = log sum_s w_s P(x | x_{t-1,s})``, ``w_s = exp(logw_s) / sum_{s' present} exp(logw_s')``, over the
    samples present (of the node, pooled with its left/right partner's when given; see the module notes).

    Args:
        prev_rects: ``{part: Rects (B, S)}`` the previous frame's sampled rectangles per tree node (row ``b``:
            the frame before row ``b``'s); a node missing here has no previous samples (prior 0).
        prev_present: ``{part: (B, S) bool}`` False where a sample has the part absent (its rect is ignored).
        prev_logw: ``(B, S)`` unnormalised log weight of each previous sample, shared by all parts, or
            ``{part: (B, S)}`` per part -- the thesis's weight is the part's own previous image likelihood
            ``log P(I_{t-1} | x_{t-1,s}^i)``. Non-finite only where absent (``-inf`` is allowed: weight 0).
        cand: ``{part: Rects (B, K_part)}`` current candidates of every tree node.
        params: motion parameters.
        tree: the tree; a prior is returned for each of its nodes.

    Returns:
        ``{part index: (B, K_part)}`` log priors; 0 in rows where no previous sample (of positive weight) is
        present.
    """
    c = _cands(cand, tree)
    pr = _by_index(prev_rects, "prev_rects")
    pp = _by_index(prev_present, "prev_present")
    pw = _by_index(prev_logw, "prev_logw") if isinstance(prev_logw, Mapping) else prev_logw
    B = c[tree.root].shape[0]
    out: dict[int, Tensor] = {}
    for n in tree.nodes:
        K = c[n].shape[1]
        like = c[n].center
        zero = torch.zeros(B, K, dtype=like.dtype, device=like.device)
        got = _pooled(n, pr, pp, pw)
        if got is None:
            out[n] = zero
            continue
        rects, pres, logw = got
        if rects.shape[0] != B:
            raise ValueError(f"previous samples of {PARTS[n]} have batch {rects.shape[0]}, expected {B}")
        rects = rects.to(device=like.device, dtype=like.dtype)
        logw = torch.where(pres.to(like.device), logw.to(like), torch.full_like(logw.to(like), float("-inf")))
        z = logsumexp_safe(logw, 1, keepdim=True)  # (B, 1)
        ok = torch.isfinite(z)  # rows with some present sample of positive weight
        logw = logw - torch.where(ok, z, torch.zeros_like(z))  # normalised over the samples present
        S = rects.shape[1]
        if params.for_part(PARTS[n]).model == "none" or K == 0 or S == 0:
            out[n] = zero
            continue
        rows = max(1, CHUNK_ELEMENTS // max(1, K * S))
        parts = []
        for b0 in range(0, B, rows):  # chunks of frames (bounded memory), not a loop over candidates
            sl = slice(b0, b0 + rows)
            pot = motion_log_potential(rects[sl], c[n][sl], params, part_type(PARTS[n]))  # (b, K, S)
            parts.append(logsumexp_safe(pot + logw[sl, None, :], -1))  # (b, K)
        prior = torch.cat(parts, 0) if parts else zero
        out[n] = torch.where(ok, prior, zero)
    return out
