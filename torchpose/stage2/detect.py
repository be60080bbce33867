"""Stage 2, detection (thesis 5.1-5.3): colour part filters, the single-arm single-leg pictorial structure,
posterior samples and their modes, every step batched over the frames of a chunk.

Pipeline::

    frames (T,3,H,W) --part_probability_maps--> I (T,6,H,W) [x foreground probability]
      --PartFilters (FFT, 72 kernels)--> log Phi (T,6,O,H,W) --units/threshold--> Candidates per part type
      --general_pairwise + sample_posterior (mixture root: with / without the arm)--> samples (T,S,5)
      --modes_from_samples (mean shift, first and second modes)--> Track (T,10)

**Units of the potentials** (``detect.units``):

* ``relative`` (default): ``score = log Phi / c`` with ``c`` the interior filter's total weight (the cost of
  an empty interior with clean flanks), so ``score = -0.3`` means "30 % of an empty part's cost" for every part
  size and orientation. Thresholds are given in these units (a candidate needs ``score >= -thresholds[type]``)
  and the tree's image likelihood is ``softmax(score / k)`` over a frame's candidates (thesis eq. 5.2.1 with
  a per-type annealing ``k_i = k c_i``). Scale-free: the same values serve a 60 px and a 300 px person.
* ``thesis``: the thesis's eq. 5.1.3 as written, ``log Phi = -cost / (L W k)``; thresholds are
  ``log(thresh_i)`` (Table 6.1: ``-3.0`` for the torso), likelihood ``softmax(log Phi)``.

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    P. F. Felzenszwalb, D. P. Huttenlocher. Pictorial Structures for Object Recognition. IJCV 61(1), 2005.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from torchpose.core.body import PART_TYPES, PARTS, Body, part_type
from torchpose.core.config import DetectConfig, typed
from torchpose.core.types import Candidates, Rects, Track
from torchpose.model.appearance import AppearanceModel, part_probability_maps
from torchpose.model.inference import RootPosterior, sample_posterior
from torchpose.model.modes import modes_from_samples
from torchpose.model.partnet import cached_partnet, fuse_maps, part_probabilities
from torchpose.model.potentials import GeneralParams, general_pairwise
from torchpose.ops.candidates import cat_candidates
from torchpose.stage2.filters import PartFilters, candidates_from_potentials

__all__ = [
    "Detection",
    "Detector",
    "Prepared",
    "detect_unary",
    "cat_detections",
    "frame_generators",
    "pick",
    "scale_score",
]

_TORSO, _HEAD = PARTS.index("torso"), PARTS.index("head")
_UA, _UL = PARTS.index("upper_arm_1"), PARTS.index("upper_leg_1")


@dataclass
class Detection:
    """Detection output for the frames of one chunk (processing pixels).

    Attributes:
        track: :class:`Track` ``(T, 10)``: the modes (first modes of the tree's parts, second modes as the
            partner limbs); ``score`` = support fraction of each mode.
        samples: int64 ``(T, S, N)`` candidate indices of the ``S`` posterior samples, columns in
            ``tree.nodes`` order, ``-1`` for an absent part (the arm of the arm-less mixture component).
        candidates: ``{part_type: Candidates (T, K)}``; ``logscore`` in the units of ``detect.units``.
        unary: ``{part: (T, K)}`` the tree's log image likelihoods (normalised over candidates).
        root: the :class:`~torchpose.model.inference.RootPosterior` of the torso.
        scale: ``(T,)`` the person-height factor each frame was detected at (1 without a scale search).
        potentials: ``(T, 6, O, H, W)`` log-potentials when asked for (``keep_potentials``), else ``None`` (with
            ``detect.stride`` s, ``(T, 6, O, ceil(H / s), ceil(W / s))``: image pixel ``(s x, s y)``).
    """

    track: Track
    samples: Tensor
    candidates: dict[str, Candidates]
    unary: dict[int, Tensor]
    root: RootPosterior
    scale: Tensor
    potentials: Tensor | None = None
    evidence: Tensor | None = field(default=None)
    #: the temporal variants' carry into the next chunk (:class:`torchpose.temporal.state.TemporalState`)
    state: Any = None


@dataclass
class Prepared:
    """The per-chunk inputs of the tree (:meth:`Detector.prepare`): candidates, node rects, unary, pairwise."""

    candidates: dict[str, Candidates]
    rects: dict[int, Rects]
    unary: dict[int, Tensor]
    pairwise: dict[int, Tensor]
    potentials: Tensor | None = None


def cat_detections(dets: list[Detection]) -> Detection:
    """Concatenate per-frame detections (candidate sets padded to the largest)."""

    if len(dets) == 1:
        return dets[0]
    track = Track.cat([d.track for d in dets])
    track = Track(track.rects, track.score, track.present, torch.arange(len(dets), device=track.index.device))
    cands = {t: cat_candidates([d.candidates[t] for d in dets]) for t in PART_TYPES}
    S = max(d.samples.shape[1] for d in dets)
    samples = torch.cat([F.pad(d.samples, (0, 0, 0, S - d.samples.shape[1]), value=-1) for d in dets])
    unary = {}
    for p in dets[0].unary:
        K = max(d.unary[p].shape[1] for d in dets)
        unary[p] = torch.cat([F.pad(d.unary[p], (0, K - d.unary[p].shape[1]), value=-math.inf) for d in dets])
    K = max(d.root.logp.shape[1] for d in dets)
    logp = torch.cat([F.pad(d.root.logp, (0, K - d.root.logp.shape[1]), value=-math.inf) for d in dets])
    pots = None if dets[0].potentials is None else torch.cat([d.potentials for d in dets])
    return Detection(
        track,
        samples,
        cands,
        unary,
        RootPosterior(logp),
        torch.cat([d.scale for d in dets]),
        pots,
        torch.cat([d.evidence for d in dets]),
    )


def detect_unary(cands: Candidates, k: float, units: str) -> Tensor:
    """The tree's image likelihood (eq. 5.2.1): ``log softmax`` of a frame's candidate scores, ``(T, K)``."""
    s = cands.logscore if units == "thesis" else cands.logscore / k
    u = torch.log_softmax(s.masked_fill(~cands.valid, -math.inf), dim=1)
    return torch.nan_to_num(u, nan=-math.inf, neginf=-math.inf)


class Detector:
    """Stage 2 for one appearance model and one image size: ``Detector(body, model, (H, W), cfg.detect)``.

    Filters and FFT spectra are built once per person-height factor (``detect.scale_factors``; several give
    a per-frame scale search: each frame keeps the factor whose best sample scores highest). With
    ``detect.scale_search_below`` set (the default, -1.0) the search is gated: every frame is detected at the
    factor 1.0 (:attr:`base`, its index), and the other factors' potentials are computed, and their trees run,
    only for the frames whose evidence there is below the gate (:attr:`Detection.evidence`; ``-inf`` where no
    pose is found), so a clip the learned size fits pays for one factor.

    Args:
        body: part sizes at the learned person height (processing pixels).
        appearance: the learned :class:`~torchpose.model.appearance.AppearanceModel`.
        image_size: ``(H, W)`` of the frames.
        cfg: the ``detect`` config (:class:`~torchpose.core.config.DetectConfig`, or a mapping of its keys).
        device: where filters and spectra live.

    Every frame is detected on its own (thesis 5.2.1); :class:`torchpose.temporal.sequential.SequentialDetector`
    runs the same pieces frame by frame with a motion prior (5.2.2).
    """

    def __init__(
        self,
        body: Body,
        appearance: AppearanceModel,
        image_size: tuple[int, int],
        cfg: DetectConfig | None = None,
        device: torch.device | str = "cpu",
    ):
        self.cfg = cfg = typed(cfg, DetectConfig, "detect.")
        self.device = torch.device(device)
        self.appearance = appearance.to(device=self.device)
        self.image_size = tuple(int(v) for v in image_size)
        self.units = cfg.units
        self.k = float(cfg.k)
        self.params = GeneralParams.from_config(cfg.constraints)
        self.factors = [float(s) for s in cfg.scale_factors]
        self.scale_prior = float(cfg.scale_prior)
        below = cfg.scale_search_below
        # gated search: the other factors only in frames whose evidence at factor 1.0 is below this
        self.search_below = None if below is None or len(self.factors) == 1 else float(below)
        # the learned size: what potentials() gives by default and where the gated search looks first
        self.base = self.factors.index(1.0) if 1.0 in self.factors else 0
        self.bodies = [body if f == 1.0 else _scaled_body(body, f) for f in self.factors]
        # one filter bank (kernels and FFT spectra) per factor, built on first use: with the gated search a clip
        # that the learned size fits never builds the other factors' banks (time and memory)
        self.filters = _Lazy(
            lambda b: PartFilters(
                b,
                self.image_size,
                num_orient=cfg.num_orient,
                flank_weight=cfg.flank_weight,
                k=(self.k if self.units == "thesis" else 1.0),
                spread=cfg.spread,
                binarize=cfg.binarize,
                device=self.device,
                stride=cfg.stride,
            ),
            self.bodies,
        )
        self.filters[self.base]  # noqa: B018 - the learned size's bank now (every frame uses it)
        thr = torch.tensor([float(getattr(cfg.thresholds, t)) for t in PART_TYPES], device=self.device)
        self.log_thresholds = thr if self.units == "thesis" else -thr / self.k
        # detect.part_maps=learned|fused: the part-map network (read once per weights file and device)
        self.partnet = None if cfg.part_maps == "colour" else cached_partnet(cfg.learned.weights, self.device)

    # -- pieces, each usable on its own --------------------------------------------------------------------
    def probability_maps(self, frames: Tensor, foreground: Tensor | None = None) -> Tensor:
        """``(T, 6, H, W)`` part-type probabilities (``detect.part_maps``: the colour models', the part-map
        network's or both fused), times the foreground probability ``(T, H, W)`` if given."""
        mode = self.cfg.part_maps
        if mode == "colour":
            prob = part_probability_maps(frames, self.appearance)
        else:
            learned = part_probabilities(self.partnet, frames, int(self.cfg.learned.chunk))
            if mode == "learned":
                prob = learned
            else:
                prob = fuse_maps(part_probability_maps(frames, self.appearance), learned, self.cfg.learned.fuse_weight)
        if foreground is not None and self.cfg.fuse_foreground == "multiply":
            fg = foreground[:, None].to(prob)
            prob = prob * fg if (prob.requires_grad or fg.requires_grad) else prob.mul_(fg)  # prob is a fresh array
        return prob

    def potentials(self, prob: Tensor, which: int | None = None) -> Tensor:
        """``(T, 6, O, H, W)`` scores in ``detect.units`` (higher is better) for scale factor index ``which``
        (default :attr:`base`, the factor 1.0: the learned size); with ``detect.stride`` s, at every s-th pixel,
        ``(T, 6, O, ceil(H / s), ceil(W / s))`` (``[..., y, x]`` is image pixel ``(s x, s y)``)."""
        pf = self.filters[self.base if which is None else which]
        d = None
        if self.units == "relative":  # divided by the interior weight (k = 1) times k, inside the correlation's copy
            d = pf.constant.to(prob).clamp_min(1e-12) * self.k  # (6, O)
        return pf(prob, divide=d)

    def frame_thresholds(self, pot: Tensor) -> Tensor:
        """The candidates' log-thresholds of potentials ``pot`` ``(T, 6, O, H, W)``: ``(6,)`` (``detect.thresholds``),
        or with learned or fused maps and ``detect.learned.keep_best`` ``(T, 6)``, each lowered to the frame's best
        value of the part type where nothing reaches it, so that every part type keeps a candidate."""
        thr = self.log_thresholds.to(pot)
        if self.cfg.part_maps == "colour" or not self.cfg.learned.keep_best or pot.shape[0] == 0:
            return thr
        best = pot.amax(dim=(2, 3, 4))  # (T, 6)
        best = torch.where(torch.isfinite(best), best, thr[None].expand_as(best))
        return torch.minimum(thr[None], best)

    def begin(
        self,
        frames: Tensor,
        foreground: Tensor | None = None,
        generator: torch.Generator | None = None,
        keep_potentials: bool = False,
    ) -> tuple[Tensor, list["Prepared | None"], int | None]:
        """The batched part of a chunk: ``(prob, preps, seed)`` = the part maps ``(T, 6, H, W)``, the
        :meth:`prepare` of each scale factor (with the gated search only the base factor's; the others are
        ``None``) and the chunk's seed of the per-frame generators (:func:`frame_generators`)."""
        if tuple(frames.shape[-2:]) != self.image_size:
            raise ValueError(f"Detector built for {self.image_size} frames, got {tuple(frames.shape[-2:])}")
        prob = self.probability_maps(frames, foreground)
        gated = self.search_below is not None
        # gated: only the base factor's potentials for every frame; the others per frame, where needed
        preps = [
            self.prepare(prob, i, generator, keep_potentials) if (not gated or i == self.base) else None
            for i in range(len(self.factors))
        ]
        # One seed per chunk; each frame's (and scale's) samples get a generator of their own from it, so the
        # single-frame and the temporal variants (frame by frame) draw the same numbers for the same frame:
        # without a motion model they give identical tracks, and a difference is the motion prior's.
        seed = (
            None
            if generator is None
            else int(torch.randint(0, 2**62, (1,), generator=generator, device=generator.device))
        )
        return prob, preps, seed

    def __call__(
        self,
        frames: Tensor,
        foreground: Tensor | None = None,
        generator: torch.Generator | None = None,
        keep_potentials: bool = False,
    ) -> Detection:
        """Detect the person in ``frames`` ``(T, 3, H, W)`` float in [0, 1] (on the detector's device), every
        frame on its own; ``foreground`` ``(T, H, W)`` is fused into the part maps (``detect.fuse_foreground``)."""
        prob, preps, seed = self.begin(frames, foreground, generator, keep_potentials)
        T = frames.shape[0]
        if self.search_below is not None:
            b = self.base
            best = self.infer(preps[b], b, slice(None), frame_generators(seed, b, range(T), generator))
            rows = (best.evidence < self.search_below).nonzero().squeeze(1)
            if rows.numel():
                sub, idx, low = _rows_of(best, rows), rows.tolist(), prob[rows]
                for i in range(len(self.factors)):
                    if i != b:
                        prep = self.prepare(low, i, generator)
                        sub = pick(
                            sub,
                            self.infer(prep, i, slice(None), frame_generators(seed, i, idx, generator)),
                            self.scale_prior,
                        )
                best = _set_rows(best, rows, sub)
            return best
        best = None
        for i, prep in enumerate(preps):
            det = self.infer(prep, i, slice(None), frame_generators(seed, i, range(T), generator))
            best = det if best is None else pick(best, det, self.scale_prior)
        return best

    # -- stage pieces --------------------------------------------------------------------------------------
    def prepare(self, prob: Tensor, i: int, generator=None, keep_potentials: bool = False) -> "Prepared":
        """Potentials -> candidates -> the tree's unary and pairwise terms for scale factor ``i``, batched over
        the frames of ``prob`` (``detect.frame_chunk`` frames of potentials at a time)."""
        cfg, body = self.cfg, self.bodies[i]
        T = prob.shape[0]
        step = cfg.frame_chunk
        cands_parts, pots = [], []
        for t0 in range(0, T, step):  # bounds the (t, 6, O, H, W) potentials
            pot = self.potentials(prob[t0 : t0 + step], i)
            cands_parts.append(
                candidates_from_potentials(
                    pot,
                    self.filters[i].angles,
                    body,
                    self.frame_thresholds(pot),
                    int(cfg.max_candidates),
                    generator,
                    stride=self.filters[i].stride,
                )
            )
            if keep_potentials:
                pots.append(pot)
        cands = {t: cat_candidates([c[t] for c in cands_parts]) for t in PART_TYPES}
        tree = body.trees["single"]
        rects = {p: cands[part_type(PARTS[p])].rects for p in tree.nodes}
        unary = {p: detect_unary(cands[part_type(PARTS[p])], self.k, self.units) for p in tree.nodes}
        pairwise = general_pairwise(body, rects, self.params, tree)
        return Prepared(cands, rects, unary, pairwise, torch.cat(pots) if keep_potentials else None)

    def infer(
        self,
        prep: "Prepared",
        i: int,
        rows: slice,
        generator=None,
        extra_unary: dict[int, Tensor] | None = None,
        pool: bool | None = None,
    ) -> Detection:
        """Root posterior (mixture), samples and modes of the frames ``rows`` of ``prep`` (scale factor ``i``);
        ``extra_unary`` ``{part: (rows, K)}`` adds log terms to the tree's nodes (a motion prior), ``pool`` pools
        the neighbouring frames' samples into mode finding (None = ``detect.temporal_smoothing``)."""
        cfg, body = self.cfg, self.bodies[i]
        tree = body.trees["single"]
        rects = {p: r[rows] for p, r in prep.rects.items()}
        unary = {p: u[rows] for p, u in prep.unary.items()}
        pairwise = {p: w[rows] for p, w in prep.pairwise.items()}
        cands = {t: c[rows] for t, c in prep.candidates.items()}
        mixture = [{_UL, _HEAD}, {_UL, _HEAD, _UA}] if cfg.mixture else None
        samples, root, _ = sample_posterior(
            tree, unary, pairwise, int(cfg.num_samples), mixture=mixture, extra_unary=extra_unary, generator=generator
        )
        bw = float(cfg.bandwidth)
        if cfg.bandwidth_unit == "torso":  # thesis 5.3: the torso length, every part
            bandwidth: Any = bw * float(body.length[_TORSO])
        else:  # each part's own length: limbs sharing a joint (two thighs at the hip) stay apart
            bandwidth = {p: bw * float(body.length[p]) for p in tree.nodes}
        track = modes_from_samples(
            tree,
            samples,
            rects,
            bandwidth,
            {"arm": float(cfg.second_mode.arm), "leg": float(cfg.second_mode.leg)},
            pool=cfg.temporal_smoothing if pool is None else pool,
            first_mode_fraction=float(cfg.first_mode),
        )
        raw = {p: cands[part_type(PARTS[p])].logscore for p in tree.nodes}
        evidence = _sample_evidence(tree, samples, raw)
        T = samples.shape[0]
        pots = None if prep.potentials is None else prep.potentials[rows]
        return Detection(
            track, samples, cands, unary, root, torch.full((T,), self.factors[i], device=samples.device), pots, evidence
        )


class _Lazy:
    """A read-only sequence whose item ``i`` is ``make(args[i])``, computed on first access and kept."""

    def __init__(self, make, args):
        self._make, self._args = make, list(args)
        self._items: list = [None] * len(self._args)

    def __len__(self) -> int:
        return len(self._args)

    def __getitem__(self, i: int):
        if self._items[i] is None:
            self._items[i] = self._make(self._args[i])
        return self._items[i]

    def built(self) -> list[int]:
        """Indices built so far."""
        return [i for i, v in enumerate(self._items) if v is not None]


def frame_generators(seed: int | None, scale: int, frames, generator) -> list[torch.Generator] | None:
    """One ``torch.Generator`` per frame of ``frames`` (indices within the chunk) for scale factor ``scale``,
    seeded from the chunk's ``seed``; ``None`` (the global generator) without one."""
    if seed is None:
        return None
    out = []
    for t in frames:
        g = torch.Generator(device=generator.device)
        g.manual_seed((seed + 7919 * int(scale) + int(t)) % 2**63)
        out.append(g)
    return out


def _scaled_body(body: Body, f: float) -> Body:
    import dataclasses

    return dataclasses.replace(body, person_height=body.person_height * f, length=body.length * f, width=body.width * f)


def _sample_evidence(tree, samples: Tensor, raw: dict[int, Tensor]) -> Tensor:
    """``(T,)`` the best sample's mean raw candidate score over its present parts (an absent arm adds 0, an
    absent torso makes the sample ``-inf``): compares scale factors per frame. ``-inf`` where nothing was found."""
    T, S, N = samples.shape
    total = torch.zeros(T, S, device=samples.device)
    for j, n in enumerate(tree.nodes):
        x = samples[:, :, j]
        v = torch.gather(raw[n], 1, x.clamp(min=0))
        # an absent arm contributes the mean of present parts' scores (neutral), torso absent -> -inf
        v = torch.where(x >= 0, v, torch.zeros_like(v) if n != _TORSO else torch.full_like(v, -math.inf))
        total = total + v
    present = (samples >= 0).sum(-1).clamp_min(1)
    return (total / present).amax(1)


def _rows_of(det: Detection, rows: Tensor) -> Detection:
    """The track, scale and evidence of the frames ``rows`` of ``det`` (what :func:`pick` merges); the
    per-candidate fields stay ``det``'s (whole chunk)."""
    return Detection(
        det.track[rows],
        det.samples,
        det.candidates,
        det.unary,
        det.root,
        det.scale[rows],
        det.potentials,
        det.evidence[rows],
    )


def _set_rows(det: Detection, rows: Tensor, sub: Detection) -> Detection:
    """``det`` with the track, scale and evidence of the frames ``rows`` replaced by ``sub``'s."""
    t, u = det.track, sub.track

    def put(a, b):
        a = a.clone()
        a[rows] = b
        return a

    rects = Rects(
        put(t.rects.center, u.rects.center),
        put(t.rects.angle, u.rects.angle),
        put(t.rects.length, u.rects.length),
        put(t.rects.width, u.rects.width),
    )
    track = Track(rects, put(t.score, u.score), put(t.present, u.present), t.index)
    return Detection(
        track,
        det.samples,
        det.candidates,
        det.unary,
        det.root,
        put(det.scale, sub.scale),
        det.potentials,
        put(det.evidence, sub.evidence),
        det.state,
    )


def scale_score(evidence: Tensor, factor: Tensor | float, scale_prior: float = DetectConfig.scale_prior) -> Tensor:
    """What the per-frame scale search maximises: ``evidence - scale_prior * |ln factor|`` (``detect.scale_prior``:
    a prior for the learned scale), for ``evidence`` ``(T,)`` at person-height ``factor`` (a number or ``(T,)``)."""
    f = torch.as_tensor(factor, dtype=evidence.dtype, device=evidence.device)
    return evidence - scale_prior * f.log().abs()


def pick(a: Detection, b: Detection, scale_prior: float = DetectConfig.scale_prior) -> Detection:
    """Per frame, the detection with the higher evidence, less ``scale_prior * |ln factor|`` (a prior for the
    learned scale; ``detect.scale_prior``). Candidates and samples of different scales have different shapes,
    so only the track, scale and evidence are merged per frame; samples, candidates, unary, root and potentials
    are those of the detection that wins most frames."""
    win = scale_score(b.evidence, b.scale, scale_prior) > scale_score(a.evidence, a.scale, scale_prior)  # (T,)
    ta, tb = a.track, b.track
    w2 = win[:, None]
    rects = Rects(
        torch.where(w2[..., None], tb.rects.center, ta.rects.center),
        torch.where(w2, tb.rects.angle, ta.rects.angle),
        torch.where(w2, tb.rects.length, ta.rects.length),
        torch.where(w2, tb.rects.width, ta.rects.width),
    )
    track = Track(rects, torch.where(w2, tb.score, ta.score), torch.where(w2, tb.present, ta.present), ta.index)
    major = b if int(win.sum()) * 2 > win.numel() else a
    return Detection(
        track,
        major.samples,
        major.candidates,
        major.unary,
        major.root,
        torch.where(win, b.scale, a.scale),
        major.potentials,
        torch.maximum(a.evidence, b.evidence),
    )
