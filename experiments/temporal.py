"""Temporal pictorial structures (thesis 5.2.2, 6.2): single_frame, mode_parent (Algorithm 1) and
sample_marginal (Algorithm 2), each temporal variant with every motion model, on synthetic clips with fast
motion and distractors and on every clip of ../shared/data/clips.

    python experiments/temporal.py --jobs 2                 # everything, default settings, as in README
    python experiments/temporal.py --clips synthetic:fast:torso_arms:0 --jobs 2
    python experiments/temporal.py -- detect.k=0.3          # Hydra overrides after "--"
    python experiments/temporal.py --clips synthetic --out experiments/results/temporal_synthetic   # the 18 synthetic clips (or: real)

Per clip, model building runs once (cached on disk by experiments/cache.py) and every variant reuses it (same seed, same appearance model), so the
rows differ only by the detection stage. Columns: side-agnostic strict PCP per part; ``jitter``: the mean
frame-to-frame displacement of the torso centre (input pixels, consecutive frames where both the prediction
and the reference have a torso) minus that of the reference (0 = as smooth as the reference).

Writes experiments/results/temporal.csv, temporal.md and temporal.png (overall PCP per clip and variant), and
temporal_summary.md: per group of clips (the synthetic clips by distractor, the real clips) and combination,
the mean overall PCP, its difference from single_frame, and on how many clips it is higher / lower than
single_frame (by more than 0.005).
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
from detection import DATA, RESULTS, TYPES, compose  # noqa: E402
from cache import cached_build  # noqa: E402
from tables import write_rows  # noqa: E402

#: synthetic:<motion>:<distractor>:<seed>
SYNTHETIC = ([f"synthetic:fast:lookalike:{s}" for s in range(8)] + [f"synthetic:fast:torso_arms:{s}" for s in range(8)]
             + ["synthetic:fast:puppet:0", "synthetic:fast:puppet:1"])
COMBOS = [("single_frame", "none"),
          ("mode_parent", "none"), ("mode_parent", "bounded_velocity"), ("mode_parent", "gaussian_von_mises"),
          ("sample_marginal", "none"), ("sample_marginal", "bounded_velocity"),
          ("sample_marginal", "gaussian_von_mises")]


def all_clips() -> list[str]:
    real = sorted(p.name for p in (DATA / "clips").iterdir()) if (DATA / "clips").exists() else []
    return SYNTHETIC + real


def _synthetic(spec: str, tmp: Path):
    from torchpose.eval.datasets import load_reference
    from torchpose.eval.synth import SynthConfig, render_clip, write_clip

    _, motion, distractor, seed = spec.split(":")
    sc = SynthConfig(motion=motion, distractor=distractor, seed=int(seed), num_frames=48, min_visible=0.5)
    stem = spec.replace(":", "_")
    path = write_clip(render_clip(sc), tmp / f"{stem}.mp4", truth_path=tmp / f"{stem}_truth.json")
    return path, load_reference(tmp / f"{stem}_truth.json"), float(sc.person_height)


def load_clip(name: str, cfg, tmp: Path):
    """``(path, reference)`` of a clip: a synthetic spec (rendered into ``tmp``; sets
    ``cfg.processing.input_person_height`` to its true height) or a clip of ../shared/data/clips."""
    from torchpose.eval.datasets import find_reference, load_reference

    if name.startswith("synthetic:"):
        path, ref, ph = _synthetic(name, tmp)
        cfg.processing.input_person_height = ph
        return path, ref
    path = DATA / "clips" / name
    return path, load_reference(find_reference(path))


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
    name, overrides, combos, threads = job
    import torch

    if threads:
        torch.set_num_threads(threads)
    from torchpose.core.errors import TorchposeError
    from torchpose.eval.metrics import evaluate
    from torchpose.tracker import Tracker

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose(list(overrides))
        path, ref = load_clip(name, cfg, Path(tmp))
        try:
            build = cached_build(path, cfg, name)
        except TorchposeError as e:
            return [{"clip": name, "variant": v, "motion": m, "error": str(e)} for v, m in combos]
        for variant, motion in combos:
            c = compose([f"variant={variant}", f"motion={motion}", *overrides])
            c.processing.input_person_height = cfg.processing.input_person_height
            t0 = time.perf_counter()
            res = Tracker(c).track(path, build=build)
            row = {"clip": name, "variant": variant, "motion": motion,
                   "seconds": round(time.perf_counter() - t0, 1)}
            m = evaluate(res.poses_file(), ref)
            for t in TYPES:
                v = m["strict"].get(t)
                row[t] = None if v is None or v != v else round(float(v), 3)
            row["jitter"] = jitter(res.track, ref)
            rows.append(row)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", nargs="*", default=None)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", default=str(RESULTS / "temporal"))
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    names = a.clips or all_clips()
    if names == ["synthetic"]:
        names = SYNTHETIC
    elif names == ["real"]:
        names = [c for c in all_clips() if not c.startswith("synthetic:")]
    clips = [c for c in names if c.startswith("synthetic:") or (DATA / "clips" / c).exists()]
    jobs = [(c, a.overrides, COMBOS, 1 if a.jobs > 1 else 0) for c in clips]
    rows = []
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            for rs in ex.map(run_clip, jobs):
                for r in rs:
                    print(json.dumps(r), flush=True)
                rows += rs
    else:
        for j in jobs:
            rs = run_clip(j)
            for r in rs:
                print(json.dumps(r), flush=True)
            rows += rs
    out = Path(a.out)
    write(rows, out)
    plot(rows, out.with_suffix(".png"))
    summary = summarise(rows)
    args = sys.argv[1:] if argv is None else list(argv)
    text = f"`python experiments/temporal.py {' '.join(args)}`\n\n" + summary
    out.with_name(out.name + "_summary.md").write_text(text)
    print(text)


def write(rows: list[dict], out: Path) -> None:
    write_rows(rows, out, ["clip", "variant", "motion", *TYPES, "jitter", "seconds", "error"])


def group(clip: str) -> str:
    """``synthetic:fast:lookalike`` for ``synthetic:fast:lookalike:3``; ``real`` for a clip of ../shared/data."""
    return clip.rsplit(":", 1)[0] if clip.startswith("synthetic:") else "real"


def summarise(rows: list[dict], tol: float = 0.005) -> str:
    """A Markdown table: per clip group and combination, the mean overall PCP over the group's clips that
    ran, the difference from single_frame's mean, and the clips where it is higher / lower than
    single_frame by more than ``tol``."""
    ok = [r for r in rows if r.get("overall") is not None and not r.get("error")]
    single = {r["clip"]: r["overall"] for r in ok if r["variant"] == "single_frame"}
    lines = ["| clips | variant | motion | n | mean overall | minus single_frame | higher | lower |",
             "|---|---|---|---|---|---|---|---|"]
    for g in dict.fromkeys(group(r["clip"]) for r in ok):
        for v, m in dict.fromkeys((r["variant"], r["motion"]) for r in ok):
            rs = [r for r in ok if group(r["clip"]) == g and r["variant"] == v and r["motion"] == m and r["clip"] in single]
            if not rs:
                continue
            mean = sum(r["overall"] for r in rs) / len(rs)
            base = sum(single[r["clip"]] for r in rs) / len(rs)
            hi = sum(r["overall"] > single[r["clip"]] + tol for r in rs)
            lo = sum(r["overall"] < single[r["clip"]] - tol for r in rs)
            lines.append(f"| {g} | {v} | {m} | {len(rs)} | {mean:.3f} | {mean - base:+.3f} | {hi} | {lo} |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    clips = list(dict.fromkeys(r["clip"] for r in rows))
    combos = list(dict.fromkeys((r["variant"], r["motion"]) for r in rows))
    fig, ax = plt.subplots(figsize=(max(8, 1.2 * len(clips)), 4))
    w = 0.8 / max(len(combos), 1)
    for k, (v, m) in enumerate(combos):
        ys = [next((r.get("overall") or 0.0 for r in rows if r["clip"] == c and r["variant"] == v and r["motion"] == m), 0.0)
              for c in clips]
        ax.bar([i + k * w for i in range(len(clips))], ys, w, label=f"{v} / {m}")
    ax.set_xticks([i + 0.4 - w / 2 for i in range(len(clips))])
    ax.set_xticklabels([c.replace("synthetic:", "syn:") for c in clips], rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("strict PCP (overall)")
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
