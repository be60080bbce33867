"""The full tracker (model building + detection) on every clip: side-agnostic strict PCP per part against the
reference, for the default settings (the cross-validated ``preset=default``), ``preset=hand_set`` (the
hand-set values tuning started from) and ``preset=thesis``.

    python -m experiments.detection                                  # every clip, every preset
    python -m experiments.detection --clips sports2d_walk_wall.mp4 --presets default
    python -m experiments.detection --jobs 2 -- detect.k=0.3         # Hydra overrides after "--"
    python -m experiments.detection --clips sports2d_walk_wall.mp4 --presets default \
        "detect.flank_weight=thesis" "detect.fuse_foreground=off" --name detection_ablation
                                      # a --presets entry with "=" is a set of overrides (an ablation row)

Clips: the synthetic walk and mixed clips (exact truth, far parts hidden more than half scored as not
visible) and every clip of ../shared/data/clips (MediaPipe reference; PCP over the frames where the reference
sees the person). ``empty_torso`` is the fraction of the last 40 frames of sports2d_walk_wall.mp4 (an empty
scene) that report a torso. With ``--stills``, an overlay still of the best-tracked frame of those clips
(default preset) in docs/figures/detection_<clip>.jpg.

Model building runs once per clip and configuration (:func:`experiments.common.cached_build`; ``preset=thesis``
has its own), so ``seconds`` is the detection stage.

Publishes docs/results/<name>.{csv,md} (every row; markers ``<name>``, default ``detection``) and, for the main
table (``--name detection``) when the default preset ran, the default preset's rows as docs/results/accuracy.{csv,md}
(markers ``accuracy``; also for another ``--name`` with ``--accuracy``), into docs/results.md and README.md where
they hold the markers.
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
from pathlib import Path

from experiments.common import (
    DATA,
    TYPES,
    all_clips,
    available,
    clip_input,
    command_line,
    publish,
    run_jobs,
    track_config,
    track_scored,
    write_still,
)

SYNTHETIC = ["synthetic:walk", "synthetic:mixed"]
PRESETS = ["default", "hand_set", "thesis"]
DOCS = ("docs/results.md", "README.md")
KEYS = [
    "clip",
    "preset",
    *TYPES,
    "torso_found",
    "empty_torso",
    "people",
    "matched",
    "primary_overall",
    "second",
    "second_track",
    "frames",
    "seconds",
    "error",
]
#: The columns of the default preset's table.
ACCURACY = ["clip", *TYPES, "frames", "error"]


def preset_overrides(preset: str, overrides=()) -> list[str]:
    """The Hydra overrides of a ``--presets`` entry: ``preset=<name>`` (none for ``default``), or the entry's own
    space-separated overrides when it holds ``=`` (an ablation row); then ``overrides``."""
    if "=" in preset:
        return preset.split() + list(overrides)
    return ([f"preset={preset}"] if preset != "default" else []) + list(overrides)


def run(job: tuple[str, str, list[str], str | None]) -> dict:
    """One clip under one preset: the row of the table (and the overlay still ``job[3]``, a figure name)."""
    name, preset, overrides, still = job

    cfg = track_config(preset_overrides(preset, overrides))
    with tempfile.TemporaryDirectory() as tmp:
        path, ref, ph = clip_input(name, Path(tmp))
        cfg.processing.input_person_height = ph
        got, res = track_scored(name, path, ref, cfg)
        row: dict = {"clip": name, "preset": preset, **got}
        if res is None:
            return row
        if name == "sports2d_walk_wall.mp4":
            import torch

            tracks = [t for _, t in res.people] or [res.track]  # a torso of anyone
            anyone = torch.stack([t.present[-40:, 0] for t in tracks]).any(0)
            row["empty_torso"] = round(float(anyone.float().mean()), 3)
        truth = path.parent / f"{name.replace(':', '_')}_truth.json"
        if name.startswith("synthetic:") and truth.exists():
            row.update(_second_person(res, truth))
        if still:
            _still(res, ref, still)
    return row


def _second_person(res, truth_path: Path) -> dict:
    """For a synthetic clip of two people: the second true person's strict overall PCP on the track assigned to
    it (``second``) and that track's id (``second_track``; empty when no track is assigned); nothing for a clip
    of one person."""
    from torchpose.eval.datasets import load_references
    from torchpose.eval.metrics import evaluate

    truths = load_references(truth_path)
    if len(truths) < 2:
        return {}
    m = evaluate(res.poses_file(), truths)
    t = [x for x in m["truth_people"] if x["id"] == truths[1][0]][0]
    overall = t["strict"]["overall"]
    return {"second": None if overall is None else round(float(overall), 4), "second_track": t["matched_person"]}


def _still(res, ref, name: str) -> None:
    """The overlay of the reference frame where the most parts are found (with the frame index drawn)."""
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
    write_still(img, name)


def still_name(clip: str) -> str:
    """The figure name of a clip's overlay still."""
    return f"detection_{Path(clip).stem.replace(':', '_')}.jpg"


def write_tables(rows: list[dict], name: str = "detection", command: str | None = None, accuracy: bool = False) -> None:
    """Publish the full table as ``name`` and, for the main table (``detection``) or with ``accuracy``, the
    default preset's rows as the ``accuracy`` table."""
    publish(name, rows, KEYS, command, docs=DOCS)
    default = [r for r in rows if r.get("preset") == "default"]
    if default and (name == "detection" or accuracy):
        publish("accuracy", default, ACCURACY, command, docs=DOCS)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", nargs="*", default=None, help="default: synthetic walk/mixed + every real clip")
    ap.add_argument("--presets", nargs="*", default=PRESETS)
    ap.add_argument("--jobs", type=int, default=1, help="clips run in parallel (one torch thread each)")
    ap.add_argument("--name", default="detection", help="the table's name in docs/results")
    ap.add_argument("--stills", nargs="*", default=[], help="clips to save an overlay still of (default preset)")
    ap.add_argument("--accuracy", action="store_true", help="also publish the default rows as the accuracy table")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    clips = available(a.clips or all_clips(SYNTHETIC))
    if not clips:
        print(f"no clips: {DATA / 'clips'} is absent")
    jobs = [
        (name, preset, a.overrides, still_name(name) if preset == "default" and name in a.stills else None)
        for preset in a.presets
        for name in clips
    ]
    rows = []
    for row in run_jobs(run, jobs, a.jobs):
        print(json.dumps(row), flush=True)
        rows.append(row)
    write_tables(rows, a.name, command_line("detection", argv), a.accuracy)


if __name__ == "__main__":
    main()
