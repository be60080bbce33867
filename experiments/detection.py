"""The full tracker (model building + detection) on every clip: side-agnostic strict PCP per part against the
reference, for the default settings (the cross-validated ``preset=default``), ``preset=hand_set`` (the group
files' values before tuning) and ``preset=thesis``.

    python experiments/detection.py                                  # every clip, default + thesis
    python experiments/detection.py --clips sports2d_walk_wall.mp4 --presets default
    python experiments/detection.py --jobs 2 -- detect.k=0.3         # Hydra overrides after "--"
    python experiments/detection.py --clips sports2d_walk_wall.mp4 --presets default \
        "detect.flank_weight=thesis" "detect.fuse_foreground=off" --out experiments/results/detection_ablation
                                      # a --presets entry with "=" is a set of overrides (an ablation row)

Clips: the synthetic walk and mixed clips (exact truth, far parts hidden more than half scored as not
visible) and every clip of ../shared/data/clips (MediaPipe reference; PCP over the frames where the reference
sees the person). ``empty_torso`` is the fraction of the last 40 frames of sports2d_walk_wall.mp4 (an empty
scene) that report a torso. With ``--stills``, an overlay still of the best-tracked frame of two clips.

Model building runs once per clip and configuration (cached by experiments/cache.py; ``preset=thesis`` has its
own), so ``seconds`` is the detection stage of the run.

Writes experiments/results/detection.csv and detection.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cache import cached_build, compose  # noqa: E402,F401 (compose: used by temporal.py too)
from tables import write_rows  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
RESULTS = REPO / "experiments" / "results"
SYNTHETIC = ["synthetic:walk", "synthetic:mixed"]
TYPES = ("torso", "head", "upper_arm", "lower_arm", "upper_leg", "lower_leg", "overall")


def all_clips() -> list[str]:
    real = sorted(p.name for p in (DATA / "clips").iterdir()) if (DATA / "clips").exists() else []
    return SYNTHETIC + real


def synthetic(motion: str, tmp: Path):
    from torchpose.eval.datasets import load_reference
    from torchpose.eval.synth import SynthConfig, render_clip, write_clip

    sc = SynthConfig(motion=motion, num_frames=48, seed=0, min_visible=0.5)
    clip = render_clip(sc)
    path = write_clip(clip, tmp / f"synthetic_{motion}.mp4", truth_path=tmp / f"synthetic_{motion}_truth.json")
    return path, load_reference(tmp / f"synthetic_{motion}_truth.json"), float(sc.person_height)


def run(job: tuple[str, str, list[str], str | None, int]) -> dict:
    name, preset, overrides, still, threads = job
    import torch

    if threads:
        torch.set_num_threads(threads)
    from torchpose.eval.datasets import find_reference, load_reference
    from torchpose.core.errors import TorchposeError
    from torchpose.tracker import Tracker

    if "=" in preset:  # an ablation: a space-separated list of overrides on top of the defaults
        ov = preset.split() + list(overrides)
    else:
        ov = ([f"preset={preset}"] if preset != "default" else []) + list(overrides)
    cfg = compose(ov)
    with tempfile.TemporaryDirectory() as tmp:
        if name.startswith("synthetic:"):
            path, ref, ph = synthetic(name.split(":", 1)[1], Path(tmp))
            cfg.processing.input_person_height = ph
        else:
            path = DATA / "clips" / name
            ref = load_reference(find_reference(path))
        row: dict = {"clip": name, "preset": preset}
        try:
            build = cached_build(path, cfg, name)
            t0 = time.perf_counter()
            res = Tracker(cfg).track(path, build=build)
        except TorchposeError as e:
            return {**row, "error": str(e)}
        row["seconds"] = round(time.perf_counter() - t0, 1)
        row["frames"] = len(res.track)
        row.update(scores(res, ref))
        if name == "sports2d_walk_wall.mp4":
            row["empty_torso"] = round(float(res.track.present[-40:, 0].float().mean()), 3)
        if still:
            _still(res, ref, Path(still))
    return row


def scores(res, ref) -> dict:
    """Side-agnostic strict PCP per part type and overall of a tracker result against a reference (None where
    nothing is counted), and ``torso_found``: the fraction of all frames with a torso."""
    from torchpose.eval.metrics import evaluate

    m = evaluate(res.poses_file(), ref)
    out = {}
    for t in TYPES:
        v = m["strict"].get(t)
        out[t] = None if v is None or v != v else round(float(v), 3)
    out["torso_found"] = round(float(res.track.present[:, 0].float().mean()), 3)
    return out


def _still(res, ref, out: Path) -> None:
    """The overlay of the reference frame where the most parts are correct (with the frame index drawn)."""
    import numpy as np

    from torchpose.io.video import draw_label, draw_pose

    best, best_n = None, -1
    for j in range(0, len(ref.index), max(1, len(ref.index) // 40)):
        if not ref.visible[j].any():
            continue
        f = int(ref.index[j])
        rows = [i for i in range(len(res.track)) if int(res.track.index[i]) == f]
        if not rows:
            continue
        n = int(res.track.present[rows[0]].sum())
        if n > best_n:
            best, best_n = (rows[0], f), n
    if best is None:
        return
    i, f = best
    img = res.source.read([f]).frames[0].permute(1, 2, 0).numpy().copy()
    draw_pose(img, res.track, i)
    draw_label(img, f"frame {f}")
    import cv2

    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), np.ascontiguousarray(img[..., ::-1]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", nargs="*", default=None, help="default: synthetic walk/mixed + every real clip")
    ap.add_argument("--presets", nargs="*", default=["default", "hand_set", "thesis"])
    ap.add_argument("--jobs", type=int, default=1, help="clips run in parallel (one torch thread each)")
    ap.add_argument("--out", default=str(RESULTS / "detection"))
    ap.add_argument("--stills", nargs="*", default=[], help="clips to save an overlay still of (default preset)")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    clips = a.clips or all_clips()
    jobs = []
    for preset in a.presets:
        for name in clips:
            if not name.startswith("synthetic:") and not (DATA / "clips" / name).exists():
                print(f"skip {name}: not in {DATA / 'clips'}")
                continue
            still = None
            if preset == "default" and name in a.stills:
                still = str(RESULTS / f"detection_{Path(name).stem.replace(':', '_')}.jpg")
            jobs.append((name, preset, a.overrides, still, 1 if a.jobs > 1 else 0))
    rows = []
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            for row in ex.map(run, jobs):
                print(json.dumps(row), flush=True)
                rows.append(row)
    else:
        for job in jobs:
            row = run(job)
            print(json.dumps(row), flush=True)
            rows.append(row)
    write_table(rows, Path(a.out))


def write_table(rows: list[dict], out: Path) -> None:
    write_rows(rows, out, ["clip", "preset", *TYPES, "torso_found", "empty_torso", "frames", "seconds", "error"])

if __name__ == "__main__":
    main()
