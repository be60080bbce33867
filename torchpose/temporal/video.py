"""Video-level inference (``variant=video``): the torso's best track over the whole clip, then each frame's
limbs given it.

The torso's candidates in every frame, linked frame to frame by the motion model's torso potential, form a chain in
time, on which max-product is exact: the chain's evidence for a torso candidate is its single-frame posterior (the
spatial tree's upward messages summed over the limbs, normalised per frame), so the track is the best path under
those per-frame posteriors, the motion potential and the entry and exit costs. Two passes:

1. **Evidence** (streamed, one chunk at a time, :meth:`VideoDetector.evidence`): the single-frame pieces of
   :class:`~torchpose.stage2.detect.Detector` (part maps, potentials, candidates, the tree's upward messages) give
   every torso candidate of every frame its evidence, the single-frame root posterior (with the mixture root).
   Only the per-frame candidate sets and their unary terms are kept (:attr:`VideoChunk.bytes_per_frame`); the
   potentials (unless kept, then on the CPU) and the pairwise terms are dropped.
2. **Decoding** (:meth:`VideoDetector.decode`): the torso chain over every frame (:mod:`torchpose.temporal.chain`)
   with the motion model's torso potential between consecutive frames and an absent state
   (``variant.absent``, ``variant.enter``, ``variant.leave``) gives the best torso track (max-product); then,
   frame by frame, the tree with its torso fixed to the track and the limbs' motion prior of Algorithm 1 from
   the previous frame's modes (clamped by ``detect.motion_floor``) gives the samples and modes of the other
   parts (``variant.limbs=mode_parent``). A frame where the track is absent reports no part.

**Limb chains** (``variant.limbs=chain``). The spatial tree of every frame, linked in time through each part by
its motion potential, is still exact part by part *given the parents*: once the torso's track is fixed, each
part follows its parent's track with a chain in time of its own, in tree order (head, upper arm and upper leg
given the torso; the lower arm and leg given the chosen upper ones). The chain's evidence of candidate ``k`` of
part ``p`` in frame ``t`` (:func:`limb_unary`) is ``p``'s unary term plus the pairwise term to its parent's
chosen candidate plus the upward messages of ``p``'s own children (its subtree's evidence), normalised over
``k``: the single-frame conditional ``log P(x_p | x_parent, I_t)``. With ``variant.density`` it is the mass of
that conditional within the part's mean-shift bandwidth (``detect.bandwidth``, ``detect.bandwidth_unit``), as for
the torso. With the mixture root (``detect.mixture``) a torso child that some component leaves out (the arm)
adds ``log P(component with it | torso)`` to its candidates, and ``log P(component without it | torso)`` is its
absent state's evidence; every other absent state costs ``variant.absent`` (the entry and exit costs are
``variant.enter`` and ``variant.leave``, as the torso's). A frame where the parent is absent has the part absent.
The transition is the motion model's potential of the part (:func:`part_transition`; with
``motion.predict=torso_velocity`` the previous frame's candidates are moved by the torso track's displacement).
Each chain is solved by max-product (:func:`~torchpose.temporal.chain.chain_best`); a part's ``score`` in the
track is its chain's posterior marginal of the chosen state (sum-product,
:func:`~torchpose.temporal.chain.chain_marginals`), in ``[0, 1]`` as a mode's support is.

The single-arm, single-leg tree has one node per limb type (``_1``); the partner limb (``_2``) has a chain of its
own on the same candidates and the same parent (the torso, or the partner's upper limb), so the two limbs of a pair
are separate chains given the parents: the pair's mutual exclusion is not in any chain. A simple rule stands for
it, the second-mode rule of the single-frame modes (thesis 5.3): in each frame the ``_2`` chain's candidates within
the bandwidth of the ``_1`` chain's choice are excluded, and an upper ``_2`` limb's absent state has the evidence
``log detect.second_mode.{arm,leg}`` (it is found where the remaining mass near a candidate exceeds the
second-mode fraction). The tree is still run once per frame with the torso and the ``_1`` choices clamped, for the
detection's samples, root posterior and evidence; the track is the chains' choices.

Scale search, as the other variants do it: every frame is prepared at the learned person height (the detector's
base scale factor); a frame whose evidence there is below ``detect.scale_search_below`` (every frame when it is
null) is prepared at the other ``detect.scale_factors`` as well and keeps the factor with the highest evidence
(:func:`~torchpose.stage2.detect.pick`'s rule), so that factor's candidates join the chain.

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from torchpose.core.body import PARTNER, PARTS, part_type
from torchpose.core.config import VariantConfig, typed
from torchpose.core.types import Rects, Track
from torchpose.model.inference import logsumexp_safe, normalise_log, root_log_posterior, upward_messages
from torchpose.model.modes import rect_features
from torchpose.model.motion import MotionParams, motion_log_potential, motion_params
from torchpose.model.potentials import general_edge, general_pairwise
from torchpose.stage2.detect import Detection, Detector, Prepared, cat_detections, frame_generators, scale_score
from torchpose.temporal.chain import chain_best, chain_marginals
from torchpose.temporal.priors import mode_parent_prior
from torchpose.temporal.state import floored, state_of

__all__ = [
    "VideoChunk",
    "VideoDetector",
    "limb_unary",
    "parent_column",
    "part_transition",
    "posterior_density",
    "torso_transition",
]

_TORSO, _HEAD = PARTS.index("torso"), PARTS.index("head")
_UA, _UL = PARTS.index("upper_arm_1"), PARTS.index("upper_leg_1")


@dataclass
class VideoChunk:
    """Pass 1's record of one chunk of ``T`` frames.

    Attributes:
        preps: ``{factor index: (factor index, Prepared)}`` the tree's inputs
            (:class:`~torchpose.stage2.detect.Prepared`, without the pairwise terms: they are recomputed from the
            candidates when decoding): the base factor's for every frame of the chunk, another factor's for the
            frames that keep it.
        frames: ``(T,)`` list of ``(key, row)``: where each frame's inputs are.
        seed: the chunk's seed of the per-frame generators (:func:`~torchpose.stage2.detect.frame_generators`).
        torso_logp: ``(T, K)`` the single-frame root posterior of each frame's torso candidates (``-inf``: padded
            or no valid configuration).
        torso: :class:`~torchpose.core.types.Rects` ``(T, K)`` those candidates.
    """

    preps: dict[int, tuple[int, Prepared]]
    frames: list[tuple[int, int]]
    seed: int | None
    torso_logp: Tensor
    torso: Rects

    @property
    def num_frames(self) -> int:
        return int(self.torso_logp.shape[0])

    @property
    def bytes_per_frame(self) -> float:
        """Bytes kept per frame until decoding: the candidate sets, their unary terms and the torso posterior
        (and the potentials when kept)."""
        tensors = [self.torso_logp, *_rect_tensors(self.torso)]
        for _, prep in self.preps.values():
            for c in prep.candidates.values():
                tensors += [*_rect_tensors(c.rects), c.logscore, c.valid]
            tensors += list(prep.unary.values())
            if prep.potentials is not None:
                tensors.append(prep.potentials)
        return sum(x.numel() * x.element_size() for x in tensors) / max(1, self.num_frames)


def _rect_tensors(r: Rects) -> list[Tensor]:
    return [r.center, r.angle, r.length, r.width]


def _pad_rects(r: Rects, K: int) -> Rects:
    p = K - r.shape[1]
    if p <= 0:
        return r
    return Rects(F.pad(r.center, (0, 0, 0, p)), _pad(r.angle, K, 0.0), _pad(r.length, K, 1.0), _pad(r.width, K, 1.0))


def torso_transition(prev: Rects, cur: Rects, params: MotionParams) -> Tensor:
    """``(Kp, Kc)`` the torso's motion log potential from each candidate of one frame ``prev`` ``(Kp,)`` to each
    of the next ``cur`` ``(Kc,)`` (:func:`~torchpose.model.motion.motion_log_potential`), indexed ``[previous,
    current]`` as :mod:`torchpose.temporal.chain` takes it."""
    return motion_log_potential(prev[None], cur[None], params, "torso")[0].T


def part_transition(prev: Rects, cur: Rects, params: MotionParams, part: str, shift: Tensor | None = None) -> Tensor:
    """``(Kp, Kc)`` the motion log potential of part ``part`` (a name or type) from each candidate of one frame
    ``prev`` ``(Kp,)`` to each of the next ``cur`` ``(Kc,)``, indexed ``[previous, current]``;
    ``shift`` ``(2,)`` moves the previous candidates first (a predicted displacement)."""
    if shift is not None:
        prev = Rects(prev.center + shift.to(prev.center), prev.angle, prev.length, prev.width)
    return motion_log_potential(prev[None], cur[None], params, part_type(part))[0].T


def parent_column(pairwise: Tensor, parent: Tensor) -> Tensor:
    """``(T, K)`` the pairwise terms ``(T, K, K_parent)`` to each frame's chosen parent candidate ``parent``
    ``(T,)`` (``-1``: absent, then the row is ``-inf``)."""
    T, K, _ = pairwise.shape
    if pairwise.shape[2] == 0:
        return pairwise.new_full((T, K), -math.inf)
    col = pairwise.gather(2, parent.clamp(min=0)[:, None, None].expand(T, K, 1))[..., 0]
    return col.masked_fill((parent < 0)[:, None], -math.inf)


def limb_unary(collected: Tensor, column: Tensor) -> Tensor:
    """``(T, K)`` a part's evidence in its chain given its parent's track: ``collected`` ``(T, K)`` (the part's
    unary term plus the upward messages of its children) plus ``column`` ``(T, K)`` (the pairwise term to the
    parent's chosen candidate, :func:`parent_column`), normalised over the candidates of each frame: the
    single-frame conditional ``log P(x | x_parent, I)``. A row without any finite entry (the parent absent, or no
    candidate compatible with it) stays all ``-inf``."""
    return normalise_log(collected + column, -1)


def posterior_density(logp: Tensor, rects: Rects, bandwidth: float) -> Tensor:
    """``(T, K)`` the posterior mass within ``bandwidth`` of each candidate: ``log sum_j p(j)`` over the candidates
    ``j`` whose axis ends (:func:`~torchpose.model.modes.rect_features`) lie within ``bandwidth`` pixels of
    candidate ``k``'s, the density a uniform-kernel mean shift climbs (thesis 5.3). ``-inf`` stays ``-inf``
    (padded candidates neither get nor give mass)."""
    f = rect_features(rects)  # (T, K, 4)
    near = torch.cdist(f, f, compute_mode="donot_use_mm_for_euclid_dist") <= bandwidth  # (T, K, K)
    dens = logsumexp_safe(logp[:, None, :].masked_fill(~near, -math.inf), -1)
    return torch.where(torch.isfinite(logp), dens, logp)


def _pad(x: Tensor, K: int, value: float) -> Tensor:
    return F.pad(x, (0, K - x.shape[1]), value=value) if x.shape[1] < K else x


class VideoDetector:
    """Stage 2 over the whole video: the torso chain, then each frame's limbs given the torso's track.

    Args:
        detector: the single-frame :class:`~torchpose.stage2.detect.Detector` (its ``begin``, ``infer`` and
            parameters are used).
        motion: the ``motion`` config (:func:`~torchpose.model.motion.motion_params`; ``None`` = no motion model:
            the torso chain then links frames by the entry and exit costs alone).
        variant: the ``variant`` config (:class:`~torchpose.core.config.VariantConfig`: ``absent``, ``enter``,
            ``leave``).

    Use :meth:`run` on an iterable of ``(frames, foreground)`` chunks, or :meth:`evidence` per chunk and then
    :meth:`decode`; calling the detector on one chunk treats that chunk as the whole video.
    """

    def __init__(self, detector: Detector, motion: Any = None, variant: VariantConfig | Any = None):
        self.detector = detector
        self.motion = motion_params(motion)
        self.variant = typed(variant, VariantConfig, "variant.")
        self.motion_floor = float(detector.cfg.motion_floor)

    @property
    def cfg(self):
        return self.detector.cfg

    # -- pass 1 --------------------------------------------------------------------------------------------
    def evidence(
        self,
        frames: Tensor,
        foreground: Tensor | None = None,
        generator: torch.Generator | None = None,
        keep_potentials: bool = False,
    ) -> VideoChunk:
        """Pass 1 on one chunk ``(T, 3, H, W)``: candidates, unary terms and the torso candidates' evidence (see
        the module notes for the scale search)."""
        d = self.detector
        prob, preps, seed = d.begin(frames, foreground, generator, keep_potentials)
        b = d.base
        base = preps[b]
        T = base.unary[_TORSO].shape[0]
        factor = torch.full((T,), b, dtype=torch.long)  # each frame's scale factor
        won: dict[int, tuple[Prepared, Tensor]] = {}  # factor -> (its prep of the searched frames, their frames)
        others = [i for i in range(len(d.factors)) if i != b]
        if others:
            gens = frame_generators(seed, b, range(T), generator)
            ev = d.infer(base, b, slice(None), gens, None, False).evidence.cpu()
            low = torch.arange(T) if d.search_below is None else (ev < d.search_below).nonzero().squeeze(1)
            if low.numel():
                best = scale_score(ev[low], d.factors[b], d.scale_prior)
                for i in others:
                    prep = preps[i] if preps[i] is not None else d.prepare(prob[low], i, generator)
                    if preps[i] is not None:
                        prep = _rows(prep, low.to(base.unary[_TORSO].device))
                    gens = frame_generators(seed, i, low.tolist(), generator)
                    e = scale_score(
                        d.infer(prep, i, slice(None), gens, None, False).evidence.cpu(), d.factors[i], d.scale_prior
                    )
                    win = e > best
                    best = torch.where(win, e, best)
                    factor[low[win]] = i
                    won[i] = (prep, low)
        del prob
        kept = {b: (b, base)}
        where = [(b, t) for t in range(T)]
        for i, (prep, low) in won.items():
            mine = (factor[low] == i).nonzero().squeeze(1)
            if mine.numel():
                kept[i] = (i, _rows(prep, mine.to(prep.unary[_TORSO].device)))
                for r, j in enumerate(low[mine].tolist()):
                    where[j] = (i, r)
        logps = {key: self._root(prep, i) for key, (i, prep) in kept.items()}
        kept = {key: (i, _light(prep)) for key, (i, prep) in kept.items()}
        K = max(int(x.shape[1]) for x in logps.values())
        torso_logp = torch.stack([_pad(logps[k][r : r + 1], K, -math.inf)[0] for k, r in where])
        torso = Rects.cat([_pad_rects(kept[k][1].rects[_TORSO][r : r + 1], K) for k, r in where], 0)
        if self.variant.density:
            torso_logp = posterior_density(torso_logp, torso, self._bandwidth())
        return VideoChunk(kept, where, seed, torso_logp, torso)

    def _bandwidth(self) -> float:
        """The torso's mean-shift bandwidth in pixels (``detect.bandwidth`` x the torso length)."""
        d = self.detector
        return float(d.cfg.bandwidth) * float(d.bodies[d.base].length[_TORSO])

    def _root(self, prep: Prepared, i: int, rows: slice = slice(None)) -> Tensor:
        """``(T, K)`` the single-frame root posterior of the torso candidates of ``prep``'s frames ``rows``."""
        d = self.detector
        tree = d.bodies[i].trees["single"]
        unary = {p: u[rows] for p, u in prep.unary.items()}
        pairwise = {p: w[rows] for p, w in prep.pairwise.items()}
        msgs = upward_messages(tree, unary, pairwise)
        mixture = [{_UL, _HEAD}, {_UL, _HEAD, _UA}] if d.cfg.mixture else None
        return root_log_posterior(tree, unary, msgs, mixture).logp

    # -- pass 2 --------------------------------------------------------------------------------------------
    def torso_track(self, chunks: list[VideoChunk], exclude: Any = None) -> tuple[Tensor, Tensor]:
        """The best torso track over the frames of ``chunks`` (in order): ``(index (T,) int64, score ())``, each
        frame's torso candidate (:attr:`VideoChunk.torso`), ``-1`` where absent. ``exclude``: the torsos other
        people hold in those frames (:class:`~torchpose.temporal.people.Exclusion`), which the chain may not
        take."""
        K = max(int(c.torso_logp.shape[1]) for c in chunks)
        unary = torch.cat([_pad(c.torso_logp, K, -math.inf) for c in chunks])
        rects = Rects.cat([_pad_rects(c.torso, K) for c in chunks], 0)
        if exclude is not None:
            unary = unary.masked_fill(exclude.near(slice(None), rects.center).to(unary.device), -math.inf)
        v, params = self.variant, self.motion

        def transition(t: int) -> Tensor:
            return torso_transition(rects[t - 1], rects[t], params)

        return chain_best(unary, transition, -float(v.absent), float(v.enter), float(v.leave))

    def decode(
        self, chunks: list[VideoChunk], generator: torch.Generator | None = None, exclude: Any = None
    ) -> list[Detection]:
        """Pass 2: the torso chain over all ``chunks``, then each frame's tree given its torso; one
        :class:`~torchpose.stage2.detect.Detection` per chunk. ``exclude``: see :meth:`torso_track`."""
        if not chunks:
            return []
        torso, _ = self.torso_track(chunks, exclude)
        if self.variant.limbs == "chain":
            return self._decode_chains(chunks, torso, generator)
        d = self.detector
        out, state, t0 = [], None, 0
        for c in chunks:
            full = {key: (i, _with_pairwise(prep, d, i)) for key, (i, prep) in c.preps.items()}
            dets = []
            for t, (key, row) in enumerate(c.frames):
                i, prep = full[key]
                tree = d.bodies[i].trees["single"]
                k = int(torso[t0 + t])
                extra: dict[int, Tensor] = {}
                if state is not None and self.motion.model != "none":
                    cand = {p: r[row : row + 1] for p, r in prep.rects.items()}
                    extra = mode_parent_prior(state.modes, cand, self.motion, tree)
                    extra = {p: floored(e, self.motion_floor) for p, e in extra.items()}
                if k >= 0:
                    extra[_TORSO] = _fixed(prep.unary[_TORSO][row : row + 1], k)
                gens = frame_generators(c.seed, i, [t], generator)
                det = d.infer(prep, i, slice(row, row + 1), gens, extra or None, False)
                if k < 0:  # the track is absent: no part is reported
                    tr = det.track
                    det.track = Track(tr.rects, tr.score, torch.zeros_like(tr.present), tr.index)
                dets.append(det)
                state = state_of(det, tree) if k >= 0 and bool(det.track.present[0, _TORSO]) else None
            out.append(cat_detections(dets))
            t0 += c.num_frames
        return out

    # -- limb chains (variant.limbs=chain) --------------------------------------------------------------------
    def _bandwidth_of(self, body, p: int) -> float:
        """Part ``p``'s mean-shift bandwidth in pixels (``detect.bandwidth``, ``detect.bandwidth_unit``)."""
        bw = float(self.detector.cfg.bandwidth)
        return bw * float(body.length[_TORSO if self.detector.cfg.bandwidth_unit == "torso" else p])

    def limb_tracks(self, chunks: list[VideoChunk], torso: Tensor) -> dict[tuple[int, int], tuple[Tensor, Tensor]]:
        """The limb chains given the torso track ``torso`` ``(T,)`` (see the module notes): ``{(tree node, side):
        (index (T,) int64, score (T,))}`` for every non-root node of the tree (side 1) and the partner of each limb
        node (side 2, on the node's candidates), ``-1`` where absent; ``score`` is the chain's marginal of the
        chosen state (0 where absent)."""
        d, v = self.detector, self.variant
        tree = d.bodies[d.base].trees["single"]
        parent_of = dict(zip(tree.nodes, tree.parent))
        kids = {n: tree.children(n) for n in tree.nodes}
        mixture = [{_UL, _HEAD}, {_UL, _HEAD, _UA}] if d.cfg.mixture else None
        # where each frame of the video is: (chunk, key, row), and each chunk key's rows and frames
        groups: list[tuple[int, int, Prepared, list[int], list[int]]] = []  # (factor, key, prep, rows, frames)
        g0 = 0
        for c in chunks:
            for key, (i, prep) in c.preps.items():
                mine = [(t, r) for t, (k, r) in enumerate(c.frames) if k == key]
                if mine:
                    groups.append((i, key, prep, [r for _, r in mine], [g0 + t for t, _ in mine]))
            g0 += c.num_frames
        T = g0
        # pass over the chunks (pairwise terms recomputed one chunk key at a time): each node's unary plus its
        # children's messages, and with the mixture root each torso child's presence given each torso candidate
        collected: dict[int, list[Tensor | None]] = {n: [None] * T for n in tree.nodes[1:]}
        present_log = {n: torch.zeros(T) for n in kids[_TORSO]}
        absent_log = {n: torch.full((T,), -float(v.absent)) for n in kids[_TORSO]}
        for i, _, prep, rows, frames in groups:
            sub = _with_pairwise(_rows(prep, torch.tensor(rows, device=prep.unary[_TORSO].device)), d, i)
            msgs = upward_messages(tree, sub.unary, sub.pairwise)
            for n in tree.nodes[1:]:
                a = sub.unary[n]
                for ch in kids[n]:
                    a = a + msgs[ch]
                for j, g in enumerate(frames):
                    collected[n][g] = a[j]
            if mixture is not None:
                comp = root_log_posterior(tree, sub.unary, msgs, mixture).component_logp  # (B, K, M)
                comps = [frozenset(m) for m in mixture]
                for j, g in enumerate(frames):
                    k = int(torso[g])
                    if k < 0:
                        continue
                    for n in kids[_TORSO]:
                        inc = [m for m, s in enumerate(comps) if n in s]
                        exc = [m for m, s in enumerate(comps) if n not in s]
                        if exc:
                            present_log[n][g] = logsumexp_safe(comp[j, k, inc], 0).cpu()
                            absent_log[n][g] = logsumexp_safe(comp[j, k, exc], 0).cpu()
        torso_centre = _chosen_centres(chunks, torso)
        shift = None
        if self.motion.predict == "torso_velocity":

            def shift(t: int) -> Tensor | None:
                if int(torso[t]) < 0 or int(torso[t - 1]) < 0:
                    return None
                return torso_centre[t] - torso_centre[t - 1]

        tracks: dict[tuple[int, int], tuple[Tensor, Tensor]] = {}
        for n in tree.nodes[1:]:
            q = parent_of[n]
            sides = [1, 2] if PARTNER[n] != n and PARTNER[n] not in tree.nodes else [1]
            for side in sides:
                parent = torso if q == _TORSO else tracks[(q, side)][0]
                first = tracks[(n, 1)][0] if side == 2 else None
                unary: list[Tensor | None] = [None] * T
                rects: list[Rects | None] = [None] * T
                for i, _, prep, rows, frames in groups:
                    body = d.bodies[i]
                    r = torch.tensor(rows)
                    cand, par = prep.rects[n][r], prep.rects[q][r]  # (B, K), (B, Kq)
                    j = parent[torch.tensor(frames)].to(par.angle.device)
                    B = len(rows)
                    if par.shape[1] == 0 or cand.shape[1] == 0:
                        col = cand.angle.new_full((B, cand.shape[1]), -math.inf)
                    else:
                        chosen = par[torch.arange(B, device=j.device), j.clamp(min=0)]  # (B,)
                        col = general_edge(body, n, q, cand, chosen[:, None], d.params)[..., 0]
                        col = col.masked_fill((j < 0)[:, None], -math.inf)
                    coll = torch.stack([collected[n][g] for g in frames])
                    e = limb_unary(coll, col)
                    h = self._bandwidth_of(body, n)
                    if first is not None:  # the second-mode rule: not within the bandwidth of the first limb
                        f = first[torch.tensor(frames)].to(j.device)
                        one = cand[torch.arange(B, device=j.device), f.clamp(min=0)]
                        near = (rect_features(cand) - rect_features(one)[:, None]).norm(dim=-1) <= h
                        e = e.masked_fill(near & (f >= 0)[:, None], -math.inf)
                    if v.density:
                        e = posterior_density(e, cand, h)
                    for b, g in enumerate(frames):
                        unary[g] = e[b]
                        rects[g] = cand[b : b + 1]
                ab = torch.full((T,), -float(v.absent))
                if q == _TORSO:
                    pres = present_log[n]
                    ab = absent_log[n].clone()
                    if side == 2:
                        frac = d.cfg.second_mode.arm if part_type(PARTS[n]) == "upper_arm" else d.cfg.second_mode.leg
                        ab = torch.full((T,), math.log(max(float(frac), 1e-30)))
                    unary = [u + pres[g].to(u) for g, u in enumerate(unary)]
                tracks[(n, side)] = self._limb_chain(unary, rects, ab, PARTS[n], shift)
        return tracks

    def _limb_chain(
        self, unary: list[Tensor], rects: list[Rects], absent: Tensor, part: str, shift
    ) -> tuple[Tensor, Tensor]:
        """One limb's chain over the frames (per-frame evidence ``(K_t,)`` and candidates ``(1, K_t)``):
        ``(index (T,), score (T,))``."""
        T = len(unary)
        K = max(int(u.shape[0]) for u in unary)
        if K == 0:
            return torch.full((T,), -1, dtype=torch.long), torch.zeros(T)
        u = torch.stack([_pad(x[None], K, -math.inf)[0] for x in unary])
        r = Rects.cat([_pad_rects(x, K) for x in rects], 0)
        v, params = self.variant, self.motion

        def transition(t: int) -> Tensor:
            return part_transition(r[t - 1], r[t], params, part, None if shift is None else shift(t))

        ab = absent.to(u)
        path, _ = chain_best(u, transition, ab, float(v.enter), float(v.leave))
        marg = chain_marginals(u, transition, ab, float(v.enter), float(v.leave)).marginals  # (T, K + 1)
        state = torch.where(path < 0, torch.full_like(path, K), path)
        score = marg.gather(1, state[:, None])[:, 0].exp()
        return path.cpu(), torch.where(path < 0, torch.zeros_like(score), score).cpu()

    def _decode_chains(
        self, chunks: list[VideoChunk], torso: Tensor, generator: torch.Generator | None
    ) -> list[Detection]:
        """Pass 2 with ``variant.limbs=chain``: the limb chains given the torso track, then each frame's tree with
        the torso and the ``_1`` choices clamped (the detection's samples, root and evidence); the track holds the
        chains' choices."""
        d = self.detector
        tree = d.bodies[d.base].trees["single"]
        tracks = self.limb_tracks(chunks, torso)
        # which chain gives each of the 10 parts: (tree node, side); the torso's is the torso track
        source = {_TORSO: (_TORSO, 1)}
        for n, side in tracks:
            source[n if side == 1 else PARTNER[n]] = (n, side)
        out, t0 = [], 0
        for c in chunks:
            full = {key: (i, _with_pairwise(prep, d, i)) for key, (i, prep) in c.preps.items()}
            dets = []
            for t, (key, row) in enumerate(c.frames):
                i, prep = full[key]
                g = t0 + t
                k = int(torso[g])
                extra: dict[int, Tensor] = {}
                if k >= 0:
                    for n in tree.nodes:
                        kn = k if n == _TORSO else int(tracks[(n, 1)][0][g])
                        if kn >= 0:
                            extra[n] = _fixed(prep.unary[n][row : row + 1], kn)
                gens = frame_generators(c.seed, i, [t], generator)
                det = d.infer(prep, i, slice(row, row + 1), gens, extra or None, False)
                det.track = _chain_track(det.track, prep, row, k, g, source, tracks)
                dets.append(det)
            out.append(cat_detections(dets))
            t0 += c.num_frames
        return out

    def run(
        self,
        chunks: Iterable[tuple[Tensor, Tensor | None]],
        generator: torch.Generator | None = None,
        keep_potentials: bool = False,
    ) -> list[Detection]:
        """Both passes over ``chunks`` (an iterable of ``(frames (T, 3, H, W), foreground (T, H, W) | None)``, in
        video order): one :class:`~torchpose.stage2.detect.Detection` per chunk."""
        records = [self.evidence(f, fg, generator, keep_potentials) for f, fg in chunks]
        return self.decode(records, generator)

    def __call__(
        self,
        frames: Tensor,
        foreground: Tensor | None = None,
        generator: torch.Generator | None = None,
        keep_potentials: bool = False,
    ) -> Detection:
        """Detect the person in ``frames`` ``(T, 3, H, W)``, the chunk being the whole video."""
        return self.run([(frames, foreground)], generator, keep_potentials)[0]


def _chosen_centres(chunks: list[VideoChunk], torso: Tensor) -> Tensor:
    """``(T, 2)`` the centre of each frame's chosen torso candidate (0 where absent)."""
    cs = []
    for c in chunks:
        cs.append(c.torso.center)
    K = max(int(x.shape[1]) for x in cs)
    centre = torch.cat([F.pad(x, (0, 0, 0, K - x.shape[1])) for x in cs])  # (T, K, 2)
    k = torso.to(centre.device).clamp(min=0)
    return centre[torch.arange(centre.shape[0], device=centre.device), k]


def _chain_track(track: Track, prep: Prepared, row: int, k: int, g: int, source, tracks) -> Track:
    """The one-frame track of the limb chains: each part at its chain's candidate (``source``: part -> (tree node,
    side)), the torso at ``k``; the other fields of ``track`` (the clamped tree's) where a chain has none."""
    rects = track.rects
    center, angle, length, width = (x.clone() for x in (rects.center, rects.angle, rects.length, rects.width))
    score, present = track.score.clone(), torch.zeros_like(track.present)
    if k >= 0:
        for p, (n, side) in source.items():
            j = k if n == _TORSO else int(tracks[(n, side)][0][g])
            if j < 0:
                continue
            r = prep.rects[n][row, j]
            center[0, p], angle[0, p], length[0, p], width[0, p] = r.center, r.angle, r.length, r.width
            if n != _TORSO:  # the torso keeps the clamped tree's support
                score[0, p] = float(tracks[(n, side)][1][g])
            present[0, p] = True
    return Track(Rects(center, angle, length, width), score, present, track.index)


def _fixed(unary: Tensor, k: int) -> Tensor:
    """``(1, K)`` the log term that fixes a part to its candidate ``k``: 0 there, ``-inf`` elsewhere (``unary``
    ``(1, K)`` gives the shape)."""
    out = torch.full_like(unary, -math.inf)
    out[0, k] = 0.0
    return out


def _light(prep: Prepared) -> Prepared:
    """``prep`` without its pairwise terms (recomputed by :func:`_with_pairwise`), its potentials (when kept) on
    the CPU, so that memory on the device does not grow with the video."""
    pots = None if prep.potentials is None else prep.potentials.cpu()
    return Prepared(prep.candidates, prep.rects, prep.unary, {}, pots)


def _with_pairwise(prep: Prepared, d: Detector, i: int) -> Prepared:
    body = d.bodies[i]
    pw = general_pairwise(body, prep.rects, d.params, body.trees["single"])
    return Prepared(prep.candidates, prep.rects, prep.unary, pw, prep.potentials)


def _rows(prep: Prepared, rows: slice | Tensor) -> Prepared:
    """The frames ``rows`` of ``prep``."""
    return Prepared(
        {k: c[rows] for k, c in prep.candidates.items()},
        {p: r[rows] for p, r in prep.rects.items()},
        {p: u[rows] for p, u in prep.unary.items()},
        {p: w[rows] for p, w in prep.pairwise.items()},
        None if prep.potentials is None else prep.potentials[rows],
    )
