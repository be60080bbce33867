"""Bad input through the command line: one stderr line naming the problem, a non-zero exit, no traceback and
no output file left behind; odd but valid input (one frame, grayscale) ends cleanly either way."""

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from torchpose.eval.synth import SynthConfig, render_clip, write_clip
from torchpose.io.poses import read_poses
from torchpose.io.video import VideoSource

pytestmark = pytest.mark.slow  # the command line in subprocesses: make test-fast skips these

ENV = dict(os.environ, HYDRA_FULL_ERROR="0")
#: small and fast: the person's size is given, one height, few samples
FAST = ["processing.input_person_height=40", "build.scale_factors=[1.0]", "build.num_samples=50"]
H, W = 64, 80


def track(tmp_path, video, *overrides):
    out = tmp_path / "out"
    p = subprocess.run(
        [sys.executable, "-m", "torchpose.cli", "track", f"video={video}", f"output_dir={out}", *FAST, *overrides],
        capture_output=True,
        cwd=tmp_path,
        env=ENV,
        timeout=300,
    )
    # decode leniently: native libraries may print raw bytes, which must fail the test, not crash it
    return subprocess.CompletedProcess(
        p.args, p.returncode, p.stdout.decode("utf-8", "replace"), p.stderr.decode("utf-8", "replace")
    ), out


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
    assert_clean_error(p, out, "cannot decode", cut.name)


@pytest.mark.parametrize(
    "override,key",
    [("body.person_height=-1", "body.person_height"), ("build.k=0", "build.k"), ("chunk_size=0", "chunk_size")],
)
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
    # model building finds the pose on the one frame and poses.json (and the overlay) is written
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

    p = subprocess.run(
        [sys.executable, "-m", "torchpose.cli", "track", "video=x.mp4", f"output_dir={tmp_path}", override],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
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
    cfg = OmegaConf.create(
        {"processing": {"person_height": 120.0, "max_side": 960, "input_person_height": 200.0, "person_fraction": 0.45}}
    )
    with caplog.at_level(logging.INFO, logger="torchpose.tracker"):
        s = processing_scale(src, cfg.processing)
    assert max(src.width, src.height) * s <= 960 + 1e-6
    assert any("downscaled" in r.getMessage() for r in caplog.records)
    frames = src.read([0], s).frames
    assert max(frames.shape[-2:]) <= 960


def test_killed_run_leaves_no_half_written_file(tmp_path):
    """SIGKILL in the middle of a run: the output folder holds no poses.json and no temporary file."""
    import signal
    import time

    video = write_clip(
        render_clip(SynthConfig(height=240, width=320, num_frames=120, clutter=2)), tmp_path / "src" / "clip.mp4"
    )
    out = tmp_path / "out"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "torchpose.cli",
            "track",
            f"video={video}",
            f"output_dir={out}",
            "processing.input_person_height=120",
        ],
        cwd=tmp_path,
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    t0 = time.time()
    while (
        not any(tmp_path.glob("outputs/**/.hydra")) and time.time() - t0 < 120
    ):  # the job started (Hydra wrote its config)
        time.sleep(0.2)
    time.sleep(3.0)
    assert p.poll() is None, "the run finished before it could be killed; make the clip longer"
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=30)
    left = sorted(f.name for f in out.glob("*") if f.is_file() and not f.name.endswith(".log")) if out.exists() else []
    assert "poses.json" not in left and not any(n.startswith(".") for n in left), left


# -- damaged inputs tracked over what can be read (torchpose/io/video.py): one notice line each ---------------

NOTICE = "torchpose: notice: "
#: model building on the clips below finds the pose without the background model too
NO_FG = ["build.foreground.enabled=false"]


def _boxes(data: bytes, start: int = 0, end: int | None = None):
    """``(type, start, size, header size)`` of the ISO-BMFF boxes in ``data[start:end]``."""
    import struct

    end = len(data) if end is None else end
    i = start
    while i + 8 <= end:
        size, typ = struct.unpack(">I4s", data[i : i + 8])
        hdr = 8
        if size == 1:
            size, hdr = struct.unpack(">Q", data[i + 8 : i + 16])[0], 16
        elif size == 0:
            size = end - i
        yield typ, i, size, hdr
        i += size


def _faststart(data: bytes) -> bytes:
    """An mp4 with its ``moov`` box (the index, with the frame count) moved before ``mdat`` (the frames), as
    ``ffmpeg -movflags faststart`` writes it; OpenCV's writer puts it at the end, so a truncated OpenCV mp4 has
    no index at all. The chunk offsets (``stco``/``co64``) move by the size of ``moov``."""
    import struct

    top = list(_boxes(data))
    _, start, size, _ = next(b for b in top if b[0] == b"moov")
    moov = bytearray(data[start : start + size])

    def shift(a: int, b: int) -> None:
        for typ, s, n, hdr in _boxes(moov, a, b):
            if typ in (b"trak", b"mdia", b"minf", b"stbl"):
                shift(s + hdr, s + n)
            elif typ in (b"stco", b"co64"):
                w, fmt = (4, ">I") if typ == b"stco" else (8, ">Q")
                count = struct.unpack(">I", moov[s + hdr + 4 : s + hdr + 8])[0]
                for k in range(count):
                    o = s + hdr + 8 + k * w
                    struct.pack_into(fmt, moov, o, struct.unpack(fmt, moov[o : o + w])[0] + size)

    shift(8, len(moov))
    out = bytearray()
    for typ, s, n, _ in top:
        if typ == b"mdat":
            out += moov
        if typ != b"moov":
            out += data[s : s + n]
    return bytes(out)


def _decodable(path) -> tuple[int, int]:
    """(frames the container states, frames that decode), by OpenCV's FFmpeg reader directly."""
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    stated, n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0
    while cap.read()[0]:
        n += 1
    cap.release()
    return stated, n


def _truncated(tmp_path, kind: str, fraction: float = 0.6, n: int = 10):
    name = "clip.avi" if kind == "avi" else "clip.mp4"
    data = _clip(tmp_path, name, n=n).read_bytes()
    if kind == "mp4_faststart":
        data = _faststart(data)
    cut = tmp_path / f"cut_{kind}{Path(name).suffix}"
    cut.write_bytes(data[: int(fraction * len(data))])
    return cut


def _lines(text: str) -> list[str]:
    return [l for l in text.splitlines() if l.strip()]


def test_faststart_keeps_the_video_whole(tmp_path):
    clip = _clip(tmp_path, n=10)
    fast = tmp_path / "fast.mp4"
    fast.write_bytes(_faststart(clip.read_bytes()))
    assert [b[0] for b in _boxes(fast.read_bytes())].index(b"moov") < [b[0] for b in _boxes(fast.read_bytes())].index(
        b"mdat"
    )
    assert _decodable(fast) == _decodable(clip) == (10, 10)
    a, b = VideoSource(clip), VideoSource(fast)
    assert all(np.array_equal(x, y) for (_, x), (_, y) in zip(a.frames(), b.frames()))


@pytest.mark.parametrize("kind", ["mp4_faststart", "avi"])
def test_truncated_video_is_tracked_over_the_frames_that_decode(tmp_path, kind):
    cut = _truncated(tmp_path, kind)
    stated, decodable = _decodable(cut)
    assert stated == 10 and 0 < decodable < stated, (stated, decodable)  # the container states more than it holds
    p, out = track(tmp_path, cut, *NO_FG)
    assert "Traceback" not in p.stdout + p.stderr
    assert p.returncode == 0, p.stderr
    assert _lines(p.stderr) == [
        f"{NOTICE}video {cut} states {stated} frames but only {decodable} could be decoded "
        f"(truncated or corrupt): tracking those {decodable}"
    ], p.stderr
    assert read_poses(out / "poses.json").track.index.tolist() == list(range(decodable))
    assert _decodable(out / "overlay.mp4")[1] == decodable


@pytest.mark.parametrize("kind,fraction", [("mp4", 0.6), ("mp4_faststart", "header")])
def test_truncated_video_with_no_frame_left(tmp_path, kind, fraction):
    """An OpenCV mp4 cut at 60 % has lost its index (written last); a faststart mp4 cut after its index has no
    frame data: both are the one-line error."""
    if fraction == "header":
        data = _faststart(_clip(tmp_path, n=10).read_bytes())
        end = max(s + n for t, s, n, _ in _boxes(data) if t == b"moov")
        cut = tmp_path / "header_only.mp4"
        cut.write_bytes(data[: end + 16])
    else:
        cut = _truncated(tmp_path, kind, fraction)
    assert _decodable(cut)[1] == 0
    p, out = track(tmp_path, cut, *NO_FG)
    assert_clean_error(p, out, "cannot decode", cut.name)


def _png_folder(tmp_path, bad: list[int], n: int = 8):
    """The frames of the mp4 clip (as decoded) as PNGs, the ``bad`` ones replaced by garbage bytes."""
    folder = tmp_path / "src" / "frames"
    folder.mkdir(parents=True)
    for i, img in VideoSource(_clip(tmp_path, n=n)).frames():
        assert cv2.imwrite(str(folder / f"{i:05d}.png"), img[..., ::-1])
    for i in bad:
        (folder / f"{i:05d}.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage " * 40)
    return folder


@pytest.mark.parametrize("bad", [3, 0])
def test_folder_with_a_corrupt_image_skips_that_frame(tmp_path, bad):
    folder = _png_folder(tmp_path, [bad])
    p, out = track(tmp_path, folder, *NO_FG)
    assert "Traceback" not in p.stdout + p.stderr
    assert p.returncode == 0, p.stderr
    assert _lines(p.stderr) == [
        f"{NOTICE}cannot read image {folder / f'{bad:05d}.png'} (corrupt or not an image): frame {bad} skipped"
    ], p.stderr
    # the other frames keep their position in the sorted folder as their index
    assert read_poses(out / "poses.json").track.index.tolist() == [i for i in range(8) if i != bad]
    assert _decodable(out / "overlay.mp4")[1] == 7


def test_folder_of_corrupt_images_is_one_error(tmp_path):
    folder = _png_folder(tmp_path, list(range(3)), n=3)
    p, out = track(tmp_path, folder)
    assert_clean_error(p, out, "cannot read image", "00000.png", "no readable image", str(folder))


def test_video_source_skips_and_notices_once(tmp_path, capfd):
    """VideoSource: read() and frames() leave an unreadable image out (Chunk.index says which came), with one
    notice per image however often it is passed; a truncated video's read() drops the indices past its real
    end, but an index past the stated end is still an error."""
    from torchpose.core.errors import InputError

    folder = _png_folder(tmp_path, [2, 5], n=7)
    src = VideoSource(folder)
    assert src.num_frames == 7 and (src.width, src.height) == (W, H)
    assert src.read([1, 2, 3]).index.tolist() == [1, 3]
    assert [i for i, _ in src.frames()] == [0, 1, 3, 4, 6]
    assert torch.cat([c.index for c in src.chunks(chunk_size=2)]).tolist() == [0, 1, 3, 4, 6]
    assert src.skipped == {2, 5}
    assert _lines(capfd.readouterr().err) == [
        f"{NOTICE}cannot read image {folder / f'0000{i}.png'} (corrupt or not an image): frame {i} skipped"
        for i in (2, 5)
    ]
    with pytest.raises(InputError, match="cannot read any of the requested frames"):
        src.read([2, 5])

    cut = _truncated(tmp_path, "mp4_faststart")
    stated, decodable = _decodable(cut)
    src = VideoSource(cut)
    assert (src.num_frames, src.stated_frames) == (stated, stated)
    assert src.read([0, decodable - 1, stated - 1]).index.tolist() == [0, decodable - 1]
    assert src.num_frames == decodable and len(list(src.frames())) == decodable
    assert len(_lines(capfd.readouterr().err)) == 1
    with pytest.raises(InputError, match=f"frame {stated} not found"):
        src.read([0, decodable + 1, stated])


def test_video_one_frame_short_of_its_count_is_no_notice(tmp_path, capfd):
    """A container's frame count can be an estimate (duration x fps) off by a frame: ending one frame early is
    logged, not noticed, and read() still drops the index past the real end."""
    src = VideoSource(_clip(tmp_path, n=10))
    src.num_frames = src.stated_frames = 11  # as an estimated count would state it
    assert src.read([0, 10]).index.tolist() == [0]
    assert src.num_frames == 10 and len(list(src.frames())) == 10
    assert _lines(capfd.readouterr().err) == []


@pytest.mark.parametrize("override", ["motion.vmax=4", "detect.tresholds.torso=0.5"])
def test_override_of_a_key_the_config_lacks_is_one_line(tmp_path, override):
    """A key the config does not have (a typo) is refused in one line with exit 2, not Hydra's block."""
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "torchpose.cli",
            "track",
            f"video={tmp_path / 'x.mp4'}",
            f"output_dir={tmp_path / 'out'}",
            override,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and override.split("=")[0] in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()
