"""Video input as a stream of chunks, and the overlay video writer.

A source is a video file (anything OpenCV decodes) or a folder of frames (jpg/png/bmp/tif/webp), sorted by
the number in the file name (``output_image-2.jpg`` before ``output_image-10.jpg``). Frames come out as RGB
``uint8`` tensors ``(T, 3, h, w)`` in chunks, optionally resized to a processing scale, so the whole video
is never held in memory.

Damaged inputs are tracked over what can be read, with one notice line on stderr (:func:`notice`) each: a
video that ends before the frame count its container states (a truncated download) yields the frames that
decode; an unreadable image in a frames folder is skipped, and the other frames keep their position in the
sorted folder as their index (so ``poses.json`` stays aligned with the folder). Nothing readable at all is
an :class:`~torchpose.core.errors.InputError`.
"""

from __future__ import annotations

import colorsys
import contextlib
import logging
import math
import os
import re
import sys
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor

from torchpose.core.body import PARTS, part_type
from torchpose.core.config import PipelineConfig
from torchpose.core.errors import InputError
from torchpose.core.types import Track

log = logging.getLogger(__name__)

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv", ".flv", ".ogv")


def notice(message: str) -> None:
    """Tell the user about a damaged input that is processed anyway: one ``torchpose: notice: ...`` line on
    stderr (Hydra's console log is stdout, so the notice stands out beside the one-line errors), and the log."""
    log.info("%s", message)
    print(f"torchpose: notice: {message}", file=sys.stderr, flush=True)


def natural_key(p: Path):
    return [int(s) if s.isdigit() else s.lower() for s in re.split(r"(\d+)", p.name)]


def list_frames(folder: str | os.PathLike) -> list[Path]:
    """Image files of ``folder`` sorted by the numbers in their names (natural order)."""
    folder = Path(folder)
    return sorted(
        (p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()), key=natural_key
    )


@dataclass
class Chunk:
    """Consecutive frames of a source: ``frames`` ``(T, 3, h, w)`` uint8 RGB, ``index`` ``(T,)`` int64."""

    frames: Tensor
    index: Tensor


def _to_rgb(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    if img.shape[2] == 1:
        return cv2.cvtColor(img[..., 0], cv2.COLOR_GRAY2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


@contextlib.contextmanager
def native_stderr_to_log(what: str) -> Iterator[None]:
    """Catch what native code writes to file descriptor 2 inside the block (libpng's ``libpng error: ...``,
    libjpeg's ``Premature end of JPEG file``, FFmpeg's and OpenCV's ``[ERROR:0@...]`` lines on corrupt files;
    tests/test_fuzz.py) and log it as one warning line instead: the caller reports the
    failure itself, and a command's stderr stays one line. Python's own ``sys.stderr`` is flushed first."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no fd 2 (closed / embedded): nothing to catch
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = " ".join(tmp.read().decode("utf-8", "replace").split())
            if text:
                log.warning("%s: %s", what, text)


def open_capture(path: str | os.PathLike) -> cv2.VideoCapture:
    """``cv2.VideoCapture`` through FFmpeg when OpenCV has it: OpenCV's fallback readers (its own MJPEG/AVI
    parser, image sequences) print raw, non-UTF-8 messages to stderr on files FFmpeg rejects. What FFmpeg
    and OpenCV print while opening goes to the log (:func:`native_stderr_to_log`)."""
    with native_stderr_to_log(f"opening {path}"):
        if cv2.videoio_registry.hasBackend(cv2.CAP_FFMPEG):
            return cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
        return cv2.VideoCapture(str(path))


def _read_frame(cap: cv2.VideoCapture, path) -> tuple[bool, np.ndarray | None]:
    with native_stderr_to_log(f"decoding {path}"):
        return cap.read()


class VideoSource:
    """An opened video file or frames folder.

    Attributes:
        path: the input path.
        width, height: frame size in pixels of the input.
        fps: frames per second (25 for a frames folder unless given).
        num_frames: number of frames (for video files, the container's count: may be approximate; iteration
            stops at the real end, and when that comes first ``num_frames`` becomes the number decoded, with a
            :func:`notice` unless it is short by at most 1 frame or 1 %). For a folder, the number of image
            files, readable or not: frame ``i`` is the ``i``-th file.
        stated_frames: the container's frame count of a video file (``num_frames`` before any pass).
        skipped: indices of the unreadable images of a frames folder found so far (skipped by
            :meth:`frames` and :meth:`read`, each with one :func:`notice`).

    Raises:
        InputError: the path is missing, the folder holds no images (or none readable), the file is empty,
            not a video, or its first frame cannot be decoded.

    Example:
        >>> src = VideoSource("clip.mp4")                             # doctest: +SKIP
        >>> for chunk in src.chunks(chunk_size=16, scale=0.5): ...   # doctest: +SKIP
    """

    def __init__(self, path: str | os.PathLike, fps: float | None = None):
        self.path = Path(path)
        if not self.path.exists():
            raise InputError(f"input not found: {self.path}")
        self._files: list[Path] | None = None
        self.skipped: set[int] = set()
        self._noticed: set[int] = set()
        self._truncated = False
        if self.path.is_dir():
            self._files = list_frames(self.path)
            for sub in ("frames", "images", "img"):  # dataset layouts: clip/frames/*.jpg beside clip/masks/
                if not self._files and (self.path / sub).is_dir():
                    self._files = list_frames(self.path / sub)
            if not self._files:
                raise InputError(f"no image files ({', '.join(IMAGE_EXTENSIONS)}) in folder {self.path}")
            first = None
            for i, p in enumerate(self._files):  # the frame size is the first readable image's
                try:
                    first = self._read_image(p)
                    break
                except InputError:
                    self.skipped.add(i)
            if first is None:
                raise InputError(
                    f"cannot read image {self._files[0]} (corrupt or not an image): no readable image in "
                    f"folder {self.path} ({len(self._files)} image files)"
                )
            self.height, self.width = first.shape[:2]
            self.fps = float(fps or 25.0)
            self.num_frames = len(self._files)
            self.stated_frames = self.num_frames
        else:
            if self.path.stat().st_size == 0:
                raise InputError(f"input file is empty: {self.path}")
            if self.path.suffix.lower() in IMAGE_EXTENSIONS:
                # a single image is a one-frame clip
                self._files = [self.path]
                first = self._read_image(self.path)
                self.height, self.width = first.shape[:2]
                self.fps = float(fps or 25.0)
                self.num_frames = self.stated_frames = 1
                return
            cap = open_capture(self.path)
            try:
                ok, frame = _read_frame(cap, self.path) if cap.isOpened() else (False, None)
                if not ok or frame is None or frame.size == 0:
                    raise InputError(f"cannot decode video {self.path} (not a video, or corrupt)")
                self.height, self.width = frame.shape[:2]
                f = cap.get(cv2.CAP_PROP_FPS)
                self.fps = float(fps or (f if f and math.isfinite(f) and 0 < f < 1000 else 25.0))
                n = cap.get(cv2.CAP_PROP_FRAME_COUNT)
                n = int(n) if n and math.isfinite(n) and n > 0 else 0
                self.num_frames = self.stated_frames = max(n, 1)
            finally:
                cap.release()

    @property
    def is_folder(self) -> bool:
        return self._files is not None

    def _read_image(self, p: Path) -> np.ndarray:
        with native_stderr_to_log(f"reading {p}"):
            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None or img.size == 0:
            raise InputError(f"cannot read image {p} (corrupt or not an image)")
        if img.dtype != np.uint8:
            img = (
                cv2.convertScaleAbs(img, alpha=255.0 / max(float(img.max()), 1.0))
                if img.dtype != np.uint16
                else (img >> 8).astype(np.uint8)
            )
        return _to_rgb(img)

    def _folder_frame(self, i: int) -> np.ndarray | None:
        """Frame ``i`` of a folder at the source's size, or ``None`` for an unreadable image (skipped, with
        one :func:`notice` per image and source)."""
        p = self._files[i]
        img = None
        if i not in self.skipped:
            try:
                img = self._read_image(p)
            except InputError:
                self.skipped.add(i)
        if img is None:
            if i not in self._noticed:
                self._noticed.add(i)
                notice(f"cannot read image {p} (corrupt or not an image): frame {i} skipped")
            return None
        if img.shape[:2] != (self.height, self.width):
            log.warning(
                "frame %s is %dx%d, resized to %dx%d", p.name, img.shape[1], img.shape[0], self.width, self.height
            )
            img = cv2.resize(img, (self.width, self.height), interpolation=cv2.INTER_AREA)
        return img

    def frames(self) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(index, rgb (H, W, 3) uint8)`` for every readable frame, in order (see the module notes
        for what is skipped)."""
        if self._files is not None:
            n = 0
            for i in range(len(self._files)):
                img = self._folder_frame(i)
                if img is not None:
                    n += 1
                    yield i, img
            if n == 0:
                raise InputError(f"cannot read any image of {self.path}")
            return
        cap = open_capture(self.path)
        try:
            i = 0
            while True:
                ok, frame = _read_frame(cap, self.path)
                if not ok or frame is None:
                    break
                if frame.shape[:2] != (self.height, self.width):
                    frame = cv2.resize(frame, (self.width, self.height), interpolation=cv2.INTER_AREA)
                yield i, _to_rgb(frame)
                i += 1
        finally:
            cap.release()
        if i == 0:
            raise InputError(f"cannot decode any frame of {self.path}")
        if i < self.stated_frames and not self._truncated:  # the real end came first: truncated or corrupt
            self._truncated = True
            self.num_frames = i
            msg = (
                f"video {self.path} states {self.stated_frames} frames but only {i} could be decoded "
                f"(truncated or corrupt): tracking those {i}"
            )
            if self.stated_frames - i > max(1, self.stated_frames // 100):
                notice(msg)
            else:  # within what a container's estimated count (duration x fps) can be off by: no notice
                log.info("%s", msg)

    def chunks(
        self,
        chunk_size: int = PipelineConfig.chunk_size,
        scale: float = 1.0,
        start: int = 0,
        stop: int | None = None,
        step: int = 1,
    ) -> Iterator[Chunk]:
        """Yield :class:`Chunk` s of at most ``chunk_size`` frames (frames ``start:stop:step``), resized by
        ``scale``."""
        if chunk_size < 1 or step < 1:
            raise ValueError("chunk_size and step must be >= 1")
        buf, idx = [], []
        for i, img in self.frames():
            if stop is not None and i >= stop:
                break
            if i < start or (i - start) % step:
                continue
            buf.append(resize(img, scale))
            idx.append(i)
            if len(buf) == chunk_size:
                yield _chunk(buf, idx)
                buf, idx = [], []
        if buf:
            yield _chunk(buf, idx)

    def read(self, indices: list[int], scale: float = 1.0) -> Chunk:
        """The frames with the given indices (one pass over the source; for a folder, direct access), sorted.

        Unreadable images of a folder, and indices past the real end of a video that turned out shorter than
        its container states, are left out (each with a :func:`notice`): ``Chunk.index`` says which came.

        Raises:
            InputError: an index outside the folder / past the stated end of the video, or none readable.
        """
        want = sorted(set(int(i) for i in indices))
        if not want:
            raise ValueError("no frame indices given")
        if self._files is not None:
            bad = [i for i in want if not 0 <= i < len(self._files)]
            if bad:
                raise InputError(f"frame index {bad[0]} out of range for {self.path} ({len(self._files)} frames)")
            imgs = {i: self._folder_frame(i) for i in want}
            got = {i: resize(img, scale) for i, img in imgs.items() if img is not None}
            if not got:
                raise InputError(f"cannot read any of the requested frames of {self.path}")
            return _chunk(list(got.values()), list(got))
        got: dict[int, np.ndarray] = {}
        for i, img in self.frames():
            if i in want:
                got[i] = resize(img, scale)
            if i >= want[-1]:
                break
        missing = [i for i in want if i not in got]
        beyond = [i for i in missing if not self._truncated or i >= self.stated_frames]
        if beyond or (missing and not got):
            raise InputError(f"frame {(beyond or missing)[0]} not found in {self.path}")
        return _chunk([got[i] for i in want if i in got], [i for i in want if i in got])


def resize(img: np.ndarray, scale: float) -> np.ndarray:
    """Resize an ``(H, W, 3)`` image by ``scale`` (area interpolation when shrinking)."""
    if scale == 1.0:
        return img
    h, w = img.shape[:2]
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)


def _chunk(buf: list[np.ndarray], idx: list[int]) -> Chunk:
    arr = np.ascontiguousarray(np.stack(buf).transpose(0, 3, 1, 2))
    return Chunk(torch.from_numpy(arr), torch.tensor(idx, dtype=torch.int64))


# -- overlay -----------------------------------------------------------------------------------------------

#: One colour (RGB) per part type.
PART_COLOURS: dict[str, tuple[int, int, int]] = {
    "torso": (230, 25, 75),
    "head": (255, 225, 25),
    "upper_arm": (60, 180, 75),
    "lower_arm": (70, 240, 240),
    "upper_leg": (0, 130, 200),
    "lower_leg": (245, 130, 48),
}


#: Per part type, ``(hue offset, saturation, value)`` of a person's colour family (:func:`person_colours`).
_FAMILY: dict[str, tuple[float, float, float]] = {
    "torso": (0.0, 0.95, 1.0),
    "head": (0.03, 0.35, 1.0),
    "upper_arm": (-0.03, 0.75, 0.8),
    "lower_arm": (0.05, 0.55, 1.0),
    "upper_leg": (-0.05, 0.95, 0.6),
    "lower_leg": (0.03, 0.65, 0.75),
}
#: Hue (0..1) of person ``k``'s colour family: golden-ratio steps from red, so neighbouring ids differ most.
_GOLDEN = 0.6180339887


def person_hue(k: int) -> float:
    """The base hue (``[0, 1)``) of person ``k``'s colour family in an overlay of several people."""
    return (int(k) * _GOLDEN) % 1.0


def person_colours(k: int) -> dict[str, tuple[int, int, int]]:
    """The colour family (RGB per part type) of person ``k`` in an overlay of several people.

    Every part type of a person is a shade of the person's hue (:func:`person_hue`, within 0.05 of it), the
    types told apart by saturation and brightness; an overlay of one person uses :data:`PART_COLOURS`."""
    h = person_hue(k)
    out = {}
    for t, (dh, sat, val) in _FAMILY.items():
        r, g, b = colorsys.hsv_to_rgb((h + dh) % 1.0, sat, val)
        out[t] = (round(255 * r), round(255 * g), round(255 * b))
    return out


def _outlined_text(img: np.ndarray, text: str, org: tuple[int, int], colour: tuple[int, int, int]) -> None:
    """``text`` at ``org`` in ``colour`` on a 1-px black outline (see :func:`draw_label`)."""
    x, y = org
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            if dx or dy:
                cv2.putText(img, text, (x + dx, y + dy), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.6, colour, 1, cv2.LINE_AA)


def draw_label(img: np.ndarray, text: str) -> np.ndarray:
    """Write ``text`` in the top-left corner (white on a black outline).

    The outline is the same 1-px text stamped at the 8 neighbouring offsets: OpenCV 5 advances thicker text
    further (thickness 3 ends about 8 px to the right of thickness 1 over 20 characters), so a thick black
    copy under the white one no longer lines up with it."""
    _outlined_text(img, text, (8, 22), (255, 255, 255))
    return img


def draw_pose(
    img: np.ndarray,
    track: Track,
    f: int,
    thickness: int = 2,
    colours: dict[str, tuple[int, int, int]] | None = None,
) -> np.ndarray:
    """Draw frame ``f`` of ``track`` (input-pixel coordinates) on ``img`` (RGB, modified in place), each part in
    ``colours[part type]`` (default :data:`PART_COLOURS`)."""
    colours = PART_COLOURS if colours is None else colours
    corners = track.rects.corners()[f].detach().cpu().numpy()
    present = track.present[f].cpu().numpy()
    for p, name in enumerate(PARTS):
        if not present[p] or not np.isfinite(corners[p]).all():
            continue
        pts = np.round(corners[p] * 16).astype(np.int32)  # 4 fractional bits
        cv2.polylines(img, [pts], True, colours[part_type(name)], thickness, cv2.LINE_AA, shift=4)
    return img


def draw_person(img: np.ndarray, track: Track, f: int, person_id: int, thickness: int = 2) -> np.ndarray:
    """Draw frame ``f`` of person ``person_id``'s ``track`` in its colour family (:func:`person_colours`) and
    its id (``#k``) beside the torso centre, when the torso is found (``img`` RGB, modified in place)."""
    colours = person_colours(person_id)
    draw_pose(img, track, f, thickness, colours)
    c = track.rects.center[f, 0].detach().cpu().numpy()
    if bool(track.present[f, 0]) and np.isfinite(c).all():
        w = float(track.rects.width[f, 0])
        org = (int(round(c[0] + 0.5 * w + 3)), int(round(c[1])))
        _outlined_text(img, f"#{int(person_id)}", org, colours["torso"])
    return img


class OverlayWriter:
    """Writes an overlay video (mp4v, fps rounded) atomically: the file appears only when closed cleanly.

    Raises:
        InputError: when OpenCV cannot open a writer for the path, or a frame has the wrong size.
    """

    def __init__(self, path: str | os.PathLike, fps: float, width: int, height: int):
        self.path = Path(path)
        self.size = (int(width), int(height))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.stem}.{os.getpid()}.part{self.path.suffix}")
        fps_r = max(1, int(round(fps or 25)))
        with native_stderr_to_log(f"opening a video writer for {self.path}"):
            self._writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps_r, self.size)
        if not self._writer.isOpened():
            self._writer = None
            self._tmp.unlink(missing_ok=True)
            raise InputError(f"cannot open a video writer (mp4v) for {self.path}")
        self.count = 0

    def write(self, rgb: np.ndarray) -> None:
        if rgb.shape[1::-1] != self.size:
            raise InputError(
                f"overlay frame is {rgb.shape[1]}x{rgb.shape[0]}, writer expects {self.size[0]}x{self.size[1]}"
            )
        self._writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        self.count += 1

    def close(self, ok: bool = True) -> None:
        """Finish the file; with ``ok=False`` (or no frame written) remove it instead."""
        if self._writer is None:
            return
        self._writer.release()
        self._writer = None
        if ok and self.count > 0 and self._tmp.exists() and self._tmp.stat().st_size > 0:
            os.replace(self._tmp, self.path)
        else:
            self._tmp.unlink(missing_ok=True)
            if ok:
                raise InputError(f"overlay video {self.path} came out empty")

    def __enter__(self) -> "OverlayWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(ok=exc_type is None)


def write_overlay(
    source: VideoSource,
    track: Track,
    path: str | os.PathLike,
    people: Sequence[tuple[int, Track]] | None = None,
) -> Path:
    """Draw ``track`` (input-pixel coordinates, one entry per frame index) over ``source`` into ``path``.

    With ``people`` (``(id, Track)`` of every tracked person, as :attr:`torchpose.io.poses.PosesFile.people`,
    each Track with its own frame indices) of more than one person, each person is drawn in its colour family
    with its id (:func:`draw_person`) and ``track`` is not drawn apart; otherwise ``track`` is drawn in
    :data:`PART_COLOURS`."""
    many = people is not None and len(people) > 1
    drawn = list(people) if many else [(0, track)]
    rows = [{int(i): r for r, i in enumerate(t.index.tolist())} for _, t in drawn]
    thickness = max(1, round(source.height / 240))
    with OverlayWriter(path, source.fps, source.width, source.height) as w:
        for i, img in source.frames():
            img = img.copy()
            for (k, t), r in zip(drawn, rows):
                if i not in r:
                    continue
                if many:
                    draw_person(img, t, r[i], k, thickness=thickness)
                else:
                    draw_pose(img, t, r[i], thickness=thickness)
            draw_label(img, f"frame {i}")
            w.write(img)
    return Path(path)


def to_float(frames_u8: Tensor, device) -> Tensor:
    return frames_u8.to(device=device, dtype=torch.float32).div_(255.0)
