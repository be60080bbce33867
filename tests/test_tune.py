"""The leave-one-clip-out selection of experiments/tune.py on hand-made per-clip score tables, and the frame
choice the studies and ``torchpose tune tune.frames=N`` share (torchpose.tune.choose_frames)."""

import math

import torch

from experiments.tune import best_trial, loco_select, main, majority_choice, report
from torchpose.tune import choose_frames

# trial -> clip -> PCP. Over all clips, B is best (mean 0.5); without x, C wins (0.6 on y, z); without y or z,
# B still wins; A is good on x only.
SCORES = {
    "A": {"x": 0.9, "y": 0.1, "z": 0.1},
    "B": {"x": 0.7, "y": 0.4, "z": 0.4},
    "C": {"x": 0.0, "y": 0.6, "z": 0.6},
}


def test_loco_select_leaves_each_clip_out():
    sel = loco_select(SCORES)
    assert {c: v["trial"] for c, v in sel.items()} == {"x": "C", "y": "B", "z": "B"}
    assert sel["x"]["left_out"] == 0.0 and math.isclose(sel["x"]["train_mean"], 0.6)
    assert sel["y"]["left_out"] == 0.4 and math.isclose(sel["y"]["train_mean"], 0.55)
    # the in-sample best differs from the fold of x: in-sample 0.7 on x, left out 0.0
    assert best_trial(SCORES, ["x", "y", "z"])[0] == "B"
    assert majority_choice(sel, SCORES) == "B"


def test_loco_select_brute_force_on_random_tables():
    g = torch.Generator().manual_seed(0)
    clips = [f"c{i}" for i in range(5)]
    for _ in range(20):
        vals = torch.rand(7, 5, generator=g)
        scores = {t: {c: float(vals[t, i]) for i, c in enumerate(clips)} for t in range(7)}
        sel = loco_select(scores)
        for i, c in enumerate(clips):
            others = [j for j in range(5) if j != i]
            want = int(vals[:, others].mean(1).argmax())
            assert sel[c]["trial"] == want
            assert sel[c]["left_out"] == float(vals[want, i])


def test_ties_missing_scores_and_report():
    scores = {0: {"x": 0.5, "y": 0.5}, 1: {"x": 0.5, "y": 0.5}, 2: {"x": 1.0}}  # 2 lacks y
    sel = loco_select(scores)
    assert sel["x"]["trial"] == 0  # tie -> first trial
    assert sel["y"]["trial"] == 2 and sel["y"]["left_out"] is None  # 2 is best without y but has no y score
    assert best_trial(scores, ["x", "y"])[0] == 0  # 2 is not eligible over both clips
    rows, lines = report({"x": 0.2, "y": 0.3, "z": None}, SCORES, {t: [f"t={t}"] for t in SCORES}, {"bad": "no pose"})
    by = {r["clip"]: r for r in rows}
    assert by["x"]["tuned"] == 0.7 and by["x"]["left_out"] == 0.0 and by["x"]["left_out_trial"] == "C"
    assert by["bad"]["error"] == "no pose"
    assert by["x"]["clip_best"] == 0.9 and by["x"]["clip_best_trial"] == "A" and by["z"]["clip_best_trial"] == "C"
    assert by["mean"]["left_out"] == round((0.0 + 0.4 + 0.4) / 3, 4)
    assert any("t=B" in s and "beats" in s for s in lines)


class _Ref:
    def __init__(self, vis):
        self.index = torch.arange(len(vis))
        self.visible = torch.tensor(vis)[:, None].expand(-1, 10)


def test_choose_frames_runs():
    vis = [False] * 10 + [True] * 100 + [False] * 20
    runs = choose_frames(_Ref(vis), 130, frames=32, runs=4)
    assert [len(r) for r in runs] == [8, 8, 8, 8]
    assert runs[0][0] == 10 and runs[-1][-1] == 109
    assert all(r == list(range(r[0], r[0] + 8)) for r in runs)
    short = choose_frames(_Ref([True] * 20), 20, frames=32, runs=4)
    assert short == [list(range(20))]
    merged = choose_frames(_Ref([True] * 34), 34, frames=32, runs=4)  # overlapping runs merge
    assert sum(len(r) for r in merged) <= 32 and len(merged) < 4 and merged[0][0] == 0 and merged[-1][-1] == 33
    assert choose_frames(_Ref([False] * 5), 5, frames=32, runs=4) == []


def test_report_only_rewrites_from_the_trials_table(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHPOSE_DOCS", str(tmp_path))
    res = tmp_path / "results"
    res.mkdir()
    (res / "tune.csv").write_text(
        "clip,default,tuned,left_out,left_out_trial,error\nx,0.25,,,,\ny,0.3,,,,\nbad,,,,,no pose\nmean,,,,,\n"
    )
    (res / "tune.md").write_text("old\n\nRun time: 12 s for 3 trials\n")
    (res / "tune_trials.csv").write_text(
        "trial,mean,x,y,overrides\n0,0.3,0.2,0.4,a=1\n1,0.35,0.5,0.2,a=2 b=3\n2,0.1,0.1,0.1,a=3\n"
    )
    main(["--report-only"])
    md = (res / "tune.md").read_text()
    assert md.startswith("Written by `python -m experiments.tune --report-only` at commit ")
    assert "| x | 0.25 | 0.5 | 0.2 | 0 | 0.5 | 1 |" in md  # fold x picks trial 0 (best on y)
    assert "| y | 0.3 | 0.2 | 0.2 | 1 | 0.4 | 0 |" in md  # fold y picks trial 1 (best on x)
    assert "does not beat" in md and "a=2 b=3" in md  # tie of the folds -> the better all-clip mean (trial 1)
    assert "| bad |" in md and "no pose" in md and "Run time: 12 s for 3 trials" in md
    assert (tmp_path / "figures" / "tune.png").stat().st_size > 0
