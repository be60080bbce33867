"""Stage 1 with a person detector's boxes as the edge weight: would a person cue get issue 3's two real clips over
0.8? A measured prototype, not a config value.

    python experiments/person_prior.py                     # every real clip, modes off / box / max
    python experiments/person_prior.py --clips haggui_walk3 --modes off box

For each clip, model building runs at the default settings with its edge weight replaced:

- ``off``: stage 1 as it is (the foreground weighting of ``build.foreground``);
- ``box``: the edges weighted by the union of the person detector's boxes on that frame (1 inside, 0 outside; a
  frame with no box has no edges, so no pose), for every clip, still camera or not;
- ``max``: where the camera moves, the larger of the moving-camera foreground and the box mask (a still-camera
  clip keeps its clip-wide foreground: its row is the ``off`` row).

The detector is OpenCV's HOG people detector (Dalal and Triggs 2005, ``cv2.HOGDescriptor_getDefaultPeopleDetector``,
64x128 windows over an image pyramid), run on each searched frame at a scale where a person of a quarter of the
frame's height fills the window. OpenCV 5's main module has no HOG (opencv-python-headless, the project's
dependency); opencv-contrib-python-headless of the same version has it. So this script runs in its own venv:

    python3 -m venv .venv-hog && .venv-hog/bin/pip install torch==2.13.0 && .venv-hog/bin/pip install -e .
    .venv-hog/bin/pip uninstall -y opencv-python-headless
    .venv-hog/bin/pip install --no-deps --force-reinstall opencv-contrib-python-headless==5.1.0.95
    .venv-hog/bin/python experiments/person_prior.py

Each chosen pose, and every found pose, is scored as experiments/frame_choice.py scores them (strict one-arm PCP
against the MediaPipe reference of its frame, parts the reference sees). Stage 1 is not cached here (the patched
weight is not part of the config). Writes experiments/results/person_prior.csv and .md.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path
from typing import Iterator

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cache import DATA, compose  # noqa: E402
from detection import RESULTS  # noqa: E402
from torchpose.core.body import PART_TYPES  # noqa: E402
from frame_choice import pose_pcps  # noqa: E402
from tables import write_rows  # noqa: E402

CLIPS = ["sports2d_walk_wall.mp4", "haggui_walk3", "haggui_walk1", "haggui_walk2", "sports2d_run.mp4",
         "davis_parkour", "jhmdb_goalkeeper", "davis_dance_twirl"]
MODES = ("off", "box", "max")


def hog_detector():
    """OpenCV's HOG people detector; exits with one line when this OpenCV has none."""
    import cv2

    if not hasattr(cv2, "HOGDescriptor"):
        raise SystemExit(f"OpenCV {cv2.__version__} has no HOGDescriptor: install opencv-contrib-python-headless "
                         f"of the same version in place of opencv-python-headless (this script's docstring)")
    hog = cv2.HOGDescriptor()
    hog.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())
    return hog


def hog_boxes(source, index: list[int], min_fraction: float = 0.25, window_person: float = 96.0,
              hog=None) -> dict[int, list[tuple[float, float, float, float, float]]]:
    """The HOG detector's boxes ``{frame: [(x, y, w, h, score), ...]}`` (input pixels, every box
    ``detectMultiScale`` keeps at hit threshold 0) on the frames ``index`` of ``source``, each read at the scale
    where a person ``min_fraction`` of the frame's height tall is ``window_person`` pixels (the person inside the
    detector's 128-pixel window), or at the input scale if that is smaller."""
    import numpy as np

    hog = hog or hog_detector()
    s = min(1.0, window_person / (min_fraction * source.height))
    got = source.read(list(index), s)
    out = {}
    for t, f in zip(got.index.tolist(), got.frames):
        fr = np.ascontiguousarray(f.permute(1, 2, 0).numpy()[..., ::-1])
        rects, w = hog.detectMultiScale(fr, hitThreshold=0, winStride=(8, 8), padding=(16, 16), scale=1.05)
        w = np.asarray(w, dtype=float).ravel()
        out[int(t)] = [tuple(float(v) / s for v in r) + (float(x),) for r, x in zip(rects, w)]
    return out


def box_weight(boxes: dict[int, list[tuple]], index: list[int], shape: tuple[int, int], scale: float):
    """Edge weight ``(T, H, W)``: 1 inside any box of frame ``index[i]`` (input pixels, times ``scale`` to the
    ``(H, W)`` processing frame), 0 elsewhere and on frames without a box."""
    import torch

    H, W = shape
    m = torch.zeros(len(index), H, W)
    for i, t in enumerate(index):
        for x, y, w, h, _ in boxes.get(int(t), []):
            x0, y0 = max(0, int(round(x * scale))), max(0, int(round(y * scale)))
            x1, y1 = min(W, int(round((x + w) * scale))), min(H, int(round((y + h) * scale)))
            m[i, y0:y1, x0:x1] = 1.0
    return m


@contextlib.contextmanager
def person_prior(boxes: dict[int, list[tuple]], scale: float, mode: str) -> Iterator[None]:
    """Model building (:func:`torchpose.stage1.build.build_model`) with its edge weight replaced per ``mode`` (module
    docstring) while the context is open: ``box`` turns the per-frame weight on for every clip and returns the
    box mask, ``max`` keeps the moving-camera switch and returns the larger of its foreground and the mask."""
    import torch

    import torchpose.stage1.build as B

    if mode == "off":
        yield
        return
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, not {mode!r}")
    on, weight = B.local_foreground_on, B.local_weight

    def local_on(b, background):
        return True if mode == "box" else on(b, background)

    def local_weight(frames_u8, index, lookup, num_frames, g, device="cpu", cache=None):
        m = box_weight(boxes, index, tuple(frames_u8.shape[-2:]), scale).to(device)
        if mode == "box":
            return m
        return torch.maximum(weight(frames_u8, index, lookup, num_frames, g, device, cache), m)

    B.local_foreground_on, B.local_weight = local_on, local_weight
    try:
        yield
    finally:
        B.local_foreground_on, B.local_weight = on, weight


def chosen_parts(build, ref) -> dict[str, float]:
    """Per-part-type PCP of the chosen pose (the columns of experiments/model_building.py's table)."""
    from torchpose.eval.metrics import pcp_one_arm, sticks_from_track
    from torchpose.core.types import Track

    i = ref.index.tolist().index(int(build.best_frame))
    pe, pp = sticks_from_track(Track.from_poses([build.pose]).scale(1.0 / build.scale))
    r = pcp_one_arm(pe, pp, ref.ends[i:i + 1], ref.visible[i:i + 1])
    return {t: round(v, 3) for t, v in r.rates.items() if v == v}


def run_clip(name: str, modes=MODES, overrides=()) -> Iterator[dict]:
    """One row per mode for clip ``name`` (a folder or file under ../shared/data/clips)."""
    import torch

    from torchpose.stage1.build import build_model
    from torchpose.stage1.frames import search_indices
    from torchpose.eval.datasets import find_reference, load_reference
    from torchpose.core.errors import TorchposeError
    from torchpose.io.video import VideoSource
    from torchpose.tracker import processing_scale

    torch.set_num_threads(1)
    cfg = compose(list(overrides))
    path = DATA / "clips" / name
    source = VideoSource(path)
    ref = load_reference(find_reference(path))
    scale = processing_scale(source, cfg)
    index = search_indices(source.num_frames, cfg.build)
    t0 = time.perf_counter()
    boxes = hog_boxes(source, index) if any(m != "off" for m in modes) else {}
    hog_s = time.perf_counter() - t0
    for mode in modes:
        row = {"clip": name, "mode": mode, "searched": len(index),
               "with_box": sum(bool(boxes.get(t)) for t in index) if mode != "off" else None,
               "hog_s": round(hog_s, 1) if mode != "off" else None}
        t0 = time.perf_counter()
        try:
            with person_prior(boxes, scale, mode):
                build = build_model(source, cfg, scale)
        except TorchposeError as e:
            row.update(error=str(e).split(";")[0], s=round(time.perf_counter() - t0, 1))
            yield row
            continue
        pcp = pose_pcps(build, ref)
        moving = build.background is not None and build.background.camera_moving
        key = (int(build.best_frame), round(float(build.person_height), 3))
        row.update(camera="moving" if moving else "still", found=len(pcp), best_frame=int(build.best_frame),
                   height=round(float(build.person_height), 1), chosen=round(pcp[key], 3) if key in pcp else None,
                   **(chosen_parts(build, ref) if key in pcp else {}), best_found=round(max(pcp.values()), 3) if pcp else None,
                   right_found=sum(v >= 0.75 for v in pcp.values()), s=round(time.perf_counter() - t0, 1))
        yield row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", nargs="*", default=CLIPS)
    ap.add_argument("--modes", nargs="*", default=list(MODES), choices=MODES)
    ap.add_argument("--out", default=str(RESULTS / "person_prior"))
    ap.add_argument("overrides", nargs="*", help="Hydra overrides (after --)")
    a = ap.parse_args(argv)
    if any(m != "off" for m in a.modes):
        hog_detector()
    rows = []
    for name in a.clips:
        for row in run_clip(name, a.modes, a.overrides):
            rows.append(row)
            print(row, flush=True)
    for mode in a.modes:
        got = [r.get("chosen") or 0.0 for r in rows if r["mode"] == mode]  # no pose found counts as 0
        if got:
            rows.append({"clip": f"mean over {len(got)} clips", "mode": mode, "chosen": round(sum(got) / len(got), 3)})
    cols = ["clip", "mode", "camera", "searched", "with_box", "found", "right_found", "best_frame", "height", "chosen",
            *PART_TYPES, "best_found", "hog_s", "s", "error"]
    write_rows(rows, Path(a.out), cols)


if __name__ == "__main__":
    main()
