"""Thesis Tables 6.1 and 6.2 on the real clips, as Hydra sweeps: candidate search precision against the
MediaPipe reference.

    python -m experiments.study --multirun study=table6_1    # stage 2: colour (appearance) candidates
    python -m experiments.study --multirun study=table6_2    # stage 1: chamfer (rectangle template) candidates

The config is torchpose's (``pkg://torchpose.conf``, the pipeline sections of
:class:`torchpose.core.config.PipelineConfig`) plus the study's own keys (:class:`StudyConfig`, stored in
Hydra's ConfigStore as ``study_schema``, the first entry of experiments/conf/study.yaml's defaults list).

Each job is one clip x one threshold setting (x one appearance source for Table 6.1); it writes
``rows.json`` (one row per part type) into its job folder. When the sweep ends, the :class:`Aggregate`
callback (``hydra.callbacks`` in experiments/conf/study.yaml) collects the jobs' rows and publishes them
(:func:`experiments.common.publish`) as docs/results/<study.name>.{csv,md}, a thesis-layout summary
docs/results/<study.name>_summary.md (markers ``<study.name>`` and ``<study.name>_summary``) and the plot
docs/figures/<study.name>.png (precision and count against the threshold, a line per clip); with
``results_dir=DIR`` all of them go to DIR.
The sweep (clips, thresholds) is ``hydra.sweeper.params`` of experiments/conf/study/<table>.yaml; any of it
can be overridden, e.g. ``clip=sports2d_run.mp4 study.threshold=0.5,0.7``. Jobs run with the joblib launcher
(``hydra.launcher.n_jobs``, one torch thread each).

**Table 6.1** (thesis 6.1.1). For ~10 frames spread over the frames where the reference sees the person:
the stage-2 part potentials (``Detector.probability_maps`` / ``Detector.potentials``, the foreground fused
as ``torchpose track`` does) and every candidate that passes the threshold (``candidates_from_potentials``,
local maxima per orientation; ``detect.max_candidates`` is raised so none is dropped). A candidate is
correct when its centre is less than ``study.fractions`` (thesis: 0.4) x the reference part's diagonal from
the centre of a reference part of its type (either side). Two appearance sources (``study.appearance``):

* ``build``: what the tracker uses, the stage-1 model (:func:`experiments.common.cached_build`), at its
  learned part sizes;
* ``reference``: an oracle, the colour models fitted on the reference pose of one frame (the thesis's
  set-up: "body part size and appearance parameters known"), part sizes from the reference of each frame.

**Table 6.2** (thesis 6.1.2). On ``study.frames`` frames with a lateral walking pose (where the reference's
ankles are furthest apart, a few frames apart), at the person height the reference gives: every chamfer
candidate of model building (``StylisedDetector``'s edges, matcher and candidate extraction) that passes
the chamfer threshold, and how many are correct (thesis: centre within 0.1 x the diagonal).

Thresholds: ``study.threshold`` sets all part types' thresholds (``detect.thresholds.*``, relative units:
a candidate needs ``score >= -threshold``; ``build.chamfer.thresholds.*``, pixels of mean chamfer distance:
a candidate needs ``cost <= threshold``); ``null`` keeps the config's per-part values (the ``default`` setting).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import tempfile
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import hydra
from hydra.core.config_store import ConfigStore
from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from experiments.common import (
    DATA,
    cached_build,
    clip_input,
    command_line,
    pipeline,
    publish,
    publish_text,
    save_figure,
)
from torchpose.core.config import PipelineConfig

log = logging.getLogger("study")


@dataclass
class StudyConfig(PipelineConfig):
    """The study app's config: torchpose's pipeline sections and the study's own keys."""

    #: the table's settings (``study=table6_1`` or ``table6_2``: experiments/conf/study/*.yaml)
    study: Any = None
    #: a clip of ../shared/data/clips, ``synthetic:<motion>``, or a path to a video / frames folder (then
    #: ``reference=PATH`` of its MediaPipe reference or truth json, unless it lies in ../shared/data)
    clip: str = "sports2d_walk_wall.mp4"
    reference: Optional[str] = None
    #: where the aggregate tables, summary and plot go (null = docs/results and docs/figures)
    results_dir: Optional[str] = None


ConfigStore.instance().store(name="study_schema", node=StudyConfig)

#: Part types in PARTS order and the columns of their side-agnostic truth (left, right).
TYPE_PARTS = {
    "torso": (0,),
    "head": (1,),
    "upper_arm": (2, 4),
    "lower_arm": (3, 5),
    "upper_leg": (6, 8),
    "lower_leg": (7, 9),
}
#: Index in PARTS of the first part of each type (its size).
PARTS_FIRST = {t: ix[0] for t, ix in TYPE_PARTS.items()}
#: Chamfer threshold class of each part type (build.chamfer.thresholds).
CLASS = {
    "torso": "torso",
    "head": "head",
    "upper_arm": "arm",
    "lower_arm": "arm",
    "upper_leg": "leg",
    "lower_leg": "leg",
}


# -- pure pieces ---------------------------------------------------------------------------------------------


def one_direction(c, doubled: bool = True):
    """The first half of :class:`Candidates` ``(T, 2K)`` made by ``expand_directions`` (each rectangle once)."""
    if not doubled:
        return c
    K = c.shape[1] // 2
    return c[:, :K]


def part_precision(cand_rects, valid, truth_rects, truth_present, fraction: float):
    """Side-agnostic candidate precision of one part type (thesis 6.1.1): a candidate is correct when its
    centre is less than ``fraction`` x the diagonal of a present reference part of its type (either side)
    from that part's centre (:func:`torchpose.eval.metrics.candidate_correct`).

    Args:
        cand_rects: :class:`Rects` ``(T, K)``; valid: ``(T, K)`` bool.
        truth_rects: :class:`Rects` ``(T, S)`` the type's reference parts (``S`` = 1 or 2 sides).
        truth_present: ``(T, S)`` bool.

    Returns:
        ``(correct (T, K) bool, counted (T, K) bool)``: counted = valid candidates of frames where the
        reference shows at least one part of the type.
    """
    from torchpose.eval.metrics import candidate_correct

    correct = counted = None
    for s in range(truth_rects.shape[1]):
        c, n = candidate_correct(cand_rects, valid, truth_rects[:, s], fraction, truth_present[:, s])
        correct = c if correct is None else correct | c
        counted = n if counted is None else counted | n
    return correct, counted


def person_heights(ref, proportions: dict[str, float]):
    """``(T,)`` person height (input px) each reference frame gives: the median over its visible sticks of
    ``stick length / (length fraction of the part type)`` (the body model's proportions; NaN without sticks)."""
    import torch

    from torchpose.core.body import PARTS, part_type

    frac = torch.tensor([float(proportions[part_type(p)]) for p in PARTS])
    length = torch.linalg.vector_norm(ref.ends[..., 1, :] - ref.ends[..., 0, :], dim=-1)  # (T, 10)
    h = torch.where(ref.visible, length / frac, torch.full_like(length, math.nan))
    return h.nanmedian(dim=1).values


def leg_spread(ref):
    """``(T,)`` ankle-to-ankle distance over the torso length (0 where a leg or the torso is not visible)."""
    import torch

    torso = torch.linalg.vector_norm(ref.ends[:, 0, 1] - ref.ends[:, 0, 0], dim=-1).clamp_min(1e-6)
    d = torch.linalg.vector_norm(ref.ends[:, 7, 1] - ref.ends[:, 9, 1], dim=-1) / torso
    ok = ref.visible[:, [0, 6, 7, 8, 9]].all(1)
    return torch.where(ok, d, torch.zeros_like(d))


def walking_frames(ref, n: int, min_gap: int) -> list[int]:
    """Rows of ``ref`` with a lateral walking pose: the ``n`` largest :func:`leg_spread`, at least
    ``min_gap`` frames apart (greedy), in frame order. Fewer where fewer frames show both legs."""
    spread = leg_spread(ref)
    order = spread.argsort(descending=True).tolist()
    chosen: list[int] = []
    for i in order:
        if float(spread[i]) <= 0 or len(chosen) >= n:
            break
        if all(abs(int(ref.index[i]) - int(ref.index[j])) >= min_gap for j in chosen):
            chosen.append(i)
    return sorted(chosen)


def training_frame(ref) -> int:
    """Row of ``ref`` to fit the oracle appearance on: the most part types visible, then the widest stride."""
    import torch

    types = torch.stack([ref.visible[:, list(ix)].any(1) for ix in TYPE_PARTS.values()], 1).sum(1).float()
    key = types * 100 + leg_spread(ref)
    key = torch.where(ref.visible[:, 0], key, torch.full_like(key, -1.0))
    return int(key.argmax())


def spread_frames(ref, n: int, exclude: set[int] = frozenset()) -> list[int]:
    """``n`` rows of ``ref`` evenly spread over the frames where the reference sees the torso (not ``exclude``)."""
    import torch

    rows = [i for i in ref.visible[:, 0].nonzero()[:, 0].tolist() if i not in exclude]
    if len(rows) <= n:
        return rows
    pick = torch.linspace(0, len(rows) - 1, n).round().long().tolist()
    return [rows[j] for j in pick]


def _size(length: float, width: float) -> str:
    return f"{length:.0f}x{width:.0f}"


def _ratio(a: int, b: int):
    return round(a / b, 4) if b else None


def _fkey(f: float) -> str:
    return f"{round(100 * float(f)):d}"


# -- jobs ----------------------------------------------------------------------------------------------------


def clip_paths(cfg, tmp: Path):
    """``(video path, Reference, input person height or None)`` of ``cfg.clip``: a clip of ../shared/data/clips,
    ``synthetic:<motion>``, or a path (with ``cfg.reference``, or the reference found beside the data)."""
    from torchpose.core.errors import InputError
    from torchpose.eval.datasets import find_reference, load_reference

    name = str(cfg.clip)
    p = Path(name)
    if not name.startswith("synthetic:") and (p.is_absolute() or not (DATA / "clips" / name).exists()) and p.exists():
        refp = cfg.reference or find_reference(p)
        if refp is None:
            raise InputError(f"no reference for {p}: set reference=PATH")
        return p, load_reference(refp), cfg.processing.input_person_height
    if not name.startswith("synthetic:") and not (DATA / "clips" / name).exists():
        raise InputError(f"clip {name!r} is neither in {DATA / 'clips'} nor a path")
    return clip_input(name, tmp, int(cfg.study.synthetic_frames))


def clip_background(source, cfg, scale: float, device):
    """The background model that model building makes (same frames, same settings), or None."""
    from torchpose.stage1.background import clip_background as background
    from torchpose.stage1.frames import search_indices

    idx = search_indices(source.num_frames, cfg.build)
    return background(lambda pos: source.read([idx[i] for i in pos], scale).frames, len(idx), cfg.build, device)


def _threshold_setting(s, section) -> str:
    """Apply ``study.threshold`` (of the study section ``s``) to every value of ``section`` (a thresholds
    dataclass); the setting's label."""
    thr = s.threshold
    if thr is None or str(thr) == "default":
        return "default"
    for f in dataclasses.fields(section):
        setattr(section, f.name, float(thr))
    return str(float(thr))


def _proportions(body) -> dict[str, float]:
    """Each part type's length fraction of the ``body`` config."""
    from torchpose.core.body import PART_TYPES

    return {t: getattr(body.proportions, t).length for t in PART_TYPES}


def appearance_rows(s, cfg, path, ref, name: str) -> list[dict]:
    """Table 6.1 rows of one clip and threshold setting (see the module docstring); ``s``: the study section,
    ``cfg``: the typed pipeline config."""
    import torch

    from torchpose.core.body import PART_TYPES, Body
    from torchpose.io.video import VideoSource, to_float
    from torchpose.model.appearance import fit_appearance
    from torchpose.model.foreground import foreground_weight
    from torchpose.stage2.detect import Detector
    from torchpose.stage2.filters import candidates_from_potentials
    from torchpose.tracker import processing_scale, resolve_device

    setting = _threshold_setting(s, cfg.detect.thresholds)
    device = resolve_device(cfg.device)
    source = VideoSource(path)
    train = training_frame(ref)
    test = spread_frames(ref, int(s.frames), exclude={train})
    source_kind = str(s.appearance)
    gen = torch.Generator(device=device).manual_seed(cfg.seed + 1)
    heights = person_heights(ref, _proportions(cfg.body))
    if source_kind == "build":
        build = cached_build(path, cfg, name)
        scale, model, background = build.scale, build.appearance, build.background
        bodies = [build.body] * len(test)
    elif source_kind == "reference":
        scale = processing_scale(source, cfg.processing)
        background = clip_background(source, cfg, scale, device)
        fr = to_float(source.read([int(ref.index[train])], scale).frames, device)[0]
        truth = ref.to_track()[train : train + 1].scale(scale)
        ap = cfg.build.appearance
        model = fit_appearance(
            fr,
            truth.rects[0],
            truth.present[0],
            space=str(ap.space),
            negatives=str(ap.negatives),
            max_negatives=int(ap.max_negatives),
            generator=torch.Generator().manual_seed(cfg.seed),
        )
        bodies = [Body.from_config(cfg.body, person_height=float(heights[i]) * scale) for i in test]
    else:
        raise ValueError(f"study.appearance must be build or reference, got {source_kind!r}")
    truth = ref.to_track().scale(scale)
    chunk = source.read([int(ref.index[i]) for i in test], scale)
    frames = to_float(chunk.frames, device)
    fg = foreground_weight(frames, background)
    fractions = [float(f) for f in s.fractions]
    acc = {t: {"total": 0, **{f: 0 for f in fractions}} for t in PART_TYPES}
    thresholds = {}
    det = Detector(build.body, model, tuple(frames.shape[-2:]), cfg.detect, device) if source_kind == "build" else None
    for j, i in enumerate(test):  # one frame at a time: the reference variant has a body per frame
        if source_kind == "reference":
            det = Detector(bodies[j], model, tuple(frames.shape[-2:]), cfg.detect, device)
        prob = det.probability_maps(frames[j : j + 1], None if fg is None else fg[j : j + 1])
        pot = det.potentials(prob)
        cands = candidates_from_potentials(
            pot,
            det.filters[det.base].angles,
            det.bodies[det.base],
            det.log_thresholds,
            int(cfg.detect.max_candidates),
            gen,
            stride=det.filters[det.base].stride,
        )
        thresholds = {t: float(getattr(cfg.detect.thresholds, t)) for t in PART_TYPES}
        for t in PART_TYPES:
            _count(acc[t], one_direction(cands[t], doubled=t != "head"), truth, i, t, fractions)
    rows = []
    for t in PART_TYPES:
        if t not in s.parts:
            continue
        k = PARTS_FIRST[t]
        if source_kind == "build":
            size = _size(float(build.body.length[k]), float(build.body.width[k]))
        else:
            size = _size(
                sum(float(b.length[k]) for b in bodies) / len(bodies),
                sum(float(b.width[k]) for b in bodies) / len(bodies),
            )
        ref_len = _median_length(truth, test, TYPE_PARTS[t])
        row = {
            "study": str(s.name),
            "clip": name,
            "appearance": source_kind,
            "part": t,
            "size": size,
            "ref_length": ref_len,
            "setting": setting,
            "threshold": thresholds.get(t),
            "frames": len(test),
            "total": acc[t]["total"],
        }
        for f in fractions:
            row[f"correct_{_fkey(f)}"] = acc[t][f]
            row[f"precision_{_fkey(f)}"] = _ratio(acc[t][f], acc[t]["total"])
        rows.append(row)
    return rows


def _count(acc: dict, cands, truth, i: int, part: str, fractions: list[float]) -> None:
    """Add the candidates ``cands`` (one frame) of part type ``part`` to ``acc``: the correct ones at each
    fraction (``acc[f]``) and the counted ones (``acc["total"]``) against reference row ``i`` of ``truth``."""
    cols = list(TYPE_PARTS[part])
    tr, tp = truth.rects[i : i + 1, cols], truth.present[i : i + 1, cols]
    counted = None
    for f in fractions:
        correct, counted = part_precision(cands.rects, cands.valid, tr, tp, f)
        acc[f] += int(correct.sum())
    acc["total"] += int(counted.sum())


def _median_length(truth, rows: list[int], cols) -> float | None:
    """Median reference stick length (processing px) of a part type over ``rows``, None if never visible."""
    import torch

    r = truth.rects
    length = r.length[rows][:, list(cols)]
    ok = truth.present[rows][:, list(cols)]
    v = length[ok]
    return round(float(torch.median(v)), 1) if v.numel() else None


def chamfer_rows(s, cfg, path, ref, name: str) -> list[dict]:
    """Table 6.2 rows of one clip and chamfer threshold setting (see the module docstring); ``s``: the study
    section, ``cfg``: the typed pipeline config."""
    import torch

    from torchpose.core.body import PART_TYPES, Body
    from torchpose.io.video import VideoSource, to_float
    from torchpose.model.foreground import foreground_weight
    from torchpose.ops.edges import oriented_edges
    from torchpose.stage1.stylised import StylisedDetector
    from torchpose.tracker import processing_scale, resolve_device

    b = cfg.build
    setting = _threshold_setting(s, b.chamfer.thresholds)
    device = resolve_device(cfg.device)
    source = VideoSource(path)
    rows_ref = walking_frames(ref, int(s.frames), int(s.min_gap))
    if not rows_ref:
        raise ValueError("no frame where the reference shows the torso and both legs")
    heights = person_heights(ref, _proportions(cfg.body))
    cfg.processing.input_person_height = float(heights[rows_ref].median())  # the person ~processing.person_height
    scale = processing_scale(source, cfg.processing)
    background = clip_background(source, cfg, scale, device)
    truth = ref.to_track().scale(scale)
    chunk = source.read([int(ref.index[i]) for i in rows_ref], scale)
    frames = to_float(chunk.frames, device)
    weight = foreground_weight(frames, background)
    e = b.edges
    edges = oriented_edges(
        frames,
        sigma=float(e.sigma),
        elongation=float(e.elongation),
        threshold=float(e.threshold),
        num_bins=int(e.num_bins),
        weight=weight,
    )
    gen = torch.Generator(device=device).manual_seed(cfg.seed)
    fractions = [float(f) for f in s.fractions]
    acc = {t: {"total": 0, **{f: 0 for f in fractions}} for t in PART_TYPES}
    sizes = {t: [] for t in PART_TYPES}
    for j, i in enumerate(rows_ref):  # the body (part sizes) of each frame's reference height
        body = Body.from_config(cfg.body, person_height=float(heights[i]) * scale)
        det = StylisedDetector(body, tuple(frames.shape[-2:]), b, device)
        # the candidate step of StylisedDetector.__call__, without the tree (the counts are the point here)
        cands = det.candidates(edges[j : j + 1], gen)[0][0]
        for t in PART_TYPES:
            k = PARTS_FIRST[t]
            sizes[t].append((float(body.length[k]), float(body.width[k])))
            _count(acc[t], one_direction(cands[t]), truth, i, t, fractions)
    rows = []
    for t in PART_TYPES:
        if t not in s.parts:
            continue
        L = sum(a for a, _ in sizes[t]) / len(sizes[t])
        W = sum(w for _, w in sizes[t]) / len(sizes[t])
        row = {
            "study": str(s.name),
            "clip": name,
            "part": t,
            "class": CLASS[t],
            "size": _size(L, W),
            "ref_length": _median_length(truth, rows_ref, TYPE_PARTS[t]),
            "setting": setting,
            "threshold": float(getattr(b.chamfer.thresholds, CLASS[t])),
            "frames": len(rows_ref),
            "frame_index": " ".join(str(int(ref.index[i])) for i in rows_ref),
            "total": acc[t]["total"],
        }
        for f in fractions:
            row[f"correct_{_fkey(f)}"] = acc[t][f]
            row[f"precision_{_fkey(f)}"] = _ratio(acc[t][f], acc[t]["total"])
        rows.append(row)
    return rows


def run_job(cfg: DictConfig, out_dir: Path) -> list[dict]:
    """One sweep job: the rows of ``cfg.clip`` under ``cfg``, written to ``out_dir/rows.json``. Errors
    (no stylised pose found, unreadable clip, ...) become one row with ``error`` so that the sweep goes on."""
    import torch

    s = cfg.study
    if s.threads:
        torch.set_num_threads(int(s.threads))
    name = str(cfg.clip)
    base = {"study": str(s.name), "clip": name, "setting": str(s.threshold or "default")}
    if s.kind == "appearance":
        base["appearance"] = str(s.appearance)
    t0 = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            path, ref, ph = clip_paths(cfg, Path(tmp))
            pcfg = pipeline(cfg)
            if ph is not None:
                pcfg.processing.input_person_height = float(ph)
            if s.kind == "appearance":
                rows = appearance_rows(s, pcfg, path, ref, name)
            elif s.kind == "chamfer":
                rows = chamfer_rows(s, pcfg, path, ref, name)
            else:
                raise ValueError(f"study.kind must be appearance or chamfer, got {s.kind!r}")
    except Exception as e:  # noqa: BLE001 - one failed clip must not stop the sweep (and its aggregate)
        log.error("%s: %s", name, traceback.format_exc())
        rows = [{**base, "error": f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"}]
    seconds = round(time.perf_counter() - t0, 1)
    for r in rows:
        r["seconds"] = seconds
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "rows.json").write_text(json.dumps(rows, indent=1))
    return rows


# -- aggregation ---------------------------------------------------------------------------------------------

KEYS = {
    "appearance": [
        "study",
        "clip",
        "appearance",
        "part",
        "size",
        "ref_length",
        "setting",
        "threshold",
        "frames",
        "total",
        "correct_40",
        "precision_40",
        "correct_10",
        "precision_10",
        "seconds",
        "error",
    ],
    "chamfer": [
        "study",
        "clip",
        "part",
        "class",
        "size",
        "ref_length",
        "setting",
        "threshold",
        "frames",
        "frame_index",
        "total",
        "correct_10",
        "precision_10",
        "correct_40",
        "precision_40",
        "seconds",
        "error",
    ],
}


def collect(sweep_dir: Path) -> list[dict]:
    """The rows of every job folder of a sweep (``<num>/rows.json``), in job order."""
    files = sorted(
        Path(sweep_dir).glob("*/rows.json"),
        key=lambda p: (
            not p.parent.name.isdigit(),
            int(p.parent.name) if p.parent.name.isdigit() else 0,
            p.parent.name,
        ),
    )
    rows = []
    for f in files:
        rows.extend(json.loads(f.read_text()))
    return rows


def _fmt_pct(c, t) -> str:
    return "-" if not t else f"{100 * c / t:.1f}% ({c}/{t})"


def summary_appearance(rows: list[dict], fraction_key: str) -> str:
    """Markdown: per appearance source, a table part x clip of "precision (correct/total)" at the default
    thresholds, with each part's size (processing px) and threshold, as the thesis's Table 6.1."""
    ok = [r for r in rows if "error" not in r]
    clips = list(dict.fromkeys(r["clip"] for r in rows))
    out = []
    for source in dict.fromkeys(r.get("appearance") for r in rows):
        sub = [r for r in ok if r.get("appearance") == source and r["setting"] == "default"]
        if not sub:
            continue
        out.append(
            f"**appearance = {source}**, default thresholds, correct = centre within "
            f"{int(fraction_key) / 100:g} x diagonal; cells: precision (correct/total), size LxW px\n"
        )
        out.append("| part | " + " | ".join(clips) + " |")
        out.append("|---|" + "---|" * len(clips))
        parts = list(dict.fromkeys(r["part"] for r in sub))
        for p in parts:
            cells = []
            for c in clips:
                r = next((x for x in sub if x["clip"] == c and x["part"] == p), None)
                err = next((x for x in rows if x["clip"] == c and x.get("appearance") == source and "error" in x), None)
                if r is None:
                    cells.append("error" if err else "")
                else:
                    cells.append(f"{_fmt_pct(r[f'correct_{fraction_key}'], r['total'])}, {r['size']}")
            thr = next((x["threshold"] for x in sub if x["part"] == p), None)
            out.append(f"| {p} (thr {thr}) | " + " | ".join(cells) + " |")
        errs = sorted({f"{x['clip']}: {x['error']}" for x in rows if x.get("appearance") == source and "error" in x})
        out += [""] + [f"- {e}" for e in errs] + [""]
    return "\n".join(out) + "\n"


def summary_chamfer(rows: list[dict], fraction_keys: list[str]) -> str:
    """Markdown: per part class (torso, head, arm, leg: upper and lower pooled), a table threshold x clip of
    "total / correct at each fraction", as the thesis's Table 6.2."""
    ok = [r for r in rows if "error" not in r]
    clips = list(dict.fromkeys(r["clip"] for r in rows))
    fr = " / ".join(f"{int(k) / 100:g}" for k in fraction_keys)
    out = []
    for cls in dict.fromkeys(r["class"] for r in ok):
        sub = [r for r in ok if r["class"] == cls]
        frames = {r["clip"]: r["frames"] for r in sub}
        out.append(
            f"**{cls}**: total / correct (centre within {fr} x diagonal), summed over "
            f"{'/'.join(str(frames[c]) for c in clips if c in frames)} frames per clip\n"
        )
        out.append("| threshold (px) | " + " | ".join(clips) + " |")
        out.append("|---|" + "---|" * len(clips))
        for thr in sorted({r["threshold"] for r in sub}):
            cells = []
            for c in clips:
                rr = [r for r in sub if r["clip"] == c and r["threshold"] == thr]
                if not rr:
                    cells.append("")
                    continue
                t = sum(r["total"] for r in rr)
                cells.append(" / ".join([str(t)] + [str(sum(r[f"correct_{k}"] for r in rr)) for k in fraction_keys]))
            out.append(f"| {thr:g} | " + " | ".join(cells) + " |")
        out.append("")
    errs = sorted({f"{x['clip']}: {x['error']}" for x in rows if "error" in x})
    out += [f"- {e}" for e in errs]
    return "\n".join(out) + "\n"


def plot(rows: list[dict], kind: str, fraction_keys: list[str], name: str, folder: Path | None = None) -> None:
    """Precision (top) and candidate count (bottom, log scale) against the threshold: one column per part
    type (Table 6.1) or part class (Table 6.2, upper and lower limbs pooled), a line per clip. Line styles:
    Table 6.1 solid = stage-1 appearance, dashed = reference appearance; Table 6.2 solid = the first
    correctness fraction, dotted = the second."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if "error" not in r and r.get("setting") != "default"]
    if not ok:
        return
    group = "part" if kind == "appearance" else "class"
    groups = list(dict.fromkeys(r[group] for r in ok))
    clips = list(dict.fromkeys(r["clip"] for r in ok))
    sources = list(dict.fromkeys(r.get("appearance") for r in ok))
    colours = plt.get_cmap("tab10")
    fig, axes = plt.subplots(2, len(groups), figsize=(3.2 * len(groups), 6.4), squeeze=False, sharex=True)
    src_style = {"build": "-", "reference": "--"}
    frac_style = ["-", ":", "-."]
    labelled: set[str] = set()
    for gi, g in enumerate(groups):
        for ci, c in enumerate(clips):
            for source in sources:
                sub = [r for r in ok if r[group] == g and r["clip"] == c and r.get("appearance") == source]
                thr = sorted({r["threshold"] for r in sub})
                if not thr:
                    continue
                ls = src_style.get(source, "-")
                colour = colours(ci % 10)
                tot = [sum(r["total"] for r in sub if r["threshold"] == x) for x in thr]
                for fi, fk in enumerate(fraction_keys if kind == "chamfer" else fraction_keys[:1]):
                    cor = [sum(r[f"correct_{fk}"] for r in sub if r["threshold"] == x) for x in thr]
                    prec = [k / t if t else math.nan for k, t in zip(cor, tot)]
                    label = c if (gi == 0 and c not in labelled) else None
                    labelled.add(c)
                    axes[0, gi].plot(
                        thr,
                        prec,
                        color=colour,
                        ls=ls if kind == "appearance" else frac_style[fi % 3],
                        marker=".",
                        label=label,
                    )
                axes[1, gi].plot(thr, [max(t, 0.5) for t in tot], color=colour, ls=ls, marker=".")
        axes[0, gi].set_title(g)
        axes[0, gi].set_ylim(-0.02, 1.02)
        axes[1, gi].set_yscale("log")
        axes[1, gi].set_xlabel("threshold" + (" (relative)" if kind == "appearance" else " (px)"))
    fr = " / ".join(f"{int(k) / 100:g}" for k in (fraction_keys if kind == "chamfer" else fraction_keys[:1]))
    axes[0, 0].set_ylabel(f"precision (< {fr} diag)")
    axes[1, 0].set_ylabel("candidates (all frames)")
    fig.legend(loc="lower center", ncol=min(len(clips), 4), fontsize=8, frameon=False)
    if kind == "appearance":
        note = "solid: stage-1 appearance and sizes, dashed: appearance fitted on the reference, reference sizes"
    else:
        note = "chamfer candidates at the reference's person height; precision solid: " + " / dotted: ".join(
            f"{int(k) / 100:g} x diagonal" for k in fraction_keys
        )
    fig.suptitle(f"{name}: {note}", fontsize=10)
    fig.tight_layout(rect=(0, 0.1, 1, 0.96))
    save_figure(fig, f"{name}.png", folder, dpi=90)


def aggregate(
    sweep_dir: Path,
    results_dir: Path | None,
    name: str,
    kind: str,
    fraction_keys: list[str],
    command: str | None = None,
) -> list[dict]:
    """Publish ``<name>.csv/.md``, ``<name>_summary.md`` and ``<name>.png`` from a sweep's jobs (into
    ``results_dir``, or docs/results and docs/figures when it is None)."""
    rows = collect(sweep_dir)
    if not rows:
        log.warning("no job results under %s", sweep_dir)
        return rows
    folder = Path(results_dir) if results_dir else None
    publish(name, rows, KEYS[kind], command, folder=folder)
    summary = (
        summary_appearance(rows, fraction_keys[0]) if kind == "appearance" else summary_chamfer(rows, fraction_keys)
    )
    publish_text(f"{name}_summary", summary, command, folder=folder)
    plot(rows, kind, fraction_keys, name, folder)
    return rows


class Aggregate(Callback):
    """Hydra callback: when a multirun ends, aggregate its jobs' ``rows.json`` (see :func:`aggregate`)."""

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        s = config.study
        rows = aggregate(
            Path(config.hydra.sweep.dir),
            config.results_dir,
            str(s.name),
            str(s.kind),
            [_fkey(f) for f in s.fractions],
            command_line("study"),
        )
        log.info("aggregated %d rows of %s", len(rows), s.name)


@hydra.main(config_path="conf", config_name="study", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    logging.getLogger("torchpose").setLevel(logging.WARNING)
    out = Path(HydraConfig.get().runtime.output_dir)
    rows = run_job(cfg, out)
    for r in rows:
        log.info("%s", json.dumps(r))


if __name__ == "__main__":
    main()
