"""``torchpose tune``: search the detection and temporal parameters on labelled clips with Optuna.

    torchpose tune tune.clips=[a.mp4,b.mp4] tune.truth=truths/ output_dir=tune/ [tune.trials=40]
                   [tune.sampler=tpe|random] [tune.seed=0] [tune.folds=true] [tune.space.motion.v_max=[4,30]]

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

import csv
import json
import logging
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from torchpose.core.config import PipelineConfig, space_leaves
from torchpose.core.errors import ConfigError, InputError, NotFoundError
from torchpose.io.atomic import atomic_path, write_text
from torchpose.io.summary import to_csv

log = logging.getLogger(__name__)

STUDY = "torchpose-tune"
STORAGE = "study.db"


def list_clips(clips: Any) -> list[Path]:
    """The clips of ``tune.clips``: a list of videos / clip folders, or a folder of them (a batch folder, or one
    clip folder)."""
    from torchpose.batch import list_batch

    if isinstance(clips, (list, tuple)) or hasattr(clips, "__iter__") and not isinstance(clips, str):
        paths = [Path(str(c)) for c in clips]
    elif clips is None or not str(clips).strip():
        paths = []
    else:
        folder = Path(str(clips))
        paths = list_batch(folder) or [folder]
    if not paths:
        raise InputError("tune.clips is empty: give a list of clips or a folder of them")
    for p in paths:
        if not p.exists():
            raise InputError(f"clip not found: {p}")
    stems = [p.name if p.is_dir() else p.stem for p in paths]
    dup = sorted({s for s in stems if stems.count(s) > 1})
    if dup:
        raise InputError(f"two clips are named {dup[0]}: the truths and the scores go by name")
    return paths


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
    from torchpose.eval.metrics import evaluate
    from torchpose.tracker import Tracker, check_frame_size

    t_cfg = cfg.tune
    leaves = space_leaves(t_cfg.space)
    out = Path(str(cfg.output_dir))
    clips = list_clips(t_cfg.clips)
    if t_cfg.truth is None or not str(t_cfg.truth).strip():
        raise InputError("tune needs the clips' truths: tune.truth=FOLDER (or a file for one clip)")
    if Path(str(t_cfg.truth)).is_file() and len(clips) > 1:
        raise InputError(f"tune.truth is one file for {len(clips)} clips: give a folder of <clip name>.json truths")
    names = [c.name if c.is_dir() else c.stem for c in clips]
    truths = {}
    for name, clip in zip(names, clips):
        check_frame_size(cfg, clip)
        path = truth_file(t_cfg.truth, clip)
        truths[name] = read_truth(path, clip, cfg.truth_format)
    base = cfg
    trial_config(base, base_values(base, leaves))  # the space fits the config's types
    builds = {}  # stage 1 once per clip, before anything is written
    for name, clip in zip(names, clips):
        t0 = time.perf_counter()
        try:
            builds[name] = Tracker(base).build(clip)[1]
        except NotFoundError as e:
            raise NotFoundError(f"{clip}: {e}") from None
        log.info("model building of %s: %.1f s", clip, time.perf_counter() - t0)
    out.mkdir(parents=True, exist_ok=True)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = f"sqlite:///{(out / STORAGE).resolve()}"
    study = optuna.create_study(study_name=STUDY, storage=storage, direction="maximize", load_if_exists=True)
    made_for = {"clips": [str(c.resolve()) for c in clips], "space": json.loads(json.dumps(leaves))}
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
        scores = {}
        for name, clip in zip(names, clips):
            res = Tracker(c).track(clip, build=builds[name])
            s = evaluate(res.poses_file(), truths[name])["strict"]["overall"]
            scores[name] = float(s) if s is not None and s == s else 0.0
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
