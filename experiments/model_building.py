"""Model building (stage 1) on synthetic and real clips: chosen frame, its stylised pose's PCP against the
reference, and how well the learned appearance tells the person's pixels from the rest.

    python experiments/model_building.py                       # default clips, default config
    python experiments/model_building.py --clips sports2d_walk_wall.mp4 --figures
    python experiments/model_building.py -- build.k=2.0       # Hydra overrides after "--"

Writes experiments/results/model_building.csv (and .md), and with --figures the stage's pictures for the
first real clip into experiments/results/model_building_<clip>.png.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path


REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
RESULTS = REPO / "experiments" / "results"
DEFAULT_CLIPS = ["synthetic:walk", "synthetic:mixed", "sports2d_walk_wall.mp4", "haggui_walk3", "sports2d_run.mp4",
                 "haggui_walk1", "davis_parkour"]


def compose(overrides):
    from hydra import compose as hcompose, initialize_config_dir

    from torchpose.cli import conf_dir

    with initialize_config_dir(conf_dir(), version_base="1.3"):
        return hcompose("track", overrides=["video=none"] + list(overrides))


def synthetic(motion: str, tmp: Path):
    from torchpose.eval.synth import SynthConfig, render_clip, write_clip

    clip = render_clip(SynthConfig(motion=motion, num_frames=48))
    path = write_clip(clip, tmp / f"synthetic_{motion}.mp4", truth_path=tmp / f"synthetic_{motion}_truth.json")
    from torchpose.eval.datasets import load_reference

    return path, load_reference(tmp / f"synthetic_{motion}_truth.json"), float(SynthConfig().person_height)


def run_clip(name: str, cfg, tmp: Path) -> dict:
    from torchpose.stage1.build import build_model
    from torchpose.eval.datasets import find_reference, load_reference
    from torchpose.io.video import VideoSource
    from torchpose.eval.metrics import pcp_one_arm, sticks_from_track
    from torchpose.tracker import processing_scale
    from torchpose.core.types import Track
    from torchpose.model.appearance import classification_accuracy
    from torchpose.ops.raster import rect_masks

    if name.startswith("synthetic:"):
        path, ref, ph = synthetic(name.split(":", 1)[1], tmp)
        cfg.processing.input_person_height = ph
    else:
        path = DATA / "clips" / name
        ref = load_reference(find_reference(path))
        cfg.processing.input_person_height = None
    src = VideoSource(path)
    scale = processing_scale(src, cfg)
    t0 = time.perf_counter()
    res = build_model(src, cfg, scale)
    seconds = time.perf_counter() - t0
    i = ref.index.tolist().index(res.best_frame)
    pose = Track.from_poses([res.pose]).scale(1.0 / scale)
    pe, pp = sticks_from_track(pose)
    r = pcp_one_arm(pe, pp, ref.ends[i:i + 1], ref.visible[i:i + 1])
    # appearance: "any part > 0.5" against the reference puppet (rasterised reference sticks) of other frames
    rtrack = ref.to_track()
    test = [j for j in range(0, len(ref.index), max(1, len(ref.index) // 8)) if ref.visible[j].any()][:8]
    chunk = src.read([int(ref.index[j]) for j in test], scale)
    accs = []
    for k, j in enumerate(test):
        fr = chunk.frames[k].float() / 255
        rr = rtrack[j:j + 1].scale(scale)
        m = rect_masks(rr.rects[0], fr.shape[-2], fr.shape[-1])[rr.present[0]].any(0)
        accs.append(classification_accuracy(res.appearance, fr, m))
    mean = lambda key: sum(a[key] for a in accs) / max(len(accs), 1)
    found = sum(1 for row in res.frame_scores if row["found"])
    return {
        "clip": name, "frames_searched": len({row["index"] for row in res.frame_scores}), "found": found,
        "best_frame": res.best_frame, "person_height_px": round(res.person_height / scale, 1),
        "pcp_strict": round(r.overall, 3), **{f"pcp_{t}": (None if r.rates[t] != r.rates[t] else round(r.rates[t], 2)) for t in r.rates},
        "appearance_auc": round(mean("auc"), 3), "appearance_bal_acc": round(mean("balanced_accuracy"), 3),
        "seconds": round(seconds, 1),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", nargs="*", default=DEFAULT_CLIPS)
    ap.add_argument("--out", default=str(RESULTS / "model_building"))
    ap.add_argument("--figures", action="store_true")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    import tempfile

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.clips:
            if not name.startswith("synthetic:") and not (DATA / "clips" / name).exists():
                print(f"skip {name}: not in {DATA / 'clips'}")
                continue
            try:
                row = run_clip(name, compose(a.overrides), Path(tmp))
            except Exception as e:  # noqa: BLE001 - report and go on with the other clips
                row = {"clip": name, "error": f"{type(e).__name__}: {e}"}
            print(json.dumps(row))
            rows.append(row)
    from tables import write_rows

    keys = sorted({k for r in rows for k in r}, key=lambda k: list(rows[0]).index(k) if k in rows[0] else 99)
    write_rows(rows, Path(a.out), keys)
    if a.figures:
        from figures_model_building import make_figures  # noqa: E402

        real = next((c for c in a.clips if not c.startswith("synthetic:")), None)
        if real:
            make_figures(DATA / "clips" / real, compose(a.overrides), RESULTS / f"model_building_{Path(real).stem}.png")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    main()
