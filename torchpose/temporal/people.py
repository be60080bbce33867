"""Several people at once: one detector per person (each with that person's appearance and height), run over the
same chunks in person order, so that no two people hold the same torso in a frame.

Suppression in person order: a person's torso candidates within ``detect.exclusion`` torso lengths (plus the
mean-shift bandwidth, :attr:`Exclusion.margin`) of a torso that an earlier person holds in that frame get a log
penalty of :data:`PENALTY` in the tree (``mode_parent``,
``sample_marginal``), or, within ``detect.exclusion`` torso lengths alone (the chain takes candidates, not
means), are removed from the torso chain (``variant=video``: the chain's absent state takes the frame when nothing
else is left); a frame whose torso still lands on an earlier person's (the single-frame
variant, or a frame with no other candidate) reports no part for the later person (:func:`suppress`). The first
person is detected exactly as when alone.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from torchpose.core.body import PARTS
from torchpose.core.types import Rects, Track
from torchpose.stage2.detect import Detection, Detector
from torchpose.temporal.sequential import SequentialDetector
from torchpose.temporal.video import VideoDetector

__all__ = ["PENALTY", "Exclusion", "detect_people", "exclusion_of", "suppress"]

_TORSO = PARTS.index("torso")

#: the log penalty of a torso candidate another person holds (finite: a frame whose every candidate is held keeps
#: a well-defined posterior, and :func:`suppress` then reports it absent)
PENALTY = -1.0e4


@dataclass
class Exclusion:
    """The torsos earlier people hold in each of ``T`` frames.

    Attributes:
        centres: ``(T, Q, 2)`` their centres (processing pixels).
        held: ``(T, Q)`` bool, whether person ``q`` holds a torso in the frame.
        radius: a torso centre within this many pixels of a held one is the same torso.
        margin: the candidates penalised reach this many pixels further (the mean-shift bandwidth: a mode is a
            mean of the samples near it, so candidates on both sides of a held torso would average onto it).
    """

    centres: Tensor
    held: Tensor
    radius: float
    margin: float = 0.0

    def near(self, rows: slice | Tensor, centres: Tensor, reach: float | None = None) -> Tensor:
        """``(R, K)`` bool: which of the candidates' ``centres`` ``(R, K, 2)`` in frames ``rows`` lie within
        ``reach`` (default :attr:`radius`) of a held torso."""
        c, h = self.centres[rows].to(centres), self.held[rows].to(centres.device)
        d = torch.cdist(centres, c, compute_mode="donot_use_mm_for_euclid_dist")  # (R, K, Q)
        return ((d <= (self.radius if reach is None else reach)) & h[:, None, :]).any(-1)

    def penalty(self, rows: slice | Tensor, torso: Rects) -> Tensor:
        """``(R, K)`` the log penalty (:data:`PENALTY` or 0) of the torso candidates ``torso`` ``(R, K)`` within
        :attr:`radius` + :attr:`margin` of a held torso."""
        near = self.near(rows, torso.center, self.radius + self.margin)
        return torch.where(near, PENALTY, 0.0).to(torso.center.dtype)


def exclusion_of(tracks: Sequence[Track], radius: float, margin: float = 0.0) -> Exclusion | None:
    """The :class:`Exclusion` of the earlier people's ``tracks`` (each ``(T, 10)``, processing pixels) over the
    same frames; ``None`` when there are none."""
    if not tracks:
        return None
    centres = torch.stack([t.rects.center[:, _TORSO] for t in tracks], 1)
    held = torch.stack([t.present[:, _TORSO] for t in tracks], 1)
    return Exclusion(centres, held, float(radius), float(margin))


def suppress(track: Track, exclude: Exclusion | None) -> Track:
    """``track`` with no part in the frames whose torso lies on a torso an earlier person holds."""
    if exclude is None:
        return track
    on = exclude.near(slice(None), track.rects.center[:, _TORSO : _TORSO + 1])[:, 0] & track.present[:, _TORSO]
    if not bool(on.any()):
        return track
    return Track(track.rects, track.score, track.present & ~on.to(track.present.device)[:, None], track.index)


def _reach(det) -> tuple[float, float]:
    """The exclusion radius (``detect.exclusion`` torso lengths) and margin (the torso's mean-shift bandwidth)
    of a detector, in pixels."""
    d = det.detector if isinstance(det, (SequentialDetector, VideoDetector)) else det
    torso = float(d.bodies[d.base].length[_TORSO])
    return float(d.cfg.exclusion) * torso, float(d.cfg.bandwidth) * torso


def detect_people(
    detectors: Sequence[Detector | SequentialDetector | VideoDetector],
    chunks: Iterable[tuple[Tensor, Tensor | None]],
    generator: torch.Generator | None = None,
    keep_potentials: bool = False,
) -> Iterator[list[Detection]]:
    """Each person's :class:`~torchpose.stage2.detect.Detection` of each chunk, chunk by chunk (for
    ``variant=video`` after the last chunk's evidence), people in order with the suppression of the module notes.

    Args:
        detectors: one per person, all of one kind (:func:`~torchpose.temporal.sequential.make_detector`).
        chunks: ``(frames (T, 3, H, W), foreground (T, H, W) | None)`` in video order.
        keep_potentials: keep the first person's potentials in its detections.
        generator: the random source; each later person draws from a generator of its own (seeded with its
            initial seed plus the person's number), so the first person's numbers are those it draws alone.

    Yields:
        per chunk, the list of the people's detections (``track`` in processing pixels).
    """
    gens: dict[int, torch.Generator | None] = {}

    def gen(k: int) -> torch.Generator | None:
        if k not in gens:
            gens[k] = generator if k == 0 else _generator(generator, k)
        return gens[k]

    chunks = iter(chunks)
    first = next(chunks, None)  # ``detectors`` may be filled as the first chunk is made
    if first is None:
        return
    if isinstance(detectors[0], VideoDetector):
        records: list[list] = [[] for _ in detectors]
        for frames, fg in itertools.chain([first], chunks):
            for k, d in enumerate(detectors):
                records[k].append(d.evidence(frames, fg, gen(k), keep_potentials and k == 0))
        decoded: list[list[Detection]] = []
        for k, d in enumerate(detectors):
            earlier = [Track.cat([c.track for c in dets]) for dets in decoded]
            exclude = exclusion_of(earlier, *_reach(d))
            dets = d.decode(records[k], gen(k), exclude=exclude)
            if exclude is not None:
                t0 = 0
                for det in dets:
                    n = len(det.track)
                    det.track = suppress(det.track, _rows(exclude, slice(t0, t0 + n)))
                    t0 += n
            decoded.append(dets)
        yield from (list(x) for x in zip(*decoded))
        return
    states: list = [None] * len(detectors)
    for frames, fg in itertools.chain([first], chunks):
        out: list[Detection] = []
        for k, d in enumerate(detectors):
            exclude = exclusion_of([o.track for o in out], *_reach(d))
            keep = keep_potentials and k == 0
            if isinstance(d, SequentialDetector):
                det = d(frames, fg, gen(k), keep_potentials=keep, state=states[k], exclude=exclude)
                states[k] = det.state
            else:
                det = d(frames, fg, gen(k), keep_potentials=keep)
            det.track = suppress(det.track, exclude)
            out.append(det)
        yield out


def _rows(e: Exclusion, rows: slice) -> Exclusion:
    return Exclusion(e.centres[rows], e.held[rows], e.radius, e.margin)


def _generator(generator: torch.Generator | None, k: int) -> torch.Generator | None:
    """Person ``k``'s generator: seeded with ``generator``'s initial seed plus ``k`` (``generator`` is not drawn
    from)."""
    if generator is None:
        return None
    return torch.Generator(device=generator.device).manual_seed((generator.initial_seed() + k) % 2**64)
