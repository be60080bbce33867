"""End-to-end tests of the ``torchpose`` console script (subprocesses, as a user runs it)."""

import json
import os
import subprocess
import sys

import pytest

from torchpose.core.types import Rects, Track
from torchpose.io.poses import PosesFile, read_poses, write_poses

pytestmark = pytest.mark.slow  # the command line in subprocesses: make test-fast skips these

ENV = dict(os.environ, HYDRA_FULL_ERROR="0")


def run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "torchpose.cli", *args], capture_output=True, text=True, cwd=cwd, env=ENV, timeout=300
    )


def _one_error_line(p):
    assert p.returncode != 0
    lines = [l for l in p.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("torchpose: error:"), p.stderr
    assert "Traceback" not in p.stdout + p.stderr


def test_help_and_unknown_command():
    p = run("--help")
    assert p.returncode == 0 and "torchpose track" in p.stdout
    _one_error_line(run("frobnicate"))


def test_track_missing_input(tmp_path):
    p = run("track", f"video={tmp_path / 'nope.mp4'}", f"output_dir={tmp_path / 'out'}")
    _one_error_line(p)
    assert "not found" in p.stderr and not (tmp_path / "out" / "poses.json").exists()


def test_track_missing_video_value(tmp_path):
    p = run("track", f"output_dir={tmp_path / 'out'}")
    _one_error_line(p)
    assert "video" in p.stderr


def test_track_text_file_named_mp4(tmp_path):
    bad = tmp_path / "x.mp4"
    bad.write_text("hello\n" * 100)
    p = run("track", f"video={bad}", f"output_dir={tmp_path / 'out'}")
    _one_error_line(p)
    assert "cannot decode" in p.stderr


def test_demo_writes_its_files(tmp_path):
    out = tmp_path / "demo"
    p = run("demo", f"output_dir={out}", "synth.num_frames=6", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    for name in ("clip.mp4", "truth.json", "poses.json", "overlay.mp4", "metrics.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == 6 and "overall" in m["strict"]
    assert len(read_poses(out / "poses.json").track) == 6


def _truth(tmp_path):
    from torchpose.eval.synth import SynthConfig, render_clip

    clip = render_clip(SynthConfig(num_frames=5))
    path = tmp_path / "truth.json"
    write_poses(path, PosesFile(clip.truth, "synthetic", 320, 240, 25.0, truth=True))
    return path, clip.truth


def _evaluate(tmp_path, pred_track, truth_path, name):
    pred = tmp_path / f"{name}.json"
    write_poses(pred, PosesFile(pred_track, "x", 320, 240, 25.0))
    out = tmp_path / f"eval_{name}"
    p = run("evaluate", f"prediction={pred}", f"truth={truth_path}", f"output_dir={out}")
    assert p.returncode == 0, p.stderr
    assert "overall" in p.stdout
    return json.loads((out / "metrics.json").read_text())


def test_evaluate_self_shifted_swapped(tmp_path):
    truth_path, t = _truth(tmp_path)
    assert _evaluate(tmp_path, t, truth_path, "self")["strict"]["overall"] == 1.0
    shift = t.rects.length.max() * 1.0
    moved = Track(
        Rects(t.rects.center + shift, t.rects.angle, t.rects.length, t.rects.width), t.score, t.present, t.index
    )
    assert _evaluate(tmp_path, moved, truth_path, "shifted")["strict"]["overall"] == 0.0
    perm = [0, 1, 4, 5, 2, 3, 8, 9, 6, 7]
    swapped = Track(t.rects[:, perm], t.score[:, perm], t.present[:, perm], t.index)
    assert _evaluate(tmp_path, swapped, truth_path, "swapped")["strict"]["overall"] == 1.0


def test_evaluate_mediapipe_reference(tmp_path, data_dir):
    from torchpose.eval.datasets import load_mediapipe

    ref_path = data_dir / "reference" / "mediapipe" / "haggui_walk3.json"
    if not ref_path.is_file():
        pytest.skip(f"{ref_path} missing")
    ref = load_mediapipe(ref_path)
    t = ref.to_track()
    m = _evaluate(tmp_path, t, ref_path, "mp_self")
    assert m["strict"]["overall"] == 1.0 and m["frames"] == len(t)
    perm = [0, 1, 4, 5, 2, 3, 8, 9, 6, 7]
    sw = Track(t.rects[:, perm], t.score[:, perm], t.present[:, perm], t.index)
    assert _evaluate(tmp_path, sw, ref_path, "mp_swapped")["strict"]["overall"] == 1.0
    moved = Track(
        Rects(t.rects.center + 300.0, t.rects.angle, t.rects.length, t.rects.width), t.score, t.present, t.index
    )
    assert _evaluate(tmp_path, moved, ref_path, "mp_shift")["strict"]["overall"] == 0.0


def test_build_writes_model_and_json(tmp_path):
    from torchpose.eval.synth import SynthConfig, render_clip, write_clip

    clip = write_clip(render_clip(SynthConfig(num_frames=6)), tmp_path / "walk.mp4")
    out = tmp_path / "b"
    p = run(
        "build", f"video={clip}", f"output_dir={out}", "processing.input_person_height=120", "build.scale_factors=[1.0]"
    )
    assert p.returncode == 0, p.stderr
    doc = json.loads((out / "model_building.json").read_text())
    assert set(doc) >= {"best_frame", "person_height", "frame_scores", "pose"}
    assert doc["person_height"] == pytest.approx(120.0) and 0 <= doc["best_frame"] < 6
    assert doc["pose"]["parts"]["torso"] is not None and doc["pose"]["parts"]["upper_arm_2"] is None
    # the frames the appearance was learned from (build.pool), the best frame first, each a found one
    frames = doc["appearance_frames"]
    found = {r["index"] for r in doc["frame_scores"] if r["found"]}
    assert frames[0] == doc["best_frame"] and 1 <= len(frames) <= 5 and set(frames) <= found
    from torchpose.model.appearance import AppearanceModel

    assert AppearanceModel.load(out / "appearance.pt").weights.shape[0] == 6


def test_build_no_person_one_line_exit_3(tmp_path):
    import cv2
    import numpy as np

    path = tmp_path / "grey.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (96, 64))
    for _ in range(4):
        w.write(np.full((64, 96, 3), 128, np.uint8))
    w.release()
    p = run("build", f"video={path}", f"output_dir={tmp_path / 'b'}", "build.scale_factors=[1.0]")
    _one_error_line(p)
    assert p.returncode == 3 and "no stylised" in p.stderr and "relax" in p.stderr
    assert not (tmp_path / "b" / "model_building.json").exists()


def test_bad_build_config_one_line(tmp_path):
    from torchpose.eval.synth import SynthConfig, render_clip, write_clip

    clip = write_clip(render_clip(SynthConfig(num_frames=2)), tmp_path / "w.mp4")
    p = run("build", f"video={clip}", f"output_dir={tmp_path / 'b'}", "build.k=-1")
    _one_error_line(p)
    assert "build.k" in p.stderr


def test_bad_people_value_one_line(tmp_path):
    p = run("track", f"video={tmp_path / 'none.mp4'}", f"output_dir={tmp_path / 'o'}", "people=none")
    _one_error_line(p)
    assert "people must be auto or an integer >= 1" in p.stderr
    assert p.returncode == 2


def test_track_with_truth_writes_metrics_and_bad_truth_is_one_line(tmp_path):
    """truth= on track: metrics.json beside poses.json, the same table as `torchpose evaluate`; a missing truth, or
    one with frames the video does not have, is one error line before anything is written."""
    from torchpose.eval.synth import SynthConfig, render_clip, write_clip

    clip = render_clip(SynthConfig(num_frames=8, height=160, width=200, person_height=80.0))
    video = write_clip(clip, tmp_path / "w.mp4", truth_path=tmp_path / "truths" / "w.json")
    common = ["processing.input_person_height=80", "overlay=false", "device=cpu"]
    p = run("track", f"video={video}", f"output_dir={tmp_path / 'o'}", f"truth={tmp_path / 'truths'}", *common)
    assert p.returncode == 0, p.stderr
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["truth"] == str(tmp_path / "truths" / "w.json") and m["strict"]["overall"] is not None
    e = run(
        "evaluate",
        f"prediction={tmp_path / 'o' / 'poses.json'}",
        f"truth={tmp_path / 'truths' / 'w.json'}",
        f"output_dir={tmp_path / 'e'}",
    )
    assert e.returncode == 0, e.stderr
    assert json.loads((tmp_path / "e" / "metrics.json").read_text())["strict"] == m["strict"]
    p = run("track", f"video={video}", f"output_dir={tmp_path / 'x'}", f"truth={tmp_path / 'nope.json'}", *common)
    _one_error_line(p)
    assert p.returncode == 2 and "truth file not found" in p.stderr
    longer = write_clip(
        render_clip(SynthConfig(num_frames=12, height=160, width=200, person_height=80.0)),
        tmp_path / "long.mp4",
        truth_path=tmp_path / "long.json",
    )
    p = run("track", f"video={video}", f"output_dir={tmp_path / 'y'}", f"truth={tmp_path / 'long.json'}", *common)
    _one_error_line(p)
    assert p.returncode == 2 and "has frame 11" in p.stderr
    assert longer.exists() and not (tmp_path / "y" / "poses.json").exists()


def test_batch_with_a_truth_folder_scores_each_input(tmp_path):
    from torchpose.eval.synth import SynthConfig, render_clip, write_clip

    for i in range(2):
        clip = render_clip(SynthConfig(num_frames=4, height=160, width=200, person_height=80.0, seed=i))
        write_clip(clip, tmp_path / "vids" / f"c{i}.mp4", truth_path=tmp_path / "truths" / f"c{i}.json")
    p = run(
        "track",
        f"video={tmp_path / 'vids'}",
        f"output_dir={tmp_path / 'out'}",
        f"truth={tmp_path / 'truths'}",
        "processing.input_person_height=80",
        "overlay=false",
        "device=cpu",
    )
    assert p.returncode == 0, p.stderr
    found = sorted(tmp_path.glob("out/*/metrics.json"))
    assert [f.parent.name.split("-")[0] for f in found] == ["c0", "c1"]
    assert json.loads(found[1].read_text())["truth"].endswith("c1.json")
