"""Stage 1, model building (thesis chapter 4): find a lateral walking pose, pick the best frame, learn the
appearance of each part.

Pipeline, every step batched over the frames of a chunk and over orientations::

    frames (T,3,H,W) --oriented_edges--> Edges (T,H,W) [weighted by the foreground probability]
      --ChamferMatcher--> costs (T,6,H,W) + best orientation --extract_candidates--> Candidates per part type
      --stylised_pairwise + sample_posterior--> 2000 samples (T,S,8) --best_sample--> pose per frame
      --frame_score--> the best frame (and person height) --fit_appearance--> AppearanceModel

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    H. G. Barrow et al. Parametric correspondence and chamfer matching. IJCAI 1977.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import torch
import torch.nn.functional as F
from torch import Tensor

from .appearance import AppearanceModel, fit_appearance, frame_score
from .body import PART_CLASS, PART_TYPES, PARTS, Body, part_type
from .candidates import expand_directions, extract_candidates
from .chamfer import ChamferMatcher
from .templates import orientations
from .edges import oriented_edges
from .errors import ConfigError, NotFoundError
from .foreground import Background, background_model, foreground_weight, local_foreground, neighbour_homographies
from .inference import best_sample, sample_posterior
from .potentials import StylisedParams, stylised_pairwise, stylised_sibling
from .types import Candidates, Pose, Rects, Track

log = logging.getLogger(__name__)

#: index in PARTS of the first part of each part type (sizes are per type)
TYPE_PART = {t: PARTS.index(t if t in ("torso", "head") else f"{t}_1") for t in PART_TYPES}


@dataclass(frozen=True)
class StylisedDetection:
    """The best stylised pose of each frame of a chunk (processing pixels).

    Attributes:
        track: :class:`Track` ``(T, 10)``; parts of the stylised tree present where a pose was found.
        found: ``(T,)`` bool, a pose satisfying the strict constraints exists.
        loglik: ``(T,)`` summed image log-likelihood of the chosen sample (``-inf`` where not found).
        candidates: ``{part_type: Candidates (T, K)}`` (both directions) for experiments and figures.
        cost: ``(T, 6, H, W)`` best chamfer cost per part type (lower is better).
        chamfer: ``(T,)`` mean chamfer distance (pixels) of the chosen pose's parts (``inf`` where not found).
    """

    track: Track
    found: Tensor
    loglik: Tensor
    candidates: dict[str, Candidates] = field(default_factory=dict)
    cost: Tensor | None = None
    chamfer: Tensor | None = None


def stylised_params(cfg: Any) -> StylisedParams:
    c = cfg.get("constraints", {}) or {}
    deg = lambda k, d: math.radians(float(c.get(k, d)))
    return StylisedParams(
        joint_tol=float(c.get("joint_tol", 0.25)), torso_tol=deg("torso_tol", 20), head_tol=deg("head_tol", 30),
        elbow_tol=deg("elbow_tol", 30), upper_leg_max=deg("upper_leg_max", 60), lower_leg_max=deg("lower_leg_max", 75),
        same_side_tol=deg("same_side_tol", 15), knee_sep=float(c.get("knee_sep", 0.25)), ankle_sep=float(c.get("ankle_sep", 0.5)),
        side_margin=deg("side_margin", 0),
    )


def stylised_orientations(params: StylisedParams, angles: Tensor) -> Tensor:
    """``(6, O)`` bool: the template orientations ``angles`` (a half turn) at which each part type (PART_TYPES
    order) can be in a stylised pose at all, from its absolute hard constraints: the torso within ``torso_tol`` of
    vertical, the head within ``torso_tol + head_tol`` (its axis is within ``head_tol`` of the torso's), the upper
    and lower legs within ``upper_leg_max`` / ``lower_leg_max`` of straight down; the arms at every orientation.
    A candidate at another orientation fails a hard constraint of every pose, so not matching it there changes no
    pose's score (only which candidates fill the ``max_candidates`` slots)."""
    a = torch.remainder(torch.as_tensor(angles, dtype=torch.float64), math.pi)
    dev = (a - math.pi / 2).abs()  # from vertical, of the downward direction of the undirected template
    eps = 1e-6
    lim = {"torso": params.torso_tol, "head": params.torso_tol + params.head_tol if params.head_oriented else math.inf,
           "upper_arm": math.inf, "lower_arm": math.inf, "upper_leg": params.upper_leg_max,
           "lower_leg": params.lower_leg_max}
    return torch.stack([dev <= lim[t] + eps for t in PART_TYPES])


#: ``build.scale_by`` values: how the (frame, person height) is chosen among the found stylised poses.
SCALE_BY = ("frame_score", "chamfer", "consensus", "rank_sum")


def check_build_config(cfg: Any) -> None:
    """Raise :class:`ConfigError` naming the first out-of-range value of the ``build`` config."""
    def need(cond, what):
        if not cond:
            raise ConfigError(f"build.{what}")
    need(float(cfg.k) > 0, f"k must be > 0, got {cfg.k}")
    need(int(cfg.num_samples) >= 1, f"num_samples must be >= 1, got {cfg.num_samples}")
    need(int(cfg.chamfer.max_candidates) >= 1, f"chamfer.max_candidates must be >= 1, got {cfg.chamfer.max_candidates}")
    need(int(cfg.chamfer.num_orient) >= 2, f"chamfer.num_orient must be >= 2, got {cfg.chamfer.num_orient}")
    st = cfg.chamfer.get("stride", 1)
    need(isinstance(st, int) and not isinstance(st, bool) and st >= 1, f"chamfer.stride must be an integer >= 1, got {st}")
    rf = cfg.chamfer.get("refine_frames", 0)
    need(isinstance(rf, int) and not isinstance(rf, bool) and rf >= 0, f"chamfer.refine_frames must be an integer >= 0, got {rf}")
    need(float(cfg.edges.threshold) >= 0, f"edges.threshold must be >= 0, got {cfg.edges.threshold}")
    for k, v in cfg.chamfer.thresholds.items():
        need(float(v) > 0, f"chamfer.thresholds.{k} must be > 0 (pixels), got {v}")
    need(len(cfg.scale_factors) >= 1 and all(float(s) > 0 for s in cfg.scale_factors), "scale_factors must be positive numbers")
    need(cfg.frame_stride is None or int(cfg.frame_stride) >= 1, f"frame_stride must be >= 1 or null, got {cfg.frame_stride}")
    need(int(cfg.max_frames) >= 1, f"max_frames must be >= 1, got {cfg.max_frames}")
    need(str(cfg.get("scale_by", "frame_score")) in SCALE_BY,
         f"scale_by must be {', '.join(SCALE_BY[:-1])} or {SCALE_BY[-1]}, got {cfg.get('scale_by')}")
    need(str(cfg.score_normalised) in ("True", "False", "part_mean"),
         f"score_normalised must be true, false or part_mean, got {cfg.score_normalised}")


class StylisedDetector:
    """Finds the stylised pose on chunks of frames of one size, for one or more bodies (person heights).

    Edges and orientation-selected distance transforms do not depend on the part sizes, so they are
    computed once per chunk; the rectangle templates of every body are one filter bank (built once), so
    the automatic scale search costs one batched correlation, not one pass per height.

    Args:
        bodies: part sizes (processing pixels), one :class:`Body` per person height tried.
        image_size: ``(H, W)`` of the frames.
        cfg: the ``build`` config.
        device: where templates and spectra live.
        stride: the chamfer costs' stride; None = ``cfg.chamfer.stride``.
    """

    def __init__(self, bodies: Body | list[Body], image_size: tuple[int, int] | None, cfg: Any,
                 device: torch.device | str = "cpu", stride: int | None = None):
        self.bodies = [bodies] if isinstance(bodies, Body) else list(bodies)
        self.cfg, self.device = cfg, torch.device(device)
        self.stride = int(cfg.chamfer.get("stride", 1)) if stride is None else int(stride)
        self.lengths = torch.stack([b.length[TYPE_PART[t]] for b in self.bodies for t in PART_TYPES])
        self.widths = torch.stack([b.width[TYPE_PART[t]] for b in self.bodies for t in PART_TYPES])
        self.num_types = len(PART_TYPES)
        self.params = stylised_params(cfg)
        self.matcher = None
        if image_size is not None:
            self._make_matcher(tuple(image_size))

    def _make_matcher(self, image_size: tuple[int, int]) -> None:
        ch = self.cfg.chamfer
        active = None
        if bool(ch.get("prune_orientations", True)):
            angles = orientations(int(ch.num_orient), half_turn=True)
            active = stylised_orientations(self.params, angles).repeat(len(self.bodies), 1)
        self.matcher = ChamferMatcher(
            self.lengths, self.widths, image_size, num_orient=int(ch.num_orient), tolerance_bins=int(ch.tolerance_bins),
            max_distance=float(ch.max_distance), short_sides=bool(ch.short_sides), device=self.device, active=active,
            stride=self.stride,
        )

    def __call__(self, frames: Tensor, weight: Tensor | None = None, generator: torch.Generator | None = None,
                 keep_cost: bool = False) -> list[StylisedDetection]:
        """``frames`` ``(T, 3, H, W)`` float in [0, 1] (on the detector's device); ``weight`` ``(T, H, W)``.

        Returns one :class:`StylisedDetection` per body.
        """
        if self.matcher is None or self.matcher.image_size != tuple(frames.shape[-2:]):
            self._make_matcher(tuple(frames.shape[-2:]))
        e = self.cfg.edges
        edges = oriented_edges(frames, sigma=float(e.sigma), elongation=float(e.elongation), threshold=float(e.threshold),
                               num_bins=int(e.num_bins), weight=weight)
        per_o = bool(self.cfg.chamfer.get("per_orientation", True))
        T = frames.shape[0]
        step = max(1, int(self.cfg.chamfer.get("frame_chunk", 4))) if per_o else T
        cands_all: list[list[dict[str, Candidates]]] = [[] for _ in self.bodies]
        costs = [[] for _ in self.bodies]
        for t0 in range(0, T, step):
            per_body, best = self.candidates(edges[t0:t0 + step], generator, keep_cost)
            for bi in range(len(self.bodies)):
                cands_all[bi].append(per_body[bi])
                if keep_cost:
                    costs[bi].append(best[:, bi * self.num_types:(bi + 1) * self.num_types])
        out = []
        for bi, body in enumerate(self.bodies):
            cands = {t: _cat_candidates([c[t] for c in cands_all[bi]]) for t in PART_TYPES}
            cost = torch.cat(costs[bi]) if keep_cost else None
            out.append(self._detect(frames, body, cands, self.widths[bi * self.num_types:(bi + 1) * self.num_types],
                                    generator, cost))
        return out

    def candidates(self, edges, generator=None, keep_cost: bool = False):
        """Chamfer candidates of every body on :class:`~torchpose.edges.Edges` ``(t, H, W)``: every orientation
        (``chamfer.per_orientation``, :meth:`_sparse`) or the best orientation per pixel (the thesis's step 3).

        Returns ``([{part_type: Candidates}] per body, best cost over orientations (t, B*6, H, W) or None)``."""
        if self.matcher is None or self.matcher.image_size != tuple(edges.bins.shape[-2:]):
            self._make_matcher(tuple(edges.bins.shape[-2:]))
        if bool(self.cfg.chamfer.get("per_orientation", True)):
            return self._sparse(edges, generator, keep_cost)
        res = self.matcher(edges, reduce=True)  # cost (t, B*6, H, W)
        n = self.num_types
        out = [self._candidates(res.cost[:, bi * n:(bi + 1) * n], res.angle[:, bi * n:(bi + 1) * n],
                                self.lengths[bi * n:(bi + 1) * n], self.widths[bi * n:(bi + 1) * n], generator)
               for bi in range(len(self.bodies))]
        return out, (res.cost if keep_cost else None)

    def _sparse(self, edges, generator, keep_cost: bool = False):
        """Candidates of every body from the chamfer costs of every orientation: non-maximum suppression in
        position within each orientation, so a part whose best orientation at its centre belongs to a neighbouring
        structure is still found at its own. The costs come one orientation at a time
        (:meth:`~torchpose.chamfer.ChamferMatcher.orientation_costs`), so the ``(t, B*6, O, H, W)`` array is never
        built; each body is sampled as :func:`sparse_candidates` on it alone would be.

        Returns ``([{part_type: Candidates}] per body, best cost over orientations (t, B*6, H, W) or None)``."""
        cfg = self.cfg
        k = float(cfg.k)
        B, n = len(self.bodies), self.num_types
        thr = torch.tensor([float(cfg.chamfer.thresholds[PART_CLASS[t]]) for t in PART_TYPES], device=edges.bins.device)
        thr = (-thr / k).repeat(B)  # score units
        found, best = [], None
        for o, idx, cost in self.matcher.orientation_costs(edges):  # cost (t, n_o, H, W)
            ti, pl, _, yi, xi, s = find_peaks(cost[:, :, None], thr[idx.to(thr.device)], scale=-1.0 / k)
            found.append((ti, idx.to(pl.device)[pl], torch.full_like(pl, o), yi, xi, s))
            if keep_cost:
                if best is None:
                    best = cost.new_full((cost.shape[0], B * n) + cost.shape[-2:], math.inf)
                best[:, idx] = torch.minimum(best[:, idx], cost)
        if found:
            peaks = tuple(torch.cat(v) for v in zip(*found))
        else:
            z = torch.zeros(0, dtype=torch.long, device=thr.device)
            peaks = (z, z, z, z, z, torch.zeros(0, device=thr.device))
        shape = (edges.bins.shape[0], int(self.matcher.angles.shape[0]), *self.matcher.out_size)
        out = _sample_blocks(peaks, B, shape, self.matcher.angles, self.lengths, self.widths,
                             int(cfg.chamfer.max_candidates), generator, peaks[-1].dtype, self.matcher.stride)
        return out, best

    def _candidates(self, cost, angle, lengths, widths, generator) -> dict[str, Candidates]:
        """Candidates per part type from best-orientation costs ``(t, 6, H, W)`` (``angle`` ``(t, 6, H, W)``; the
        thesis's step 3, ``chamfer.per_orientation=false``; the per-orientation search is :meth:`_sparse`)."""
        cfg = self.cfg
        k = float(cfg.k)
        thr = torch.tensor([float(cfg.chamfer.thresholds[PART_CLASS[t]]) for t in PART_TYPES], device=cost.device)
        N = int(cfg.chamfer.max_candidates)
        out = {}
        for n, t in enumerate(PART_TYPES):
            c = extract_candidates(-cost[:, n] / k, angle[:, n], lengths[n], widths[n], threshold=float(-thr[n] / k),
                                   max_candidates=N, sample=True, generator=generator)
            st = self.matcher.stride
            if st != 1:  # costs at every st-th pixel: centres back in image pixels
                c = Candidates(Rects(c.rects.center * st, c.rects.angle, c.rects.length, c.rects.width), c.logscore,
                               c.valid)
            out[t] = expand_directions(c)
        return out

    def _detect(self, frames, body, cands, widths, generator, cost) -> StylisedDetection:
        cfg = self.cfg
        tree = body.trees["stylised"]
        node_rects = {p: cands[part_type(PARTS[p])].rects for p in tree.nodes}
        # eq. 4.2.1: P(I | x) = exp(-cost / k) / sum exp(-cost / k), over each frame's candidates
        unary = {p: torch.log_softmax(cands[part_type(PARTS[p])].logscore, dim=1) for p in tree.nodes}
        unary = {p: torch.nan_to_num(u, nan=-math.inf, neginf=-math.inf) for p, u in unary.items()}
        pairwise = stylised_pairwise(body, node_rects, self.params, tree)
        sibling = stylised_sibling(body, node_rects, self.params)
        sibling = self._add_leg_order(node_rects, sibling)
        if cfg.get("leg_colour_similarity", False):
            sibling = self._add_colour_similarity(frames, node_rects, sibling, float(widths[PART_TYPES.index("upper_leg")]))
        samples, root, _ = sample_posterior(tree, unary, pairwise, int(cfg.num_samples),
                                            sibling_pairwise=sibling, generator=generator)
        # a stylised pose has every part: samples missing one (nothing survived the leg coupling) never win
        idx, score = best_sample(tree, samples, unary, absent_score=-math.inf)
        found = torch.isfinite(root.logp).any(dim=1) & torch.isfinite(score)
        track = self._to_track(tree, node_rects, unary, idx, found)
        loglik = torch.where(found, score, torch.full_like(score, -math.inf))
        k = float(cfg.k)
        raw = torch.stack([cands[part_type(PARTS[p])].logscore.gather(1, idx[:, i:i + 1].clamp(min=0)).squeeze(1)
                           for i, p in enumerate(tree.nodes)], 1)  # (T, nodes) = -cost / k
        chamfer = torch.where(found, -raw.mean(1) * k, torch.full_like(score, math.inf))
        return StylisedDetection(track, found, loglik, cands, cost, chamfer)

    @staticmethod
    def _to_track(tree, node_rects, unary, idx: Tensor, found: Tensor) -> Track:
        T = idx.shape[0]
        dev = idx.device
        centre = torch.zeros(T, 10, 2, device=dev)
        angle, length, width, score = (torch.zeros(T, 10, device=dev) for _ in range(4))
        present = torch.zeros(T, 10, dtype=torch.bool, device=dev)
        for i, p in enumerate(tree.nodes):
            j = idx[:, i].clamp(min=0)
            r = node_rects[p]
            g = lambda x: x.gather(1, j[:, None]).squeeze(1)
            centre[:, p] = r.center.gather(1, j[:, None, None].expand(-1, 1, 2)).squeeze(1)
            angle[:, p], length[:, p], width[:, p] = g(r.angle), g(r.length), g(r.width)
            score[:, p] = g(unary[p])
            present[:, p] = found & (idx[:, i] >= 0)
        score = torch.where(present, score, torch.zeros_like(score))
        return Track(Rects(centre, angle, length, width), score, present, torch.arange(T, device=dev))

    def _add_leg_order(self, node_rects, sibling):
        """The two upper legs are told apart by orientation (thesis 4.2, step 5): ``upper_leg_1`` points at
        least ``constraints.leg_order`` degrees further to the image left than ``upper_leg_2``. Relative, so a
        stride with both thighs behind the hip (both pointing the same way) still splits."""
        margin = math.radians(float(self.cfg.constraints.get("leg_order", 0.0)))
        if margin <= 0:
            return sibling
        a, b = PARTS.index("upper_leg_1"), PARTS.index("upper_leg_2")
        wrap = lambda x: torch.remainder(x, 2 * math.pi)  # downward legs: (0, pi), no wrap-around issue
        diff = wrap(node_rects[a].angle)[:, None, :] - wrap(node_rects[b].angle)[:, :, None]  # (T, Kb, Ka)
        term = torch.where(diff >= margin, 0.0, -math.inf).to(diff)
        sibling = dict(sibling)
        sibling[(a, b)] = sibling[(a, b)] + term if (a, b) in sibling else term
        return sibling

    def _add_colour_similarity(self, frames, node_rects, sibling, leg_width: float):
        """Ramanan et al.'s leg constraint: the two legs' mean colours (a box around each centre) are similar."""
        a, b = PARTS.index("upper_leg_1"), PARTS.index("upper_leg_2")
        w = max(3, int(leg_width) | 1)
        mean = F.avg_pool2d(frames, w, stride=1, padding=w // 2, count_include_pad=False)  # (T,3,H,W)
        def colours(r: Rects):
            T, K = r.shape
            xy = r.center.round().long()
            xy[..., 0].clamp_(0, frames.shape[-1] - 1)
            xy[..., 1].clamp_(0, frames.shape[-2] - 1)
            flat = mean.flatten(2)  # (T,3,HW)
            lin = xy[..., 1] * frames.shape[-1] + xy[..., 0]
            return flat.gather(2, lin[:, None, :].expand(-1, 3, -1)).transpose(1, 2)  # (T,K,3)
        ca, cb = colours(node_rects[a]), colours(node_rects[b])
        d = torch.cdist(cb, ca)  # (T, Kb, Ka)
        term = torch.where(d <= float(self.cfg.leg_colour_max_distance), 0.0, -math.inf).to(d)
        key = (a, b)
        sibling = dict(sibling)
        sibling[key] = sibling[key] + term if key in sibling else term
        return sibling


def sparse_candidates(score: Tensor, angles: Tensor, threshold: Tensor, lengths: Tensor, widths: Tensor,
                      max_candidates: int, generator: torch.Generator | None = None,
                      scale: float = 1.0, blocks: int = 1,
                      stride: int = 1) -> dict[str, Candidates] | list[dict[str, Candidates]]:
    """Candidates of every part type and orientation from scores ``scale * score`` ``(t, P, O, H, W)`` (higher
    is better; ``threshold`` ``(P,)`` is in the same units as ``scale * score``).

    A candidate is a local maximum in position (3x3, ties broken in raster order as
    :func:`~torchpose.candidates.local_maxima`) within its orientation's map whose score passes the part's
    ``threshold``; at most ``max_candidates`` per frame and part are drawn with replacement from
    ``exp(score)`` (duplicates removed) as :func:`~torchpose.candidates.extract_candidates` does. Only the
    pixels that pass the threshold (a few percent) are visited, so the cost grows with the number of
    plausible placements, not with ``P x O x H x W``.

    ``scale`` (non-zero) lets a caller pass costs as they are (``score = cost``, ``scale = -1 / k``) instead of a
    negated copy of the whole array: only the visited pixels are scaled. ``blocks``: ``P = blocks x 6`` (e.g. the
    part types of several person heights, one contiguous array): the peak search is one pass, and each block is
    sampled as a separate call on it would be (same random stream), giving one dict per block. ``stride``: the
    scores are sampled every ``stride`` pixels (``score[..., y, x]`` is at image pixel ``(stride x, stride y)``),
    so the candidates' centres are in image pixels.

    Returns:
        ``{part_type: Candidates (t, K)}`` with both directions of every rectangle (``K`` = twice the count), or a
        list of ``blocks`` such dicts when ``blocks > 1``.
    """
    t, P, O, H, W = score.shape
    n = len(PART_TYPES)
    if int(blocks) < 1 or P != int(blocks) * n:
        raise ValueError(f"sparse_candidates: score must have blocks x {n} = {int(blocks) * n} parts, got {P}")
    out = _sample_blocks(find_peaks(score, threshold, scale), int(blocks), (t, O, H, W), angles, lengths, widths,
                         max_candidates, generator, score.dtype, stride)
    return out if blocks > 1 else out[0]


def _sample_blocks(peaks, blocks: int, shape, angles, lengths, widths, max_candidates, generator,
                   dtype, stride: int = 1) -> list[dict[str, Candidates]]:
    """:func:`find_peaks`'s ``(frame, part, orientation, y, x, score)`` over ``blocks x 6`` parts -> one dict of
    sampled candidates per block, each sampled as a call on that block alone would be (same random stream).
    ``shape`` = ``(t, O, H, W)``; ``lengths``, ``widths`` ``(blocks x 6,)``."""
    ti, pi, oi, yi, xi, s = peaks
    t, O, H, W = shape
    n = len(PART_TYPES)
    out = []
    for bi in range(blocks):
        m = (pi // n) == bi if blocks > 1 else slice(None)
        out.append(_sample_peaks(ti[m], pi[m] - bi * n, oi[m], yi[m], xi[m], s[m], (t, n, O, H, W), angles,
                                 lengths[bi * n:(bi + 1) * n], widths[bi * n:(bi + 1) * n], max_candidates, generator,
                                 dtype, stride))
    return out


def find_peaks(score: Tensor, threshold: Tensor, scale: float = 1.0) -> tuple[Tensor, ...]:
    """The local maxima of :func:`sparse_candidates` in ``scale * score`` ``(t, P, O, H, W)`` that pass
    ``threshold`` ``(P,)``: ``(frame, part, orientation, y, x, scale * score)`` index and value tensors, in
    the flat order of ``score``.

    ``score`` may be a view with gaps between its rows and planes (e.g. the crop of a padded FFT output,
    :meth:`~torchpose.chamfer.ChamferMatcher.orientation_costs`): it is read in place, never copied; other
    layouts are made contiguous first."""
    t, P, O, H, W = score.shape
    scale = float(scale)
    if scale == 0 or not math.isfinite(scale):
        raise ValueError(f"find_peaks: scale must be finite and non-zero, got {scale}")
    # scale * v >= thr  <=>  v >= thr / scale (scale > 0), v <= thr / scale (scale < 0); s below is in score units
    thr_raw = threshold.to(score) / scale
    if score.numel() == 0:
        z = torch.zeros(0, dtype=torch.long, device=score.device)
        return z, z, z, z, z, score.new_zeros(0)
    st = _row_major_strides(score)
    if st is None:
        score = score.contiguous()
        st = _row_major_strides(score)
    span = 1 + sum((n - 1) * k for n, k in zip(score.shape, st))
    flat = score.as_strided((span,), (1,), score.storage_offset())  # the storage under score, gaps included
    # Rows first: only the image rows whose best value passes the threshold are compared pixel by pixel
    # (a row reduction reads the array once, 4x faster than the broadcast compare; on stage-2 potentials
    # about 1 row in 8 passes). Rows holding a NaN are kept, so they are treated as before.
    best = score.amax(-1) if scale > 0 else score.amin(-1)  # (t, P, O, H)
    row_thr = thr_raw.view(1, P, 1, 1)
    keep = (best >= row_thr) if scale > 0 else (best <= row_thr)
    r = (keep | best.isnan()).nonzero()  # (rows, 4), in flat order
    roff = (r * torch.tensor(st[:4], device=r.device)).sum(1)  # storage offset of each kept row (no integer matmul on CUDA)
    # the row offsets are multiples of st[3] (the outer strides are), so the kept rows are copied whole
    rows = score.as_strided(((span + st[3] - 1) // st[3], W), (st[3], 1), score.storage_offset())
    sel = rows.index_select(0, roff // st[3])  # (rows, W)
    rt = thr_raw[r[:, 1], None]
    ok = (sel >= rt) if scale > 0 else (sel <= rt)
    ri, xs = ok.nonzero(as_tuple=True)
    lin = roff[ri] + xs  # storage offsets, increasing in the flat order of score
    s = flat[lin] * scale
    yi = (lin % st[2]) // st[3]
    xi = lin % st[3]
    # The 8 neighbours in two rounds (left/right/up/down, then the diagonals), dropping the pixels that
    # fail after each round: most threshold-passing pixels lose to a horizontal or vertical neighbour, so
    # the diagonals are read for a fraction of them (same peaks; 1.4x faster on stage-1 costs).
    last = span - 1
    for offsets in (((0, -1), (0, 1), (-1, 0), (1, 0)), ((-1, -1), (-1, 1), (1, -1), (1, 1))):
        peak = torch.ones_like(s, dtype=torch.bool)
        for dy, dx in offsets:
            inside = ((yi + dy) >= 0) & ((yi + dy) < H) & ((xi + dx) >= 0) & ((xi + dx) < W)
            ns = flat[(lin + (dy * st[3] + dx)).clamp_(0, last)] * scale
            better = (s > ns) if (dy < 0 or (dy == 0 and dx < 0)) else (s >= ns)
            peak &= better | ~inside
        keep = peak.nonzero().squeeze(1)
        lin, s, yi, xi = lin[keep], s[keep], yi[keep], xi[keep]
    oi = (lin % st[1]) // st[2]
    pi = (lin % st[0]) // st[1]
    return lin // st[0], pi, oi, yi, xi, s


def _row_major_strides(x: Tensor) -> list[int] | None:
    """Strides of ``x`` ``(t, P, O, H, W)`` as a row-major layout with gaps, so that index ``i`` of a storage
    offset ``lin`` is ``(lin % st[i - 1]) // st[i]``: unit stride along ``W``, each non-singleton dim's stride a
    multiple of the next one's and at least its extent; singleton dims take the stride of the next dim out
    (index always 0; the outermost one a stride beyond the storage). None if ``x`` is not such a layout."""
    size, st = list(x.shape), list(x.stride())
    if size[-1] > 1 and st[-1] != 1:
        return None
    span = 1 + sum((n - 1) * k for n, k in zip(size, st))
    inner = [i for i in range(5) if size[i] > 1]
    for a, b in zip(inner, inner[1:]):
        if st[a] % st[b] or st[a] < size[b] * st[b]:
            return None
    out = [1] * 5
    for i in range(5):
        if size[i] > 1:
            out[i] = st[i]
        else:
            out[i] = out[i - 1] if i else span
    out[4] = 1
    return out


def _sample_peaks(ti, pi, oi, yi, xi, s, shape, angles, lengths, widths, max_candidates, generator,
                  dtype, stride: int = 1) -> dict[str, Candidates]:
    """The peaks of one block (frame ``ti``, part ``pi`` < 6, orientation, y, x, score ``s``, on a grid of
    ``stride`` pixels) -> sampled candidates, centres ``stride x (x, y)``."""
    t, P, O, H, W = shape
    device = s.device
    # pad the peaks of each (frame, part) group into one row, then sample rows as extract_candidates does
    g = ti * P + pi
    G = t * P
    order = torch.argsort(g, stable=True)
    g, ti, pi, oi, yi, xi, s = g[order], ti[order], pi[order], oi[order], yi[order], xi[order], s[order]
    counts = torch.bincount(g, minlength=G)
    M = max(int(counts.max()) if counts.numel() else 0, 1)
    start = torch.cumsum(counts, 0) - counts
    pos = torch.arange(g.numel(), device=device) - start[g]
    rows = torch.full((G, M), -math.inf, dtype=dtype, device=device)
    rows[g, pos] = s
    lin = torch.zeros((G, M), dtype=torch.long, device=device)
    lin[g, pos] = (oi * H + yi) * W + xi
    c = extract_candidates(rows[:, None, :], torch.zeros_like(rows)[:, None, :], 1.0, 1.0, max_candidates=max_candidates,
                           sample=True, generator=generator, radius=0, trim=False)
    K = c.shape[1]
    j = c.rects.center[..., 0].long().clamp(0, M - 1)  # position within the row
    li = lin.gather(1, j)
    o = li // (H * W)
    y = (li // W) % H
    x = li % W
    ang = angles.to(device=device, dtype=dtype)[o]
    valid = c.valid.reshape(t, P, K)
    out = {}
    z = torch.zeros((), dtype=dtype, device=device)
    for n, tname in enumerate(PART_TYPES):
        sl = slice(n, None, P)
        v = valid[:, n]
        centre = torch.stack([x[sl], y[sl]], -1).to(dtype)
        if stride != 1:
            centre = centre * stride
        centre = torch.where(v[..., None], centre, z)
        rects = Rects(centre, torch.where(v, ang[sl], z), torch.where(v, lengths[n].to(dtype), z),
                      torch.where(v, widths[n].to(dtype), z))
        kk = max(int(v.sum(1).max()) if v.numel() else 0, 1)
        cand = Candidates(rects[:, :kk], c.logscore[sl][:, :kk], v[:, :kk])
        out[tname] = expand_directions(cand)
    return out


@dataclass
class BuildResult:
    """The outcome of model building.

    Attributes:
        best_frame: input frame index of the chosen stylised pose.
        person_height: chosen person height in processing pixels.
        scale: input -> processing scale factor.
        pose: :class:`Pose` ``(10,)`` of the best frame, processing pixels.
        appearance: the learned :class:`AppearanceModel`.
        body: the :class:`Body` at the chosen height.
        frame_scores: ``[{"index", "person_height", "found", "misclassified", "fraction", "loglik"}]``.
        background: the clip's :class:`Background` (or None).
        detections: ``{person_height: (index (T,), StylisedDetection)}`` of the searched frames.
        local_foreground: the ``build.foreground`` config when stage 1 weighted its edges by
            :func:`local_weight` (a moving camera), else None; stage 2 then fuses the same foreground.
    """

    best_frame: int
    person_height: float
    scale: float
    pose: Pose
    appearance: AppearanceModel
    body: Body
    frame_scores: list[dict]
    background: Background | None = None
    detections: dict = field(default_factory=dict)
    local_foreground: Any = None


def to_float(frames_u8: Tensor, device) -> Tensor:
    return frames_u8.to(device=device, dtype=torch.float32).div_(255.0)


def search_indices(num_frames: int, cfg: Any) -> list[int]:
    stride = cfg.frame_stride or max(1, math.ceil(num_frames / int(cfg.max_frames)))
    return list(range(0, num_frames, int(stride)))


def clip_background(read: Callable[[list[int]], Tensor], num_searched: int, b: Any,
                    device: torch.device | str = "cpu") -> Background | None:
    """Model building's background model (``build.foreground``): the median of ``foreground.num_frames`` of the
    ``num_searched`` searched frames, spread evenly; None when the model is off or fewer than 3 frames are searched.

    ``read(positions)`` returns those searched frames ``(S, 3, H, W)`` uint8 (positions into the searched frames),
    so a caller that has not read them all reads only the sample."""
    if not b.foreground.enabled or num_searched < 3:
        return None
    pos = torch.linspace(0, num_searched - 1, min(num_searched, int(b.foreground.num_frames))).round().long().tolist()
    return background_model(to_float(read(pos), device), moving_threshold=float(b.foreground.moving_threshold),
                            align=bool(b.foreground.get("align", False)),
                            max_shift=float(b.foreground.get("max_shift", 0.1)))


def neighbour_indices(index: list[int], offsets: list[int], num_frames: int) -> list[list[int]]:
    """The neighbours ``t + o`` of each frame index ``t``; an offset that leaves the clip is mirrored (``t - o``),
    then clamped, so the frames at the clip's ends still get neighbours on one side."""
    out = []
    for t in index:
        row = []
        for o in offsets:
            j = t + o if 0 <= t + o < num_frames else t - o
            row.append(min(max(j, 0), num_frames - 1))
        out.append(row)
    return out


def local_weight(frames_u8: Tensor, index: list[int], lookup: Callable[[list[int]], dict[int, Tensor]],
                 num_frames: int, g: Any, device: torch.device | str = "cpu", cache: dict | None = None) -> Tensor:
    """``build.foreground.moving_camera=local``: the foreground probability ``(T, H, W)`` of the frames
    ``frames_u8`` (``(T, 3, H, W)`` uint8, video frames ``index``) against their own neighbours
    (``g.local_offsets``, mirrored at the clip's ends) registered onto them
    (:func:`~torchpose.foreground.local_foreground`).

    ``lookup(indices)`` returns ``{index: (3, H, W) uint8}`` for the neighbours it can read (a missing one is not
    used); ``cache`` keeps the frames' ORB features between calls (keyed by frame index)."""
    nb = neighbour_indices(index, [int(o) for o in g.local_offsets], num_frames)
    got = lookup(sorted({j for row in nb for j in row}))
    if not got:
        return torch.ones(frames_u8.shape[0], *frames_u8.shape[-2:], device=device)
    blank = next(iter(got.values()))
    neighbours = torch.stack([torch.stack([got.get(j, blank) for j in row]) for row in nb])  # (T, N, 3, H, W)
    usable = torch.tensor([[j != t and j in got for j in row] for t, row in zip(index, nb)])
    keys = [[t] + row for t, row in zip(index, nb)]
    hom, ok = neighbour_homographies(frames_u8, neighbours, min_inliers=int(g.local_min_inliers), keys=keys,
                                     cache=cache)
    return local_foreground(to_float(frames_u8, device), neighbours, hom, ok & usable,
                            radius=int(g.local_radius), sigma=float(g.local_sigma))


def read_lookup(source, scale: float) -> Callable[[list[int]], dict[int, Tensor]]:
    """A :func:`local_weight` lookup that reads the frames from ``source`` (unreadable ones left out)."""
    def lookup(indices: list[int]) -> dict[int, Tensor]:
        got = source.read(indices, scale)
        return {int(i): f for i, f in zip(got.index, got.frames)}
    return lookup


def local_foreground_on(b: Any, background: Background | None) -> bool:
    """Whether stage 1 (and stage 2's fusion) use :func:`local_weight`: ``build.foreground`` on,
    ``moving_camera=local``, and the clip's background model finds the camera moving (a clip with fewer than 3
    searched frames has no model, and no foreground of either kind)."""
    g = b.foreground
    return bool(g.enabled) and str(g.get("moving_camera", "off")) == "local" and (
        background is not None and background.camera_moving)


def build_model(source, cfg: Any, scale: float, device: torch.device | str = "cpu", seed: int = 0) -> BuildResult:
    """Run stage 1 on a :class:`~torchpose.io.video.VideoSource` at the processing ``scale``.

    Args:
        source: the opened video.
        cfg: the full config (uses ``cfg.build``, ``cfg.body``, ``cfg.chunk_size``).
        scale: input -> processing pixels.

    Raises:
        NotFoundError: no searched frame yields a pose that satisfies the strict constraints.
    """
    b = cfg.build
    check_build_config(b)
    device = torch.device(device)
    gen = torch.Generator(device=device).manual_seed(int(seed))
    idx_all = search_indices(source.num_frames, b)
    chunk = source.read(idx_all, scale)
    frames_u8, index = chunk.frames, chunk.index
    T, _, H, W = frames_u8.shape
    background = clip_background(lambda pos: frames_u8[pos], T, b, device)
    if background is not None:
        log.info("background model: motion score %.3f, camera %s", background.motion_score,
                 "moving (foreground off)" if background.camera_moving else "still (foreground on)")
    base = float(cfg.body.person_height)
    heights = [base * float(f) for f in b.scale_factors]
    bodies = [Body.from_config(cfg.body, person_height=h) for h in heights]
    detector = StylisedDetector(bodies, (H, W), b, device)
    cs = max(1, int(cfg.get("chunk_size", 16)))
    local = local_foreground_on(b, background)
    lookup, cache = None, None
    if local:  # every searched frame's neighbours in one pass over the video (not one pass per chunk)
        log.info("moving camera: foreground from each searched frame's neighbours %s", list(b.foreground.local_offsets))
        offsets = [int(o) for o in b.foreground.local_offsets]
        want = sorted({j for row in neighbour_indices([int(i) for i in index], offsets, source.num_frames) for j in row})
        near = read_lookup(source, scale)(want)
        lookup, cache = (lambda ids: {i: near[i] for i in ids if i in near}), {}

    def search(det_: StylisedDetector, positions: list[int]) -> list[StylisedDetection]:
        """``det_`` on the searched frames at ``positions``, a chunk at a time: one detection per height."""
        parts: list[list[StylisedDetection]] = []
        for c0 in range(0, len(positions), cs):
            pos = positions[c0:c0 + cs]
            fr = to_float(frames_u8[pos], device)
            w = foreground_weight(fr, background)
            if local:
                w = local_weight(frames_u8[pos], [int(index[p]) for p in pos], lookup, source.num_frames,
                                 b.foreground, device, cache)
            parts.append(det_(fr, w, gen))
        return [_cat([p[hi] for p in parts]) for hi in range(len(heights))]

    def score(positions: list[int], dets: list[StylisedDetection], stride: int) -> list[dict]:
        """Frame-score rows (4.3.3) of the found poses, height by height."""
        rows = []
        for hi, h in enumerate(heights):
            det = dets[hi]
            for j, t in enumerate(positions):
                row = {"index": int(index[t]), "person_height": h, "found": bool(det.found[j]), "stride": stride}
                if row["found"]:
                    pose = det.track[j]
                    frac, per_part, tested = frame_score(to_float(frames_u8[t], device), pose.rects, pose.present,
                                                         normalised=True, return_tested=True)
                    row.update(misclassified=round(frac * tested), fraction=float(frac),
                               part_mean=float(per_part[pose.present].mean()), loglik=float(det.loglik[j]))
                rows.append(row)
            log.info("person height %.1f px: stylised pose found in %d of %d frames (chamfer stride %d)", h,
                     int(det.found.sum()), len(positions), stride)
        return rows

    everything = list(range(T))
    dets = search(detector, everything)
    rows = score(everything, dets, detector.stride)
    chosen_from, chosen_rows = (everything, dets), rows
    shortlist = shortlist_frames(rows, b) if detector.stride > 1 else []
    if detector.stride > 1 and not any(r["found"] for r in rows):  # the grid missed every pose: every pixel
        log.info("no stylised pose at chamfer stride %d: searching again at stride 1", detector.stride)
        shortlist = [int(i) for i in index]
    if shortlist:  # the best few frames of the strided search, searched again at every pixel
        pos = sorted(t for t in everything if int(index[t]) in shortlist)
        log.info("re-scoring frames %s at chamfer stride 1", [int(index[t]) for t in pos])
        fine = search(StylisedDetector(bodies, (H, W), b, device, stride=1), pos)
        fine_rows = score(pos, fine, 1)
        if any(r["found"] for r in fine_rows):
            again = {int(index[t]) for t in pos}
            rows = [r for r in rows if r["index"] not in again] + fine_rows
            chosen_from, chosen_rows = (pos, fine), fine_rows
        else:  # none holds at every pixel: keep the strided search's poses
            log.info("no stylised pose in the re-scored frames at stride 1: choosing from the strided search")
    positions, dets = chosen_from
    detections = {h: (index[positions], dets[hi]) for hi, h in enumerate(heights)}
    best = _choose(chosen_rows, detections, b)
    if best is None:
        th = b.chamfer.thresholds
        raise NotFoundError(
            f"no stylised (lateral walking) pose found in {T} searched frames; relax build.chamfer.thresholds "
            f"(torso={th.torso}, arm={th.arm}, leg={th.leg}, head={th.head}), build.constraints, or set "
            f"body.person_height / processing.input_person_height to the person's real height")
    h, row = best
    j = [i for i, t in enumerate(positions) if int(index[t]) == row["index"]][0]
    t = positions[j]
    body = bodies[heights.index(h)]
    pose = dets[heights.index(h)].track[j]
    pose = Pose(pose.rects, pose.score, pose.present, int(index[t]))
    fr = to_float(frames_u8[t], device)
    ap = b.appearance
    model = fit_appearance(fr, pose.rects, pose.present, space=str(ap.space), negatives=str(ap.negatives),
                           max_negatives=int(ap.max_negatives), generator=gen)
    log.info("best frame %d (person height %.1f px, %.3f misclassified)", row["index"], h, row["fraction"])
    return BuildResult(int(index[t]), h, scale, pose, model, body, rows, background, detections,
                       b.foreground if local else None)


def _score_key(b: Any) -> str:
    """The frame-score row field that ``build.score_normalised`` ranks by (lower is better)."""
    return {"True": "fraction", "False": "misclassified", "part_mean": "part_mean"}[str(b.score_normalised)]


def shortlist_frames(rows: list[dict], b: Any) -> list[int]:
    """The frame indices that a strided stage 1 searches again at every pixel: the ``build.chamfer.refine_frames``
    whose best found pose (over the heights) has the best frame score (the key ``build.score_normalised`` picks),
    best first; none when ``chamfer.refine_frames`` is 0."""
    key, n = _score_key(b), int(b.chamfer.get("refine_frames", 0))
    out: list[int] = []
    for r in sorted((r for r in rows if r["found"]), key=lambda r: r[key]):
        if len(out) >= n:
            break
        if r["index"] not in out:
            out.append(r["index"])
    return out


def _choose(rows: list[dict], detections: dict, b: Any) -> tuple[float, dict] | None:
    """The (person height, frame row) that model building keeps, per ``build.scale_by`` (see the config)."""
    key = _score_key(b)
    found = [r for r in rows if r["found"]]
    if not found:
        return None
    mode = str(b.get("scale_by", "frame_score"))
    if mode == "rank_sum":
        return _rank_sum(found, key)
    if mode == "frame_score":
        h = min(found, key=lambda r: r[key])["person_height"]
    elif mode == "consensus":  # the median height of the 5 best-scoring (frame, height) pairs
        hs = sorted(r["person_height"] for r in sorted(found, key=lambda r: r[key])[:5])
        h = hs[len(hs) // 2]
    else:  # chamfer: the height whose found poses fit the edges best (median chamfer distance)
        fits = {}
        for hh, (_, det) in detections.items():
            ch = det.chamfer[torch.isfinite(det.chamfer)]
            if ch.numel():
                fits[hh] = float(ch.median())
        h = min(fits, key=fits.get)
    return h, min((r for r in found if r["person_height"] == h), key=lambda r: r[key])


def _rank_sum(found: list[dict], key: str) -> tuple[float, dict]:
    """The found (frame, height) row whose rank by frame score (``key``, lower is better) plus its rank by the
    stylised pose's image likelihood (``loglik``, higher is better) is smallest; ties go to the better frame
    score, then to the earlier row. Ranks make the two measures' units irrelevant: the frame score says how well
    the pose's parts separate from their flanks in colour (thesis 4.3.3), the likelihood how well its rectangles
    fit the edges (4.2)."""
    by_score = sorted(range(len(found)), key=lambda i: (found[i][key], i))
    by_lik = sorted(range(len(found)), key=lambda i: (-found[i]["loglik"], i))
    rank = [0] * len(found)
    for order in (by_score, by_lik):
        for r, i in enumerate(order):
            rank[i] += r
    best = min(range(len(found)), key=lambda i: (rank[i], found[i][key], i))
    return found[best]["person_height"], found[best]


def _cat_candidates(items: list[Candidates]) -> Candidates:
    """Concatenate per-chunk candidates over frames, padding ``K`` to the largest."""
    K = max(c.shape[1] for c in items)
    padded = []
    for c in items:
        p = K - c.shape[1]
        if p:
            r = c.rects
            pad2 = lambda x, v=0.0: F.pad(x, (0, p), value=v)
            c = Candidates(Rects(F.pad(r.center, (0, 0, 0, p)), pad2(r.angle), pad2(r.length), pad2(r.width)),
                           pad2(c.logscore, -math.inf), F.pad(c.valid, (0, p), value=False))
        padded.append(c)
    return Candidates(Rects.cat([c.rects for c in padded], 0), torch.cat([c.logscore for c in padded]),
                      torch.cat([c.valid for c in padded]))


def _cat(parts: list[StylisedDetection]) -> StylisedDetection:
    tr = Track.cat([p.track for p in parts])
    tr = Track(tr.rects, tr.score, tr.present, torch.arange(len(tr), device=tr.index.device))
    return StylisedDetection(tr, torch.cat([p.found for p in parts]), torch.cat([p.loglik for p in parts]),
                             chamfer=torch.cat([p.chamfer for p in parts]))
