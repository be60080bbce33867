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
   parts. A frame where the track is absent reports no part.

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

from torchpose.core.body import PARTS
from torchpose.core.config import VariantConfig, typed
from torchpose.core.types import Rects, Track
from torchpose.model.inference import logsumexp_safe, root_log_posterior, upward_messages
from torchpose.model.modes import rect_features
from torchpose.model.motion import MotionParams, motion_log_potential, motion_params
from torchpose.model.potentials import general_pairwise
from torchpose.stage2.detect import Detection, Detector, Prepared, cat_detections, frame_generators, scale_score
from torchpose.temporal.chain import chain_best
from torchpose.temporal.priors import mode_parent_prior
from torchpose.temporal.state import floored, state_of

__all__ = ["VideoChunk", "VideoDetector", "posterior_density", "torso_transition"]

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
                    clamp = torch.full_like(prep.unary[_TORSO][row : row + 1], -math.inf)
                    clamp[0, k] = 0.0
                    extra[_TORSO] = clamp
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
