"""Model building (stage 1) on synthetic and real clips: chosen frame, its stylised pose's PCP against the
reference, and how well the learned appearance tells the person's pixels from the rest.

    python -m experiments.model_building                       # default clips, default config
    python -m experiments.model_building --clips sports2d_walk_wall.mp4 --figures
    python -m experiments.model_building -- build.k=2.0       # Hydra overrides after "--"

Stage 1 runs here (not from the cache), so ``seconds`` is its time. The synthetic clips' truth counts every
part in the image (``min_visible=0``). Publishes docs/results/<name>.{csv,md} (default ``model_building``;
markers of the same name), and with ``--figures`` the stage's pictures for the first real clip as
docs/figures/model_building_<clip>.png (:mod:`experiments.figures_model_building`).
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
from pathlib import Path

from experiments.common import DATA, available, clip_input, command_line, publish, track_config

DEFAULT_CLIPS = [
    "synthetic:walk",
    "synthetic:mixed",
    "sports2d_walk_wall.mp4",
    "haggui_walk3",
    "sports2d_run.mp4",
    "haggui_walk1",
    "davis_parkour",
]
KEYS = [
    "clip",
    "frames_searched",
    "found",
    "best_frame",
    "person_height_px",
    "pcp_strict",
    *[f"pcp_{t}" for t in ("torso", "head", "upper_arm", "lower_arm", "upper_leg", "lower_leg")],
    "appearance_auc",
    "appearance_bal_acc",
    "seconds",
    "error",
]


def run_clip(name: str, cfg, tmp: Path) -> dict:
    from torchpose.core.types import Track
    from torchpose.eval.metrics import pcp_one_arm, sticks_from_track
    from torchpose.io.video import VideoSource
    from torchpose.model.appearance import classification_accuracy
    from torchpose.ops.raster import rect_masks
    from torchpose.stage1.build import build_model
    from torchpose.tracker import processing_scale

    path, ref, ph = clip_input(name, tmp, min_visible=0.0)
    cfg.processing.input_person_height = ph
    src = VideoSource(path)
    scale = processing_scale(src, cfg.processing)
    t0 = time.perf_counter()
    res = build_model(src, cfg, scale)
    seconds = time.perf_counter() - t0
    i = ref.index.tolist().index(res.best_frame)
    pose = Track.from_poses([res.pose]).scale(1.0 / scale)
    pe, pp = sticks_from_track(pose)
    r = pcp_one_arm(pe, pp, ref.ends[i : i + 1], ref.visible[i : i + 1])
    # appearance: "any part > 0.5" against the reference puppet (rasterised reference sticks) of other frames
    rtrack = ref.to_track()
    test = [j for j in range(0, len(ref.index), max(1, len(ref.index) // 8)) if ref.visible[j].any()][:8]
    chunk = src.read([int(ref.index[j]) for j in test], scale)
    accs = []
    for k, j in enumerate(test):
        fr = chunk.frames[k].float() / 255
        rr = rtrack[j : j + 1].scale(scale)
        m = rect_masks(rr.rects[0], fr.shape[-2], fr.shape[-1])[rr.present[0]].any(0)
        accs.append(classification_accuracy(res.appearance, fr, m))
    mean = lambda key: sum(a[key] for a in accs) / max(len(accs), 1)
    found = sum(1 for row in res.frame_scores if row["found"])
    return {
        "clip": name,
        "frames_searched": len({row["index"] for row in res.frame_scores}),
        "found": found,
        "best_frame": res.best_frame,
        "person_height_px": round(res.person_height / scale, 1),
        "pcp_strict": round(r.overall, 3),
        **{f"pcp_{t}": (None if r.rates[t] != r.rates[t] else round(r.rates[t], 2)) for t in r.rates},
        "appearance_auc": round(mean("auc"), 3),
        "appearance_bal_acc": round(mean("balanced_accuracy"), 3),
        "seconds": round(seconds, 1),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", nargs="*", default=DEFAULT_CLIPS)
    ap.add_argument("--name", default="model_building", help="the table's name in docs/results")
    ap.add_argument("--figures", action="store_true")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in available(a.clips):
            try:
                row = run_clip(name, track_config(a.overrides), Path(tmp))
            except Exception as e:  # noqa: BLE001 - report and go on with the other clips
                row = {"clip": name, "error": f"{type(e).__name__}: {e}"}
            print(json.dumps(row))
            rows.append(row)
    publish(a.name, rows, KEYS, command_line("model_building", argv))
    if a.figures:
        from experiments.figures_model_building import make_figures

        real = next((c for c in a.clips if not c.startswith("synthetic:")), None)
        if real:
            print(make_figures(DATA / "clips" / real, track_config(a.overrides)))


if __name__ == "__main__":
    main()
