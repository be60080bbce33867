"""Batch runs: ``torchpose track video=FOLDER output_dir=DIR`` on a folder of videos.

A folder whose own entries are images (or that has a ``frames``/``images``/``img`` sub-folder of images) is
one clip, as :class:`~torchpose.io.video.VideoSource` reads it. A folder whose entries are video files
and/or sub-folders of frames is a *batch*: every input is tracked into its own folder ::

    DIR/<name>-<hash>/   poses.json, overlay.mp4, model_building.json, appearance.pt, done.json   (tracked)
    DIR/<name>-<hash>/   error.txt                                                             (failed)

``<name>`` is the video's stem (the folder's name for a clip folder; the full file name where two inputs
share a stem) and ``<hash>`` the first 8 hex digits of the SHA-256 of the resolved config without
``video``, ``output_dir`` and ``batch`` (:func:`config_hash`): a run with other settings writes beside the
old one instead of over it. ``done.json`` is written last, atomically; it records the config hash and the
input's size and modification time, and a re-run skips an input only when all three still match and the
files it lists exist. One failing input (a :class:`~torchpose.core.errors.TorchposeError` or an OpenCV decoding
error) is reported and written to its ``error.txt``; the others go on.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import logging
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2

from torchpose.core.config import BatchConfig
from torchpose.core.errors import TorchposeError
from torchpose.io.atomic import write_text
from torchpose.io.video import VIDEO_EXTENSIONS, list_frames, natural_key

log = logging.getLogger(__name__)

#: Config keys that do not change an input's result and are left out of :func:`config_hash`.
HASH_EXCLUDE = ("video", "output_dir", "batch", "truth")
#: Files a finished input's folder holds besides done.json (as :meth:`torchpose.tracker.Tracker.write` names them).
OUTPUT_FILES = ("poses.json", "overlay.mp4", "model_building.json", "appearance.pt")
DONE, ERROR = "done.json", "error.txt"
#: Sub-folders :class:`~torchpose.io.video.VideoSource` reads a clip's frames from (dataset layouts).
FRAME_SUBDIRS = ("frames", "images", "img")


def clip_frames(folder: str | os.PathLike) -> list[Path]:
    """The image files :class:`~torchpose.io.video.VideoSource` would read from ``folder`` (``[]``: not a clip)."""
    folder = Path(folder)
    files = list_frames(folder)
    for sub in FRAME_SUBDIRS:
        if not files and (folder / sub).is_dir():
            files = list_frames(folder / sub)
    return files


def list_batch(folder: str | os.PathLike, exclude: Sequence[str | os.PathLike] = ()) -> list[Path]:
    """The inputs of a batch folder: its video files and clip sub-folders, in natural name order.

    Returns ``[]`` when ``folder`` is not a batch: not a folder, a clip folder (images of its own or in a
    ``frames``/``images``/``img`` sub-folder), or a folder with no video and no clip in it. Hidden entries
    (``.name``, e.g. partly written files), other files and sub-folders without images are ignored, and so
    are the folders in ``exclude`` (the output folder when it lies inside the batch folder).
    """
    folder = Path(folder)
    if not folder.is_dir() or clip_frames(folder):
        return []
    skip = {Path(p).resolve() for p in exclude}
    out = []
    for p in sorted(folder.iterdir(), key=natural_key):
        if p.name.startswith(".") or p.resolve() in skip:
            continue
        if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS:
            out.append(p)
        elif p.is_dir() and clip_frames(p):
            out.append(p)
    return out


def output_names(inputs: Sequence[Path]) -> dict[Path, str]:
    """``{input: name}`` of each input's output folder: the stem, or the full name where stems collide
    (``a.mp4`` and ``a.avi``); a name still taken gets ``_2``, ``_3``, ... (in input order)."""
    stem = lambda p: p.name if p.is_dir() else p.stem
    counts: dict[str, int] = {}
    for p in inputs:
        counts[stem(p)] = counts.get(stem(p), 0) + 1
    names, used = {}, set()
    for p in inputs:
        base = stem(p) if counts[stem(p)] == 1 else p.name
        name, k = base, 1
        while name in used:
            k += 1
            name = f"{base}_{k}"
        names[p] = name
        used.add(name)
    return names


def config_dict(cfg: Any) -> dict:
    """The resolved config as plain data, without :data:`HASH_EXCLUDE` (interpolations resolved)."""
    from omegaconf import DictConfig, OmegaConf

    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):  # a typed config (torchpose.core.config)
        cfg = OmegaConf.structured(cfg)
    if isinstance(cfg, DictConfig):
        raw = OmegaConf.to_container(cfg, resolve=False, throw_on_missing=False)
        for k in HASH_EXCLUDE:  # output_dir may interpolate ${hydra:...}: never resolve what is dropped
            raw.pop(k, None)
        d = OmegaConf.to_container(OmegaConf.create(raw), resolve=True, throw_on_missing=False)
    else:
        d = copy.deepcopy(dict(cfg))
    for k in HASH_EXCLUDE:
        d.pop(k, None)
    return d


def config_hash(cfg: Any) -> str:
    """8 hex digits of the SHA-256 of :func:`config_dict` (keys sorted), e.g. ``"3fa2c0d1"``."""
    text = json.dumps(config_dict(cfg), sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:8]


def input_signature(path: str | os.PathLike) -> dict:
    """What a resume compares: ``{"path", "size", "mtime_ns"}`` of a video file; of a clip folder the total
    size and the newest modification time of its frames, and their number."""
    path = Path(path).resolve()
    if path.is_dir():
        files = clip_frames(path)
        stats = [f.stat() for f in files]
        return {
            "path": str(path),
            "size": sum(s.st_size for s in stats),
            "mtime_ns": max((s.st_mtime_ns for s in stats), default=0),
            "frames": len(files),
        }
    st = path.stat()
    return {"path": str(path), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def is_done(out: str | os.PathLike, chash: str, signature: Mapping) -> bool:
    """Whether ``out/done.json`` records this config hash and input signature and its files all exist."""
    try:
        doc = json.loads((Path(out) / DONE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    if not isinstance(doc, dict) or doc.get("config_hash") != chash or doc.get("input") != dict(signature):
        return False
    files = doc.get("files")
    return isinstance(files, list) and all(isinstance(f, str) and (Path(out) / f).is_file() for f in files)


def one_line(e: BaseException) -> str:
    """The message of ``e`` on one line (OpenCV's errors span several)."""
    msg = " ".join(str(e).split())
    if isinstance(e, cv2.error):
        msg = f"decoding error: {msg}"
    return msg or e.__class__.__name__


def job_config(cfg: Any, video: Path, out: Path) -> Any:
    """A copy of ``cfg`` with ``video`` and ``output_dir`` set to one input's."""
    from omegaconf import DictConfig, open_dict

    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return dataclasses.replace(cfg, video=str(video), output_dir=str(out))
    c = copy.deepcopy(cfg)
    if isinstance(c, DictConfig):
        with open_dict(c):
            c.video, c.output_dir = str(video), str(out)
    else:
        c["video"], c["output_dir"] = str(video), str(out)
    return c


@dataclass
class BatchResult:
    """Inputs tracked, skipped (already done) and failed (``(input, one-line message)``)."""

    tracked: list[Path] = field(default_factory=list)
    skipped: list[Path] = field(default_factory=list)
    failed: list[tuple[Path, str]] = field(default_factory=list)
    folders: dict[Path, Path] = field(default_factory=dict)

    def summary(self) -> str:
        return f"tracked {len(self.tracked)}, skipped {len(self.skipped)}, failed {len(self.failed)}"


#: ``track_one(cfg, output_dir) -> {name: path}``: tracks ``cfg.video`` and returns the files it wrote.
TrackOne = Callable[[Any, Path], Mapping[str, Path]]


def run_batch(
    cfg: Any,
    inputs: Sequence[str | os.PathLike],
    output_dir: str | os.PathLike,
    track_one: TrackOne,
    resume: bool = BatchConfig.resume,
    report: Callable[[str], None] | None = None,
) -> BatchResult:
    """Track every input into ``output_dir/<name>-<config hash>/``, skipping finished ones (``resume``).

    ``track_one`` gets a copy of ``cfg`` whose ``video`` and ``output_dir`` are the input's. A
    :class:`~torchpose.core.errors.TorchposeError` or ``cv2.error`` of one input removes its partial outputs,
    writes ``error.txt`` and calls ``report`` (default: ``torchpose: error: <input>: <message>`` on
    stderr); any other exception propagates. ``done.json`` is written last, atomically.
    """
    report = report or (lambda line: print(line, file=sys.stderr, flush=True))
    chash = config_hash(cfg)
    inputs = [Path(p) for p in inputs]
    names = output_names(inputs)
    res = BatchResult()
    for i, video in enumerate(inputs):
        out = Path(output_dir) / f"{names[video]}-{chash}"
        res.folders[video] = out
        try:
            sig = input_signature(video)
        except OSError as e:  # gone (or unreadable) since the folder was listed
            _fail(res, video, out, f"cannot read input ({e.__class__.__name__}: {e.strerror or e})", report)
            continue
        if resume and is_done(out, chash, sig):
            log.info("[%d/%d] %s: done already in %s, skipped", i + 1, len(inputs), video, out)
            res.skipped.append(video)
            continue
        log.info("[%d/%d] %s -> %s", i + 1, len(inputs), video, out)
        for name in (DONE, ERROR):
            (out / name).unlink(missing_ok=True)
        try:
            files = track_one(job_config(cfg, video, out), out)
        except (TorchposeError, cv2.error) as e:
            _fail(res, video, out, one_line(e), report)
            continue
        rel = sorted(os.path.relpath(Path(p), out) for p in files.values())
        doc = {"config_hash": chash, "input": sig, "files": rel}
        write_text(out / DONE, json.dumps(doc, indent=1) + "\n")
        res.tracked.append(video)
    return res


def _fail(res: BatchResult, video: Path, out: Path, msg: str, report: Callable[[str], None]) -> None:
    """Record a failed input: remove its partial outputs, write ``error.txt``, report one line."""
    for name in OUTPUT_FILES:
        (out / name).unlink(missing_ok=True)
    write_text(out / ERROR, f"{video}: {msg}\n")
    report(f"torchpose: error: {video}: {msg}")
    log.error("%s: %s", video, msg)
    res.failed.append((video, msg))


__all__ = [
    "list_batch",
    "clip_frames",
    "config_hash",
    "config_dict",
    "input_signature",
    "is_done",
    "run_batch",
    "BatchResult",
    "output_names",
]
