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
from torch import Tensor

from torchpose.model.appearance import AppearanceModel, part_probability_maps
from torchpose.core.body import PART_TYPES, PARTS, Body, part_type
from torchpose.core.errors import ConfigError
from torchpose.stage2.filters import PartFilters, candidates_from_potentials
from torchpose.model.inference import RootPosterior, sample_posterior
from torchpose.model.modes import modes_from_samples
from torchpose.model.potentials import GeneralParams, general_pairwise
from torchpose.core.types import Candidates, Rects, Track

__all__ = ["Detection", "Detector", "general_params", "check_detect_config", "detect_unary"]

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
    state: "TemporalState | None" = None


@dataclass
class Prepared:
    """The per-chunk inputs of the tree (:meth:`Detector.prepare`): candidates, node rects, unary, pairwise."""

    candidates: dict[str, Candidates]
    rects: dict[int, Rects]
    unary: dict[int, Tensor]
    pairwise: dict[int, Tensor]
    potentials: Tensor | None = None


@dataclass
class TemporalState:
    """What the next frame's motion prior needs from a frame (batch of 1): its modes (Algorithm 1) and its
    samples' rectangles, presence and log image likelihoods per tree node (Algorithm 2)."""

    modes: Track
    sample_rects: dict[int, Rects]
    sample_present: dict[int, Tensor]
    sample_logw: dict[int, Tensor]
    #: ``(1, 2)`` the torso centre's displacement into this frame (``motion.predict=torso_velocity``), or None.
    velocity: Tensor | None = None


def _state_of(det: Detection, tree) -> TemporalState:
    rects, present, logw = {}, {}, {}
    for j, n in enumerate(tree.nodes):
        idx = det.samples[:, :, j]  # (1, S)
        c = det.candidates[part_type(PARTS[n])]
        g = idx.clamp(min=0)
        r = c.rects
        rects[n] = Rects(r.center.gather(1, g[..., None].expand(-1, -1, 2)), r.angle.gather(1, g),
                         r.length.gather(1, g), r.width.gather(1, g))
        present[n] = idx >= 0
        logw[n] = torch.where(idx >= 0, det.unary[n].gather(1, g), torch.full_like(g, -math.inf, dtype=r.angle.dtype))
    return TemporalState(det.track, rects, present, logw)


def _cat_detections(dets: list[Detection]) -> Detection:
    """Concatenate per-frame detections (candidate sets padded to the largest)."""
    from torchpose.ops.candidates import cat_candidates
    import torch.nn.functional as F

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
    return Detection(track, samples, cands, unary, RootPosterior(logp), torch.cat([d.scale for d in dets]), pots,
                     torch.cat([d.evidence for d in dets]))


def general_params(cfg: Any) -> GeneralParams:
    """:class:`GeneralParams` from the ``detect.constraints`` config (angles in degrees)."""
    c = cfg.get("constraints", {}) or {}
    d = GeneralParams()
    return GeneralParams(
        joint_tol=float(c.get("joint_tol", d.joint_tol)), joint_weight=float(c.get("joint_weight", d.joint_weight)),
        head_tol=math.radians(float(c.get("head_tol", math.degrees(d.head_tol)))),
        head_weight=float(c.get("head_weight", d.head_weight)),
        away_weight=float(c.get("away_weight", d.away_weight)),
        lower_leg_away_weight=float(c.get("lower_leg_away_weight", d.lower_leg_away_weight)),
        wrist_radius=float(c.get("wrist_radius", d.wrist_radius)), wrist_weight=float(c.get("wrist_weight", d.wrist_weight)),
    )


def check_detect_config(cfg: Any) -> None:
    """Raise :class:`ConfigError` naming the first out-of-range value of the ``detect`` config."""
    def need(cond, what):
        if not cond:
            raise ConfigError(f"detect.{what}")
    need(str(cfg.units) in ("relative", "thesis"), f"units must be relative or thesis, got {cfg.units}")
    need(float(cfg.k) > 0, f"k must be > 0, got {cfg.k}")
    need(int(cfg.num_samples) >= 1, f"num_samples must be >= 1, got {cfg.num_samples}")
    need(int(cfg.max_candidates) >= 1, f"max_candidates must be >= 1, got {cfg.max_candidates}")
    st = cfg.get("stride", 1)
    need(isinstance(st, int) and not isinstance(st, bool) and st >= 1, f"stride must be an integer >= 1, got {st}")
    need(int(cfg.num_orient) >= 1, f"num_orient must be >= 1, got {cfg.num_orient}")
    need(str(cfg.flank_weight) in ("thesis", "balanced"), f"flank_weight must be thesis or balanced, got {cfg.flank_weight}")
    need(cfg.binarize is None or 0.0 <= float(cfg.binarize) < 1.0, f"binarize must be null or in [0, 1), got {cfg.binarize}")
    for t in PART_TYPES:
        need(t in cfg.thresholds, f"thresholds.{t} is missing")
        v = float(cfg.thresholds[t])
        if str(cfg.units) == "relative":
            need(v > 0, f"thresholds.{t} must be > 0 (a fraction of an empty part's cost), got {v}")
        else:
            need(v <= 0, f"thresholds.{t} must be <= 0 (log Phi, thesis units), got {v}")
    for c in ("arm", "leg"):
        v = float(cfg.second_mode[c])
        need(0.0 <= v <= 1.0, f"second_mode.{c} must be in [0, 1], got {v}")
    need(float(cfg.get("bandwidth", 1.0)) > 0, f"bandwidth must be > 0, got {cfg.get('bandwidth')}")
    need(str(cfg.get("bandwidth_unit", "torso")) in ("torso", "part"),
         f"bandwidth_unit must be torso or part, got {cfg.get('bandwidth_unit')}")
    need(0.0 <= float(cfg.get("motion_floor", 0.0)) <= 1.0,
         f"motion_floor must be in [0, 1], got {cfg.get('motion_floor')}")
    need(0.0 <= float(cfg.first_mode) <= 1.0, f"first_mode must be in [0, 1], got {cfg.first_mode}")
    sf = list(cfg.get("scale_factors", [1.0]))
    need(len(sf) >= 1 and all(float(s) > 0 for s in sf), "scale_factors must be positive numbers")
    need(float(cfg.get("scale_prior", 0.0)) >= 0, f"scale_prior must be >= 0, got {cfg.get('scale_prior')}")
    below = cfg.get("scale_search_below", None)
    need(below is None or (isinstance(below, (int, float)) and math.isfinite(float(below))),
         f"scale_search_below must be null or a number, got {below}")
    need(below is None or len(sf) == 1 or any(float(s) == 1.0 for s in sf),
         "scale_search_below needs 1.0 among scale_factors (the factor every frame is searched at)")
    need(str(cfg.get("fuse_foreground", "multiply")) in ("off", "multiply"),
         f"fuse_foreground must be off or multiply, got {cfg.get('fuse_foreground')}")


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
        cfg: the ``detect`` config.
        device: where filters and spectra live.
        motion: the ``motion`` config (:func:`torchpose.model.motion.motion_params`; ``None`` = no motion model).
        variant: ``single_frame`` (frames independent, batched), ``mode_parent`` (thesis Algorithm 1) or
            ``sample_marginal`` (Algorithm 2); the temporal variants run the tree frame by frame in order, the
            potentials and candidates stay batched over the chunk.
    """

    def __init__(self, body: Body, appearance: AppearanceModel, image_size: tuple[int, int], cfg: Any,
                 device: torch.device | str = "cpu", motion: Any = None, variant: str = "single_frame"):
        check_detect_config(cfg)
        self.cfg, self.device = cfg, torch.device(device)
        self.appearance = appearance.to(device=self.device)
        self.image_size = tuple(int(v) for v in image_size)
        self.units = str(cfg.units)
        self.k = float(cfg.k)
        self.params = general_params(cfg)
        self.factors = [float(s) for s in cfg.get("scale_factors", [1.0])]
        self.scale_prior = float(cfg.get("scale_prior", 0.0))
        below = cfg.get("scale_search_below", None)
        # gated search: the other factors only in frames whose evidence at factor 1.0 is below this
        self.search_below = None if below is None or len(self.factors) == 1 else float(below)
        # the learned size: what potentials() gives by default and where the gated search looks first
        self.base = self.factors.index(1.0) if 1.0 in self.factors else 0
        self.bodies = [body if f == 1.0 else _scaled_body(body, f) for f in self.factors]
        # one filter bank (kernels and FFT spectra) per factor, built on first use: with the gated search a clip
        # that the learned size fits never builds the other factors' banks (time and memory)
        self.filters = _Lazy(lambda b: PartFilters(
            b, self.image_size, num_orient=int(cfg.num_orient), flank_weight=str(cfg.flank_weight),
            k=(self.k if self.units == "thesis" else 1.0), spread=str(cfg.get("spread", "variance")),
            binarize=cfg.binarize, device=self.device, stride=int(cfg.get("stride", 1))), self.bodies)
        self.filters[self.base]  # noqa: B018 - the learned size's bank now (every frame uses it)
        from torchpose.model.motion import motion_params
        from torchpose.temporal.priors import check_variant

        self.variant = check_variant(str(variant))
        self.motion = motion_params(motion)
        self.motion_floor = float(cfg.get("motion_floor", 0.0))
        thr = torch.tensor([float(cfg.thresholds[t]) for t in PART_TYPES], device=self.device)
        self.log_thresholds = thr if self.units == "thesis" else -thr / self.k

    # -- pieces, each usable on its own --------------------------------------------------------------------
    def probability_maps(self, frames: Tensor, foreground: Tensor | None = None) -> Tensor:
        """``(T, 6, H, W)`` part-type probabilities, times the foreground probability ``(T, H, W)`` if given."""
        prob = part_probability_maps(frames, self.appearance)
        if foreground is not None and str(self.cfg.get("fuse_foreground", "multiply")) == "multiply":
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

    def __call__(self, frames: Tensor, foreground: Tensor | None = None, generator: torch.Generator | None = None,
                 keep_potentials: bool = False, state: "TemporalState | None" = None) -> Detection:
        """Detect the person in ``frames`` ``(T, 3, H, W)`` float in [0, 1] (on the detector's device).

        ``state``: the temporal variant's carry from the previous chunk (:attr:`Detection.state`); ``None``
        starts a new sequence (its first frame is detected by the single-frame structure).
        """
        if tuple(frames.shape[-2:]) != self.image_size:
            raise ValueError(f"Detector built for {self.image_size} frames, got {tuple(frames.shape[-2:])}")
        prob = self.probability_maps(frames, foreground)
        gated = self.search_below is not None
        # gated: only the base factor's potentials for every frame; the others per frame, where needed
        preps = [self.prepare(prob, i, generator, keep_potentials) if (not gated or i == self.base) else None
                 for i in range(len(self.factors))]
        # One seed per chunk; each frame's (and scale's) samples get a generator of their own from it, so the
        # single-frame and the temporal variants (frame by frame) draw the same numbers for the same frame:
        # without a motion model they give identical tracks, and a difference is the motion prior's.
        seed = None if generator is None else int(torch.randint(0, 2 ** 62, (1,), generator=generator,
                                                                device=generator.device))
        if self.variant == "single_frame":
            T = frames.shape[0]
            if gated:
                b = self.base
                best = self.infer(preps[b], b, slice(None), _frame_generators(seed, b, range(T), generator))
                rows = (best.evidence < self.search_below).nonzero().squeeze(1)
                if rows.numel():
                    sub, idx, low = _rows_of(best, rows), rows.tolist(), prob[rows]
                    for i in range(len(self.factors)):
                        if i != b:
                            prep = self.prepare(low, i, generator)
                            sub = _pick(sub, self.infer(prep, i, slice(None), _frame_generators(seed, i, idx, generator)),
                                        self.scale_prior)
                    best = _set_rows(best, rows, sub)
                return best
            best = None
            for i, prep in enumerate(preps):
                det = self.infer(prep, i, slice(None), _frame_generators(seed, i, range(T), generator))
                best = det if best is None else _pick(best, det, self.scale_prior)
            return best
        return self._sequential(preps, generator, state, seed, prob)

    # -- stage pieces --------------------------------------------------------------------------------------
    def prepare(self, prob: Tensor, i: int, generator=None, keep_potentials: bool = False) -> "Prepared":
        """Potentials -> candidates -> the tree's unary and pairwise terms for scale factor ``i``, batched over
        the frames of ``prob`` (``detect.frame_chunk`` frames of potentials at a time)."""
        cfg, body = self.cfg, self.bodies[i]
        T = prob.shape[0]
        step = max(1, int(cfg.get("frame_chunk", 4)))
        cands_parts, pots = [], []
        for t0 in range(0, T, step):  # bounds the (t, 6, O, H, W) potentials
            pot = self.potentials(prob[t0:t0 + step], i)
            cands_parts.append(candidates_from_potentials(pot, self.filters[i].angles, body, self.log_thresholds,
                                                          int(cfg.max_candidates), generator,
                                                          stride=self.filters[i].stride))
            if keep_potentials:
                pots.append(pot)
        from torchpose.ops.candidates import cat_candidates

        cands = {t: cat_candidates([c[t] for c in cands_parts]) for t in PART_TYPES}
        tree = body.trees["single"]
        rects = {p: cands[part_type(PARTS[p])].rects for p in tree.nodes}
        unary = {p: detect_unary(cands[part_type(PARTS[p])], self.k, self.units) for p in tree.nodes}
        pairwise = general_pairwise(body, rects, self.params, tree)
        return Prepared(cands, rects, unary, pairwise, torch.cat(pots) if keep_potentials else None)

    def infer(self, prep: "Prepared", i: int, rows: slice, generator=None,
              extra_unary: dict[int, Tensor] | None = None) -> Detection:
        """Root posterior (mixture), samples and modes of the frames ``rows`` of ``prep`` (scale factor ``i``)."""
        cfg, body = self.cfg, self.bodies[i]
        tree = body.trees["single"]
        rects = {p: r[rows] for p, r in prep.rects.items()}
        unary = {p: u[rows] for p, u in prep.unary.items()}
        pairwise = {p: w[rows] for p, w in prep.pairwise.items()}
        cands = {t: c[rows] for t, c in prep.candidates.items()}
        mixture = [{_UL, _HEAD}, {_UL, _HEAD, _UA}] if bool(cfg.get("mixture", True)) else None
        samples, root, _ = sample_posterior(tree, unary, pairwise, int(cfg.num_samples), mixture=mixture,
                                            extra_unary=extra_unary, generator=generator)
        bw = float(cfg.get("bandwidth", 1.0))
        if str(cfg.get("bandwidth_unit", "torso")) == "torso":  # thesis 5.3: the torso length, every part
            bandwidth: Any = bw * float(body.length[_TORSO])
        else:  # each part's own length: limbs sharing a joint (two thighs at the hip) stay apart
            bandwidth = {p: bw * float(body.length[p]) for p in tree.nodes}
        track = modes_from_samples(
            tree, samples, rects, bandwidth,
            {"arm": float(cfg.second_mode.arm), "leg": float(cfg.second_mode.leg)},
            pool=bool(cfg.get("temporal_smoothing", False)) and self.variant == "single_frame",
            first_mode_fraction=float(cfg.first_mode),
        )
        raw = {p: cands[part_type(PARTS[p])].logscore for p in tree.nodes}
        evidence = _sample_evidence(tree, samples, raw)
        T = samples.shape[0]
        pots = None if prep.potentials is None else prep.potentials[rows]
        return Detection(track, samples, cands, unary, root, torch.full((T,), self.factors[i], device=samples.device),
                         pots, evidence)

    def _sequential(self, preps: list["Prepared | None"], generator, state: "TemporalState | None",
                    seed: int | None = None, prob: Tensor | None = None) -> Detection:
        """mode_parent / sample_marginal: frames in order, each frame's tree given the previous frame's modes
        (Algorithm 1) or samples (Algorithm 2) as a motion prior (``extra_unary``). A ``None`` entry of
        ``preps`` (gated scale search) is prepared from ``prob`` for a frame only when the base factor's
        evidence there is below ``detect.scale_search_below``."""
        from torchpose.temporal.priors import mode_parent_prior, sample_marginal_prior

        tree = self.bodies[0].trees["single"]
        gated = self.search_below is not None
        order = [self.base] + [i for i in range(len(preps)) if i != self.base] if gated else range(len(preps))
        T = preps[self.base if gated else 0].unary[_TORSO].shape[0]
        dets = []
        for t in range(T):
            best = None
            for i in order:
                prep, r = preps[i], slice(t, t + 1)
                if prep is None:
                    if float(best.evidence[0]) >= self.search_below:
                        break  # the base factor is good enough here (base first in order)
                    prep, r = self.prepare(prob[t:t + 1], i, generator), slice(0, 1)
                extra = None
                if state is not None and self.motion.model != "none":
                    cand = {p: v[r] for p, v in prep.rects.items()}
                    prev = _predicted(state) if self.motion.predict == "torso_velocity" else state
                    if self.variant == "mode_parent":
                        extra = mode_parent_prior(prev.modes, cand, self.motion, tree)
                    else:
                        extra = sample_marginal_prior(prev.sample_rects, prev.sample_present, prev.sample_logw,
                                                      cand, self.motion, tree)
                    extra = {p: _floored(v, self.motion_floor) for p, v in extra.items()}
                det = self.infer(prep, i, r, _frame_generators(seed, i, [t], generator), extra)
                best = det if best is None else _pick(best, det, self.scale_prior)
            dets.append(best)
            new = _state_of(best, tree) if bool(best.track.present[0, _TORSO]) else None
            if new is not None and state is not None:
                new.velocity = new.modes.rects.center[:, _TORSO] - state.modes.rects.center[:, _TORSO]
            state = new
        out = _cat_detections(dets)
        out.state = state
        return out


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


def _frame_generators(seed: int | None, scale: int, frames, generator) -> list[torch.Generator] | None:
    """One ``torch.Generator`` per frame of ``frames`` (indices within the chunk) for scale factor ``scale``,
    seeded from the chunk's ``seed``; ``None`` (the global generator) without one."""
    if seed is None:
        return None
    out = []
    for t in frames:
        g = torch.Generator(device=generator.device)
        g.manual_seed((seed + 7919 * int(scale) + int(t)) % 2 ** 63)
        out.append(g)
    return out


def _predicted(state: TemporalState) -> TemporalState:
    """The previous frame's modes and samples moved by its torso velocity (constant-velocity prediction of
    the whole body; ``motion.predict=torso_velocity``); unchanged when the velocity is unknown (the frame
    before had no torso)."""
    if state.velocity is None:
        return state
    v = state.velocity  # (1, 2)
    m = state.modes
    modes = Track(Rects(m.rects.center + v[:, None], m.rects.angle, m.rects.length, m.rects.width),
                  m.score, m.present, m.index)
    rects = {n: Rects(r.center + v[:, None], r.angle, r.length, r.width) for n, r in state.sample_rects.items()}
    return TemporalState(modes, rects, state.sample_present, state.sample_logw, state.velocity)


def _floored(prior: Tensor, floor: float) -> Tensor:
    """A motion log-prior ``(B, K)`` made robust: shifted so each row's best candidate has 0 (the posterior is
    unchanged by a per-row constant) and clamped below at ``log(floor)``, so a limb that the previous frame
    missed, or that moved faster than the motion model expects, can still be found on image evidence alone
    (with the thesis's rules a limb lost once is suppressed in every later frame). ``floor = 0``: unchanged."""
    prior = torch.nan_to_num(prior, nan=0.0, neginf=-1e4)
    if floor <= 0:
        return prior
    top = prior.amax(dim=1, keepdim=True)
    return (prior - top).clamp_min(math.log(floor))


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
    """The track, scale and evidence of the frames ``rows`` of ``det`` (what :func:`_pick` merges); the
    per-candidate fields stay ``det``'s (whole chunk)."""
    return Detection(det.track[rows], det.samples, det.candidates, det.unary, det.root, det.scale[rows], det.potentials,
                     det.evidence[rows])


def _set_rows(det: Detection, rows: Tensor, sub: Detection) -> Detection:
    """``det`` with the track, scale and evidence of the frames ``rows`` replaced by ``sub``'s."""
    t, u = det.track, sub.track

    def put(a, b):
        a = a.clone()
        a[rows] = b
        return a

    rects = Rects(put(t.rects.center, u.rects.center), put(t.rects.angle, u.rects.angle),
                  put(t.rects.length, u.rects.length), put(t.rects.width, u.rects.width))
    track = Track(rects, put(t.score, u.score), put(t.present, u.present), t.index)
    return Detection(track, det.samples, det.candidates, det.unary, det.root, put(det.scale, sub.scale),
                     det.potentials, put(det.evidence, sub.evidence), det.state)


def _pick(a: Detection, b: Detection, scale_prior: float = 0.0) -> Detection:
    """Per frame, the detection with the higher evidence, less ``scale_prior * |ln factor|`` (a prior for the
    learned scale; ``detect.scale_prior``). Candidates and samples of different scales have different shapes,
    so only the track, scale and evidence are merged per frame; samples, candidates, unary, root and potentials
    are those of the detection that wins most frames."""
    win = b.evidence - scale_prior * b.scale.log().abs() > a.evidence - scale_prior * a.scale.log().abs()  # (T,)
    ta, tb = a.track, b.track
    w2 = win[:, None]
    rects = Rects(torch.where(w2[..., None], tb.rects.center, ta.rects.center), torch.where(w2, tb.rects.angle, ta.rects.angle),
                  torch.where(w2, tb.rects.length, ta.rects.length), torch.where(w2, tb.rects.width, ta.rects.width))
    track = Track(rects, torch.where(w2, tb.score, ta.score), torch.where(w2, tb.present, ta.present), ta.index)
    major = b if int(win.sum()) * 2 > win.numel() else a
    return Detection(track, major.samples, major.candidates, major.unary, major.root,
                     torch.where(win, b.scale, a.scale), major.potentials, torch.maximum(a.evidence, b.evidence))
