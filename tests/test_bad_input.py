"""Bad input through the command line: one stderr line naming the problem, a non-zero exit, no traceback and
no output file left behind; odd but valid input (one frame, grayscale) ends cleanly either way."""

import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from torchpose.io.poses import read_poses
from torchpose.synth import SynthConfig, render_clip, write_clip

ENV = dict(os.environ, HYDRA_FULL_ERROR="0")
#: small and fast: the person's size is given, one height, few samples
FAST = ["processing.input_person_height=40", "build.scale_factors=[1.0]", "build.num_samples=50"]
H, W = 64, 80


def track(tmp_path, video, *overrides):
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "torchpose.cli", "track", f"video={video}", f"output_dir={out}", *FAST,
                        *overrides], capture_output=True, cwd=tmp_path, env=ENV, timeout=300)
    # decode leniently: native libraries may print raw bytes, which must fail the test, not crash it
    return subprocess.CompletedProcess(p.args, p.returncode, p.stdout.decode("utf-8", "replace"),
                                       p.stderr.decode("utf-8", "replace")), out


def _frames(n=6):
    return render_clip(SynthConfig(height=H, width=W, num_frames=n, person_height=40, clutter=0, noise_std=0))


def _clip(tmp_path, name="clip.mp4", n=6):
    src = tmp_path / "src"  # not the output folder: write_clip puts truth.json beside the video
    return write_clip(_frames(n), src / name)


def assert_clean_error(p, out, *words, code=2):
    lines = [l for l in p.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("torchpose: error:"), p.stderr
    assert "Traceback" not in p.stdout + p.stderr
    assert p.returncode == code, (p.returncode, p.stderr)
    for w in words:
        assert w in lines[0], (w, lines[0])
    left = sorted(str(f.relative_to(out)) for f in out.rglob("*") if f.is_file()) if out.exists() else []
    assert not left, f"files left in the output folder: {left}"


def test_missing_path(tmp_path):
    p, out = track(tmp_path, tmp_path / "nope.mp4")
    assert_clean_error(p, out, "not found", "nope.mp4")


def test_folder_without_images(tmp_path):
    (tmp_path / "frames").mkdir()
    (tmp_path / "frames" / "notes.txt").write_text("no images here\n")
    p, out = track(tmp_path, tmp_path / "frames")
    assert_clean_error(p, out, "no image files", "frames")


def test_empty_mp4(tmp_path):
    (tmp_path / "empty.mp4").write_bytes(b"")
    p, out = track(tmp_path, tmp_path / "empty.mp4")
    assert_clean_error(p, out, "empty", "empty.mp4")


def test_text_file_named_mp4(tmp_path):
    (tmp_path / "notes.mp4").write_text("hello\n" * 100)
    p, out = track(tmp_path, tmp_path / "notes.mp4")
    assert_clean_error(p, out, "cannot decode", "notes.mp4")


@pytest.mark.parametrize("name", ["clip.mp4", "clip.avi"])
def test_truncated_video(tmp_path, name):
    clip = _clip(tmp_path, name, n=8)
    data = clip.read_bytes()
    cut = tmp_path / f"cut_{name}"
    cut.write_bytes(data[: int(0.3 * len(data))])
    p, out = track(tmp_path, cut)
    # an mp4v .mp4 keeps its index at the end, an MJPG .avi its header at the start: 30 % decodes nothing
    # (OpenCV's own AVI reader used to print a raw binary line on stderr for this one)
    assert_clean_error(p, out, "cannot decode", cut.name)


@pytest.mark.parametrize("override,key", [("body.person_height=-1", "body.person_height"), ("build.k=0", "build.k"),
                                          ("chunk_size=0", "chunk_size")])
def test_invalid_config_values(tmp_path, override, key):
    p, out = track(tmp_path, _clip(tmp_path), override)
    assert_clean_error(p, out, key)


def _ok_or_not_found(p, out, num_frames):
    """A valid but odd input: poses.json for every frame, or a clean NotFound (exit 3) with nothing written."""
    assert "Traceback" not in p.stdout + p.stderr, p.stderr
    if p.returncode == 0:
        assert len(read_poses(out / "poses.json").track) == num_frames
        return "poses.json"
    assert_clean_error(p, out, "no stylised", code=3)
    return "not found"


def test_one_frame_video(tmp_path):
    p, out = track(tmp_path, _clip(tmp_path, n=1))
    # measured: model building finds the pose on the one frame and poses.json (and the overlay) is written
    assert _ok_or_not_found(p, out, 1) == "poses.json"
    assert (out / "overlay.mp4").is_file()


def _gray_video(tmp_path, n=4):
    path = tmp_path / "src" / "gray.avi"
    path.parent.mkdir(parents=True, exist_ok=True)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (W, H), False)
    assert w.isOpened()
    for f in _frames(n).frames:
        w.write(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY))
    w.release()
    return path


def _gray_folder(tmp_path, n=4):
    folder = tmp_path / "src" / "gray_frames"
    folder.mkdir(parents=True)
    for i, f in enumerate(_frames(n).frames):
        assert cv2.imwrite(str(folder / f"{i:03d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2GRAY))  # 1-channel PNG
    return folder


@pytest.mark.parametrize("make", [_gray_video, _gray_folder], ids=["video", "png_folder"])
def test_grayscale_input(tmp_path, make):
    p, out = track(tmp_path, make(tmp_path))
    _ok_or_not_found(p, out, 4)


@pytest.mark.parametrize("override", ["motion=foo", "variant=bar", "preset=nope"])
def test_unknown_config_group_option_one_line(tmp_path, override):
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "torchpose.cli", "track", "video=x.mp4", f"output_dir={tmp_path}", override],
                       capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 2
    lines = [l for l in p.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("torchpose: error: unknown "), p.stderr
    assert override.split("=")[1] in lines[0]


def test_very_large_frame_is_downscaled_with_a_notice(tmp_path, caplog):
    """A 4000 x 3000 frame is processed at processing.max_side (with a log notice), not at full size."""
    import logging

    from omegaconf import OmegaConf

    from torchpose.io.video import VideoSource
    from torchpose.tracker import processing_scale

    folder = tmp_path / "big"
    folder.mkdir()
    cv2.imwrite(str(folder / "00000.png"), np.full((3000, 4000, 3), 128, np.uint8))
    src = VideoSource(folder)
    cfg = OmegaConf.create({"processing": {"person_height": 120.0, "max_side": 960, "input_person_height": 200.0,
                                           "person_fraction": 0.45}})
    with caplog.at_level(logging.INFO, logger="torchpose.tracker"):
        s = processing_scale(src, cfg)
    assert max(src.width, src.height) * s <= 960 + 1e-6
    assert any("downscaled" in r.getMessage() for r in caplog.records)
    frames = src.read([0], s).frames
    assert max(frames.shape[-2:]) <= 960


def test_killed_run_leaves_no_half_written_file(tmp_path):
    """SIGKILL in the middle of a run: the output folder holds no poses.json and no temporary file."""
    import signal
    import time

    video = write_clip(render_clip(SynthConfig(height=240, width=320, num_frames=120, clutter=2)),
                       tmp_path / "src" / "clip.mp4")
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "torchpose.cli", "track", f"video={video}", f"output_dir={out}",
                          "processing.input_person_height=120"], cwd=tmp_path, env=ENV,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    while not any(tmp_path.glob("outputs/**/.hydra")) and time.time() - t0 < 120:  # the job started (Hydra wrote its config)
        time.sleep(0.2)
    time.sleep(3.0)
    assert p.poll() is None, "the run finished before it could be killed; make the clip longer"
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=30)
    left = sorted(f.name for f in out.glob("*") if f.is_file() and not f.name.endswith(".log")) if out.exists() else []
    assert "poses.json" not in left and not any(n.startswith(".") for n in left), left
