"""``torchpose tune``: search the detection and temporal parameters on labelled clips with Optuna.

    torchpose tune tune.clips=[a.mp4,b.mp4] tune.truth=truths/ output_dir=tune/ [tune.trials=40]
                   [tune.sampler=tpe|random] [tune.seed=0] [tune.folds=true] [tune.space.motion.v_max=[4,30]]
    torchpose tune "tune.clips=[clips/,synthetic:walk,synthetic:walk:puppet]" tune.truth=truths/ output_dir=tune/

A folder in ``tune.clips`` stands for the clips in it; ``synthetic:<motion>[:<distractor>[:<seed>]]`` is a built-in
synthetic clip (``tune.synth`` with that motion, distractor and seed), rendered into ``output_dir/synthetic/`` with
its exact truth and built at its known person height.

Model building (stage 1) runs once per clip, before the first trial (the searched keys, ``tune.space`` of
:class:`~torchpose.core.config.TuneConfig`, are all of ``detect``, ``motion`` and ``variant``: they do not change
it); each trial then tracks every clip with its setting and scores it against the clip's truth (strict overall
PCP, side-agnostic, as ``torchpose evaluate``); the objective is the mean over the clips. The other keys of the
command line (``variant=video``, ``preset=hand_set``, ``build.k=...``) are the base every trial starts from, and
the first trial of a new study is the base itself (the search's ranges permitting), so "no change" is a candidate.

Written into ``output_dir`` (each file atomically, again after every trial):

- ``study.db``: the Optuna study (SQLite). The same command again resumes it: only the trials still missing up to
  ``tune.trials`` run (a trial cut short by an interrupt is marked failed and run anew); a study made for other
  clips or another space is refused.
- ``trials.csv`` (every trial: state, mean PCP, each clip's PCP, the parameters, seconds) and ``trials.png``.
- ``preset/<tune.name>.yaml``: the best trial as a preset (the base's variant and motion model, the base's
  ``detect``/``motion``/``variant`` overrides and the trial's values):
  ``torchpose track +preset=DIR/preset/tuned.yaml``, or copied into a config folder's ``preset/``, ``preset=tuned``.
- ``folds.csv`` with ``tune.folds=true``: leave-one-clip-out, for each clip the trial with the best mean over the
  other clips and its PCP on the clip left out. With ``tune.sampler=random`` the draws ignore the scores, so this
  is exactly what tuning without the clip would pick; TPE's draws looked at every clip.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import json
import logging
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from torchpose.core.config import (
    SYNTH_DISTRACTORS,
    SYNTH_MOTIONS,
    PipelineConfig,
    SynthConfig,
    scored_synth,
    space_leaves,
)
from torchpose.core.errors import ConfigError, InputError, NotFoundError
from torchpose.io.atomic import atomic_path, write_text
from torchpose.io.summary import to_csv

log = logging.getLogger(__name__)

STUDY = "torchpose-tune"
STORAGE = "study.db"


SYNTHETIC = "synthetic:"


def clip_name(clip: Path | str) -> str:
    """A clip's name in the scores and the truth folder: a file's stem, a folder's name, a synthetic clip's name
    with ``_`` for ``:`` (``synthetic_walk_puppet``)."""
    if isinstance(clip, str):
        return clip.replace(":", "_")
    return clip.name if clip.is_dir() else clip.stem


def synthetic_config(name: str, base: SynthConfig) -> SynthConfig:
    """The settings of a ``synthetic:<motion>[:<distractor>[:<seed>]]`` clip: ``base`` with the name's motion,
    distractor (default ``none``) and seed (default ``base.seed``); one :class:`ConfigError` line for a bad name."""
    parts = name[len(SYNTHETIC) :].split(":")
    ok = 1 <= len(parts) <= 3 and parts[0] in SYNTH_MOTIONS
    ok = ok and (len(parts) < 2 or parts[1] in SYNTH_DISTRACTORS) and (len(parts) < 3 or parts[2].isdigit())
    if not ok:
        raise ConfigError(
            f"tune.clips: {name} is not synthetic:<motion>[:<distractor>[:<seed>]] with a motion of "
            f"{', '.join(SYNTH_MOTIONS)} and a distractor of {', '.join(SYNTH_DISTRACTORS)}"
        )
    kw: dict[str, Any] = {"motion": parts[0]}
    if len(parts) > 1:
        kw["distractor"] = parts[1]
    if len(parts) > 2:
        kw["seed"] = int(parts[2])
    return dataclasses.replace(base, **kw)


def list_clips(clips: Any, synth: SynthConfig | None = None) -> list[Path | str]:
    """The clips of ``tune.clips``: videos and clip folders as paths (a folder of clips stands for the clips in
    it), built-in synthetic clips as their ``synthetic:...`` names (checked against ``synth``, default
    :func:`~torchpose.core.config.scored_synth`)."""
    from torchpose.batch import list_batch

    if isinstance(clips, (list, tuple)) or hasattr(clips, "__iter__") and not isinstance(clips, str):
        entries = [str(c) for c in clips]
    elif clips is None or not str(clips).strip():
        entries = []
    else:
        entries = [str(clips)]
    out: list[Path | str] = []
    for e in entries:
        if e.startswith(SYNTHETIC):
            synthetic_config(e, synth or scored_synth())
            out.append(e)
            continue
        p = Path(e)
        if not p.exists():
            raise InputError(f"clip not found: {p}")
        out.extend(list_batch(p) or [p])
    if not out:
        raise InputError("tune.clips is empty: give a list of clips or a folder of them")
    stems = [clip_name(c) for c in out]
    dup = sorted({s for s in stems if stems.count(s) > 1})
    if dup:
        raise InputError(f"two clips are named {dup[0]}: the truths and the scores go by name")
    return out


def render_synthetic(name: str, synth: SynthConfig, folder: Path) -> tuple[Path, Path]:
    """Render the synthetic clip ``name`` into ``folder/<clip_name>.mp4`` and its exact truth beside it (``.json``);
    the same name and settings give the same clip."""
    from torchpose.eval.synth import render_clip, write_clip

    stem = clip_name(name)
    truth = folder / f"{stem}.json"
    video = write_clip(render_clip(synthetic_config(name, synth)), folder / f"{stem}.mp4", truth_path=truth)
    return video, truth


def choose_frames(ref: Any, num_frames: int, frames: int, runs: int) -> list[list[int]]:
    """Runs of consecutive frame indices: ``runs`` runs of ``frames // runs`` frames spread evenly over the span
    from the first to the last frame where ``ref`` (``index`` ``(T,)``, ``visible`` ``(T, 10)``) sees any part
    (the whole span when it is shorter than ``frames``); overlapping runs are merged. ``[]`` when it sees
    nothing."""
    seen = [int(i) for i, v in zip(ref.index.tolist(), ref.visible.any(1).tolist()) if v and 0 <= int(i) < num_frames]
    if not seen:
        return []
    lo, hi = min(seen), max(seen)
    if hi - lo + 1 <= frames:
        return [list(range(lo, hi + 1))]
    L = max(1, frames // max(1, runs))
    starts = [round(lo + k * (hi - L + 1 - lo) / max(1, runs - 1)) for k in range(runs)] if runs > 1 else [lo]
    idx = sorted({s + j for s in starts for j in range(L)})
    out, cur = [], [idx[0]]
    for i in idx[1:]:
        if i == cur[-1] + 1:
            cur.append(i)
        else:
            out.append(cur)
            cur = [i]
    out.append(cur)
    return out


def truth_runs(
    truth: Sequence[tuple[int, Any]], num_frames: int, frames: int | None, runs: int
) -> list[tuple[int, int | None]]:
    """The ``(start, stop)`` runs a trial tracks of a clip with ``num_frames`` frames and truth people ``truth``
    (``(id, Reference)``): ``[(0, None)]`` (every frame) when ``frames`` is None, else :func:`choose_frames` over
    the frames where any truth person is seen."""
    import torch

    if frames is None:
        return [(0, None)]
    seen = SimpleNamespace(
        index=torch.cat([r.index for _, r in truth]), visible=torch.cat([r.visible for _, r in truth])
    )
    return [(r[0], r[-1] + 1) for r in choose_frames(seen, num_frames, frames, runs)]


def truth_in(truth: Sequence[tuple[int, Any]], start: int, stop: int | None) -> tuple[tuple[int, Any], ...]:
    """The truth people restricted to frames ``start`` to ``stop - 1`` (``None``: to the end)."""
    out = []
    for pid, r in truth:
        keep = r.index >= start
        if stop is not None:
            keep = keep & (r.index < stop)
        names = tuple(n for n, k in zip(r.frames, keep.tolist()) if k) if len(r.frames) == len(keep) else r.frames
        out.append(
            (pid, dataclasses.replace(r, ends=r.ends[keep], visible=r.visible[keep], index=r.index[keep], frames=names))
        )
    return tuple(out)


def run_score(
    tracker: Any, clip: Path, build: Any, truth: Sequence[tuple[int, Any]], runs: Sequence[tuple[int, int | None]]
) -> float:
    """Strict overall PCP (side-agnostic, as ``torchpose evaluate``) of ``tracker`` on ``clip`` over ``runs``: one
    run is scored as ``evaluate`` scores it; several are each tracked on their own and scored against the truth of
    their frames, the correct and the counted parts summed over the runs. 0 when nothing is counted."""
    from torchpose.eval.metrics import evaluate

    tracked = [tracker.track(clip, build=build, frames=None if b is None else (a, b)) for a, b in runs]
    scored = [evaluate(res.poses_file(), truth_in(truth, a, b)) for res, (a, b) in zip(tracked, runs)]
    if len(scored) == 1:
        s = scored[0]["strict"]["overall"]
        return float(s) if s is not None and s == s else 0.0
    counted = sum(m["counts"]["overall"] for m in scored)
    return sum(m["correct"]["strict"]["overall"] for m in scored) / counted if counted else 0.0


def suggest(trial, leaves: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """One trial's values, by config key (numbers rounded to 4 significant digits: the values the preset writes
    are the values the trial ran with)."""
    out = {}
    for key, leaf in leaves.items():
        if "choices" in leaf:
            out[key] = trial.suggest_categorical(key, list(leaf["choices"]))
        else:
            x = trial.suggest_float(key, float(leaf["low"]), float(leaf["high"]), log=bool(leaf["log"]))
            out[key] = _round(x)
    return out


def _round(x: Any) -> Any:
    """A searched number as the trial uses it: 4 significant digits."""
    return float(f"{x:.4g}") if isinstance(x, float) else x


def _get(cfg: Any, key: str) -> Any:
    for k in key.split("."):
        cfg = cfg[k] if isinstance(cfg, Mapping) else getattr(cfg, k)
    return cfg


def trial_config(base: PipelineConfig, values: Mapping[str, Any]) -> PipelineConfig:
    """``base`` with ``values`` (``{config key: value}``) set, checked as the command line checks it."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    node = OmegaConf.structured(base)
    try:
        for k, v in values.items():
            OmegaConf.update(node, k, v, merge=False)
        return OmegaConf.to_object(node)
    except OmegaConfBaseException as e:
        raise ConfigError(f"tune.space: {' '.join(str(e).split())}") from None


def base_values(base: PipelineConfig, leaves: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """The base config's values of the searched keys, clipped into the ranges (a choice outside the list left
    out): the first trial of a new study."""
    out = {}
    for key, leaf in leaves.items():
        v = _get(base, key)
        if "choices" in leaf:
            if v in leaf["choices"]:
                out[key] = v
        elif isinstance(v, (int, float)) and math.isfinite(v):
            out[key] = min(max(float(v), float(leaf["low"])), float(leaf["high"]))
    return out


def _mean(xs) -> float:
    xs = [float(x) for x in xs if x is not None and x == x]
    return sum(xs) / len(xs) if xs else float("nan")


def loco(scores: Mapping[int, Mapping[str, float]], clips: Sequence[str]) -> list[dict[str, Any]]:
    """Leave-one-clip-out rows: per clip the trial with the best mean over the other clips (ties: the first),
    that mean and its score on the clip; then a ``mean`` row. One clip alone has no fold: ``[]``."""
    if len(clips) < 2 or not scores:
        return []
    rows = []
    for c in clips:
        others = [o for o in clips if o != c]
        best = max(scores, key=lambda t: (_mean(scores[t][o] for o in others), -t))
        rows.append(
            {
                "clip": c,
                "trial": best,
                "train_mean": round(_mean(scores[best][o] for o in others), 4),
                "left_out": round(scores[best][c], 4),
            }
        )
    rows.append(
        {"clip": "mean", "trial": "", "train_mean": "", "left_out": round(_mean(r["left_out"] for r in rows), 4)}
    )
    return rows


def _nested(flat: Mapping[str, Any]) -> dict:
    out: dict = {}
    for key, v in flat.items():
        d = out
        *path, last = key.split(".")
        for k in path:
            d = d.setdefault(k, {})
        d[last] = v
    return out


def preset_text(cfg: PipelineConfig, values: Mapping[str, Any], header: Sequence[str]) -> str:
    """A preset file (``# @package _global_``) of ``cfg``'s variant and motion model and ``values``."""
    import yaml

    doc = {
        "defaults": [{"override /variant": cfg.variant.name}, {"override /motion": cfg.motion.model}, "_self_"],
        **_nested({k: _get(cfg, k) for k in values}),
    }
    body = yaml.safe_dump(doc, sort_keys=False, default_flow_style=False)
    return "# @package _global_\n" + "".join(f"# {h}\n" for h in header) + body


def _plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = [(r["trial"], r["value"]) for r in rows if isinstance(r.get("value"), float)]
    fig, ax = plt.subplots(figsize=(6, 3.4))
    if done:
        xs, ys = zip(*done)
        best, run = [], -math.inf
        for y in ys:
            run = max(run, y)
            best.append(run)
        ax.scatter(xs, ys, s=16, label="trial")
        ax.step(xs, best, where="post", color="C1", label="best so far")
        ax.legend(loc="lower right")
    ax.set_xlabel("trial")
    ax.set_ylabel("mean strict PCP")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def _cli_overrides() -> list[str]:
    """The ``detect``/``motion``/``variant`` keys set on the command line (``key=value``), for the preset."""
    try:
        from hydra.core.hydra_config import HydraConfig

        task = [str(o) for o in HydraConfig.get().overrides.task]
    except Exception:  # noqa: BLE001 - called from Python
        return []
    keys = []
    for o in task:
        k = o.split("=", 1)[0].lstrip("+~")
        if "=" in o and k.split(".")[0] in ("detect", "motion", "variant") and "." in k:
            keys.append(k)
    return keys


def run_tune(cfg: Any) -> float:
    """``torchpose tune`` on its typed config (:class:`~torchpose.core.config.TuneCommandConfig`); the best mean
    PCP. Every clip and truth is checked before the first trial (one :class:`InputError` line)."""
    try:
        import optuna
    except ImportError:
        raise InputError("torchpose tune needs Optuna: pip install 'torchpose[tune]' (or pip install optuna)") from None

    from torchpose.eval.datasets import read_truth, truth_file
    from torchpose.io.video import VideoSource
    from torchpose.tracker import Tracker, check_frame_size

    t_cfg = cfg.tune
    leaves = space_leaves(t_cfg.space)
    out = Path(str(cfg.output_dir))
    entries = list_clips(t_cfg.clips, t_cfg.synth)
    real = [c for c in entries if isinstance(c, Path)]
    if real and (t_cfg.truth is None or not str(t_cfg.truth).strip()):
        raise InputError("tune needs the clips' truths: tune.truth=FOLDER (or a file for one clip)")
    if real and Path(str(t_cfg.truth)).is_file() and len(real) > 1:
        raise InputError(f"tune.truth is one file for {len(real)} clips: give a folder of <clip name>.json truths")
    names = [clip_name(c) for c in entries]
    truths = {}
    for name, clip in zip(names, entries):
        if isinstance(clip, Path):
            check_frame_size(cfg, clip)
            truths[name] = read_truth(truth_file(t_cfg.truth, clip), clip, cfg.truth_format)
    base = cfg
    trial_config(base, base_values(base, leaves))  # the space fits the config's types
    clips: list[Path] = []
    bases = {}  # each clip's config for model building: a synthetic person's height is known
    for name, clip in zip(names, entries):
        bases[name] = base
        if isinstance(clip, str):
            video, truth = render_synthetic(clip, t_cfg.synth, out / "synthetic")
            bases[name] = copy.deepcopy(base)
            bases[name].processing.input_person_height = float(t_cfg.synth.person_height)
            check_frame_size(bases[name], video)
            truths[name] = read_truth(truth, video, "poses")
            clip = video
        clips.append(clip)
    builds = {}  # stage 1 once per clip
    for name, clip in zip(names, clips):
        t0 = time.perf_counter()
        try:
            builds[name] = Tracker(bases[name]).build(clip)[1]
        except NotFoundError as e:
            raise NotFoundError(f"{clip}: {e}") from None
        log.info("model building of %s: %.1f s", clip, time.perf_counter() - t0)
    runs = {}  # the frames each trial tracks and scores
    for name, clip in zip(names, clips):
        n = VideoSource(clip).num_frames
        runs[name] = truth_runs(truths[name], n, t_cfg.frames, t_cfg.runs)
        if not runs[name]:
            raise InputError(f"the truth of {clip} sees no one in its frames: nothing to score")
        if t_cfg.frames is not None:
            log.info("%s: scored on frames %s", name, ", ".join(f"{a}-{b - 1}" for a, b in runs[name]))
    out.mkdir(parents=True, exist_ok=True)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = f"sqlite:///{(out / STORAGE).resolve()}"
    study = optuna.create_study(study_name=STUDY, storage=storage, direction="maximize", load_if_exists=True)
    made_for = {
        "clips": [str(c.resolve()) for c in clips],
        "space": json.loads(json.dumps(leaves)),
        "frames": [t_cfg.frames, t_cfg.runs],
    }
    if not study.trials:
        for k, v in made_for.items():
            study.set_user_attr(k, v)
    elif {k: study.user_attrs.get(k) for k in made_for} != made_for:
        raise InputError(
            f"{out / STORAGE} holds a study of other clips or another search space: use another output_dir"
        )
    for t in study.trials:
        if t.state == optuna.trial.TrialState.RUNNING:  # cut short by an interrupt: failed, run anew
            study.tell(t.number, state=optuna.trial.TrialState.FAIL)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    todo = max(0, int(t_cfg.trials) - len(complete))
    seed = int(t_cfg.seed) + len(study.trials)  # a resumed study draws on, not the same values again
    sampler = (
        optuna.samplers.RandomSampler(seed=seed) if t_cfg.sampler == "random" else optuna.samplers.TPESampler(seed=seed)
    )
    study.sampler = sampler
    if not study.trials:
        study.enqueue_trial(base_values(base, leaves))
    log.info("%d of %d trials done in %s; %d to run", len(complete), t_cfg.trials, out / STORAGE, todo)

    def objective(trial) -> float:
        values = suggest(trial, leaves)
        c = trial_config(base, values)
        t0 = time.perf_counter()
        tracker = Tracker(c)
        scores = {
            name: run_score(tracker, clip, builds[name], truths[name], runs[name]) for name, clip in zip(names, clips)
        }
        trial.set_user_attr("pcp", scores)
        trial.set_user_attr("seconds", round(time.perf_counter() - t0, 2))
        value = _mean(scores.values())
        log.info(
            "trial %d: mean PCP %.4f (%s) in %.1f s",
            trial.number,
            value,
            ", ".join(f"{n} {v:.3f}" for n, v in scores.items()),
            time.perf_counter() - t0,
        )
        return value

    def written(study_, _trial) -> None:
        write_outputs(study_, out, names, leaves, cfg)

    try:
        if todo:
            study.optimize(objective, n_trials=todo, callbacks=[written], catch=())
    finally:
        if any(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials):
            write_outputs(study, out, names, leaves, cfg)
    if t_cfg.folds and (out / "folds.csv").is_file():
        for r in csv.DictReader((out / "folds.csv").open(encoding="utf-8")):
            log.info("leave-one-clip-out %s: trial %s, PCP %s", r["clip"], r["trial"] or "-", r["left_out"])
    best = study.best_trial
    log.info("best trial %d: mean PCP %.4f; wrote %s", best.number, best.value, out / "preset" / f"{t_cfg.name}.yaml")
    return float(best.value)


def write_outputs(study, out: Path, names: Sequence[str], leaves: Mapping[str, Any], cfg: Any) -> None:
    """trials.csv, trials.png, the preset of the best trial and (``tune.folds``) folds.csv."""
    import optuna

    rows = []
    for t in study.trials:
        pcp = t.user_attrs.get("pcp") or {}
        rows.append(
            {
                "trial": t.number,
                "state": t.state.name.lower(),
                "value": round(float(t.value), 4) if t.value is not None else None,
                **{f"pcp_{n}": (round(pcp[n], 4) if n in pcp else None) for n in names},
                **{k: _round(t.params.get(k)) for k in leaves},
                "seconds": t.user_attrs.get("seconds"),
            }
        )
    cols = ["trial", "state", "value", *[f"pcp_{n}" for n in names], *leaves, "seconds"]
    write_text(out / "trials.csv", to_csv(cols, rows))
    _plot(rows, out / "trials.png")
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not complete:
        return
    best = max(complete, key=lambda t: (t.value, -t.number))
    values = {k: _round(v) for k, v in best.params.items()}
    c = trial_config(cfg, values)
    keys = list(dict.fromkeys([*_cli_overrides(), *values]))
    header = [
        f"preset={cfg.tune.name}: written by torchpose tune, trial {best.number} of {len(complete)} "
        f"(mean strict PCP {best.value:.4f} on {', '.join(names)}; sampler {cfg.tune.sampler}, seed {cfg.tune.seed}).",
        f"torchpose track +preset={(out / 'preset' / (cfg.tune.name + '.yaml'))} ...,",
        f"or copied into a config folder's preset/: preset={cfg.tune.name}.",
    ]
    write_text(out / "preset" / f"{cfg.tune.name}.yaml", preset_text(c, {k: None for k in keys}, header))
    if cfg.tune.folds:
        scores = {t.number: t.user_attrs.get("pcp") or {} for t in complete}
        scores = {k: v for k, v in scores.items() if all(n in v for n in names)}
        fold_rows = loco(scores, names)
        write_text(out / "folds.csv", to_csv(["clip", "trial", "train_mean", "left_out"], fold_rows))
