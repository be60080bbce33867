"""Fuzzing ``torchpose track`` with mangled inputs (hypothesis).

Every input goes through the command line in-process (``torchpose.cli.main(["track", ...])``: Hydra's
override parsing, the error guard, the batch dispatch, the tracker and the writers, as a user runs it) and
must end in either

* exit status 0 and a valid poses.json (``read_poses`` parses it, no NaN/Infinity anywhere, every present
  part finite), or
* exit status 2 or 3 with exactly one line on stderr, ``torchpose: error: ...``,

besides any ``torchpose: notice: ...`` lines (a damaged input tracked over what can be read: a truncated
video's decodable frames, a frames folder without its unreadable images; torchpose/io/video.py),

never another exception, a hang (each input has ``PER_INPUT_S`` seconds; a hang inside native code is cut by
faulthandler after three times that), stray stderr output or NaN.

Inputs: truncations and flipped bytes of a tiny valid mp4 / avi / PNG-folder clip; real container magics
(RIFF/AVI, ftyp/mp4, EBML/mkv, PNG with an IHDR, JPEG) followed by garbage; odd frame sizes (1x1, 3x1000,
...) as PNG folders and videos; and odd config values (negative / NaN / infinite thresholds, huge chunk
sizes, zero samples, ...) on the valid clip.

The suite runs a short, fixed set (``TORCHPOSE_FUZZ_EXAMPLES``, default 30, derandomised). The long run
draws new inputs each time and prints how many it tried::

    TORCHPOSE_FUZZ_EXAMPLES=2000 .venv/bin/python -m pytest tests/test_fuzz.py -q -s
"""

from __future__ import annotations

import faulthandler
import json
import math
import os
import signal
import struct
import sys
import tempfile
import time
import zlib
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

hypothesis = pytest.importorskip("hypothesis", reason="hypothesis is not installed (pip install -e '.[test]')")
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from torchpose import cli  # noqa: E402
from torchpose.eval.synth import SynthConfig, render_clip, write_clip  # noqa: E402
from torchpose.io.poses import read_poses  # noqa: E402

pytestmark = pytest.mark.slow  # the command line in subprocesses: make test-fast skips these

EXAMPLES = int(os.environ.get("TORCHPOSE_FUZZ_EXAMPLES", "30"))
LONG = "TORCHPOSE_FUZZ_EXAMPLES" in os.environ
PER_INPUT_S = int(os.environ.get("TORCHPOSE_FUZZ_TIMEOUT", "20"))
#: small search, so that one input takes well under a second; the pose is found in the clip below
FAST = [
    "processing.person_height=null",
    "body.person_height=48",
    "build.scale_factors=[1.0]",
    "build.num_samples=200",
    "build.max_frames=3",
    "detect.num_samples=50",
    "build.foreground.enabled=false",
]
H, W, T = 72, 96, 3


class Hang(BaseException):
    """An input ran past PER_INPUT_S (a BaseException: no ``except Exception`` on the way swallows it)."""


# -- the valid clip and its encodings ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> dict:
    """``{"mp4": bytes, "avi": bytes, "png": [bytes per frame]}`` of one tiny valid clip."""
    d = tmp_path_factory.mktemp("fuzz_base")
    clip = render_clip(SynthConfig(height=H, width=W, num_frames=T, person_height=48, clutter=0, noise_std=0))
    out = {ext: write_clip(clip, d / f"clip.{ext}", truth_path=d / "truth.json").read_bytes() for ext in ("mp4", "avi")}
    folder = write_clip(clip, d / "frames", truth_path=d / "truth.json")
    out["png"] = [(folder / f"{i:05d}.png").read_bytes() for i in range(T)]
    return out


# -- strategies: a case is (kind, params); materialise() turns it into files and overrides ------------------

flips = st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(1, 255)), min_size=1, max_size=24)


@st.composite
def mangled(draw):
    """Truncation and/or flipped bytes of the valid mp4, avi or one PNG frame; or frames dropped / added."""
    container = draw(st.sampled_from(["mp4", "avi", "png"]))
    op = draw(
        st.sampled_from(["truncate", "flip", "truncate+flip"] + (["drop", "junk_frame"] if container == "png" else []))
    )
    return "mangled", {
        "container": container,
        "op": op,
        "cut": draw(st.floats(0, 1)),
        "flips": draw(flips),
        "frame": draw(st.integers(0, T - 1)),
        "junk": draw(st.binary(max_size=64)),
    }


def _png_ihdr(w: int, h: int, depth: int, colour: int) -> bytes:
    body = b"IHDR" + struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0)
    return struct.pack(">I", 13) + body + struct.pack(">I", zlib.crc32(body))


MAGICS = {
    "riff_avi": lambda r: b"RIFF" + struct.pack("<I", r[0]) + b"AVI LIST" + struct.pack("<I", r[1]) + b"hdrlavih",
    "ftyp_mp4": lambda r: (
        struct.pack(">I", 24) + b"ftypisom" + b"\x00\x00\x02\x00isomiso2mp41" + struct.pack(">I", r[0] % 4096) + b"moov"
    ),
    "ebml_mkv": lambda r: b"\x1a\x45\xdf\xa3\x9f\x42\x86\x81\x01\x42\xf7\x81\x01\x42\x82\x84webm",
    "png": lambda r: (
        b"\x89PNG\r\n\x1a\n"
        + _png_ihdr(1 + r[0] % 4096, 1 + r[1] % 4096, [1, 2, 4, 8, 16][r[2] % 5], [0, 2, 3, 4, 6][r[3] % 5])
    ),
    "jpeg": lambda r: b"\xff\xd8\xff\xe0\x00\x10JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00\xff\xdb",
}
EXT = {"riff_avi": ".avi", "ftyp_mp4": ".mp4", "ebml_mkv": ".mkv", "png": ".png", "jpeg": ".jpg"}


@st.composite
def headers(draw):
    """A real container's magic (and a plausible first header) followed by garbage."""
    magic = draw(st.sampled_from(sorted(MAGICS)))
    return "header", {
        "magic": magic,
        "r": draw(st.lists(st.integers(0, 2**32 - 1), min_size=4, max_size=4)),
        "garbage": draw(st.binary(max_size=3000)),
        "ext": draw(st.sampled_from([EXT[magic], ".mp4", ".png"])),
        "in_folder": draw(st.booleans()),
    }


ODD_SIZES = [(1, 1), (3, 1000), (1000, 3), (2, 2), (1, 7), (7, 1), (5, 17), (16, 16), (31, 9)]


@st.composite
def odd_sizes(draw):
    """Frames of odd sizes (height, width), random or flat, as PNGs, an avi (MJPG; mp4v below 16 px) or mp4v mp4."""
    size = draw(st.sampled_from(ODD_SIZES) | st.tuples(st.integers(1, 48), st.integers(1, 48)))
    return "odd_size", {
        "size": size,
        "container": draw(st.sampled_from(["png", "avi", "mp4"])),
        "frames": draw(st.integers(1, 3)),
        "flat": draw(st.booleans()),
        "seed": draw(st.integers(0, 2**16)),
    }


ODD_VALUES = {
    "detect.thresholds.torso": ["nan", "-1", "inf", "-inf", "1e9", "0"],
    "detect.thresholds.upper_arm": ["nan", "-2"],
    "build.chamfer.thresholds.torso": ["nan", "-5", "0", "inf"],
    "build.chamfer.thresholds.leg": ["nan", "-1"],
    "build.edges.threshold": ["nan", "-1", "0", "1e6"],
    "chunk_size": ["1000000000", "1", "2", "-3", "1.5", "nan"],
    "detect.k": ["nan", "0", "-1", "inf", "1e-12"],
    "build.k": ["nan", "0", "-1"],
    "detect.num_samples": ["0", "1", "-5"],
    "build.num_samples": ["0", "1"],
    "detect.max_candidates": ["0", "1"],
    "build.chamfer.max_candidates": ["0", "1"],
    "build.max_frames": ["0", "1", "-1"],
    "detect.bandwidth": ["0", "nan", "-1", "1e6"],
    "detect.motion_floor": ["nan", "0", "2"],
    "body.person_height": ["nan", "0.5", "-48", "inf", "2000"],
    "processing.person_height": ["nan", "-1", "1e-3", "1e6"],
    "processing.input_person_height": ["nan", "inf", "-1", "1e-3"],
    "processing.max_side": ["1", "0", "-5"],
    "detect.num_orient": ["1", "0", "-1"],
    "build.chamfer.num_orient": ["1", "0"],
    "seed": ["-1", "18446744073709551617"],
    "motion": ["bounded_velocity", "gaussian_von_mises"],
    "variant": ["mode_parent", "sample_marginal"],
}


@st.composite
def odd_configs(draw):
    """The valid clip (any container) under one to three odd config values."""
    keys = draw(st.lists(st.sampled_from(sorted(ODD_VALUES)), min_size=1, max_size=3, unique=True))
    overrides = [f"{k}={draw(st.sampled_from(ODD_VALUES[k]))}" for k in keys]
    return "odd_config", {"container": draw(st.sampled_from(["mp4", "avi", "png"])), "overrides": overrides}


CASES = st.one_of(mangled(), headers(), odd_sizes(), odd_configs())


def _flip(data: bytes, flips) -> bytes:
    b = bytearray(data)
    for pos, x in flips:
        if b:
            b[int(pos * len(b))] ^= x
    return bytes(b)


def _valid(base: dict, container: str, d: Path) -> tuple[Path, list[Path]]:
    """Write the valid clip; returns (the video path, the files one may mangle)."""
    if container == "png":
        folder = d / "frames"
        folder.mkdir()
        files = []
        for i, data in enumerate(base["png"]):
            (folder / f"{i:05d}.png").write_bytes(data)
            files.append(folder / f"{i:05d}.png")
        return folder, files
    p = d / f"clip.{container}"
    p.write_bytes(base[container])
    return p, [p]


def materialise(case, base: dict, d: Path) -> tuple[Path, list[str]]:
    """Write the case's input under ``d``; returns (video path, extra overrides)."""
    kind, a = case
    if kind == "mangled":
        video, files = _valid(base, a["container"], d)
        target = files[a["frame"] % len(files)]
        data = target.read_bytes()
        if a["op"] == "drop":
            target.unlink()
        elif a["op"] == "junk_frame":
            (target.parent / "00001a.png").write_bytes(a["junk"])  # sorts among the frames
        else:
            if "truncate" in a["op"]:
                data = data[: int(a["cut"] * len(data))]
            if "flip" in a["op"]:
                data = _flip(data, a["flips"])
            target.write_bytes(data)
        return video, []
    if kind == "header":
        data = MAGICS[a["magic"]](a["r"]) + a["garbage"]
        if a["in_folder"]:
            (d / "frames").mkdir()
            (d / "frames" / f"00000{a['ext']}").write_bytes(data)
            return d / "frames", []
        (d / f"input{a['ext']}").write_bytes(data)
        return d / f"input{a['ext']}", []
    if kind == "odd_size":
        h, w = a["size"]
        rng = np.random.default_rng(a["seed"])
        frames = [
            np.full((h, w, 3), rng.integers(0, 256, 3), np.uint8)
            if a["flat"]
            else rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
            for _ in range(a["frames"])
        ]
        if a["container"] != "png":
            p = d / f"odd.{a['container']}"
            # OpenCV's own MJPEG encoder corrupts the heap on some tiny frames (5x5, 8x2, 9x3; fine
            # from 16x16, the smallest synth.write_clip renders): mp4v in the avi below that
            mjpg = a["container"] == "avi" and min(h, w) >= 16
            fourcc = cv2.VideoWriter_fourcc(*("MJPG" if mjpg else "mp4v"))
            wr = cv2.VideoWriter(str(p), fourcc, 10, (w, h))
            if wr.isOpened():
                for f in frames:
                    wr.write(f)
                wr.release()
                if p.is_file() and p.stat().st_size > 0:
                    return p, []
            p.unlink(missing_ok=True)  # the encoder refuses this size: use PNG frames instead
        (d / "frames").mkdir()
        for i, f in enumerate(frames):
            assert cv2.imwrite(str(d / "frames" / f"{i:05d}.png"), f)
        return d / "frames", []
    if kind == "odd_config":
        video, _ = _valid(base, a["container"], d)
        return video, list(a["overrides"])
    raise AssertionError(kind)


# -- running one input ----------------------------------------------------------------------------------


def _no_constants(name):
    raise ValueError(f"non-finite number {name} in JSON")


def _alarm(signum, frame):
    raise Hang(f"input ran past {PER_INPUT_S} s")


def run_track(video: Path, out: Path, overrides: list[str], capfd) -> tuple[int, str]:
    """``torchpose track`` in-process; returns (exit status, stderr)."""
    capfd.readouterr()
    argv = sys.argv
    old = signal.signal(signal.SIGALRM, _alarm)
    faulthandler.dump_traceback_later(3 * PER_INPUT_S, exit=True)  # a hang in native code: kill with a trace
    signal.alarm(PER_INPUT_S)
    code = 0
    try:
        cli.main(
            [
                "track",
                f"video={video}",
                f"output_dir={out}",
                f"hydra.run.dir={out.parent / 'run'}",
                "hydra.output_subdir=null",
                *FAST,
                *overrides,
            ]
        )
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        signal.alarm(0)
        faulthandler.cancel_dump_traceback_later()
        signal.signal(signal.SIGALRM, old)
        sys.argv = argv
    return code, capfd.readouterr().err


def check_outcome(code: int, err: str, out: Path) -> str:
    """Assert the input ended cleanly; returns ``"ok"``, ``"error"`` or ``"not_found"``."""
    lines = [l for l in err.splitlines() if l.strip() and not l.startswith("torchpose: notice: ")]
    assert "Traceback" not in err, err
    if code == 0:
        assert not lines, f"exit 0 but stderr: {err!r}"
        text = (out / "poses.json").read_text(encoding="utf-8")
        json.loads(text, parse_constant=_no_constants)
        pf = read_poses(out / "poses.json")
        assert len(pf.track) >= 1
        tr = pf.track
        for x in (tr.rects.center, tr.rects.length, tr.rects.width, tr.rects.angle):
            sel = x[tr.present]
            assert bool(np.isfinite(sel.numpy()).all()), "non-finite pose values"
        if (out / "model_building.json").is_file():
            json.loads((out / "model_building.json").read_text(encoding="utf-8"), parse_constant=_no_constants)
        return "ok"
    assert code in (2, 3), (code, err)
    assert len(lines) == 1 and lines[0].startswith("torchpose: error:"), err
    return "error" if code == 2 else "not_found"


def test_fuzz_track(base, capfd, monkeypatch, tmp_path, request):
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")  # an unexpected exception propagates here, not exit status 1
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny inputs: threads only add overhead (restored below)
    try:
        _fuzz(base, capfd, tmp_path, verbose=LONG or request.config.getoption("capture") == "no")
    finally:
        torch.set_num_threads(threads)


def _fuzz(base, capfd, tmp_path, verbose: bool):
    stats: Counter = Counter()
    t0 = time.monotonic()

    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        database=None,
        derandomize=not LONG,
        print_blob=True,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example],
    )
    @given(case=CASES)
    @example(case=("odd_config", {"container": "mp4", "overrides": ["chunk_size=1000000000"]}))
    @example(
        case=(
            "odd_config",
            {"container": "png", "overrides": ["detect.thresholds.torso=inf", "motion=gaussian_von_mises"]},
        )
    )
    @example(
        case=(
            "mangled",
            {"container": "avi", "op": "flip", "cut": 1.0, "flips": [(0.6, 255), (0.7, 1)], "frame": 0, "junk": b""},
        )
    )
    @example(
        case=(
            "mangled",
            {
                "container": "png",
                "op": "junk_frame",
                "cut": 1.0,
                "flips": [(0.0, 1)],
                "frame": 0,
                "junk": b"\x89PNG\r\n\x1a\n",
            },
        )
    )
    @example(case=("odd_size", {"size": (3, 1000), "container": "avi", "frames": 2, "flat": False, "seed": 1}))
    @example(
        case=(
            "header",
            {"magic": "png", "r": [4095, 4095, 3, 1], "garbage": b"\0" * 64, "ext": ".png", "in_folder": True},
        )
    )
    def one(case):
        with tempfile.TemporaryDirectory(dir=tmp_path) as d:
            d = Path(d)
            (d / "in").mkdir()
            video, overrides = materialise(case, base, d / "in")
            t = time.monotonic()
            code, err = run_track(video, d / "out", overrides, capfd)
            outcome = check_outcome(code, err, d / "out")
            stats[(case[0], outcome)] += 1
            stats["tried"] += 1
            stats["max_s"] = max(stats["max_s"], time.monotonic() - t)
            if LONG and stats["tried"] % 100 == 0:
                with capfd.disabled():
                    print(f"\nfuzz: {stats['tried']} inputs tried ({time.monotonic() - t0:.0f} s)", flush=True)

    one()
    by = ", ".join(f"{k[0]}/{k[1]} {v}" for k, v in sorted((k, v) for k, v in stats.items() if isinstance(k, tuple)))
    if verbose:
        with capfd.disabled():
            print(
                f"\nfuzz: tried {stats['tried']} inputs in {time.monotonic() - t0:.0f} s "
                f"(slowest {stats['max_s']:.1f} s): {by}"
            )
    assert stats["tried"] >= min(EXAMPLES, 10)
    assert math.isfinite(stats["max_s"])
    # the explicit examples above include valid inputs: the whole path down to poses.json was exercised
    assert sum(v for k, v in stats.items() if isinstance(k, tuple) and k[1] == "ok") >= 1, stats


# -- inputs that reach the deep ends of the pipeline: each must end in one stderr line --------------------------

FOUND = [
    # frames smaller than the part templates: RuntimeError in conv.FilterBank (cli._check_frame_size)
    (("odd_size", {"size": (1, 1), "container": "png", "frames": 1, "flat": False, "seed": 0}), 2, "too small"),
    (("odd_size", {"size": (3, 1000), "container": "avi", "frames": 2, "flat": False, "seed": 1}), 2, "too small"),
    (("odd_size", {"size": (31, 9), "container": "mp4", "frames": 1, "flat": False, "seed": 425}), 2, "too small"),
    # NaN / infinite person heights: ValueError / OverflowError in templates.canvas_size, a NaN processing scale
    # (rejected by the config's range checks, torchpose/core/config.py)
    (("odd_config", {"container": "mp4", "overrides": ["body.person_height=nan"]}), 2, "body.person_height must be"),
    (("odd_config", {"container": "avi", "overrides": ["body.person_height=inf"]}), 2, "body.person_height must be"),
    (
        ("odd_config", {"container": "png", "overrides": ["processing.person_height=nan"]}),
        2,
        "processing.person_height must be",
    ),
    (
        (
            "odd_config",
            {"container": "png", "overrides": ["processing.person_height=60", "processing.input_person_height=nan"]},
        ),
        2,
        "processing.input_person_height must be",
    ),
    # a seed beyond 64 bits: ValueError in torch.Generator.manual_seed (the config's range check)
    (("odd_config", {"container": "mp4", "overrides": ["seed=18446744073709551617"]}), 2, "seed must be"),
    # native messages on stderr besides torchpose's line (io/video.native_stderr_to_log):
    # libpng "bad adaptive filter value": that frame is skipped with a notice, the others tracked
    (
        (
            "mangled",
            {
                "container": "png",
                "op": "flip",
                "cut": 0.0,
                "frame": 0,
                "junk": b"",
                "flips": [
                    (0.026702628471787285, 75),
                    (0.7609166490219167, 254),
                    (0.10010620233213331, 247),
                    (0.5085169045983609, 116),
                ],
            },
        ),
        0,
        "torchpose: notice: cannot read image",
    ),
    # libjpeg "Premature end of JPEG file"
    (
        (
            "header",
            {
                "magic": "jpeg",
                "r": [113, 10393, 81983762, 137661],
                "garbage": b"\xb4",
                "ext": ".jpg",
                "in_folder": True,
            },
        ),
        2,
        "cannot read image",
    ),
    # OpenCV "[ WARN:0@...] ... backend is generally available but can't be used to capture by name"
    (
        (
            "header",
            {
                "magic": "ebml_mkv",
                "r": [7162, 480340612, 3422112537, 348],
                "garbage": b"+",
                "ext": ".mkv",
                "in_folder": False,
            },
        ),
        2,
        "cannot decode video",
    ),
    # OpenCV/FFmpeg "[ERROR:0@...] ... Could not find decoder for codec_id=0"
    (
        (
            "mangled",
            {
                "container": "mp4",
                "op": "flip",
                "cut": 0.0,
                "frame": 0,
                "junk": b"",
                "flips": [(0.9729597180546002, 99), (0.771761364094416, 41), (0.9999999999999998, 231), (0.99999, 127)],
            },
        ),
        2,
        "cannot decode video",
    ),
]


@pytest.mark.parametrize("case,code,words", FOUND, ids=[f"{c[0]}-{i}" for i, (c, _, _) in enumerate(FOUND)])
def test_fuzz_findings(base, capfd, monkeypatch, tmp_path, case, code, words):
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    (tmp_path / "in").mkdir()
    video, overrides = materialise(case, base, tmp_path / "in")
    got, err = run_track(video, tmp_path / "out", overrides, capfd)
    assert check_outcome(got, err, tmp_path / "out") == {0: "ok", 2: "error", 3: "not_found"}[code]
    assert got == code and words in err, err
