"""The tracker: stage 1 (model building) then stage 2 (detection) over a streamed video.

Data flow::

    VideoSource --chunks (T,3,h,w) uint8 at the processing scale--> stage functions --> Track (processing px)
        --scale back--> Track (input px) --> poses.json, overlay.mp4
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from .errors import ConfigError
from .io.poses import PosesFile, write_poses
from .io.video import VideoSource, write_overlay
from .types import Track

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


def processing_scale(source: VideoSource, cfg: Any) -> float:
    """Factor from input pixels to processing pixels, so the person is ~``processing.person_height`` tall."""
    p = cfg.processing
    target = p.get("person_height")
    if target is None:
        scale = 1.0
    else:
        person = p.get("input_person_height") or source.height * float(p.get("person_fraction", 0.55))
        if person <= 0 or target <= 0:
            raise ConfigError("processing.person_height and processing.input_person_height must be > 0")
        scale = float(target) / float(person)
    max_side = p.get("max_side")
    if max_side and max(source.width, source.height) * scale > max_side:
        new = float(max_side) / max(source.width, source.height)
        log.info("frames of %dx%d downscaled to a %d px side (scale %.3f instead of %.3f)",
                 source.width, source.height, max_side, new, scale)
        scale = new
    return min(scale, 4.0)


@dataclass
class TrackResult:
    """What :meth:`Tracker.track` returns.

    Attributes:
        track: the poses of every frame in input-pixel coordinates.
        source: the opened input.
        scale: input -> processing scale factor.
        stages: per-stage outputs for experiments (e.g. ``"build"``: the model-building result).
    """

    track: Track
    source: VideoSource
    scale: float
    stages: dict[str, Any] = field(default_factory=dict)

    def poses_file(self) -> PosesFile:
        s = self.source
        return PosesFile(self.track, str(s.path), s.width, s.height, s.fps)


class Tracker:
    """Tracks one person in a video: ``Tracker(cfg).track("clip.mp4")``.

    ``cfg`` is the composed Hydra config (see ``conf/track.yaml``) or any mapping with the same keys.
    """

    def __init__(self, cfg: Any):
        self.cfg = cfg
        self.device = resolve_device(cfg.get("device", "auto"))

    def track(self, video: str | os.PathLike) -> TrackResult:
        source = VideoSource(video)
        scale = processing_scale(source, self.cfg)
        log.info("input %s: %dx%d, %d frames, %.2f fps; processing scale %.3f on %s",
                 source.path, source.width, source.height, source.num_frames, source.fps, scale, self.device)
        stages: dict[str, Any] = {}
        n = 0
        indices = []
        for chunk in source.chunks(int(self.cfg.get("chunk_size", 16)), scale):
            indices.append(chunk.index)
            n += len(chunk.index)
        index = torch.cat(indices) if indices else torch.zeros(0, dtype=torch.int64)
        track = Track.empty(len(index))
        track = Track(track.rects, track.score, track.present, index)
        log.warning("no detection stage is available yet: every part of every frame is reported as null")
        return TrackResult(track.scale(1.0 / scale), source, scale, stages)

    def write(self, result: TrackResult, output_dir: str | os.PathLike, overlay: bool = True) -> dict[str, Path]:
        """Write ``poses.json`` (and ``overlay.mp4``) into ``output_dir`` atomically."""
        out = Path(output_dir)
        out.mkdir(parents=True, exist_ok=True)
        files = {"poses": write_poses(out / "poses.json", result.poses_file())}
        if overlay:
            files["overlay"] = write_overlay(result.source, result.track, out / "overlay.mp4")
        return files
