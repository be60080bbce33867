"""Batch runs (torchpose/batch.py): which folders are batches, the config hash, resume through done.json,
one failing input among good ones, ``--multirun`` over videos (joblib, and Ray where installed), and the
cluster launcher configs."""

import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import pytest
from hydra import compose, initialize_config_dir

from torchpose.batch import (
    DONE,
    ERROR,
    config_hash,
    input_signature,
    is_done,
    list_batch,
    output_names,
    run_batch,
)
from torchpose.cli import conf_dir
from torchpose.core.errors import InputError, NotFoundError
from torchpose.eval.synth import SynthConfig, render_clip, write_clip
from torchpose.io.poses import read_poses

pytestmark = pytest.mark.slow  # the command line in subprocesses: make test-fast skips these

ENV = dict(os.environ, HYDRA_FULL_ERROR="0")
#: small and fast; model building finds the pose in the 72x96 clips below as mp4, avi and PNGs
FAST = [
    "processing.person_height=null",
    "body.person_height=48",
    "build.scale_factors=[1.0]",
    "build.num_samples=200",
    "detect.num_samples=50",
    "build.foreground.enabled=false",
]
OUTPUTS = {"poses.json", "overlay.mp4", "model_building.json", "appearance.pt", DONE}


@pytest.fixture(scope="module")
def clip():
    return render_clip(SynthConfig(height=72, width=96, num_frames=3, person_height=48, clutter=0, noise_std=0))


def _touch(p: Path, text="x"):
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def _compose(*overrides):
    with initialize_config_dir(config_dir=conf_dir(), version_base="1.3"):
        return compose("track", overrides=list(overrides))


# -- list_batch ----------------------------------------------------------------------------------------------


def test_list_batch_finds_videos_and_clip_folders_in_natural_order(tmp_path):
    b = tmp_path / "batch"
    for name in ["v10.mp4", "v2.AVI", "v1.mov", "notes.txt", "truth.json", ".v3.mp4.part.mp4"]:
        _touch(b / name)
    _touch(b / "clip" / "00000.png")  # a clip folder of frames
    _touch(b / "dataset_clip" / "frames" / "1.jpg")  # dataset layout: clip/frames/*.jpg
    (b / "empty").mkdir()  # no images: ignored
    _touch(b / "out" / "x-1234abcd" / "overlay.mp4")  # an output folder inside: no images, ignored
    got = [p.name for p in list_batch(b)]
    assert got == ["clip", "dataset_clip", "v1.mov", "v2.AVI", "v10.mp4"]
    assert [p.name for p in list_batch(b, exclude=[b / "clip"])] == ["dataset_clip", "v1.mov", "v2.AVI", "v10.mp4"]


def test_list_batch_is_empty_for_a_clip_a_file_or_nothing(tmp_path):
    _touch(tmp_path / "frames_clip" / "00000.png")
    _touch(tmp_path / "frames_clip" / "sub" / "a.mp4")  # a clip folder stays a clip whatever else it holds
    _touch(tmp_path / "layout" / "images" / "0.jpg")
    _touch(tmp_path / "layout" / "b.mp4")
    _touch(tmp_path / "text_only" / "notes.txt")
    _touch(tmp_path / "v.mp4")
    for p in ["frames_clip", "layout", "text_only", "v.mp4", "missing"]:
        assert list_batch(tmp_path / p) == [], p


def test_output_names_disambiguate_shared_stems(tmp_path):
    ps = [tmp_path / n for n in ["a.mp4", "a.avi", "b.mp4", "a.mp4.avi"]]
    names = output_names(ps)
    assert names == {ps[0]: "a.mp4", ps[1]: "a.avi", ps[2]: "b", ps[3]: "a.mp4_2"}
    assert len(set(names.values())) == len(ps)


# -- config hash ------------------------------------------------------------------------------------------


def test_config_hash_ignores_video_output_dir_and_batch_and_sees_everything_else():
    h = config_hash(_compose("video=a.mp4", "output_dir=/x"))
    assert len(h) == 8 and int(h, 16) >= 0
    assert config_hash(_compose("video=b.mp4", "output_dir=/y", "batch.resume=false")) == h
    assert config_hash(_compose("video=a.mp4")) == h  # output_dir left as ${hydra:...}: not resolved, not hashed
    for o in ["detect.k=0.25", "seed=1", "motion=gaussian_von_mises", "variant=single_frame", "overlay=false"]:
        assert config_hash(_compose("video=a.mp4", o)) != h, o


def test_config_hash_is_of_the_resolved_values():
    a = {"video": "a", "x": {"y": 1.0}, "z": [1, 2]}
    from omegaconf import OmegaConf

    interp = OmegaConf.create({"video": "b", "v": 1.0, "x": {"y": "${v}"}, "z": [1, 2]})
    lit = OmegaConf.create({"video": "c", "v": 1.0, "x": {"y": 1.0}, "z": [1, 2]})
    assert config_hash(interp) == config_hash(lit)
    assert config_hash(a) == config_hash(dict(a, video="other")) != config_hash(dict(a, z=[2, 1]))


# -- resume ----------------------------------------------------------------------------------------------


def test_is_done_needs_matching_hash_signature_and_files(tmp_path):
    video = _touch(tmp_path / "v.mp4", "0123456789")
    out = tmp_path / "out"
    _touch(out / "poses.json")
    sig = input_signature(video)
    assert sig["size"] == 10 and sig["path"] == str(video.resolve())
    assert not is_done(out, "abcd0123", sig)  # no done.json
    (out / DONE).write_text(json.dumps({"config_hash": "abcd0123", "input": sig, "files": ["poses.json"]}))
    assert is_done(out, "abcd0123", sig)
    assert not is_done(out, "abcd0124", sig)
    video.write_text("01234567890")  # size changed
    assert not is_done(out, "abcd0123", input_signature(video))
    video.write_text("0123456789")
    os.utime(video, ns=(sig["mtime_ns"] + 10**9, sig["mtime_ns"] + 10**9))  # same size, newer mtime
    assert not is_done(out, "abcd0123", input_signature(video))
    (out / "poses.json").unlink()
    assert not is_done(out, "abcd0123", sig)
    (out / DONE).write_text("{not json")
    assert not is_done(out, "abcd0123", sig)


def test_input_signature_of_a_clip_folder_follows_its_frames(tmp_path):
    f = _touch(tmp_path / "clip" / "0.png", "ab")
    s0 = input_signature(tmp_path / "clip")
    assert s0["frames"] == 1 and s0["size"] == 2
    _touch(tmp_path / "clip" / "1.png", "cde")
    s1 = input_signature(tmp_path / "clip")
    assert s1["frames"] == 2 and s1["size"] == 5 and s1 != s0
    assert f.exists()


def _fake_batch(tmp_path):
    b = tmp_path / "batch"
    for n in ["a.mp4", "bad.mp4", "cv.mp4", "d.avi"]:
        _touch(b / n, n)
    return b


def _fake_track_one(calls):
    def track_one(cfg, out):
        calls.append(Path(cfg["video"]).name)
        assert Path(cfg["output_dir"]) == out
        out.mkdir(parents=True, exist_ok=True)
        (out / "poses.json").write_text("{}")
        if Path(cfg["video"]).name == "bad.mp4":
            raise InputError("cannot decode video bad.mp4")
        if Path(cfg["video"]).name == "cv.mp4":
            raise cv2.error("OpenCV(4.x) resize.cpp:4065: error: (-215:Assertion failed)\n !ssize.empty()")
        return {"poses": out / "poses.json"}

    return track_one


def test_run_batch_goes_on_after_a_failure_and_resumes(tmp_path):
    b, out = _fake_batch(tmp_path), tmp_path / "out"
    cfg = {"video": str(b), "output_dir": str(out), "k": 1}
    calls, lines = [], []
    res = run_batch(cfg, list_batch(b), out, _fake_track_one(calls), report=lines.append)
    h = config_hash(cfg)
    assert calls == ["a.mp4", "bad.mp4", "cv.mp4", "d.avi"]
    assert res.summary() == "tracked 2, skipped 0, failed 2"
    assert lines == [
        f"torchpose: error: {b / 'bad.mp4'}: cannot decode video bad.mp4",
        f"torchpose: error: {b / 'cv.mp4'}: decoding error: OpenCV(4.x) resize.cpp:4065: error: "
        "(-215:Assertion failed) !ssize.empty()",
    ]
    assert sorted(p.name for p in out.iterdir()) == [f"a-{h}", f"bad-{h}", f"cv-{h}", f"d-{h}"]
    assert sorted(p.name for p in (out / f"a-{h}").iterdir()) == [DONE, "poses.json"]
    # a failed input keeps only error.txt (its partial poses.json removed)
    assert sorted(p.name for p in (out / f"bad-{h}").iterdir()) == [ERROR]
    assert "cannot decode video bad.mp4" in (out / f"bad-{h}" / ERROR).read_text()
    done = json.loads((out / f"a-{h}" / DONE).read_text())
    assert done == {"config_hash": h, "input": input_signature(b / "a.mp4"), "files": ["poses.json"]}

    calls.clear()
    res = run_batch(cfg, list_batch(b), out, _fake_track_one(calls), report=lines.append)
    assert calls == ["bad.mp4", "cv.mp4"] and res.summary() == "tracked 0, skipped 2, failed 2"
    time.sleep(0.01)
    (b / "d.avi").write_text("changed")  # a changed input is tracked again
    calls.clear()
    run_batch(cfg, list_batch(b), out, _fake_track_one(calls), report=lines.append)
    assert calls == ["bad.mp4", "cv.mp4", "d.avi"]
    calls.clear()
    run_batch(cfg, list_batch(b), out, _fake_track_one(calls), resume=False, report=lines.append)
    assert calls == ["a.mp4", "bad.mp4", "cv.mp4", "d.avi"]
    calls.clear()
    res = run_batch(dict(cfg, k=2), list_batch(b), out, _fake_track_one(calls), report=lines.append)
    assert calls == ["a.mp4", "bad.mp4", "cv.mp4", "d.avi"]  # another config: new folders beside the old
    assert len(list(out.iterdir())) == 8


def test_run_batch_lets_other_exceptions_through(tmp_path):
    b = _fake_batch(tmp_path)

    def boom(cfg, out):
        raise RuntimeError("a bug")

    with pytest.raises(RuntimeError, match="a bug"):
        run_batch({"k": 1}, list_batch(b), tmp_path / "out", boom, report=lambda s: None)


def test_run_batch_counts_not_found_as_a_failure(tmp_path):
    b = _fake_batch(tmp_path)

    def nothing(cfg, out):
        raise NotFoundError("no stylised pose")

    lines = []
    res = run_batch({"k": 1}, list_batch(b), tmp_path / "out", nothing, report=lines.append)
    assert res.summary() == "tracked 0, skipped 0, failed 4" and len(lines) == 4


# -- the command line ------------------------------------------------------------------------------------


def _cli(cwd, *args, exe=sys.executable, timeout=300):
    p = subprocess.run(
        [exe, "-m", "torchpose.cli", "track", *args, *FAST], capture_output=True, cwd=cwd, env=ENV, timeout=timeout
    )
    return subprocess.CompletedProcess(
        p.args, p.returncode, p.stdout.decode("utf-8", "replace"), p.stderr.decode("utf-8", "replace")
    )


def _assert_tracked(folder: Path, num_frames=3):
    assert OUTPUTS <= {p.name for p in folder.iterdir()}, sorted(p.name for p in folder.iterdir())
    pf = read_poses(folder / "poses.json")
    assert len(pf.track) == num_frames


def test_track_a_batch_folder_then_resume(tmp_path, clip):
    b = tmp_path / "videos"
    write_clip(clip, b / "a.mp4", truth_path=tmp_path / "truth.json")
    write_clip(clip, b / "b.avi", truth_path=tmp_path / "truth.json")
    write_clip(clip, b / "c", truth_path=tmp_path / "truth.json")  # a clip sub-folder of PNG frames
    (b / "bad.mp4").write_text("not a video\n" * 50)
    out = tmp_path / "out"
    p = _cli(tmp_path, f"video={b}", f"output_dir={out}")
    assert "Traceback" not in p.stdout + p.stderr, p.stderr
    assert p.returncode == 2, (p.returncode, p.stderr)
    h = config_hash(_compose(f"video={b}", f"output_dir={out}", *FAST))
    lines = [l for l in p.stderr.splitlines() if l.strip()]
    assert lines == [
        f"torchpose: error: {b / 'bad.mp4'}: cannot decode video {b / 'bad.mp4'} (not a video, or corrupt)"
    ]
    assert "tracked 3, skipped 0, failed 1" in p.stdout
    assert sorted(x.name for x in out.iterdir()) == [f"a-{h}", f"b-{h}", f"bad-{h}", f"c-{h}"]
    for n in "abc":
        _assert_tracked(out / f"{n}-{h}")
    assert [x.name for x in (out / f"bad-{h}").iterdir()] == [ERROR]
    mtimes = {f: f.stat().st_mtime_ns for f in out.rglob("poses.json")}

    p = _cli(tmp_path, f"video={b}", f"output_dir={out}")
    assert p.returncode == 2 and "tracked 0, skipped 3, failed 1" in p.stdout, p.stdout[-2000:]
    assert {f: f.stat().st_mtime_ns for f in out.rglob("poses.json")} == mtimes
    (b / "bad.mp4").unlink()
    p = _cli(tmp_path, f"video={b}", f"output_dir={out}", "detect.k=0.4")
    assert p.returncode == 0 and "tracked 3, skipped 0, failed 0" in p.stdout, p.stderr
    assert len(list(out.iterdir())) == 7


def test_single_clip_folder_is_not_a_batch(tmp_path, clip):
    write_clip(clip, tmp_path / "src" / "frames")
    p = _cli(tmp_path, f"video={tmp_path / 'src' / 'frames'}", f"output_dir={tmp_path / 'out'}")
    assert p.returncode == 0, p.stderr
    assert "tracked 1, skipped" not in p.stdout
    assert {"poses.json", "overlay.mp4"} <= {x.name for x in (tmp_path / "out").iterdir()}


def _two_clips(tmp_path, clip):
    a = write_clip(clip, tmp_path / "src" / "a.mp4")
    b = write_clip(clip, tmp_path / "src" / "b.avi")
    return a, b


def test_multirun_over_videos_one_output_dir(tmp_path, clip):
    a, b = _two_clips(tmp_path, clip)
    out = tmp_path / "out"
    p = _cli(tmp_path, "--multirun", f"video={a},{b}", f"output_dir={out}", f"hydra.sweep.dir={tmp_path / 'sweep'}")
    assert p.returncode == 0 and "Traceback" not in p.stdout + p.stderr, p.stderr
    h = config_hash(_compose(f"video={a}", *FAST))
    assert sorted(x.name for x in out.iterdir()) == [f"a-{h}", f"b-{h}"]
    for n in "ab":
        _assert_tracked(out / f"{n}-{h}")
    assert read_poses(out / f"a-{h}" / "poses.json").source == str(a)


def test_multirun_over_videos_per_job_folders(tmp_path, clip):
    a, b = _two_clips(tmp_path, clip)
    sweep = tmp_path / "sweep"
    p = _cli(tmp_path, "--multirun", f"video={a},{b}", f"hydra.sweep.dir={sweep}")
    assert p.returncode == 0 and "Traceback" not in p.stdout + p.stderr, p.stderr
    for job, video in [("0", a), ("1", b)]:
        assert read_poses(sweep / job / "poses.json").source == str(video)
        assert (sweep / job / "overlay.mp4").is_file()


# -- cluster launchers ----------------------------------------------------------------------------------


def test_launcher_configs_name_their_plugins():
    root = Path(conf_dir()) / "hydra" / "launcher"
    for name, parent in [("submitit_slurm_torchpose", "submitit_slurm"), ("ray_torchpose", "ray")]:
        text = (root / f"{name}.yaml").read_text()
        assert f"defaults:\n  - {parent}\n" in text
        assert f"hydra/launcher={name}" in text and "pip install" in text


@pytest.mark.skipif(
    importlib.util.find_spec("hydra_plugins.hydra_submitit_launcher") is None,
    reason="hydra-submitit-launcher not installed (pip install hydra-submitit-launcher)",
)
def test_submitit_slurm_config_composes():
    with initialize_config_dir(config_dir=conf_dir(), version_base="1.3"):
        cfg = compose(
            "track", overrides=["video=a.mp4", "hydra/launcher=submitit_slurm_torchpose"], return_hydra_config=True
        )
    lc = cfg.hydra.launcher
    assert lc._target_.endswith("SlurmLauncher") and lc.timeout_min == 120 and lc.tasks_per_node == 1


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("ray") is None or importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is None,
    reason="ray / hydra-ray-launcher not installed (pip install hydra-ray-launcher)",
)
def test_ray_multirun_on_a_local_ray_instance(tmp_path, clip):
    a, b = _two_clips(tmp_path, clip)
    out = tmp_path / "out"
    p = _cli(
        tmp_path,
        "--multirun",
        "hydra/launcher=ray_torchpose",
        "hydra.launcher.ray.init.num_cpus=2",
        f"video={a},{b}",
        f"output_dir={out}",
        f"hydra.sweep.dir={tmp_path / 'sweep'}",
        timeout=600,
    )
    assert p.returncode == 0 and "Traceback" not in p.stdout + p.stderr, p.stderr[-3000:]
    h = config_hash(_compose(f"video={a}", *FAST))
    for n in "ab":
        _assert_tracked(out / f"{n}-{h}")


def test_multirun_over_three_clips_with_a_corrupt_one_then_resume(tmp_path, clip):
    """The cluster scenario: 3 clips and a corrupt file in one --multirun on the joblib launcher; the corrupt one
    is reported, the others finish; a second identical run skips the 3 finished clips."""
    a, b = _two_clips(tmp_path, clip)
    c = write_clip(clip, tmp_path / "src" / "c")
    bad = tmp_path / "src" / "bad.mp4"
    bad.write_text("not a video\n" * 50)
    out = tmp_path / "out"
    args = ["--multirun", f"video={a},{b},{c},{bad}", f"output_dir={out}", f"hydra.sweep.dir={tmp_path / 'sweep'}"]
    p = _cli(tmp_path, *args)
    assert "Traceback" not in p.stdout + p.stderr, p.stderr
    assert "bad.mp4" in p.stderr and "cannot decode" in p.stderr, p.stderr
    h = config_hash(_compose(f"video={a}", *FAST))
    for n in ("a", "b", "c"):
        _assert_tracked(out / f"{n}-{h}")
    mtimes = {f: f.stat().st_mtime_ns for f in out.rglob("poses.json")}
    assert len(mtimes) == 3
    p = _cli(tmp_path, *args)
    assert "Traceback" not in p.stdout + p.stderr, p.stderr
    assert {f: f.stat().st_mtime_ns for f in out.rglob("poses.json")} == mtimes  # skipped, not re-tracked
