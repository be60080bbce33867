"""experiments/study.py (thesis Tables 6.1 and 6.2 as Hydra sweeps): the precision rule on a hand-built example,
the reference-driven frame and height choices, and the sweep plumbing on a tiny synthetic clip (a two-job
joblib multirun of `python -m experiments.study` writes two job results and one aggregate; a chamfer job run
in-process)."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from experiments import study
from torchpose.core.types import Rects

REPO = Path(__file__).resolve().parents[1]
EXPERIMENTS = REPO / "experiments"

PROPORTIONS = {
    "torso": 0.30,
    "head": 0.18,
    "upper_arm": 0.165,
    "lower_arm": 0.145,
    "upper_leg": 0.22,
    "lower_leg": 0.22,
}


def _rects(xy, length, width):
    xy = torch.as_tensor(xy, dtype=torch.float32)
    shape = xy.shape[:-1]
    return Rects(xy, torch.zeros(shape), torch.full(shape, float(length)), torch.full(shape, float(width)))


def test_part_precision_hand_built():
    # Frame 0: one reference torso at (50, 50), 30 x 10 (diagonal sqrt(1000) = 31.6; 0.4 x = 12.65 px).
    # Frame 1: the torso is not visible, so its candidates are not counted.
    cands = _rects(
        [
            [[55, 50], [50, 63], [62, 50], [50, 50]],  # 5 px: yes, 13: no, 12: yes, invalid
            [[50, 50], [51, 50], [0, 0], [0, 0]],
        ],
        30,
        10,
    )
    valid = torch.tensor([[True, True, True, False], [True, True, False, False]])
    truth = _rects([[[50, 50]], [[50, 50]]], 30, 10)  # (T=2, S=1)
    present = torch.tensor([[True], [False]])
    correct, counted = study.part_precision(cands, valid, truth, present, 0.4)
    assert counted.tolist() == [[True, True, True, False], [False, False, False, False]]
    assert correct.tolist() == [[True, False, True, False], [False, False, False, False]]
    # a tighter rule (0.1 x 31.6 = 3.2 px) keeps none of them
    correct, _ = study.part_precision(cands, valid, truth, present, 0.1)
    assert int(correct.sum()) == 0


def test_part_precision_either_side():
    # Two reference limbs (left at (10, 10), right at (100, 100), 20 x 6: 0.4 x diagonal = 8.35 px); the right
    # one is hidden in frame 1. A candidate is correct near either visible side.
    cands = _rects([[[12, 10], [100, 105], [55, 55]], [[12, 10], [100, 105], [55, 55]]], 20, 6)
    valid = torch.ones(2, 3, dtype=torch.bool)
    truth = _rects([[[10, 10], [100, 100]], [[10, 10], [100, 100]]], 20, 6)
    present = torch.tensor([[True, True], [True, False]])
    correct, counted = study.part_precision(cands, valid, truth, present, 0.4)
    assert counted.all()  # each frame shows at least one limb of the type
    assert correct.tolist() == [[True, True, False], [True, False, False]]
    # brute force: distance to the nearest visible side's centre against 0.4 x its diagonal
    diag = math.hypot(20, 6)
    for t in range(2):
        for k in range(3):
            want = any(
                bool(present[t, s]) and float(torch.dist(cands.center[t, k], truth.center[t, s])) < 0.4 * diag
                for s in range(2)
            )
            assert bool(correct[t, k]) == want


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory):
    """A 6-frame synthetic walk (240 x 320, person 120 px) and its truth file."""
    from torchpose.eval.synth import SynthConfig, render_clip, write_clip

    d = tmp_path_factory.mktemp("clip")
    sc = SynthConfig(num_frames=6, seed=0, min_visible=0.5)
    path = write_clip(render_clip(sc), d / "walk.mp4", truth_path=d / "walk_truth.json")
    return path, d / "walk_truth.json", float(sc.person_height)


def test_reference_heights_and_walking_frames(tiny_clip):
    from torchpose.eval.datasets import load_reference

    _, truth, height = tiny_clip
    ref = load_reference(truth)
    h = study.person_heights(ref, PROPORTIONS)
    assert torch.allclose(h, torch.full_like(h, height), rtol=0.02)  # the synthetic body has these proportions
    spread = study.leg_spread(ref)
    rows = study.walking_frames(ref, 3, min_gap=2)
    assert rows == sorted(rows) and 1 <= len(rows) <= 3
    assert int(spread.argmax()) in rows  # the widest stride is always chosen
    assert all(abs(a - b) >= 2 for a in rows for b in rows if a != b)
    test = study.spread_frames(ref, 2, exclude={study.training_frame(ref)})
    assert len(test) == 2 and study.training_frame(ref) not in test


@pytest.mark.slow
def test_two_job_multirun_writes_two_results_and_one_aggregate(tiny_clip, tmp_path):
    """Table 6.1 on the tiny clip, two thresholds = two joblib jobs (stage 1 built once, cached under tmp)."""
    path, truth, height = tiny_clip
    sweep, results = tmp_path / "sweep", tmp_path / "results"
    env = dict(os.environ, TORCHPOSE_CACHE=str(tmp_path / "cache"), PYTHONWARNINGS="ignore")
    args = [
        sys.executable,
        "-m",
        "experiments.study",
        "--multirun",
        "study=table6_1",
        f"clip={path}",
        f"reference={truth}",
        f"processing.input_person_height={height}",
        "study.appearance=build",
        "study.threshold=0.5,0.9",
        "study.parts=[torso]",
        "study.frames=2",
        f"hydra.sweep.dir={sweep}",
        f"results_dir={results}",
    ]
    p = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    jobs = sorted(sweep.glob("*/rows.json"))
    assert [j.parent.name for j in jobs] == ["0", "1"]
    job_rows = [json.loads(j.read_text()) for j in jobs]
    assert all(len(r) == 1 and "error" not in r[0] for r in job_rows), job_rows
    with open(results / "table6_1.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2
    assert [float(r["threshold"]) for r in rows] == [0.5, 0.9]
    assert {r["part"] for r in rows} == {"torso"} and {r["appearance"] for r in rows} == {"build"}
    lo, hi = (int(r["total"]) for r in rows)
    assert hi >= lo and hi > 0  # a looser threshold admits every candidate of a tighter one
    for r in rows:
        assert int(r["correct_40"]) <= int(r["total"])
    assert (results / "table6_1.md").is_file() and (results / "table6_1_summary.md").is_file()
    assert (results / "table6_1.png").stat().st_size > 0
    assert list((tmp_path / "cache").glob("walk*.pt")), "stage 1 was not cached where TORCHPOSE_CACHE points"


@pytest.mark.filterwarnings("ignore:.*torchpose.conf is not available")
def test_chamfer_job_in_process(tiny_clip, tmp_path):
    """Table 6.2 jobs run in-process (composed config), then aggregated: counts grow with the threshold and the
    0.4-diagonal rule accepts at least what the 0.1 rule does."""
    from hydra import compose, initialize_config_dir

    path, truth, height = tiny_clip
    totals = []
    for num, thr in enumerate((2.0, 5.0)):
        with initialize_config_dir(str(EXPERIMENTS / "conf"), version_base="1.3"):
            cfg = compose(
                "study",
                overrides=[
                    "study=table6_2",
                    f"clip={path}",
                    f"reference={truth}",
                    f"processing.input_person_height={height}",
                    f"study.threshold={thr}",
                    "study.frames=2",
                    "study.min_gap=2",
                    "study.threads=null",
                ],
            )
        rows = study.run_job(cfg, tmp_path / "sweep" / str(num))
        assert len(rows) == 6 and all("error" not in r for r in rows), rows
        for r in rows:
            assert r["correct_10"] <= r["correct_40"] <= r["total"]
            assert r["threshold"] == thr
        totals.append({r["part"]: r["total"] for r in rows})
    assert all(totals[1][p] >= totals[0][p] for p in totals[0])
    assert totals[1]["torso"] > 0
    out = study.aggregate(tmp_path / "sweep", tmp_path / "results", "table6_2", "chamfer", ["10", "40"])
    assert len(out) == 12
    with open(tmp_path / "results" / "table6_2.csv") as f:
        assert len(list(csv.DictReader(f))) == 12
    summary = (tmp_path / "results" / "table6_2_summary.md").read_text()
    assert "**torso**" in summary and "**leg**" in summary
