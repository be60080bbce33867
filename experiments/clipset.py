"""The clips of the tuning and learning studies, each loaded once: model building from the cache, a few short
runs of consecutive frames decoded once at the processing scale, and detection plus scoring on those frames.

    from clipset import CLIPS, load_clip, detect_clip, score
    clip = load_clip("sports2d_walk_wall.mp4", tmpdir)          # build (cached), frames, reference
    track = detect_clip(clip, cfg)                              # Track (input px) of clip.frame_index
    score(clip, track)["overall"]                               # side-agnostic strict PCP on those frames

**Frames.** A trial scores each clip on ``runs`` runs of ``frames // runs`` consecutive frames (default 4 x 8 =
32), spread evenly over the span where the reference sees the person (all of it when shorter). Consecutive
frames keep the temporal variants' motion prior at the clip's frame rate (evenly spaced single frames would
turn a walk into jumps of a dozen frames); each run starts a new sequence (its first frame is detected by the
single-frame structure, as the first frame of a clip is). Detection is the tracker's stage 2 as
:meth:`torchpose.tracker.Tracker.track` runs it (same detector, foreground fusion, generator seed, chunks),
restricted to these frames; stage 1 is not re-run (:mod:`cache`).
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cache import DATA, cached_build, clip_input, compose  # noqa: E402,F401 (compose: for tune.py, learn.py)

#: The synthetic clips of experiments/temporal.py, the synthetic walk, then every clip of ../shared/data/clips.
SYNTHETIC = ["synthetic:fast:torso_arms:0", "synthetic:fast:torso_arms:1", "synthetic:fast:puppet:0",
             "synthetic:fast:puppet:1", "synthetic:walk"]
TYPES = ("torso", "head", "upper_arm", "lower_arm", "upper_leg", "lower_leg", "overall")


def all_clips() -> list[str]:
    real = sorted(p.name for p in (DATA / "clips").iterdir()) if (DATA / "clips").exists() else []
    return SYNTHETIC + real


@dataclass
class Clip:
    """One clip, ready for detection.

    Attributes:
        name: clip name (``synthetic:...`` or a file / folder of ../shared/data/clips).
        path: the video file or frames folder.
        ref: the full reference (input pixels).
        person_height: the synthetic clip's known person height (input px), else ``None``.
        build: the model-building result (``None`` when stage 1 failed: see ``error``).
        error: stage 1's error message, else ``None``.
        frames: uint8 ``(T, 3, h, w)`` the chosen frames at the processing scale.
        frame_index: int64 ``(T,)`` their indices in the clip.
        runs: ``[(start, stop)]`` row ranges of ``frames`` holding consecutive frames.
        foreground: ``(T, h, w)`` foreground probability (still camera), else ``None``.
        size: ``(width, height, fps)`` of the input.
    """

    name: str
    path: Path
    ref: Any
    person_height: float | None
    build: Any = None
    error: str | None = None
    frames: Any = None
    frame_index: Any = None
    runs: list = dataclasses.field(default_factory=list)
    foreground: Any = None
    size: tuple = (0, 0, 0.0)


def choose_frames(ref, num_frames: int, frames: int = 32, runs: int = 4) -> list[list[int]]:
    """Runs of consecutive frame indices: ``runs`` runs of ``frames // runs`` frames spread evenly over the span
    from the first to the last frame where the reference sees any part (the whole span when it is shorter
    than ``frames``); overlapping runs are merged. Pure function of the reference's ``index``/``visible``."""
    seen = [int(i) for i, v in zip(ref.index.tolist(), ref.visible.any(1).tolist()) if v and 0 <= int(i) < num_frames]
    if not seen:
        return []
    lo, hi = min(seen), max(seen)
    if hi - lo + 1 <= frames:
        return [list(range(lo, hi + 1))]
    L = max(1, frames // max(1, runs))
    starts = [round(lo + k * (hi - L + 1 - lo) / max(1, runs - 1)) for k in range(runs)] if runs > 1 else [lo]
    idx = sorted({s + j for s in starts for j in range(L)})
    out, cur = [], [idx[0]]
    for i in idx[1:]:
        if i == cur[-1] + 1:
            cur.append(i)
        else:
            out.append(cur)
            cur = [i]
    out.append(cur)
    return out


def load_clip(name: str, tmp: Path, frames: int = 32, runs: int = 4, cfg=None) -> Clip:
    """Reference, model building (cached) and the chosen frames of one clip (``cfg``: default ``track``)."""
    import torch

    from torchpose.core.errors import TorchposeError
    from torchpose.model.foreground import foreground_weight
    from torchpose.io.video import to_float
    from torchpose.io.video import VideoSource

    path, ref, ph = clip_input(name, Path(tmp))
    cfg = cfg if cfg is not None else compose()
    cfg.processing.input_person_height = ph
    clip = Clip(name, Path(path), ref, ph)
    try:
        clip.build = cached_build(path, cfg, name)
    except TorchposeError as e:
        clip.error = str(e)
        return clip
    src = VideoSource(path)
    clip.size = (src.width, src.height, src.fps)
    chosen = choose_frames(ref, src.num_frames, frames, runs)
    flat = [i for r in chosen for i in r]
    if not flat:
        clip.error = "the reference sees no one"
        return clip
    chunk = src.read(flat, clip.build.scale)
    order = {int(i): k for k, i in enumerate(chunk.index.tolist())}
    rows = torch.tensor([order[i] for i in flat])
    clip.frames, clip.frame_index = chunk.frames[rows], chunk.index[rows].to(torch.int64)
    clip.runs, pos = [], 0
    for r in chosen:
        clip.runs.append((pos, pos + len(r)))
        pos += len(r)
    bg = clip.build.background
    if bg is not None and not bg.camera_moving:
        clip.foreground = torch.cat([foreground_weight(to_float(clip.frames[a:b], "cpu"), bg) for a, b in clip.runs])
    return clip


_FILTERS: dict = {}


def reuse_filters() -> None:
    """Build each clip's part filters (and their FFT spectra) once per process instead of once per detector:
    :class:`torchpose.stage2.filters.PartFilters` is a deterministic function of its arguments (the body's sizes, the
    image size and the filter settings, none of which the studies vary), and building it is about a third of
    a 32-frame trial. Replaces ``torchpose.stage2.detect.PartFilters`` in this process by a memoised constructor."""
    import torchpose.stage2.detect as d

    if getattr(d.PartFilters, "_memoised", False):
        return
    orig = d.PartFilters

    def make(body, image_size, **kw):
        key = (tuple(body.length.tolist()), tuple(body.width.tolist()), tuple(int(v) for v in image_size),
               tuple(sorted((k, repr(v)) for k, v in kw.items())))
        if key not in _FILTERS:
            _FILTERS[key] = orig(body, image_size, **kw)
        return _FILTERS[key]

    make._memoised = True
    d.PartFilters = make


def make_detector(clip: Clip, cfg, detector_cls=None, **kw):
    """The stage-2 detector of ``clip`` under the ``track`` config ``cfg`` (``detector_cls``: a
    :class:`~torchpose.stage2.detect.Detector` subclass, e.g. with learned potentials; ``kw`` its extra arguments)."""
    from torchpose.stage2.detect import Detector

    from torchpose.tracker import resolve_device

    cls = detector_cls or Detector
    b = clip.build
    return cls(b.body, b.appearance, tuple(clip.frames.shape[-2:]), cfg.detect, resolve_device(cfg.get("device")),
               motion=cfg.get("motion"),
               variant=str((cfg.get("variant") or {}).get("name", "single_frame")), **kw)


def detect_clip(clip: Clip, cfg, detector=None):
    """Stage 2 on the chosen frames: a :class:`~torchpose.core.types.Track` in input pixels (index = frame index)."""
    import torch

    from torchpose.io.video import to_float
    from torchpose.core.types import Track

    det = detector if detector is not None else make_detector(clip, cfg)
    dev = det.device
    gen = torch.Generator(device=dev).manual_seed(int(cfg.get("seed", 0)) + 1)
    cs = int(cfg.get("chunk_size", 16))
    parts = []
    for a, b in clip.runs:
        state = None
        for t0 in range(a, b, cs):
            t1 = min(b, t0 + cs)
            fg = None if clip.foreground is None else clip.foreground[t0:t1].to(dev)
            d = det(to_float(clip.frames[t0:t1], dev), fg, gen, state=state)
            state = d.state
            t = d.track
            parts.append(Track(t.rects, t.score, t.present, clip.frame_index[t0:t1]))
    return Track.cat(parts).to(device="cpu").scale(1.0 / clip.build.scale)


def sub_reference(ref, frame_index):
    """The reference restricted to the frames ``frame_index``."""
    import torch

    keep = torch.isin(ref.index, frame_index.to(ref.index))
    names = tuple(n for n, k in zip(ref.frames, keep.tolist()) if k) if ref.frames else ()
    return dataclasses.replace(ref, ends=ref.ends[keep], visible=ref.visible[keep], index=ref.index[keep], frames=names)


def score(clip: Clip, track) -> dict[str, float | None]:
    """Side-agnostic strict PCP per part type and ``overall`` on the chosen frames (``None``: nothing counted)."""
    from torchpose.eval.metrics import evaluate

    m = evaluate(track, sub_reference(clip.ref, clip.frame_index))
    return {t: (None if m["strict"].get(t) is None else round(float(m["strict"][t]), 4)) for t in TYPES}
