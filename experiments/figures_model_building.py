"""The model-building stage's pictures for one clip: edges, chamfer cost, candidates, the chosen pose.

    python -m experiments.figures_model_building [CLIP] [-- hydra overrides]

CLIP defaults to ../shared/data/clips/sports2d_walk_wall.mp4; writes docs/figures/model_building_<clip>.png
(a 2x2 panel at the processing scale).
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from experiments.common import DATA, track_config, write_still


def make_figures(clip: Path, cfg) -> Path:
    """The 2x2 panel of ``clip`` under the ``track`` config ``cfg``, as docs/figures/model_building_<clip>.png."""
    from torchpose.core.body import PART_TYPES
    from torchpose.core.types import Track
    from torchpose.io.video import PART_COLOURS, VideoSource, draw_label, draw_pose, to_float
    from torchpose.model.foreground import foreground_weight
    from torchpose.ops.edges import oriented_edges
    from torchpose.stage1.build import build_model
    from torchpose.stage1.stylised import StylisedDetector
    from torchpose.tracker import processing_scale

    clip = Path(clip)
    src = VideoSource(clip)
    scale = processing_scale(src, cfg.processing)
    res = build_model(src, cfg, scale)
    chunk = src.read([res.best_frame], scale)
    fr = to_float(chunk.frames, "cpu")
    weight = foreground_weight(fr, res.background)
    if res.local_foreground is not None:  # a moving camera: the neighbour-registered foreground stage 1 used
        from torchpose.stage1.background import local_weight, read_lookup

        weight = local_weight(
            chunk.frames, chunk.index.tolist(), read_lookup(src, scale), src.num_frames, res.local_foreground
        )
    e = cfg.build.edges
    edges = oriented_edges(
        fr,
        sigma=float(e.sigma),
        elongation=float(e.elongation),
        threshold=float(e.threshold),
        num_bins=int(e.num_bins),
        weight=weight,
    )
    det = StylisedDetector([res.body], fr.shape[-2:], cfg.build)(
        fr, weight, torch.Generator().manual_seed(0), keep_cost=True
    )[0]
    img = chunk.frames[0].permute(1, 2, 0).numpy().copy()
    # edges coloured by orientation bin
    hue = ((edges.bins[0].clamp(min=0).numpy() * 180) // int(e.num_bins)).astype(np.uint8)
    hsv = np.stack([hue, np.full_like(hue, 255), (edges.mask[0].numpy() * 255).astype(np.uint8)], -1)
    edge_img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    draw_label(edge_img, "edges (hue = orientation)" + (", moving-camera foreground" if res.local_foreground else ""))
    # chamfer cost of the upper leg template, best orientation (dark = good)
    cost = det.cost[0, PART_TYPES.index("upper_leg")].numpy()
    if cost.shape != tuple(fr.shape[-2:]):  # build.chamfer.stride > 1: costs on a coarser grid
        cost = cv2.resize(cost, (fr.shape[-1], fr.shape[-2]), interpolation=cv2.INTER_NEAREST)
    c = np.clip(1 - cost / float(cfg.build.chamfer.max_distance), 0, 1) ** 3
    cost_img = cv2.applyColorMap((c * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)[..., ::-1].copy()
    draw_label(cost_img, "chamfer score, upper leg")
    # candidates of every part type (one colour per type)
    cand_img = (img * 0.5).astype(np.uint8)
    for t in PART_TYPES:
        cands = det.candidates[t]
        K = cands.shape[1] // 2
        v = cands.valid[0, :K]
        corners = cands.rects[0, :K].corners()[v].numpy()
        for q in corners[:120]:
            cv2.polylines(cand_img, [np.round(q * 16).astype(np.int32)], True, PART_COLOURS[t], 1, cv2.LINE_AA, shift=4)
    draw_label(cand_img, "candidates")
    pose_img = img.copy()
    draw_pose(pose_img, Track.from_poses([res.pose]), 0, 2)
    draw_label(pose_img, f"chosen pose, frame {res.best_frame}")
    panel = np.concatenate([np.concatenate([edge_img, cost_img], 1), np.concatenate([cand_img, pose_img], 1)], 0)
    return write_still(panel, f"model_building_{clip.stem}.png")


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    first = argv[0] if argv else ""
    clip = (
        Path(argv.pop(0))
        if first and not first.startswith("--") and "=" not in first
        else DATA / "clips" / "sports2d_walk_wall.mp4"
    )
    overrides = [a for a in argv if a != "--"]
    print(make_figures(clip, track_config(overrides)))


if __name__ == "__main__":
    main()
