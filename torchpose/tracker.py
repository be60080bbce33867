"""The tracker: stage 1 (model building) then stage 2 (detection) over a streamed video.

Data flow::

    VideoSource --chunks (T,3,h,w) uint8 at the processing scale--> stage functions --> Track (processing px)
        --scale back--> Track (input px) --> poses.json, overlay.mp4
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import os
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import torch
from torch import Tensor
from tqdm.auto import tqdm

from torchpose.core.body import PARTS
from torchpose.core.config import PipelineConfig, ProcessingConfig, TrackConfig, compose, typed
from torchpose.core.errors import ConfigError
from torchpose.core.types import Track
from torchpose.io.poses import PosesFile, write_poses
from torchpose.io.video import Chunk, VideoSource, to_float, write_overlay
from torchpose.model.foreground import foreground_weight
from torchpose.model.partnet import cached_partnet
from torchpose.runtime import retain_freed_memory
from torchpose.stage1.background import local_weight
from torchpose.stage1.build import BuildResult, build_model
from torchpose.stage1.people import Person
from torchpose.stage2.detect import Detection, Detector
from torchpose.temporal.people import detect_people
from torchpose.temporal.sequential import SequentialDetector, make_detector
from torchpose.temporal.video import VideoDetector

log = logging.getLogger(__name__)


def resolve_device(name: str | None) -> torch.device:
    """``auto`` -> cuda when available else cpu; ``cpu``/``cuda``/``cuda:N`` as given."""
    name = (name or "auto").lower()
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device={name} requested but CUDA is not available")
    if not (name == "cpu" or name.startswith("cuda")):
        raise ConfigError(f"device must be auto, cpu or cuda, got {name!r}")
    return torch.device(name)


def processing_scale(source: VideoSource, p: ProcessingConfig) -> float:
    """Factor from input pixels to processing pixels, so the person is ~``processing.person_height`` tall
    (``p``: the ``processing`` config)."""
    target = p.person_height
    if target is None:
        scale = 1.0
    else:
        person = p.input_person_height or source.height * float(p.person_fraction)
        scale = float(target) / float(person)
    max_side = p.max_side
    if max_side and max(source.width, source.height) * scale > max_side:
        new = float(max_side) / max(source.width, source.height)
        log.info(
            "frames of %dx%d downscaled to a %d px side (scale %.3f instead of %.3f)",
            source.width,
            source.height,
            max_side,
            new,
            scale,
        )
        scale = new
    return min(scale, 4.0)


def check_frame_size(cfg: PipelineConfig, video: str | os.PathLike) -> None:
    """Frames smaller than half the person at the processing scale (a 1x1 or 3x1000 video) end in one
    :class:`~torchpose.core.errors.InputError` instead of a crash of the FFT filter banks (conv.fft_size gives a
    padded size below the kernel's when the image is less than about half the template)."""
    from torchpose.core.errors import InputError

    source = VideoSource(video)
    s = processing_scale(source, cfg.processing)
    h, w = max(1, round(source.height * s)), max(1, round(source.width * s))
    factors = max(float(f) for f in cfg.build.scale_factors) * max(float(f) for f in cfg.detect.scale_factors)
    person = float(cfg.body.person_height) * factors
    if min(h, w) < max(8.0, 0.5 * person):
        raise InputError(
            f"frames of {source.width}x{source.height} px ({w}x{h} at the processing scale) are too "
            f"small for a person {person:.0f} px tall (at least half of it, and 8 px, on each side): "
            f"{source.path}; set body.person_height / processing.input_person_height to the "
            "person's real height"
        )


@dataclass
class TrackResult:
    """What :meth:`Tracker.track` returns.

    Attributes:
        track: the poses of every frame in input-pixel coordinates.
        source: the opened input.
        scale: input -> processing scale factor.
        stages: per-stage outputs for experiments (e.g. ``"build"``: the model-building result).
        people: every tracked person ``(id, Track)`` in input pixels when more than one is tracked (``track`` is
            the primary's: the longest track, that is the most frames with a torso); else empty.
    """

    track: Track
    source: VideoSource
    scale: float
    stages: dict[str, Any] = field(default_factory=dict)
    people: list[tuple[int, Track]] = field(default_factory=list)

    def poses_file(self) -> PosesFile:
        s = self.source
        return PosesFile(self.track, str(s.path), s.width, s.height, s.fps, people=tuple(self.people))


class Tracker:
    """Tracks the people of a video (``people``): ``Tracker().track("clip.mp4")``.

    Args:
        cfg: the tracker's config: a :class:`~torchpose.core.config.PipelineConfig` (or a command's config, such
            as a composed Hydra ``track`` config, or a mapping of some of its keys); missing keys take the
            defaults of :mod:`torchpose.core.config`, the same as the command line's. ``None`` = every default.
        overrides: Hydra overrides applied on top (``["variant=single_frame", "detect.k=0.3"]``), composed from
            the package's ``conf/`` exactly as the command line does; only with ``cfg=None``.

    Raises:
        ConfigError: one line for an unknown key or a value out of range.
    """

    def __init__(self, cfg: Any = None, overrides: Sequence[str] = ()):
        if overrides:
            if cfg is not None:
                raise ValueError("Tracker: give cfg or overrides, not both")
            cfg = compose("track", ["video=none", *overrides])
        self.cfg: PipelineConfig = typed(cfg, PipelineConfig)
        self.device = resolve_device(self.cfg.device)
        if self.cfg.retain_freed_memory:  # process-wide (torchpose/runtime.py)
            retain_freed_memory()
        if self.cfg.detect.part_maps != "colour":  # a missing or corrupt weights file fails before any work
            cached_partnet(self.cfg.detect.learned.weights, self.device)

    def open(self, video: str | os.PathLike) -> tuple[VideoSource, float]:
        source = VideoSource(video)
        scale = processing_scale(source, self.cfg.processing)
        log.info(
            "input %s: %dx%d, %d frames, %.2f fps; processing scale %.3f on %s",
            source.path,
            source.width,
            source.height,
            source.num_frames,
            source.fps,
            scale,
            self.device,
        )
        return source, scale

    def build(self, video: str | os.PathLike) -> tuple[VideoSource, BuildResult]:
        """Stage 1 alone: the best stylised pose and the appearance model."""
        source, scale = self.open(video)
        with torch.inference_mode():  # see plain_tensors
            res = build_model(source, self.cfg, scale, self.device)
        return source, plain_tensors(res)

    def detector(
        self, build: BuildResult, image_size: tuple[int, int], person: Person | None = None
    ) -> Detector | SequentialDetector | VideoDetector:
        """Stage 2 for a model-building result and a frame size: the single-frame
        :class:`~torchpose.stage2.detect.Detector`, a :class:`~torchpose.temporal.sequential.SequentialDetector`
        for the two-frame variants or a :class:`~torchpose.temporal.video.VideoDetector` for ``variant=video``
        (``variant``, ``motion``); with the body and appearance of ``person`` (one of ``build.people``) when given,
        else of the chosen detection."""
        c = self.cfg
        body, appearance = (build.body, build.appearance) if person is None else (person.body, person.appearance)
        return make_detector(body, appearance, image_size, c.detect, self.device, c.motion, c.variant)

    def track(
        self,
        video: str | os.PathLike,
        keep_samples: bool = False,
        keep_potentials: bool = False,
        build: BuildResult | None = None,
        frames: tuple[int, int] | None = None,
    ) -> TrackResult:
        """Model building, then detection (colour part filters, single-arm single-leg tree, samples, modes) on
        every frame of ``video``.

        Args:
            keep_samples: keep every chunk's :class:`~torchpose.stage2.detect.Detection` (samples, candidates, unary,
                root posterior; on the CPU) in ``result.stages["detect"]`` (the first person's, ``build.people[0]``).
            keep_potentials: also keep the ``(T, 6, O, H, W)`` potentials (large: ~3.5 MB per frame at 240x320).
            build: a model-building result of this video to reuse (e.g. to compare detection settings).
            frames: ``(start, stop)``: detect in frames ``start`` to ``stop - 1`` only (one run of the temporal
                chain; the track has those frames' rows), e.g. to score settings on parts of a long video.
        """
        if frames is not None and not 0 <= int(frames[0]) < int(frames[1]):
            raise ValueError(f"Tracker.track: frames must be (start, stop) with 0 <= start < stop, got {frames}")
        if build is None:
            source, build = self.build(video)
        else:
            source = VideoSource(video)
        with torch.inference_mode():  # see plain_tensors
            res = self._track(source, build, keep_samples, keep_potentials, frames)
        return plain_tensors(res)

    def _track(
        self,
        source: VideoSource,
        build: BuildResult,
        keep_samples: bool,
        keep_potentials: bool,
        frames: tuple[int, int] | None = None,
    ) -> TrackResult:
        scale = build.scale
        gen = torch.Generator(device=self.device).manual_seed(self.cfg.seed + 1)
        people = build.people or [None]
        parts: list[list[Track]] = [[] for _ in people]
        kept: list = []
        bg = build.background
        g = build.local_foreground  # a moving camera: the foreground of local_weight
        d = self.cfg.detect
        if d.fuse_foreground == "off" or not d.fuse_moving_foreground:
            g = None
        offsets = [int(o) for o in g.local_offsets] if g is not None else [0]
        start, stop = (0, None) if frames is None else (int(frames[0]), int(frames[1]))
        chunks = source.chunks(self.cfg.chunk_size, scale, start, stop)
        windows = windowed(chunks, max(0, -min(offsets)), max(0, max(offsets)))
        cache: dict = {}
        detectors: list = []
        indices: list[Tensor] = []

        def inputs() -> Iterator[tuple[Tensor, Tensor | None]]:
            """Each chunk's frames and foreground, the detectors made at the first (they need its size)."""
            for chunk, window in windows:
                frames = to_float(chunk.frames, self.device)
                if not detectors:
                    detectors.extend(self.detector(build, tuple(frames.shape[-2:]), person) for person in people)
                fg = foreground_weight(frames, bg)
                if g is not None:
                    for k in [k for k in cache if k not in window]:
                        del cache[k]
                    fg = local_weight(
                        chunk.frames,
                        chunk.index.tolist(),
                        lambda ids: {i: window[i] for i in ids if i in window},
                        source.num_frames,
                        g,
                        self.device,
                        cache,
                    )
                indices.append(chunk.index)
                bar.update(len(chunk.index))
                yield frames, fg

        total = source.num_frames if frames is None else max(0, min(source.num_frames, stop) - start)
        with tqdm(total=total, desc="frames", unit="frame", disable=None, leave=False) as bar:
            for c, dets in enumerate(detect_people(detectors, inputs(), gen, keep_potentials)):
                for k, det in enumerate(dets):  # the track, and the first person's detection on the CPU when asked
                    t = det.track
                    parts[k].append(Track(t.rects, t.score, t.present, indices[c].to(t.index.device)))
                if keep_samples or keep_potentials:
                    kept.append(_to_cpu(dets[0]))
        tracks = [Track.cat(p).to(device="cpu").scale(1.0 / scale) for p in parts]
        ids = [0 if person is None else int(person.id) for person in people]
        stages: dict[str, Any] = {"build": build}
        if kept:
            stages["detect"] = kept
        lengths = [int(t.present[:, PARTS.index("torso")].sum()) for t in tracks]
        primary = max(range(len(tracks)), key=lambda k: (lengths[k], -k))  # the longest track, then the first
        everyone = list(zip(ids, tracks)) if len(tracks) > 1 else []
        return TrackResult(tracks[primary], source, scale, stages, everyone)

    def write(
        self, result: TrackResult, output_dir: str | os.PathLike, overlay: bool = TrackConfig.overlay
    ) -> dict[str, Path]:
        """Write ``poses.json`` (and ``overlay.mp4``) into ``output_dir`` atomically."""
        out = Path(output_dir)
        out.mkdir(parents=True, exist_ok=True)
        files = {"poses": write_poses(out / "poses.json", result.poses_file())}
        if "build" in result.stages:
            files.update(write_build(result.stages["build"], result.source, out))
        if overlay:
            files["overlay"] = write_overlay(result.source, result.track, out / "overlay.mp4", result.people or None)
        return files


def plain_tensors(obj: Any, memo: dict | None = None) -> Any:
    """``obj`` with every inference tensor replaced by an ordinary copy, through dataclasses, named tuples,
    dicts, lists and tuples (other objects are kept as they are).

    :meth:`Tracker.build` and :meth:`Tracker.track` run under :func:`torch.inference_mode`: their many small
    ops (trees, sampling, mean shift, frame scores) skip autograd's bookkeeping (mode finding 15-20 % faster
    per frame), with the same values. Tensors made there are inference tensors, which outside that mode
    cannot be updated in place or saved for backward; the results are handed back through this function,
    so callers get ordinary tensors. Call it outside inference mode."""
    memo = {} if memo is None else memo
    key = id(obj)
    if key in memo:
        return memo[key]
    out = obj
    if isinstance(obj, Tensor):
        out = obj.clone() if obj.is_inference() else obj
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        changed = {}
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            nv = plain_tensors(v, memo)
            if nv is not v:
                changed[f.name] = nv
        if changed:
            out = copy.copy(obj)  # keeps attributes that are not fields; no __post_init__ again
            for k, v in changed.items():
                object.__setattr__(out, k, v)
    elif isinstance(obj, tuple) and hasattr(obj, "_fields"):  # NamedTuple
        items = [plain_tensors(v, memo) for v in obj]
        if any(a is not b for a, b in zip(items, obj)):
            out = type(obj)(*items)
    elif isinstance(obj, (list, tuple)):
        items = [plain_tensors(v, memo) for v in obj]
        if any(a is not b for a, b in zip(items, obj)):
            out = type(obj)(items)
    elif isinstance(obj, dict):
        items = {k: plain_tensors(v, memo) for k, v in obj.items()}
        if any(items[k] is not obj[k] for k in obj):
            out = items
    memo[key] = out
    return out


def windowed(chunks: Iterable[Chunk], back: int, ahead: int) -> Iterator[tuple[Chunk, dict[int, Tensor]]]:
    """Each chunk with a window ``{frame index: (3, H, W) uint8}`` of the decoded frames from ``back`` frames
    before its first to ``ahead`` frames after its last (those the video has), for
    :func:`~torchpose.stage1.background.local_weight`. Chunks are delayed until their look-ahead is decoded; the
    window holds at most ``back + ahead`` frames besides the chunk and the next one, so memory does not grow with the
    video.
    With ``back = ahead = 0`` each chunk comes at once with its own frames."""
    window: dict[int, Tensor] = {}
    pending: deque[Chunk] = deque()

    def release():
        c = pending.popleft()
        yield c, window
        keep = int(pending[0].index[0]) if pending else int(c.index[-1]) + 1
        for k in [k for k in window if k < keep - back]:
            del window[k]

    for ch in chunks:
        for i, f in zip(ch.index.tolist(), ch.frames):
            window[int(i)] = f
        pending.append(ch)
        newest = int(ch.index[-1])
        while pending and int(pending[0].index[-1]) + ahead <= newest:
            yield from release()
    while pending:
        yield from release()


def _to_cpu(det: Detection) -> Detection:
    import dataclasses

    from torchpose.model.inference import RootPosterior

    cpu = lambda x: None if x is None else x.to("cpu")
    r = det.root
    root = RootPosterior(cpu(r.logp), cpu(r.component_logp), r.components)
    return dataclasses.replace(
        det,
        track=det.track.to(device="cpu"),
        samples=cpu(det.samples),
        candidates={k: v.to(device="cpu") for k, v in det.candidates.items()},
        unary={k: cpu(v) for k, v in det.unary.items()},
        root=root,
        scale=cpu(det.scale),
        potentials=cpu(det.potentials),
        evidence=cpu(det.evidence),
    )


def write_build(build: BuildResult, source: VideoSource, output_dir: str | os.PathLike) -> dict[str, Path]:
    """Write ``appearance.pt`` and ``model_building.json`` (pose in input-pixel coordinates) atomically."""
    import json

    from torchpose.io.atomic import write_text
    from torchpose.io.poses import PosesFile, to_dict

    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    build.appearance.save(out / "appearance.pt")
    pose = Track.from_poses([build.pose]).to(device="cpu").scale(1.0 / build.scale)
    frame = to_dict(PosesFile(pose, str(source.path), source.width, source.height, source.fps))["frames"][0]
    doc = {
        "best_frame": build.best_frame,
        "person_height": round(build.person_height / build.scale, 2),
        "person_height_processing": round(build.person_height, 2),
        "processing_scale": round(build.scale, 5),
        "source": str(source.path),
        "frame_scores": build.frame_scores,
        "pose": frame,
        "appearance_frames": list(getattr(build, "pooled", None) or [build.best_frame]),
        "people": [_person_doc(person, build.scale, source) for person in getattr(build, "people", None) or []],
    }
    write_text(out / "model_building.json", json.dumps(doc, indent=1))
    return {"appearance": out / "appearance.pt", "model_building": out / "model_building.json"}


def _person_doc(person: Person, scale: float, source: VideoSource) -> dict:
    """model_building.json's record of one person (input pixels)."""
    from torchpose.io.poses import PosesFile, to_dict

    poses = Track.from_poses(person.poses).to(device="cpu").scale(1.0 / scale)
    frames = to_dict(PosesFile(poses, str(source.path), source.width, source.height, source.fps))["frames"]
    return {
        "id": int(person.id),
        "person_height": round(person.person_height / scale, 2),
        "support": int(person.support),
        "member_frames": [int(i) for i in person.members],
        "claimed_frames": [int(i) for i in person.claimed],
        "members": frames,
    }
