"""``torchpose tune`` as a way to regenerate ``preset=default``: the study on the real clips of ../shared/data plus
three synthetic clips, and how its best trial scores per clip.

    python -m experiments.tune_default --out tune/default [--trials 80]   # the study (resumable), then publish
    python -m experiments.tune_default --out tune/default --report-only   # publish an existing study

**The study** is one ``torchpose tune`` command (:func:`tune_command`): the eight clips of ../shared/data/clips
with their MediaPipe references, ``synthetic:walk``, ``synthetic:mixed`` and ``synthetic:walk:puppet`` (exact
truths), the default search space and sampler (TPE, seed 0), each trial scored on 32 frames per clip in 4 runs
(``tune.frames=32 tune.runs=4``), ``tune.folds=true``. Trial 0 is the defaults the study starts from; its best
trial is ``OUT/preset/tuned.yaml``. Whether that trial carries over to whole clips is a run of
``experiments.detection`` with its values (docs/results.md, "torchpose tune on runs of frames").

``--frames 0`` tracks whole clips instead. Publishes, under ``--name`` (default ``tune_default``):
docs/results/<name>.{csv,md} (per clip: trial 0, the best trial, and with the folds the trial picked without the
clip and its score there; marker ``<name>`` in docs/results.md), docs/results/<name>_trials.csv (every trial),
docs/results/<name>.yaml (the best trial's preset) and docs/figures/<name>.png (the trials).
"""

from __future__ import annotations

import argparse
import csv
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

from experiments.common import DATA, figure_path, mean, publish, results_dir

SYNTHETIC = ("synthetic:walk", "synthetic:mixed", "synthetic:walk:puppet")
FRAMES, RUNS = 32, 4


def tune_command(out: Path, trials: int, frames: int = FRAMES, runs: int = RUNS) -> list[str]:
    """The ``torchpose tune`` arguments of the study (``frames`` 0: every frame of every clip)."""
    clips = ",".join([str(DATA / "clips"), *SYNTHETIC])
    return [
        "tune",
        f"tune.clips=[{clips}]",
        f"tune.truth={DATA / 'reference' / 'mediapipe'}",
        f"output_dir={out}",
        *([f"tune.frames={frames}", f"tune.runs={runs}"] if frames else []),
        f"tune.trials={trials}",
        "tune.folds=true",
        f"hydra.run.dir={out / 'hydra'}",
    ]


def shown(args: list[str]) -> str:
    """The command as a user types it from the repository root (../shared for the data)."""
    text = " ".join(["torchpose", *(shlex.quote(a) for a in args if not a.startswith("hydra.run.dir="))])
    return text.replace(str(DATA), "../shared/data")


def _float(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def report(out: Path, trials: int, frames: int = FRAMES, runs: int = RUNS, name: str = "tune_default") -> None:
    rows = list(csv.DictReader((out / "trials.csv").open(encoding="utf-8")))
    done = [r for r in rows if r["state"] == "complete"]
    if not done:
        sys.exit(f"no complete trial in {out / 'trials.csv'}")
    clips = [k[4:] for k in rows[0] if k.startswith("pcp_")]
    base = next(r for r in done if r["trial"] == "0")
    best = max(done, key=lambda r: (float(r["value"]), -int(r["trial"])))
    folds = {}
    if (out / "folds.csv").is_file():
        folds = {r["clip"]: r for r in csv.DictReader((out / "folds.csv").open(encoding="utf-8"))}
    table = []
    for c in clips:
        f = folds.get(c, {})
        table.append(
            {
                "clip": c,
                "start (trial 0)": _float(base[f"pcp_{c}"]),
                f"best (trial {best['trial']})": _float(best[f"pcp_{c}"]),
                "left_out_trial": f.get("trial"),
                "left_out": _float(f.get("left_out")),
            }
        )
    keys = list(table[0])
    table.append(
        {
            "clip": "mean",
            keys[1]: mean([r[keys[1]] for r in table], 4),
            keys[2]: mean([r[keys[2]] for r in table], 4),
            "left_out": _float(folds.get("mean", {}).get("left_out")),
        }
    )
    real = [r for r in table[:-1] if not r["clip"].startswith("synthetic_")]
    params = [k for k in rows[0] if "." in k]
    changed = ", ".join(f"`{k}` {base[k]} -> {best[k]}" for k in params if base[k] != best[k]) or "none"
    seconds = sum(float(r["seconds"]) for r in done if r["seconds"])
    notes = (
        f"{len(done)} complete trials of {trials} asked ({seconds / 60:.0f} min of trials on this machine); "
        f"the real clips' mean: {mean([r[keys[1]] for r in real], 4)} at trial 0, "
        f"{mean([r[keys[2]] for r in real], 4)} at trial {best['trial']}. "
        f"The best trial's changes: {changed}."
    )
    args = tune_command(out, trials, frames, runs)
    publish(name, table, keys, command=shown(args), notes=notes)
    shutil.copyfile(out / "trials.csv", results_dir() / f"{name}_trials.csv")
    shutil.copyfile(out / "preset" / "tuned.yaml", results_dir() / f"{name}.yaml")
    shutil.copyfile(out / "trials.png", figure_path(f"{name}.png"))
    print(notes)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("tune/default"), help="the study's output_dir")
    ap.add_argument("--trials", type=int, default=80)
    ap.add_argument("--frames", type=int, default=FRAMES, help="frames scored per clip and trial (0: every frame)")
    ap.add_argument("--runs", type=int, default=RUNS)
    ap.add_argument("--name", default="tune_default", help="the published table's name")
    ap.add_argument("--report-only", action="store_true", help="publish the study in --out without running it")
    a = ap.parse_args(argv)
    out = a.out.resolve()
    if not a.report_only:
        cmd = tune_command(out, a.trials, a.frames, a.runs)
        subprocess.run([sys.executable, "-m", "torchpose.cli", *cmd], check=True)
    report(out, a.trials, a.frames, a.runs, a.name)


if __name__ == "__main__":
    main()
