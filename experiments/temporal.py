"""Temporal pictorial structures (thesis 5.2.2, 6.2): single_frame, mode_parent (Algorithm 1) and
sample_marginal (Algorithm 2), each temporal variant with every motion model, on synthetic clips with fast
motion and distractors and on every clip of ../shared/data/clips.

    python -m experiments.temporal --jobs 2                 # everything, default settings
    python -m experiments.temporal --clips synthetic:fast:torso_arms:0 --jobs 2
    python -m experiments.temporal -- detect.k=0.3          # Hydra overrides after "--"
    python -m experiments.temporal --clips synthetic --name temporal_synthetic   # the 18 synthetic clips (or: real)

Per clip, model building runs once (:func:`experiments.common.cached_build`) and every variant reuses it (same
seed, same appearance model), so the rows differ only by the detection stage. Columns: side-agnostic strict PCP
per part; ``jitter``: the mean frame-to-frame displacement of the torso centre (input pixels, consecutive frames
where both the prediction and the reference have a torso) minus that of the reference (0 = as smooth as the
reference).

Publishes docs/results/<name>.{csv,md} (default ``temporal``), docs/figures/<name>.png (overall PCP per clip and
variant) and docs/results/<name>_summary.{csv,md}: per group of clips (the synthetic clips by distractor, the
real clips) and combination, the mean overall PCP, its difference from single_frame, and on how many clips it
is higher / lower than single_frame (by more than 0.005). Markers: ``<name>`` and ``<name>_summary``.
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
from pathlib import Path

from experiments.common import (
    TYPES,
    all_clips,
    available,
    bar_chart,
    cached_build,
    clip_input,
    command_line,
    markdown_table,
    publish,
    real_clips,
    run_jobs,
    strict_pcp,
    track_config,
)

#: synthetic:<motion>:<distractor>:<seed>
SYNTHETIC = (
    [f"synthetic:fast:lookalike:{s}" for s in range(8)]
    + [f"synthetic:fast:torso_arms:{s}" for s in range(8)]
    + ["synthetic:fast:puppet:0", "synthetic:fast:puppet:1"]
)
COMBOS = [
    ("single_frame", "none"),
    ("mode_parent", "none"),
    ("mode_parent", "bounded_velocity"),
    ("mode_parent", "gaussian_von_mises"),
    ("sample_marginal", "none"),
    ("sample_marginal", "bounded_velocity"),
    ("sample_marginal", "gaussian_von_mises"),
]
KEYS = ["clip", "variant", "motion", *TYPES, "jitter", "seconds", "error"]
SUMMARY_KEYS = ["clips", "variant", "motion", "n", "mean overall", "minus single_frame", "higher", "lower"]


def jitter(track, ref) -> float | None:
    """Mean torso-centre step of the prediction minus that of the reference, over consecutive frame pairs
    where both have a torso (input pixels)."""
    import torch

    pos = {int(i): k for k, i in enumerate(track.index.tolist())}
    steps_p, steps_r = [], []
    ridx = ref.index.tolist()
    centre_r = ref.ends[:, 0].mean(1)  # (T, 2) torso stick midpoint
    for a in range(len(ridx) - 1):
        f0, f1 = int(ridx[a]), int(ridx[a + 1])
        if f1 != f0 + 1 or not (ref.visible[a, 0] and ref.visible[a + 1, 0]):
            continue
        if f0 not in pos or f1 not in pos:
            continue
        i0, i1 = pos[f0], pos[f1]
        if not (track.present[i0, 0] and track.present[i1, 0]):
            continue
        steps_p.append(float(torch.linalg.vector_norm(track.rects.center[i1, 0] - track.rects.center[i0, 0])))
        steps_r.append(float(torch.linalg.vector_norm(centre_r[a + 1] - centre_r[a])))
    if not steps_p:
        return None
    return round(sum(steps_p) / len(steps_p) - sum(steps_r) / len(steps_r), 2)


def run_clip(job) -> list[dict]:
    """Every combination of :data:`COMBOS` on one clip (one model building)."""
    name, overrides, combos = job
    from torchpose.core.errors import TorchposeError
    from torchpose.tracker import Tracker

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cfg = track_config(list(overrides))
        path, ref, ph = clip_input(name, Path(tmp))
        cfg.processing.input_person_height = ph
        try:
            build = cached_build(path, cfg, name)
        except TorchposeError as e:
            return [{"clip": name, "variant": v, "motion": m, "error": str(e)} for v, m in combos]
        for variant, motion in combos:
            c = track_config([f"variant={variant}", f"motion={motion}", *overrides])
            c.processing.input_person_height = ph
            t0 = time.perf_counter()
            res = Tracker(c).track(path, build=build)
            row = {"clip": name, "variant": variant, "motion": motion, "seconds": round(time.perf_counter() - t0, 1)}
            row.update(strict_pcp(res.poses_file(), ref))
            row["jitter"] = jitter(res.track, ref)
            rows.append(row)
    return rows


def group(clip: str) -> str:
    """``synthetic:fast:lookalike`` for ``synthetic:fast:lookalike:3``; ``real`` for a clip of ../shared/data."""
    return clip.rsplit(":", 1)[0] if clip.startswith("synthetic:") else "real"


def summary_rows(rows: list[dict], tol: float = 0.005) -> list[dict]:
    """Per clip group and combination (:data:`SUMMARY_KEYS`): the mean overall PCP over the group's clips that
    ran, the difference from single_frame's mean, and the clips where it is higher / lower than single_frame
    by more than ``tol``."""
    ok = [r for r in rows if r.get("overall") is not None and not r.get("error")]
    single = {r["clip"]: r["overall"] for r in ok if r["variant"] == "single_frame"}
    out = []
    for g in dict.fromkeys(group(r["clip"]) for r in ok):
        for v, m in dict.fromkeys((r["variant"], r["motion"]) for r in ok):
            rs = [
                r
                for r in ok
                if group(r["clip"]) == g and r["variant"] == v and r["motion"] == m and r["clip"] in single
            ]
            if not rs:
                continue
            mean = sum(r["overall"] for r in rs) / len(rs)
            base = sum(single[r["clip"]] for r in rs) / len(rs)
            out.append(
                {
                    "clips": g,
                    "variant": v,
                    "motion": m,
                    "n": len(rs),
                    "mean overall": f"{mean:.3f}",
                    "minus single_frame": f"{mean - base:+.3f}",
                    "higher": sum(r["overall"] > single[r["clip"]] + tol for r in rs),
                    "lower": sum(r["overall"] < single[r["clip"]] - tol for r in rs),
                }
            )
    return out


def summarise(rows: list[dict], tol: float = 0.005) -> str:
    """:func:`summary_rows` as a Markdown table."""
    return markdown_table(summary_rows(rows, tol), SUMMARY_KEYS)


def plot(rows: list[dict], name: str):
    """Overall PCP per clip (groups) and combination (bars) as docs/figures/<name>."""
    clips = list(dict.fromkeys(r["clip"] for r in rows))
    combos = list(dict.fromkeys((r["variant"], r["motion"]) for r in rows))
    series = {
        f"{v} / {m}": [
            next((r.get("overall") for r in rows if r["clip"] == c and r["variant"] == v and r["motion"] == m), None)
            for c in clips
        ]
        for v, m in combos
    }
    return bar_chart(name, clips, series, "strict PCP (overall)", ncol=2)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", nargs="*", default=None, help="clip names, or 'synthetic' / 'real' (default: all)")
    ap.add_argument("--jobs", type=int, default=1, help="clips run in parallel (one torch thread each)")
    ap.add_argument("--name", default="temporal", help="the table's name in docs/results")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    names = a.clips or all_clips(SYNTHETIC)
    if names == ["synthetic"]:
        names = SYNTHETIC
    elif names == ["real"]:
        names = real_clips()
    jobs = [(c, a.overrides, COMBOS) for c in available(names)]
    rows = []
    for rs in run_jobs(run_clip, jobs, a.jobs):
        for r in rs:
            print(json.dumps(r), flush=True)
        rows += rs
    command = command_line("temporal", argv)
    publish(a.name, rows, KEYS, command)
    plot(rows, f"{a.name}.png")
    publish(f"{a.name}_summary", summary_rows(rows), SUMMARY_KEYS, command)


if __name__ == "__main__":
    main()
