"""Tuning without hand work, checked leave-one-clip-out: an Optuna sweep of the appearance thresholds
(``detect.thresholds.*``), the second-mode thresholds (``detect.second_mode.*``) and the motion model
(``motion=none|bounded_velocity|gaussian_von_mises`` with its parameters, ``motion.predict`` and
``detect.motion_floor``) of the two-frame tracker (``variant=mode_parent``), maximising side-agnostic strict PCP
against the reference.

    python -m experiments.tune                      # 40 trials on every clip
    python -m experiments.tune --trials 8 --clips synthetic:walk sports2d_run.mp4   # a quick look
    python -m experiments.tune --report-only        # the tables and plot again from docs/results/tune_trials.csv

**One shared set of trials, an exact leave-one-clip-out.** The sampler (Optuna's ``RandomSampler``, seeded) does
not look at the scores, so the trials it draws do not depend on which clips are scored. Every trial is run
once on every clip and its per-clip PCP is stored. Fold ``i`` (clip ``i`` left out) then picks, among those
trials, the one with the best mean PCP over all clips but ``i`` -- exactly what a random search tuned on the
other clips alone would have picked -- and scores it on clip ``i``: the left-out score. No trial is re-run, and
no fold sees its own clip. The first three trials are the base configuration's detection values with each
motion model at its config defaults, so every fold can also pick "no change". (A score-guided sampler such as
TPE would need one study per fold: the trials it draws depend on the scores of the clips it tunes on.)

**Frames.** Model building runs once per clip (:func:`experiments.common.cached_build`); each trial runs stage 2
on 4 runs of 8 consecutive frames per clip (:func:`experiments.common.load_clip`), the default row on the same
frames. The part filters of a clip are built once per process (:func:`experiments.common.reuse_filters`), and
every trial runs with one torch thread.

Reported per clip: ``default`` (the shipped defaults, or ``--base``: ``--base preset=hand_set`` scores and tunes
from the hand-set values), ``tuned`` (the trial with the best mean over all clips, in-sample), ``left_out`` (the
trial picked without the clip, scored on it), ``left_out_trial``, and ``clip_best`` / ``clip_best_trial`` (the
best trial for that clip alone: what tuning on the clip itself would reach, the thesis's per-video setting).
The summary compares the mean left-out PCP with the mean default PCP and gives the overrides of the majority
choice of the folds (ties: the better all-clip mean).

Publishes docs/results/<name>.{csv,md} (default ``tune``: the table, then the summary and the run time),
docs/figures/<name>.png (per-clip bars) and docs/results/<name>_trials.{csv,md} (every trial: parameters and
per-clip PCP); markers ``<name>`` and ``<name>_trials``.

Optuna is used directly (``pip install -e .[experiments]``): hydra-optuna-sweeper 1.3, its last release, pins
``optuna<3.0.0``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import tempfile
import time
from collections import Counter
from collections.abc import Hashable, Mapping
from pathlib import Path

from experiments.common import (
    SYNTHETIC,
    all_clips,
    bar_chart,
    command_line,
    detect_clip,
    load_clip,
    publish,
    results_dir,
    reuse_filters,
    score,
    track_config,
)

#: The first trials: the shipped detection values with each motion model at its defaults.
BASE_MOTIONS = ("none", "bounded_velocity", "gaussian_von_mises")


# ----------------------------------------------------------------------------------------------------------
# leave-one-clip-out selection (pure functions)
# ----------------------------------------------------------------------------------------------------------
def _mean(xs) -> float:
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return sum(xs) / len(xs) if xs else -math.inf


def clip_names(scores: Mapping[Hashable, Mapping[str, float | None]]) -> list[str]:
    """Every clip scored by any trial, in first-seen order."""
    out: list[str] = []
    for s in scores.values():
        out += [c for c in s if c not in out]
    return out


def best_trial(scores: Mapping[Hashable, Mapping[str, float | None]], clips: list[str]) -> tuple[Hashable, float]:
    """The trial with the best mean score over ``clips`` (a trial lacking one of them is not eligible; ties go
    to the first trial in ``scores``' order) and that mean. ``(None, -inf)`` when no trial is eligible."""
    best, best_m = None, -math.inf
    for t, s in scores.items():
        if any(s.get(c) is None for c in clips):
            continue
        m = _mean(s[c] for c in clips)
        if m > best_m:
            best, best_m = t, m
    return best, best_m


def loco_select(scores: Mapping[Hashable, Mapping[str, float | None]]) -> dict[str, dict]:
    """Leave-one-clip-out selection on a table ``scores[trial][clip]`` of one shared set of trials.

    For each clip ``i``: ``trial`` = the trial with the best mean over every clip but ``i``, ``train_mean`` =
    that mean, ``left_out`` = its score on ``i`` (``None`` when it has none). Because the trials were drawn
    independently of the scores, this is exactly the choice a search on the other clips alone would make.

    Example:
        >>> s = {"a": {"x": 1.0, "y": 0.0, "z": 0.0}, "b": {"x": 0.0, "y": 0.6, "z": 0.6}}
        >>> {c: v["trial"] for c, v in loco_select(s).items()}
        {'x': 'b', 'y': 'b', 'z': 'b'}
    """
    clips = clip_names(scores)
    out = {}
    for i in clips:
        t, m = best_trial(scores, [c for c in clips if c != i])
        out[i] = {"trial": t, "train_mean": m, "left_out": None if t is None else scores[t].get(i)}
    return out


def majority_choice(selection: Mapping[str, dict], scores: Mapping[Hashable, Mapping[str, float | None]]) -> Hashable:
    """The trial the folds pick most often; ties go to the better mean over all clips."""
    counts = Counter(v["trial"] for v in selection.values() if v["trial"] is not None)
    if not counts:
        return None
    clips = clip_names(scores)
    return max(counts, key=lambda t: (counts[t], _mean(scores[t].get(c) for c in clips)))


# ----------------------------------------------------------------------------------------------------------
# the search space
# ----------------------------------------------------------------------------------------------------------
TYPES6 = ("torso", "head", "upper_arm", "lower_arm", "upper_leg", "lower_leg")


def suggest(trial) -> list[str]:
    """Draw one trial's parameters; returns its Hydra overrides (``variant=mode_parent`` included)."""
    ov = ["variant=mode_parent"]
    for t in TYPES6:
        ov.append(f"detect.thresholds.{t}={trial.suggest_float(f'thr_{t}', 0.4, 1.0):.4f}")
    for c in ("arm", "leg"):
        ov.append(f"detect.second_mode.{c}={trial.suggest_float(f'second_{c}', 0.02, 0.4):.4f}")
    model = trial.suggest_categorical("motion", list(BASE_MOTIONS))
    ov.append(f"motion={model}")
    if model != "none":
        ov.append(f"detect.motion_floor={trial.suggest_float('motion_floor', 0.0, 0.9):.4f}")
        ov.append(f"motion.predict={trial.suggest_categorical('predict', ['none', 'torso_velocity'])}")
    if model == "bounded_velocity":
        ov.append(f"motion.v_max={trial.suggest_float('v_max', 2.0, 30.0, log=True):.3f}")
        ov.append(f"motion.epsilon={trial.suggest_float('epsilon', 1e-4, 0.3, log=True):.3g}")
    elif model == "gaussian_von_mises":
        ov.append(f"motion.sigma_x={trial.suggest_float('sigma_x', 3.0, 30.0, log=True):.3f}")
        ov.append(f"motion.sigma_y={trial.suggest_float('sigma_y', 3.0, 30.0, log=True):.3f}")
        ov.append(f"motion.kappa={trial.suggest_float('kappa', 0.0, 8.0):.3f}")
    return ov


def base_params(model: str, base: list[str] = ()) -> dict:
    """The base configuration's detection values with ``model`` at its config defaults, as Optuna parameters."""
    cfg = track_config([*base, f"motion={model}"])
    d, m = cfg.detect, cfg.motion
    p = {f"thr_{t}": getattr(d.thresholds, t) for t in TYPES6}
    p.update(second_arm=d.second_mode.arm, second_leg=d.second_mode.leg, motion=model)
    if model != "none":
        p.update(motion_floor=d.motion_floor, predict=m.predict)
    if model == "bounded_velocity":
        p.update(v_max=m.v_max, epsilon=m.epsilon)
    elif model == "gaussian_von_mises":
        p.update(sigma_x=m.sigma_x, sigma_y=m.sigma_y, kappa=m.kappa)
    return p


# ----------------------------------------------------------------------------------------------------------
# running
# ----------------------------------------------------------------------------------------------------------
def run_config(clips, overrides: list[str]) -> dict[str, float | None]:
    """Overall PCP per loaded clip under ``overrides`` (on each clip's chosen frames)."""
    out = {}
    for clip in clips:
        cfg = track_config(overrides)
        cfg.processing.input_person_height = clip.person_height
        out[clip.name] = score(clip, detect_clip(clip, cfg))["overall"]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=40, help="trials of the shared set (the first 3 are the defaults)")
    ap.add_argument("--clips", nargs="*", default=None, help="default: experiments.common.SYNTHETIC + every real clip")
    ap.add_argument("--frames", type=int, default=32, help="frames per clip (in --runs runs of consecutive frames)")
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0, help="seed of the random sampler")
    ap.add_argument("--name", default="tune", help="the table's name in docs/results")
    ap.add_argument(
        "--base",
        nargs="*",
        default=[],
        help="Hydra overrides under the default row and every trial (e.g. preset=hand_set: tune from the "
        "hand-set values)",
    )
    ap.add_argument(
        "--report-only",
        action="store_true",
        help="publish <name>.csv/md/png again from docs/results/<name>_trials.csv and <name>.csv (no trials)",
    )
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    command = command_line("tune", argv)
    if a.report_only:
        return rereport(a.name, command)
    import optuna
    import torch

    torch.set_num_threads(1)
    reuse_filters()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        loaded, failed = [], {}
        for name in a.clips or all_clips(SYNTHETIC):
            t0 = time.perf_counter()
            c = load_clip(name, Path(tmp), a.frames, a.runs)
            if c.error:
                failed[name] = c.error
            else:
                loaded.append(c)
            print(
                json.dumps({"clip": name, "load_s": round(time.perf_counter() - t0, 1), "error": c.error}), flush=True
            )
        default = run_config(loaded, list(a.base))
        print(json.dumps({"default": default}), flush=True)
        study = optuna.create_study(direction="maximize", sampler=optuna.samplers.RandomSampler(seed=a.seed))
        for m in BASE_MOTIONS[: a.trials]:
            study.enqueue_trial(base_params(m, a.base))
        scores: dict[int, dict[str, float | None]] = {}
        overrides: dict[int, list[str]] = {}

        def objective(trial):
            ov = suggest(trial)
            t0 = time.perf_counter()
            s = run_config(loaded, [*a.base, *ov])
            scores[trial.number], overrides[trial.number] = s, ov
            trial.set_user_attr("pcp", s)
            trial.set_user_attr("overrides", ov)
            print(
                json.dumps(
                    {
                        "trial": trial.number,
                        "seconds": round(time.perf_counter() - t0, 1),
                        "mean": round(_mean(s.values()), 4),
                        "overrides": ov,
                    }
                ),
                flush=True,
            )
            return _mean(s.values())

        study.optimize(objective, n_trials=a.trials)
    trial_rows = [
        {"trial": t, "mean": round(_mean(s.values()), 4), **s, "overrides": " ".join(overrides[t])}
        for t, s in scores.items()
    ]
    publish(f"{a.name}_trials", trial_rows, ["trial", "mean", *[c.name for c in loaded], "overrides"], command)
    write_outputs(
        a.name,
        default,
        scores,
        overrides,
        failed,
        f"Run time: {time.perf_counter() - t_start:.0f} s for {len(scores)} trials on {len(loaded)} clips "
        f"({a.frames} frames each, 1 torch thread).",
        command,
    )


def write_outputs(name: str, default, scores, overrides, failed, run_line: str, command: str | None = None) -> None:
    """Publish the per-clip table with the summary and ``run_line`` after it, and its plot."""
    rows, summary = report(default, scores, overrides, failed)
    summary.append(run_line)
    publish(
        name,
        rows,
        ["clip", "default", "tuned", "left_out", "left_out_trial", "clip_best", "clip_best_trial", "error"],
        command,
        notes="\n\n".join(summary),
    )
    print("\n\n".join(summary))
    plot(rows, f"{name}.png")


def rereport(name: str, command: str | None = None) -> None:
    """``--report-only``: the tables and plot again from ``<name>_trials.csv`` and ``<name>.csv`` of docs/results
    (the default column and the failed clips), keeping the run-time line of ``<name>.md``."""
    import csv

    out = results_dir() / name
    num = lambda v: None if v in ("", None) else float(v)
    with open(out.parent / (out.name + "_trials.csv")) as f:
        trials = list(csv.DictReader(f))
    with open(out.with_suffix(".csv")) as f:
        old = [r for r in csv.DictReader(f) if r["clip"] != "mean"]
    clips = [k for k in trials[0] if k not in ("trial", "mean", "overrides")]
    scores = {int(r["trial"]): {c: num(r[c]) for c in clips} for r in trials}
    overrides = {int(r["trial"]): r["overrides"].split() for r in trials}
    default = {r["clip"]: num(r["default"]) for r in old if not r.get("error")}
    failed = {r["clip"]: r["error"] for r in old if r.get("error")}
    md = out.with_suffix(".md").read_text() if out.with_suffix(".md").exists() else ""
    run_line = next((ln for ln in md.splitlines() if ln.startswith("Run time:")), "Run time: (not recorded)")
    write_outputs(name, default, scores, overrides, failed, run_line, command)


def report(default: dict, scores: dict, overrides: dict, failed: dict) -> tuple[list[dict], list[str]]:
    """Per-clip rows (and a mean row) and the summary lines of a finished sweep."""
    sel = loco_select(scores)
    clips = clip_names(scores)
    tuned, tuned_mean = best_trial(scores, clips)
    r = lambda v: None if v is None else round(float(v), 4)
    rows = []
    for c in clips:
        cb, cbm = best_trial(scores, [c])
        rows.append(
            {
                "clip": c,
                "default": r(default.get(c)),
                "tuned": r(scores[tuned].get(c)) if tuned is not None else None,
                "left_out": r(sel[c]["left_out"]),
                "left_out_trial": sel[c]["trial"],
                "clip_best": r(cbm) if cb is not None else None,
                "clip_best_trial": cb,
            }
        )
    rows += [{"clip": c, "error": e} for c, e in failed.items()]
    dmean = _mean(default.get(c) for c in clips)
    lmean = _mean(sel[c]["left_out"] for c in clips)
    rows.append(
        {
            "clip": "mean",
            "default": r(dmean),
            "tuned": r(tuned_mean),
            "left_out": r(lmean),
            "clip_best": r(_mean(x["clip_best"] for x in rows if "clip_best" in x)),
        }
    )
    maj = majority_choice(sel, scores)
    picks = Counter(v["trial"] for v in sel.values())
    lines = [
        f"Trials: {len(scores)} (random sampler); in-sample best trial {tuned} (mean PCP {tuned_mean:.4f}); "
        f"folds picked {dict(picks)}."
    ]
    if maj is not None:
        verdict = "beats" if lmean > dmean else "does not beat"
        lines.append(
            f"Cross-validated: the mean left-out PCP {lmean:.4f} {verdict} the default's {dmean:.4f}. "
            f"Majority choice of the folds: trial {maj} (all-clip mean {_mean(scores[maj].values()):.4f}, "
            f"default {dmean:.4f}); its overrides:\n\n    " + " ".join(overrides[maj])
        )
    return rows, lines


def plot(rows: list[dict], name: str):
    """Per clip: the default, in-sample tuned, left-out and clip-best PCP, as docs/figures/<name>."""
    rows = [x for x in rows if x.get("default") is not None or x.get("tuned") is not None]
    series = {
        label: [x.get(key) for x in rows]
        for key, label in (
            ("default", "default"),
            ("tuned", "tuned on all (in-sample)"),
            ("left_out", "tuned without the clip (left out)"),
            ("clip_best", "best trial for the clip alone"),
        )
    }
    return bar_chart(
        name,
        [x["clip"] for x in rows],
        series,
        "strict PCP (overall, side-agnostic)",
        "Leave-one-clip-out tuning (mode_parent)",
    )


if __name__ == "__main__":
    main()
