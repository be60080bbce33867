"""How much of detection's error is model building's: the tracker with stage 1 as it is, and with stage 1's pose
replaced by the reference pose of the same frame (an oracle model building), on every real clip.

    python -m experiments.oracle_build                                   # every real clip
    python -m experiments.oracle_build --clips synthetic:walk             # a synthetic clip (exact truth)
    python -m experiments.oracle_build --clips haggui_walk3 --name oracle_build_haggui_walk3 \
        -- detect.fuse_moving_foreground=true
    python -m experiments.oracle_build --clips haggui_walk3 --spread 12   # also 12 other frames' oracles

For each clip, stage 1 runs as usual (:func:`experiments.common.cached_build`) and detection tracks every frame
with its result ("stage1" rows). Then the oracle: the frame stage 1 chose (or, when the reference does not see the
torso there, the nearest frame where it does), the reference sticks of that frame as the pose (rectangles of the
body model's widths, at the height whose torso has the reference torso's length), and the appearance models
fitted on that pose exactly as model building fits them (``build.appearance``); everything else of stage 1
(background, moving-camera foreground) is kept. Detection then runs again with the same settings ("oracle"
rows). Both are scored as experiments/detection.py scores (side-agnostic strict PCP against the MediaPipe
reference, over the frames where it sees the person). With ``--spread K`` the oracle is also built on K frames
spread evenly over those where the reference sees the torso ("spread" rows), since which frame the appearance
comes from matters as much as whether its pose is right. The oracle is an upper bound for a better stage 1, not
a method: the tracker never sees the reference.

Publishes docs/results/<name>.{csv,md} (default ``oracle_build``; markers of the same name).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import tempfile
import time
from pathlib import Path
from typing import Iterator

from experiments.common import (
    DATA,
    TYPES,
    available,
    cached_build,
    clip_input,
    command_line,
    publish,
    real_clips,
    scores,
    track_config,
)

KEYS = ["clip", "mode", "frame", "height", *TYPES, "torso_found", "seconds", "parts", "error"]


def torso_rows(ref) -> list[int]:
    """The reference rows whose reference sees the torso."""
    return ref.visible[:, 0].nonzero().flatten().tolist()


def oracle_frame(ref, chosen: int) -> int:
    """Reference row of the frame nearest to ``chosen`` (stage 1's frame) whose reference sees the torso."""
    rows = torso_rows(ref)
    if not rows:
        raise ValueError("the reference never sees the torso")
    return min(rows, key=lambda j: (abs(int(ref.index[j]) - chosen), int(ref.index[j])))


def oracle_build(build, source, ref, row: int, cfg):
    """``build`` with its pose replaced by the reference sticks of reference row ``row`` (processing pixels) and
    the appearance models refitted on them as :func:`torchpose.stage1.build.build_model` fits them."""
    import torch

    from torchpose.core.body import PARTS, Body, part_type
    from torchpose.core.types import Pose, Rects
    from torchpose.io.video import to_float
    from torchpose.model.appearance import fit_appearance

    scale = build.scale
    frame = int(ref.index[row])
    ends = ref.ends[row].float() * scale  # (10, 2, 2), proximal end first
    present = ref.visible[row].bool()
    torso = float(torch.linalg.vector_norm(ends[0, 1] - ends[0, 0]))
    height = torso / float(cfg.body.proportions.torso.length)
    body = Body.from_config(cfg.body, person_height=height)
    rects = Rects.from_ends(ends, body.width.float())
    pose = Pose(rects, present.float(), present, frame)
    img = to_float(source.read([frame], scale).frames[0], "cpu")
    ap = cfg.build.appearance
    gen = torch.Generator().manual_seed(cfg.seed)
    model = fit_appearance(
        img,
        rects,
        present,
        space=str(ap.space),
        negatives=str(ap.negatives),
        max_negatives=int(ap.max_negatives),
        generator=gen,
    )
    parts = sorted({part_type(PARTS[p]) for p in range(len(PARTS)) if bool(present[p])})
    return dataclasses.replace(
        build, best_frame=frame, person_height=height, pose=pose, appearance=model, body=body
    ), parts


def spread_rows(ref, k: int) -> list[int]:
    """``k`` reference rows spread evenly over those whose reference sees the torso."""
    rows = torso_rows(ref)
    if k <= 0 or not rows:
        return []
    k = min(k, len(rows))
    return [rows[round(i * (len(rows) - 1) / max(1, k - 1))] for i in range(k)]


def run(name: str, overrides: list[str], spread: int = 0) -> Iterator[dict]:
    """The clip's rows, each as soon as it is measured: "stage1", "oracle", then the ``spread`` rows."""
    with tempfile.TemporaryDirectory() as tmp:
        path, ref, ph = clip_input(name, Path(tmp))
        cfg = track_config(overrides)
        cfg.processing.input_person_height = ph
        yield from _rows(name, path, ref, cfg, spread)


def _rows(name: str, path, ref, cfg, spread: int) -> Iterator[dict]:
    from torchpose.core.errors import TorchposeError
    from torchpose.io.video import VideoSource
    from torchpose.tracker import Tracker

    base = {"clip": name}
    try:
        build = cached_build(path, cfg, name)
    except TorchposeError as e:
        yield {**base, "mode": "stage1", "error": str(e)}
        return
    tracker = Tracker(cfg)
    t0 = time.perf_counter()
    res = tracker.track(path, build=build)
    yield {
        **base,
        "mode": "stage1",
        "frame": build.best_frame,
        "height": round(build.person_height, 1),
        **scores(res, ref),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    source = VideoSource(path)
    todo = [("oracle", oracle_frame(ref, build.best_frame))] + [("spread", j) for j in spread_rows(ref, spread)]
    for mode, row in todo:
        ob, parts = oracle_build(build, source, ref, row, cfg)
        t0 = time.perf_counter()
        res = tracker.track(path, build=ob)
        yield {
            **base,
            "mode": mode,
            "frame": ob.best_frame,
            "height": round(ob.person_height, 1),
            **scores(res, ref),
            "seconds": round(time.perf_counter() - t0, 1),
            "parts": " ".join(parts),
        }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", nargs="*", default=None, help="default: every clip of ../shared/data/clips")
    ap.add_argument("--spread", type=int, default=0, help="oracles on this many more frames per clip")
    ap.add_argument("--name", default="oracle_build", help="the table's name in docs/results")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    clips = available(a.clips or real_clips())
    if not clips:
        print(f"no clips: {DATA / 'clips'} is absent")
        return
    rows = []
    for name in clips:
        for r in run(name, a.overrides, a.spread):
            print(json.dumps(r), flush=True)
            rows.append(r)
    publish(a.name, rows, KEYS, command_line("oracle_build", argv))


if __name__ == "__main__":
    main()
