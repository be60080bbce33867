"""Learned part maps, leave-one-clip-out: the part-map network (torchpose/model/partnet.py) trained by
torchpose/train/partmaps.py, plugged into detection as ``detect.part_maps=learned|fused`` and scored against the
colour maps on every real clip, by a network that never saw the clip.

    python -m experiments.learned_maps                   # folds, shipped weights, evaluation (--jobs 2)
    python -m experiments.learned_maps --stages folds    # only train the folds' networks (cached)
    python -m experiments.learned_maps --stages ship     # only the shipped weights -> torchpose/weights/partnet.pt
    python -m experiments.learned_maps --quick           # a minute's training per network (a first look)

**Data.** Every clip's frames where its reference (MediaPipe, ../shared/data/reference) sees the torso, every
second frame, at the scale where the reference person is 120 pixels tall
(:func:`torchpose.train.partmaps.clip_examples`), and the synthetic clips of :data:`SYNTHETIC_TRAIN` with
their exact truth.

**Folds.** Fold ``c`` trains on every real clip but ``c`` and on the synthetic clips; its network scores clip
``c`` only. The shipped network trains on the clips whose licence allows redistribution in an MIT package
(:data:`REDISTRIBUTABLE`: the Haggui and Sports2D clips, and the synthetic ones), with the same settings.

**Rows.** Per clip and ``maps`` (colour, learned, fused) and ``variant`` (mode_parent: the default; single_frame):
the whole clip tracked with the default settings otherwise (model building cached, as the detection study),
side-agnostic strict PCP per part type. Also per fold the network's pixel separation on the left-out clip
(``auc_*``: the chance that a pixel of a part scores above a pixel outside it).

Publishes docs/results/<name>.{csv,md} (default ``learned_maps``; marker ``learned_maps`` in docs/results.md),
docs/results/<name>_training.csv (the training curves and seconds of every network) and
docs/figures/<name>_training.png (the curves), docs/figures/<name>.png (per-clip overall PCP).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import torch

from experiments.common import (
    REPO,
    TYPES,
    available,
    cache_dir,
    clip_input,
    command_line,
    mean,
    publish,
    real_clips,
    run_jobs,
    save_figure,
    track_config,
    track_scored,
)

#: The synthetic clips every network also trains on.
SYNTHETIC_TRAIN = [
    "synthetic:walk",
    "synthetic:mixed",
    "synthetic:walk:puppet",
    "synthetic:fast:torso_arms:0",
    "synthetic:fast:puppet:1",
]
#: The clips whose licence allows shipping a network trained on them inside the MIT package.
REDISTRIBUTABLE = ["haggui_walk1", "haggui_walk2", "haggui_walk3", "sports2d_run.mp4", "sports2d_walk_wall.mp4"]
MAPS = ("colour", "learned", "fused")
VARIANTS = ("mode_parent", "single_frame")


def _folder() -> Path:
    f = cache_dir() / "partmaps"
    f.mkdir(parents=True, exist_ok=True)
    return f


def examples(name: str):
    """The cached :class:`~torchpose.train.partmaps.ClipExamples` of a clip."""
    from torchpose.train.partmaps import clip_examples

    f = _folder() / f"{name.replace(':', '_')}.examples.pt"
    if f.exists():
        return torch.load(f, weights_only=False)
    with tempfile.TemporaryDirectory() as tmp:
        path, ref, _ = clip_input(name, Path(tmp))
        ex = clip_examples(path, ref, step=2, name=name)
    tmpf = f.with_suffix(".part.pt")
    torch.save(ex, tmpf)
    tmpf.replace(f)
    return ex


def train_config(quick: bool):
    from torchpose.train.partmaps import QUICK, TrainConfig

    return dataclasses.replace(QUICK) if quick else TrainConfig()


def weights_path(fold: str, quick: bool) -> Path:
    return _folder() / f"{'quick-' if quick else ''}{fold.replace(':', '_')}.partnet.pt"


def train_job(job: tuple[str, list[str], bool, str | None]) -> dict:
    """Train one network on ``job[1]`` into ``job[3]`` (default: the fold's cache file) unless it exists."""
    fold, names, quick, out = job
    from torchpose.model.partnet import load_partnet, save_partnet
    from torchpose.train.partmaps import train_partnet

    path = Path(out) if out else weights_path(fold, quick)
    cfg = train_config(quick)
    want = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()}
    if path.exists():  # trained already on these clips with these settings: its metadata
        _, meta = load_partnet(path)
        if not out or (meta.get("trained_on") == names and meta.get("config") == want):
            return {**meta, "fold": fold}
    torch.set_num_threads(1)
    exs = [examples(n) for n in names]
    t0 = time.perf_counter()
    net, hist = train_partnet(exs, cfg, log=lambda s: print(f"[{fold}] {s}", flush=True))
    meta = {
        "fold": fold,
        "trained_on": names,
        "frames": int(sum(len(e) for e in exs)),
        "config": want,
        "history": hist.as_dict(),
        "seconds": round(time.perf_counter() - t0, 1),
        "parameters": net.num_parameters(),
    }
    save_partnet(net, path, meta)
    return meta


def pixel_job(job: tuple[str, bool]) -> dict:
    name, quick = job
    from torchpose.model.partnet import load_partnet
    from torchpose.train.partmaps import evaluate_pixels

    torch.set_num_threads(1)
    net, _ = load_partnet(weights_path(name, quick))
    return {"clip": name, **evaluate_pixels(net, [examples(name)])}


def track_job(job: tuple[str, str, str, str | None, list[str]]) -> dict:
    """One clip tracked with ``maps`` and ``variant`` (and the fold's weights, with the ``extra`` overrides): its
    row."""
    name, maps, variant, weights, extra = job

    over = [f"variant={variant}", f"detect.part_maps={maps}"]
    if weights:
        over += [f"detect.learned.weights={weights}", *extra]
    cfg = track_config(over)
    with tempfile.TemporaryDirectory() as tmp:
        path, ref, ph = clip_input(name, Path(tmp))
        cfg.processing.input_person_height = ph
        # model building does not see the part maps: one cached build for every row of a clip
        got, _ = track_scored(name, path, ref, cfg, build_cfg=track_config())
    return {"clip": name, "maps": maps, "variant": variant, **got}


def floors(rows: list[dict], variant: str) -> list[str]:
    """How ``fused`` compares with ``colour`` under ``variant`` (means, arms, the per-clip differences), as Markdown
    lines."""
    by = {(r["clip"], r["maps"]): r for r in rows if r["variant"] == variant and not r.get("error")}
    clips = sorted({c for c, m in by if m == "colour"})
    out = []
    if not clips or not any((c, "fused") in by for c in clips):
        return out

    def m(maps, t):
        return mean([by[(c, maps)].get(t) for c in clips if (c, maps) in by], 3)

    deltas = {
        c: round((by[(c, "fused")]["overall"] or 0) - (by[(c, "colour")]["overall"] or 0), 3)
        for c in clips
        if (c, "fused") in by
    }
    worst = min(deltas, key=deltas.get)
    out.append(
        f"`{variant}`, mean over {len(clips)} clips: overall colour {m('colour', 'overall')}, learned "
        f"{m('learned', 'overall')}, fused {m('fused', 'overall')}; fused upper arm {m('fused', 'upper_arm')}, "
        f"lower arm {m('fused', 'lower_arm')} (colour {m('colour', 'upper_arm')} / {m('colour', 'lower_arm')})."
    )
    out.append(
        "Fused minus colour, overall, per clip: "
        + ", ".join(f"{c} {d:+.3f}" for c, d in deltas.items())
        + f"; the largest loss: {worst} {deltas[worst]:+.3f}."
    )
    return out


def plot_training(metas: list[dict], name: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for m in metas:
        steps = m.get("history", {}).get("steps", [])
        for ax, phase in zip(axes, ("pixel", "tree")):
            pts = [(s, v) for s, p, v in steps if p == phase]
            if pts:
                ax.plot(*zip(*pts), label=m["fold"], lw=1)
    axes[0].set(title="per-pixel loss (balanced BCE)", xlabel="step", ylabel="loss")
    axes[1].set(title="tree loss: -log p(every part correct)", xlabel="step")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, f"{name}_training.png")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clips", nargs="*", default=None, help="real clips scored (default: every one)")
    ap.add_argument("--stages", nargs="*", default=["folds", "ship", "evaluate"])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="the quick training setting")
    ap.add_argument("--maps", nargs="*", default=list(MAPS))
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS))
    ap.add_argument("--name", default="learned_maps")
    ap.add_argument("--extra", nargs="*", default=[], help="overrides of the learned and fused rows")
    args = ap.parse_args(argv)
    clips = available(args.clips if args.clips is not None else real_clips())
    reals = available(real_clips())
    t0 = time.perf_counter()
    for n in reals + SYNTHETIC_TRAIN:  # the examples once, before any worker needs them
        examples(n)
    metas = []
    if "folds" in args.stages or "evaluate" in args.stages:
        jobs = [(c, [n for n in reals if n != c] + SYNTHETIC_TRAIN, args.quick, None) for c in clips]
        metas = list(run_jobs(train_job, jobs, args.jobs))
    if "ship" in args.stages:
        names = [n for n in REDISTRIBUTABLE if n in reals] + SYNTHETIC_TRAIN
        out = REPO / "torchpose" / "weights" / "partnet.pt"
        meta = train_job(("shipped", names, args.quick, str(out)))
        meta["command"] = command_line("experiments.learned_maps", argv)
        from torchpose.model.partnet import load_partnet, save_partnet

        net, _ = load_partnet(out)
        save_partnet(net, out, meta)
        metas.append(meta)
        print(f"shipped weights: {out} ({out.stat().st_size / 1e6:.2f} MB), {meta['seconds']} s")
    if metas:
        keys = ["fold", "frames", "seconds", "parameters", "tree_windows", "final_pixel", "final_tree"]
        rows = []
        for m in metas:
            h = m.get("history", {})
            px = [v for _, p, v in h.get("steps", []) if p == "pixel"]
            tr = [v for _, p, v in h.get("steps", []) if p == "tree"]
            rows.append(
                {
                    "fold": m["fold"],
                    "frames": m.get("frames"),
                    "seconds": m.get("seconds"),
                    "parameters": m.get("parameters"),
                    "tree_windows": h.get("tree_windows"),
                    "final_pixel": px[-1] if px else None,
                    "final_tree": tr[-1] if tr else None,
                }
            )
        publish(f"{args.name}_training", rows, keys, docs=())
        plot_training(metas, args.name)
    if "evaluate" not in args.stages:
        return
    pix = list(run_jobs(pixel_job, [(c, args.quick) for c in clips], args.jobs))
    jobs = [
        (c, maps, var, None if maps == "colour" else str(weights_path(c, args.quick)), list(args.extra))
        for c in clips
        for var in args.variants
        for maps in args.maps
    ]
    rows = list(run_jobs(track_job, jobs, args.jobs))
    auc = {p["clip"]: p for p in pix}
    for r in rows:
        if r["maps"] != "colour":
            r.update({k: v for k, v in auc.get(r["clip"], {}).items() if k.startswith("auc_")})
    summary = []
    for var in args.variants:
        for maps in args.maps:
            sel = [r for r in rows if r["variant"] == var and r["maps"] == maps]
            summary.append(
                {"clip": "mean", "maps": maps, "variant": var, **{t: mean([r.get(t) for r in sel], 3) for t in TYPES}}
            )
    keys = [
        "clip",
        "maps",
        "variant",
        *TYPES,
        "torso_found",
        "people",
        "auc_torso",
        "auc_upper_arm",
        "auc_lower_arm",
        "seconds",
        "error",
    ]
    notes = floors(rows, args.variants[0]) + [f"Overrides of the learned and fused rows: {args.extra}."] * bool(
        args.extra
    )
    notes += [f"Whole study: {time.perf_counter() - t0:.0f} s with --jobs {args.jobs}."]
    publish(args.name, rows + summary, keys, notes="\n".join(notes), docs=("docs/results.md",))


if __name__ == "__main__":
    main()
