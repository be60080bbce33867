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
from dataclasses import dataclass, field

import torch

from torchpose.core.body import Body
from torchpose.core.config import ForegroundConfig, PipelineConfig, people_count, typed
from torchpose.core.errors import NotFoundError
from torchpose.core.types import Pose, Rects
from torchpose.io.video import to_float
from torchpose.model.appearance import AppearanceModel, fit_appearance, fit_appearance_pooled, frame_score
from torchpose.model.foreground import (
    Background,
    foreground_weight,
)
from torchpose.stage1.background import (
    clip_background,
    local_foreground_on,
    local_weight,
    neighbour_indices,
    read_lookup,
)
from torchpose.stage1.frames import choose_frame, score_key, search_indices, shortlist_frames
from torchpose.stage1.people import Person, Sighting, could_be_tracked, group_people, select_people, to_people
from torchpose.stage1.pool import PartPixels, part_agreement, part_pixels
from torchpose.stage1.stylised import StylisedDetection, StylisedDetector, cat_stylised

log = logging.getLogger(__name__)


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
        pooled: the input frames the appearance was learned from (``build.pool``), the best frame first.
        people: every :class:`~torchpose.stage1.people.Person` tracked (``people``), the chosen detection's first.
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
    local_foreground: ForegroundConfig | None = None
    #: input frame indices whose detections the appearance was learned from (the best frame first)
    pooled: list[int] = field(default_factory=list)
    #: the people found (:mod:`torchpose.stage1.people`), the first being the chosen detection's (whose appearance,
    #: body and pose are the fields above)
    people: list[Person] = field(default_factory=list)


def build_model(source, cfg: PipelineConfig | None, scale: float, device: torch.device | str = "cpu") -> BuildResult:
    """Run stage 1 on a :class:`~torchpose.io.video.VideoSource` at the processing ``scale``.

    Args:
        source: the opened video.
        cfg: the tracker's config (:class:`~torchpose.core.config.PipelineConfig`, or a mapping of its keys;
            uses ``build``, ``body``, ``chunk_size`` and ``seed``).
        scale: input -> processing pixels.
        device: where the frames are processed.

    Raises:
        NotFoundError: no searched frame yields a pose that satisfies the strict constraints.
    """
    cfg = typed(cfg, PipelineConfig)
    b = cfg.build
    device = torch.device(device)
    gen = torch.Generator(device=device).manual_seed(int(cfg.seed))
    idx_all = search_indices(source.num_frames, b)
    chunk = source.read(idx_all, scale)
    frames_u8, index = chunk.frames, chunk.index
    T, _, H, W = frames_u8.shape
    background = clip_background(lambda pos: frames_u8[pos], T, b, device)
    if background is not None:
        log.info(
            "background model: motion score %.3f, camera %s",
            background.motion_score,
            "moving (foreground off)" if background.camera_moving else "still (foreground on)",
        )
    base = float(cfg.body.person_height)
    heights = [base * float(f) for f in b.scale_factors]
    bodies = [Body.from_config(cfg.body, person_height=h) for h in heights]
    detector = StylisedDetector(bodies, (H, W), b, device)
    cs = cfg.chunk_size
    local = local_foreground_on(b, background)
    lookup, cache = None, None
    if local:  # every searched frame's neighbours in one pass over the video (not one pass per chunk)
        log.info("moving camera: foreground from each searched frame's neighbours %s", list(b.foreground.local_offsets))
        offsets = [int(o) for o in b.foreground.local_offsets]
        want = sorted(
            {j for row in neighbour_indices([int(i) for i in index], offsets, source.num_frames) for j in row}
        )
        near = read_lookup(source, scale)(want)
        lookup, cache = (lambda ids: {i: near[i] for i in ids if i in near}), {}

    def search(det_: StylisedDetector, positions: list[int]) -> list[StylisedDetection]:
        """``det_`` on the searched frames at ``positions``, a chunk at a time: one detection per height."""
        parts: list[list[StylisedDetection]] = []
        for c0 in range(0, len(positions), cs):
            pos = positions[c0 : c0 + cs]
            fr = to_float(frames_u8[pos], device)
            w = foreground_weight(fr, background)
            if local:
                w = local_weight(
                    frames_u8[pos], [int(index[p]) for p in pos], lookup, source.num_frames, b.foreground, device, cache
                )
            parts.append(det_(fr, w, gen))
        return [cat_stylised([p[hi] for p in parts]) for hi in range(len(heights))]

    def score(positions: list[int], dets: list[StylisedDetection], stride: int) -> list[dict]:
        """Frame-score rows (4.3.3) of the found poses, height by height."""
        rows = []
        for hi, h in enumerate(heights):
            det = dets[hi]
            for j, t in enumerate(positions):
                row = {"index": int(index[t]), "person_height": h, "found": bool(det.found[j]), "stride": stride}
                if row["found"]:
                    pose = det.track[j]
                    frac, per_part, tested = frame_score(
                        to_float(frames_u8[t], device), pose.rects, pose.present, normalised=True, return_tested=True
                    )
                    row.update(
                        misclassified=round(frac * tested),
                        fraction=float(frac),
                        part_mean=float(per_part[pose.present].mean()),
                        loglik=float(det.loglik[j]),
                    )
                rows.append(row)
            log.info(
                "person height %.1f px: stylised pose found in %d of %d frames (chamfer stride %d)",
                h,
                int(det.found.sum()),
                len(positions),
                stride,
            )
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
    best = choose_frame(chosen_rows, detections, b)
    if best is None:
        th = b.chamfer.thresholds
        raise NotFoundError(
            f"no stylised (lateral walking) pose found in {T} searched frames; relax build.chamfer.thresholds "
            f"(torso={th.torso}, arm={th.arm}, leg={th.leg}, head={th.head}), build.constraints, or set "
            f"body.person_height / processing.input_person_height to the person's real height"
        )
    h, row = best
    j = [i for i, t in enumerate(positions) if int(index[t]) == row["index"]][0]
    t = positions[j]
    body = bodies[heights.index(h)]
    pose = dets[heights.index(h)].track[j]
    pose = Pose(pose.rects, pose.score, pose.present, int(index[t]))
    ap = b.appearance
    fit = dict(space=ap.space, negatives=ap.negatives, max_negatives=int(ap.max_negatives))
    log.info("best frame %d (person height %.1f px, %.3f misclassified)", row["index"], h, row["fraction"])
    key = score_key(b)
    where = {int(index[p]): jj for jj, p in enumerate(positions)}
    sightings, first = [], None
    for r in chosen_rows:
        if not r["found"]:
            continue
        jj = where[r["index"]]
        p = dets[heights.index(r["person_height"])].track[jj]
        s = Sighting(
            r["index"], r["person_height"], Pose(p.rects, p.score, p.present, r["index"]), r["fraction"], r[key], jj
        )
        sightings.append(s)
        if r is row:
            first = s
    frame_of = lambda s: to_float(frames_u8[positions[s.position]], device)
    gathered: dict[int, PartPixels] = {}

    def pixels(s: Sighting) -> PartPixels:  # each sighting's part pixels, gathered once
        if id(s) not in gathered:
            gathered[id(s)] = part_pixels(frame_of(s), s.pose, ap.space)
        return gathered[id(s)]

    def fit_members(members: list) -> AppearanceModel:
        if len(members) == 1:
            s, keep = members[0]
            return fit_appearance(frame_of(s), s.pose.rects, keep, generator=gen, **fit)
        frs = torch.stack([frame_of(s) for s, _ in members])
        return fit_appearance_pooled(
            frs,
            Rects.stack([s.pose.rects for s, _ in members]),
            torch.stack([keep.to(frs.device) for _, keep in members]),
            torch.tensor([s.weight for s, _ in members], dtype=frs.dtype, device=frs.device),
            generator=gen,
            **fit,
        )

    count = people_count(cfg.people)
    searched = len({r["index"] for r in chosen_rows})
    groups = group_people(
        sightings,
        first,
        fit_members,
        lambda s, model: part_agreement(pixels(s), None, model),
        b.people,
        int(b.pool.frames),
        float(b.pool.agree),
        1 if count == 1 else max(int(b.people.max_groups), count or 0),
        (lambda free: could_be_tracked(free, b.people, searched)) if count is None else None,
    )
    people = to_people(select_people(groups, count, b.people, searched), lambda hh: bodies[heights.index(hh)])
    for person in people:
        log.info(
            "person %d: height %.1f px, appearance from frames %s, %d detections in all",
            person.id,
            person.person_height,
            person.members,
            person.support,
        )
    model, pooled = people[0].appearance, people[0].members
    return BuildResult(
        int(index[t]),
        h,
        scale,
        pose,
        model,
        body,
        rows,
        background,
        detections,
        b.foreground if local else None,
        pooled,
        people,
    )
