"""Which frames stage 1 searches and which (frame, person height) it keeps (thesis 4.3.3, and the
``build.scale_by`` rules beyond it)."""

from __future__ import annotations

import math

import torch

from torchpose.core.config import BuildConfig


def search_indices(num_frames: int, cfg: BuildConfig) -> list[int]:
    """The frames stage 1 searches: every ``build.frame_stride``-th, or evenly so that at most
    ``build.max_frames`` are."""
    stride = cfg.frame_stride or max(1, math.ceil(num_frames / int(cfg.max_frames)))
    return list(range(0, num_frames, int(stride)))


def score_key(b: BuildConfig) -> str:
    """The frame-score row field that ``build.score_normalised`` ranks by (lower is better)."""
    return {"True": "fraction", "False": "misclassified", "part_mean": "part_mean"}[str(b.score_normalised)]


def shortlist_frames(rows: list[dict], b: BuildConfig) -> list[int]:
    """The frame indices that a strided stage 1 searches again at every pixel: the ``build.chamfer.refine_frames``
    whose best found pose (over the heights) has the best frame score (the key ``build.score_normalised`` picks),
    best first; none when ``chamfer.refine_frames`` is 0."""
    key, n = score_key(b), int(b.chamfer.refine_frames)
    out: list[int] = []
    for r in sorted((r for r in rows if r["found"]), key=lambda r: r[key]):
        if len(out) >= n:
            break
        if r["index"] not in out:
            out.append(r["index"])
    return out


def choose_frame(rows: list[dict], detections: dict, b: BuildConfig) -> tuple[float, dict] | None:
    """The (person height, frame row) that model building keeps, per ``build.scale_by`` (see the config)."""
    key = score_key(b)
    found = [r for r in rows if r["found"]]
    if not found:
        return None
    mode = b.scale_by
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
