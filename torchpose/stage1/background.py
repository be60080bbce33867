"""Stage 1's foreground weighting of the edges (beyond the thesis): the clip's background model where the
camera is still, each searched frame against its registered neighbours where it moves."""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

from torchpose.core.config import BuildConfig, ForegroundConfig
from torchpose.io.video import to_float
from torchpose.model.foreground import Background, background_model, local_foreground, neighbour_homographies


def clip_background(
    read: Callable[[list[int]], Tensor], num_searched: int, b: BuildConfig, device: torch.device | str = "cpu"
) -> Background | None:
    """Model building's background model (``build.foreground``): the median of ``foreground.num_frames`` of the
    ``num_searched`` searched frames, spread evenly; None when the model is off or fewer than 3 frames are searched.

    ``read(positions)`` returns those searched frames ``(S, 3, H, W)`` uint8 (positions into the searched frames),
    so a caller that has not read them all reads only the sample."""
    if not b.foreground.enabled or num_searched < 3:
        return None
    pos = torch.linspace(0, num_searched - 1, min(num_searched, int(b.foreground.num_frames))).round().long().tolist()
    return background_model(
        to_float(read(pos), device),
        moving_threshold=float(b.foreground.moving_threshold),
        align=b.foreground.align,
        max_shift=b.foreground.max_shift,
    )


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


def local_weight(
    frames_u8: Tensor,
    index: list[int],
    lookup: Callable[[list[int]], dict[int, Tensor]],
    num_frames: int,
    g: ForegroundConfig,
    device: torch.device | str = "cpu",
    cache: dict | None = None,
) -> Tensor:
    """``build.foreground.moving_camera=local``: the foreground probability ``(T, H, W)`` of the frames
    ``frames_u8`` (``(T, 3, H, W)`` uint8, video frames ``index``) against their own neighbours
    (``g.local_offsets``, mirrored at the clip's ends) registered onto them
    (:func:`~torchpose.model.foreground.local_foreground`).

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
    hom, ok = neighbour_homographies(
        frames_u8, neighbours, min_inliers=int(g.local_min_inliers), keys=keys, cache=cache
    )
    return local_foreground(
        to_float(frames_u8, device),
        neighbours,
        hom,
        ok & usable,
        radius=int(g.local_radius),
        sigma=float(g.local_sigma),
    )


def read_lookup(source, scale: float) -> Callable[[list[int]], dict[int, Tensor]]:
    """A :func:`local_weight` lookup that reads the frames from ``source`` (unreadable ones left out)."""

    def lookup(indices: list[int]) -> dict[int, Tensor]:
        got = source.read(indices, scale)
        return {int(i): f for i, f in zip(got.index, got.frames)}

    return lookup


def local_foreground_on(b: BuildConfig, background: Background | None) -> bool:
    """Whether stage 1 (and stage 2's fusion) use :func:`local_weight`: ``build.foreground`` on,
    ``moving_camera=local``, and the clip's background model finds the camera moving (a clip with fewer than 3
    searched frames has no model, and no foreground of either kind)."""
    g = b.foreground
    return bool(g.enabled) and g.moving_camera == "local" and (background is not None and background.camera_moving)
