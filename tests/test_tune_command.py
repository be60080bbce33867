"""``torchpose tune``: Optuna on two synthetic clips with truths, a few trials; the preset it writes is one that
``track`` loads; a rerun with more trials resumes the study (an interrupted trial is run anew, finished ones are
not repeated); bad input is one error line."""

import csv

import pytest
import yaml

pytest.importorskip("optuna")

from torchpose.tune import clip_name, list_clips, loco, synthetic_config  # noqa: E402

pytestmark = pytest.mark.slow  # the command line in subprocesses

from cli_run import one_error_line, run  # noqa: E402

FAST = ["processing.input_person_height=80", "build.scale_factors=[1.0]", "device=cpu"]


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    from torchpose.eval.synth import SynthConfig, render_clip, write_clip

    d = tmp_path_factory.mktemp("tune")
    for i, kw in enumerate([{"direction": 1}, {"direction": -1}]):
        clip = render_clip(SynthConfig(num_frames=5, height=120, width=160, person_height=80.0, **kw))
        write_clip(clip, d / "clips" / f"c{i}.mp4", truth_path=d / "truths" / f"c{i}.json")
    return d


def _trials(out):
    return list(csv.DictReader((out / "trials.csv").open()))


def test_tune_writes_a_preset_track_loads_and_resumes_without_repeating(clips, tmp_path):
    out = tmp_path / "out"
    args = ["tune", f"tune.clips={clips / 'clips'}", f"tune.truth={clips / 'truths'}", f"output_dir={out}"]
    args += ["tune.sampler=random", "tune.seed=3", "tune.folds=true", *FAST]
    p = run(*args, "tune.trials=2", cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    for name in ("study.db", "trials.csv", "trials.png", "folds.csv", "preset/tuned.yaml"):
        assert (out / name).is_file(), name
    first = _trials(out)
    assert [r["trial"] for r in first] == ["0", "1"] and all(r["state"] == "complete" for r in first)
    # trial 0 is the base config itself
    from torchpose.core.config import DetectThresholds, MotionConfig

    assert float(first[0]["detect.thresholds.torso"]) == float(f"{DetectThresholds.torso:.4g}")
    assert float(first[0]["motion.v_max"]) == float(f"{MotionConfig.v_max:.4g}")
    for r in first:
        assert float(r["value"]) == pytest.approx((float(r["pcp_c0"]) + float(r["pcp_c1"])) / 2, abs=1e-4)
    # the folds: each clip's trial is the best on the other clip, scored on the clip left out
    folds = {r["clip"]: r for r in csv.DictReader((out / "folds.csv").open())}
    for c, other in (("c0", "c1"), ("c1", "c0")):
        best = max(first, key=lambda r: (float(r[f"pcp_{other}"]), -int(r["trial"])))
        assert folds[c]["trial"] == best["trial"] and float(folds[c]["left_out"]) == float(best[f"pcp_{c}"])
    # the preset is the best trial's values, and track loads it (a later override still wins)
    preset = yaml.safe_load((out / "preset" / "tuned.yaml").read_text())
    best = max(first, key=lambda r: (float(r["value"]), -int(r["trial"])))
    assert preset["detect"]["thresholds"]["head"] == float(best["detect.thresholds.head"])
    assert {"override /variant": "mode_parent"} in preset["defaults"]
    c = run(
        "track",
        "video=x.mp4",
        f"+preset={out / 'preset' / 'tuned.yaml'}",
        "detect.k=0.77",
        "--cfg",
        "job",
        cwd=tmp_path,
    )
    assert c.returncode == 0, c.stderr
    job = yaml.safe_load(c.stdout)
    assert job["detect"]["thresholds"] == preset["detect"]["thresholds"]
    assert job["motion"]["v_max"] == preset["motion"]["v_max"] and job["detect"]["k"] == 0.77

    # an interrupted trial (left running in the storage), then a rerun with 4 trials in all
    import optuna

    study = optuna.load_study(study_name="torchpose-tune", storage=f"sqlite:///{out / 'study.db'}")
    study.ask()
    p = run(*args, "tune.trials=4", cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    log = p.stdout + p.stderr
    assert "2 of 4 trials done" in log and "; 2 to run" in log
    assert log.count("] - trial ") == 2  # trials 3 and 4 ran, 0 and 1 did not again
    again = _trials(out)
    assert [r["state"] for r in again] == ["complete", "complete", "fail", "complete", "complete"]
    assert again[:2] == first
    assert again[3]["detect.k"] != first[1]["detect.k"]  # the sampler drew on


SMALL_SYNTH = [
    "tune.synth.num_frames=5",
    "tune.synth.height=120",
    "tune.synth.width=160",
    "tune.synth.person_height=80",
]


def test_tune_on_a_synthetic_clip_needs_no_truth_file(clips, tmp_path):
    out = tmp_path / "out"
    args = [
        "tune",
        f"tune.clips=[{clips / 'clips' / 'c0.mp4'},synthetic:walk:none:2]",
        f"tune.truth={clips / 'truths'}",
    ]
    p = run(
        *args, f"output_dir={out}", "tune.trials=1", "tune.frames=4", "tune.runs=2", *SMALL_SYNTH, *FAST, cwd=tmp_path
    )
    assert p.returncode == 0, p.stderr[-3000:]
    # 4 frames in 2 runs, spread over the frames the truth sees
    assert "synthetic_walk_none_2: scored on frames 0-1, 3-4" in p.stdout + p.stderr
    video, truth = out / "synthetic" / "synthetic_walk_none_2.mp4", out / "synthetic" / "synthetic_walk_none_2.json"
    assert video.is_file() and truth.is_file()
    from torchpose.io.poses import read_poses
    from torchpose.io.video import VideoSource

    assert VideoSource(video).num_frames == 5 and len(read_poses(truth).track.index) == 5
    (row,) = _trials(out)
    assert row["state"] == "complete" and 0.0 <= float(row["pcp_synthetic_walk_none_2"]) <= 1.0
    assert float(row["value"]) == pytest.approx(
        (float(row["pcp_c0"]) + float(row["pcp_synthetic_walk_none_2"])) / 2, abs=1e-4
    )


def test_list_clips_expands_folders_and_checks_synthetic_names(clips):
    from torchpose.core.config import scored_synth
    from torchpose.core.errors import ConfigError

    got = list_clips([str(clips / "clips"), "synthetic:mixed:puppet"])
    assert got == [clips / "clips" / "c0.mp4", clips / "clips" / "c1.mp4", "synthetic:mixed:puppet"]
    assert [clip_name(c) for c in got] == ["c0", "c1", "synthetic_mixed_puppet"]
    s = synthetic_config("synthetic:walk:lookalike:7", scored_synth())
    assert (s.motion, s.distractor, s.seed, s.min_visible) == ("walk", "lookalike", 7, 0.5)
    assert synthetic_config("synthetic:jump", scored_synth()).distractor == "none"
    for bad in (
        "synthetic:",
        "synthetic:run",
        "synthetic:walk:ghost",
        "synthetic:walk:none:x",
        "synthetic:walk:none:1:2",
    ):
        with pytest.raises(ConfigError, match="is not synthetic:<motion>"):
            list_clips([bad])


def test_runs_score_as_evaluate_does(clips):
    """A trial's score over runs: each run tracked on its own and scored on its frames, the parts summed; one run
    of every frame is exactly ``evaluate``'s strict overall PCP."""
    import torch

    from torchpose.eval.datasets import read_truth
    from torchpose.eval.metrics import evaluate
    from torchpose.tracker import Tracker
    from torchpose.tune import run_score, truth_in, truth_runs

    video, truth_path = clips / "clips" / "c0.mp4", clips / "truths" / "c0.json"
    truth = read_truth(truth_path, video)
    assert truth_runs(truth, 5, None, 4) == [(0, None)]
    assert truth_runs(truth, 5, 4, 2) == [(0, 2), (3, 5)] and truth_runs(truth, 5, 10, 2) == [(0, 5)]
    part = truth_in(truth, 1, 3)[0][1]
    assert part.index.tolist() == [1, 2] and torch.equal(part.ends, truth[0][1].ends[1:3])
    tracker = Tracker(overrides=["processing.input_person_height=80", "build.scale_factors=[1.0]", "device=cpu"])
    build = tracker.build(video)[1]
    whole = evaluate(tracker.track(video, build=build).poses_file(), truth)
    assert run_score(tracker, video, build, truth, [(0, None)]) == pytest.approx(whole["strict"]["overall"])
    correct = counted = 0
    for a, b in [(0, 2), (3, 5)]:
        res = tracker.track(video, build=build, frames=(a, b))
        assert res.track.index.tolist() == list(range(a, b))
        m = evaluate(res.poses_file(), truth_in(truth, a, b))
        correct, counted = correct + m["correct"]["strict"]["overall"], counted + m["counts"]["overall"]
    assert counted > 0
    assert run_score(tracker, video, build, truth, [(0, 2), (3, 5)]) == pytest.approx(correct / counted)
    with pytest.raises(ValueError, match="start < stop"):
        tracker.track(video, build=build, frames=(3, 3))


def test_loco_rows():
    scores = {0: {"a": 0.5, "b": 0.1}, 1: {"a": 0.2, "b": 0.6}, 2: {"a": 0.6, "b": 0.6}}
    rows = {r["clip"]: r for r in loco(scores, ["a", "b"])}
    # a: trials 1 and 2 tie on b, the first wins; b: trial 2 is the best on a
    assert (rows["a"]["trial"], rows["a"]["left_out"], rows["b"]["trial"], rows["b"]["left_out"]) == (1, 0.2, 2, 0.6)
    assert rows["mean"]["left_out"] == 0.4
    rows = {r["clip"]: r for r in loco({0: {"a": 0.5, "b": 0.1}, 1: {"a": 0.2, "b": 0.6}}, ["a", "b"])}
    assert (rows["a"]["trial"], rows["a"]["left_out"]) == (1, 0.2) and (rows["b"]["trial"], rows["b"]["left_out"]) == (
        0,
        0.1,
    )
    assert loco(scores, ["a"]) == []


def test_tune_bad_inputs_are_one_line(clips, tmp_path):
    base = [f"output_dir={tmp_path / 'o'}", *FAST]
    p = run("tune", f"tune.clips=[{clips / 'clips' / 'c0.mp4'},{tmp_path / 'none.mp4'}]", *base, cwd=tmp_path)
    one_error_line(p)
    assert "clip not found" in p.stderr
    p = run("tune", f"tune.clips={clips / 'clips'}", *base, cwd=tmp_path)
    one_error_line(p)
    assert "tune.truth" in p.stderr
    (tmp_path / "few").mkdir()
    p = run("tune", f"tune.clips={clips / 'clips'}", f"tune.truth={tmp_path / 'few'}", *base, cwd=tmp_path)
    one_error_line(p)
    assert "no truth for c0.mp4" in p.stderr
    p = run("tune", f"tune.clips={clips / 'clips'}", "+tune.space.build.k=[0.1,1]", *base, cwd=tmp_path)
    one_error_line(p)
    assert "tune.space.build.k must be a key of detect, motion, variant" in p.stderr
    p = run("tune", f"tune.clips={clips / 'clips'}", "tune.space.motion.v_max=[5,1]", *base, cwd=tmp_path)
    one_error_line(p)
    assert "low < high" in p.stderr
    assert not (tmp_path / "o").exists()
    p = run("tune", "tune.clips=[synthetic:moonwalk]", *base, cwd=tmp_path)
    one_error_line(p)
    assert "synthetic:moonwalk is not synthetic:<motion>" in p.stderr
    p = run("tune", f"tune.clips={clips / 'clips'}", "tune.sampler=grid", *base, cwd=tmp_path)
    one_error_line(p)
    assert "tune.sampler must be one of random, tpe" in p.stderr
    # another study in the output folder
    out = tmp_path / "other"
    out.mkdir()
    import optuna

    study = optuna.create_study(study_name="torchpose-tune", storage=f"sqlite:///{out / 'study.db'}")
    study.set_user_attr("clips", ["/elsewhere.mp4"])
    study.enqueue_trial({})
    study.ask()
    p = run(
        "tune",
        f"tune.clips={clips / 'clips'}",
        f"tune.truth={clips / 'truths'}",
        f"output_dir={out}",
        *FAST,
        cwd=tmp_path,
    )
    one_error_line(p)
    assert "holds a study of other clips" in p.stderr
