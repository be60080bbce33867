"""The stylised detector of stage 1 (thesis 4.2): the lateral walking pose found by a strict pictorial
structure on chamfer-matched rectangle templates, batched over frames, orientations and person heights.

Pipeline, every step batched over the frames of a chunk::

    frames (T,3,H,W) --oriented_edges--> Edges (T,H,W) [weighted by the foreground probability]
      --ChamferMatcher--> costs (T,B*6,O,H,W) --find_peaks / extract_candidates--> Candidates per part type
      --stylised_pairwise + sample_posterior--> samples (T,S,8) --best_sample--> StylisedDetection (T,)

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    H. G. Barrow et al. Parametric correspondence and chamfer matching. IJCAI 1977.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor

from torchpose.core.body import PART_CLASS, PART_TYPES, PARTS, Body, part_type
from torchpose.core.config import BuildConfig, typed
from torchpose.core.types import Candidates, Rects, Track
from torchpose.model.inference import best_sample, sample_posterior
from torchpose.model.potentials import StylisedParams, stylised_pairwise, stylised_sibling
from torchpose.ops.candidates import (
    cat_candidates,
    expand_directions,
    extract_candidates,
    find_peaks,
    sample_peak_blocks,
)
from torchpose.ops.chamfer import ChamferMatcher
from torchpose.ops.edges import oriented_edges
from torchpose.ops.templates import orientations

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
    lim = {
        "torso": params.torso_tol,
        "head": params.torso_tol + params.head_tol if params.head_oriented else math.inf,
        "upper_arm": math.inf,
        "lower_arm": math.inf,
        "upper_leg": params.upper_leg_max,
        "lower_leg": params.lower_leg_max,
    }
    return torch.stack([dev <= lim[t] + eps for t in PART_TYPES])


class StylisedDetector:
    """Finds the stylised pose on chunks of frames of one size, for one or more bodies (person heights).

    Edges and orientation-selected distance transforms do not depend on the part sizes, so they are
    computed once per chunk; the rectangle templates of every body are one filter bank (built once), so
    the automatic scale search costs one batched correlation, not one pass per height.

    Args:
        bodies: part sizes (processing pixels), one :class:`Body` per person height tried.
        image_size: ``(H, W)`` of the frames.
        cfg: the ``build`` config (:class:`~torchpose.core.config.BuildConfig`, or a mapping of its keys).
        device: where templates and spectra live.
        stride: the chamfer costs' stride; None = ``cfg.chamfer.stride``.
    """

    def __init__(
        self,
        bodies: Body | list[Body],
        image_size: tuple[int, int] | None,
        cfg: BuildConfig | None = None,
        device: torch.device | str = "cpu",
        stride: int | None = None,
    ):
        self.bodies = [bodies] if isinstance(bodies, Body) else list(bodies)
        self.cfg = cfg = typed(cfg, BuildConfig, "build.")
        self.device = torch.device(device)
        self.stride = int(cfg.chamfer.stride) if stride is None else int(stride)
        self.lengths = torch.stack([b.length[TYPE_PART[t]] for b in self.bodies for t in PART_TYPES])
        self.widths = torch.stack([b.width[TYPE_PART[t]] for b in self.bodies for t in PART_TYPES])
        self.num_types = len(PART_TYPES)
        self.params = StylisedParams.from_config(cfg.constraints)
        self.matcher = None
        if image_size is not None:
            self._make_matcher(tuple(image_size))

    def _make_matcher(self, image_size: tuple[int, int]) -> None:
        ch = self.cfg.chamfer
        active = None
        if ch.prune_orientations:
            angles = orientations(int(ch.num_orient), half_turn=True)
            active = stylised_orientations(self.params, angles).repeat(len(self.bodies), 1)
        self.matcher = ChamferMatcher(
            self.lengths,
            self.widths,
            image_size,
            num_orient=int(ch.num_orient),
            tolerance_bins=int(ch.tolerance_bins),
            max_distance=float(ch.max_distance),
            short_sides=bool(ch.short_sides),
            device=self.device,
            active=active,
            stride=self.stride,
        )

    def __call__(
        self,
        frames: Tensor,
        weight: Tensor | None = None,
        generator: torch.Generator | None = None,
        keep_cost: bool = False,
    ) -> list[StylisedDetection]:
        """``frames`` ``(T, 3, H, W)`` float in [0, 1] (on the detector's device); ``weight`` ``(T, H, W)``.

        Returns one :class:`StylisedDetection` per body.
        """
        if self.matcher is None or self.matcher.image_size != tuple(frames.shape[-2:]):
            self._make_matcher(tuple(frames.shape[-2:]))
        e = self.cfg.edges
        edges = oriented_edges(
            frames,
            sigma=float(e.sigma),
            elongation=float(e.elongation),
            threshold=float(e.threshold),
            num_bins=int(e.num_bins),
            weight=weight,
        )
        per_o = self.cfg.chamfer.per_orientation
        T = frames.shape[0]
        step = self.cfg.chamfer.frame_chunk if per_o else T
        cands_all: list[list[dict[str, Candidates]]] = [[] for _ in self.bodies]
        costs = [[] for _ in self.bodies]
        for t0 in range(0, T, step):
            per_body, best = self.candidates(edges[t0 : t0 + step], generator, keep_cost)
            for bi in range(len(self.bodies)):
                cands_all[bi].append(per_body[bi])
                if keep_cost:
                    costs[bi].append(best[:, bi * self.num_types : (bi + 1) * self.num_types])
        out = []
        for bi, body in enumerate(self.bodies):
            cands = {t: cat_candidates([c[t] for c in cands_all[bi]]) for t in PART_TYPES}
            cost = torch.cat(costs[bi]) if keep_cost else None
            out.append(
                self._detect(
                    frames, body, cands, self.widths[bi * self.num_types : (bi + 1) * self.num_types], generator, cost
                )
            )
        return out

    def candidates(self, edges, generator=None, keep_cost: bool = False):
        """Chamfer candidates of every body on :class:`~torchpose.ops.edges.Edges` ``(t, H, W)``: every orientation
        (``chamfer.per_orientation``, :meth:`_sparse`) or the best orientation per pixel (the thesis's step 3).

        Returns ``([{part_type: Candidates}] per body, best cost over orientations (t, B*6, H, W) or None)``."""
        if self.matcher is None or self.matcher.image_size != tuple(edges.bins.shape[-2:]):
            self._make_matcher(tuple(edges.bins.shape[-2:]))
        if self.cfg.chamfer.per_orientation:
            return self._sparse(edges, generator, keep_cost)
        res = self.matcher(edges, reduce=True)  # cost (t, B*6, H, W)
        n = self.num_types
        out = [
            self._candidates(
                res.cost[:, bi * n : (bi + 1) * n],
                res.angle[:, bi * n : (bi + 1) * n],
                self.lengths[bi * n : (bi + 1) * n],
                self.widths[bi * n : (bi + 1) * n],
                generator,
            )
            for bi in range(len(self.bodies))
        ]
        return out, (res.cost if keep_cost else None)

    def _sparse(self, edges, generator, keep_cost: bool = False):
        """Candidates of every body from the chamfer costs of every orientation: non-maximum suppression in
        position within each orientation, so a part whose best orientation at its centre belongs to a neighbouring
        structure is still found at its own. The costs come one orientation at a time
        (:meth:`~torchpose.ops.chamfer.ChamferMatcher.orientation_costs`), so the ``(t, B*6, O, H, W)`` array is never
        built; each body is sampled as :func:`sparse_candidates` on it alone would be.

        Returns ``([{part_type: Candidates}] per body, best cost over orientations (t, B*6, H, W) or None)``."""
        cfg = self.cfg
        k = float(cfg.k)
        B, n = len(self.bodies), self.num_types
        thr = torch.tensor(
            [float(getattr(cfg.chamfer.thresholds, PART_CLASS[t])) for t in PART_TYPES], device=edges.bins.device
        )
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
        out = sample_peak_blocks(
            peaks,
            B,
            shape,
            self.matcher.angles,
            self.lengths,
            self.widths,
            int(cfg.chamfer.max_candidates),
            generator,
            peaks[-1].dtype,
            self.matcher.stride,
        )
        return out, best

    def _candidates(self, cost, angle, lengths, widths, generator) -> dict[str, Candidates]:
        """Candidates per part type from best-orientation costs ``(t, 6, H, W)`` (``angle`` ``(t, 6, H, W)``; the
        thesis's step 3, ``chamfer.per_orientation=false``; the per-orientation search is :meth:`_sparse`)."""
        cfg = self.cfg
        k = float(cfg.k)
        thr = torch.tensor(
            [float(getattr(cfg.chamfer.thresholds, PART_CLASS[t])) for t in PART_TYPES], device=cost.device
        )
        N = int(cfg.chamfer.max_candidates)
        out = {}
        for n, t in enumerate(PART_TYPES):
            c = extract_candidates(
                -cost[:, n] / k,
                angle[:, n],
                lengths[n],
                widths[n],
                threshold=float(-thr[n] / k),
                max_candidates=N,
                sample=True,
                generator=generator,
            )
            st = self.matcher.stride
            if st != 1:  # costs at every st-th pixel: centres back in image pixels
                c = Candidates(
                    Rects(c.rects.center * st, c.rects.angle, c.rects.length, c.rects.width), c.logscore, c.valid
                )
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
        if cfg.leg_colour_similarity:
            sibling = self._add_colour_similarity(
                frames, node_rects, sibling, float(widths[PART_TYPES.index("upper_leg")])
            )
        samples, root, _ = sample_posterior(
            tree, unary, pairwise, int(cfg.num_samples), sibling_pairwise=sibling, generator=generator
        )
        # a stylised pose has every part: samples missing one (nothing survived the leg coupling) never win
        idx, score = best_sample(tree, samples, unary, absent_score=-math.inf)
        found = torch.isfinite(root.logp).any(dim=1) & torch.isfinite(score)
        track = self._to_track(tree, node_rects, unary, idx, found)
        loglik = torch.where(found, score, torch.full_like(score, -math.inf))
        k = float(cfg.k)
        raw = torch.stack(
            [
                cands[part_type(PARTS[p])].logscore.gather(1, idx[:, i : i + 1].clamp(min=0)).squeeze(1)
                for i, p in enumerate(tree.nodes)
            ],
            1,
        )  # (T, nodes) = -cost / k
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
        margin = math.radians(float(self.cfg.constraints.leg_order))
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


def cat_stylised(parts: list[StylisedDetection]) -> StylisedDetection:
    tr = Track.cat([p.track for p in parts])
    tr = Track(tr.rects, tr.score, tr.present, torch.arange(len(tr), device=tr.index.device))
    return StylisedDetection(
        tr,
        torch.cat([p.found for p in parts]),
        torch.cat([p.loglik for p in parts]),
        chamfer=torch.cat([p.chamfer for p in parts]),
    )
