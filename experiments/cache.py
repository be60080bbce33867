"""Model building once per clip and configuration, cached on disk, so the studies that vary only detection
(sweeps, tuning, learned potentials, the temporal comparison) do not pay for stage 1 again.

    from cache import compose, clip_input, cached_build
    path, ref, person_height = clip_input("sports2d_walk_wall.mp4", tmpdir)  # or "synthetic:walk"
    build = cached_build(path, cfg)    # BuildResult; cfg = a composed track config

The key is the clip's path, size and modification time plus the ``build``, ``body`` and ``processing`` config
sections and the seed; the files live under experiments/cache/ (ignored by git; delete it to rebuild).
A clip where no stylised pose is found caches the error too, and raises it again.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
CACHE = Path(os.environ.get("TORCHPOSE_CACHE", REPO / "experiments" / "cache"))


def compose(overrides=()):
    """The composed ``track`` config with Hydra ``overrides`` (no video or output folder)."""
    from hydra import compose as hcompose, initialize_config_dir

    from torchpose.cli import conf_dir

    with initialize_config_dir(conf_dir(), version_base="1.3"):
        return hcompose("track", overrides=["video=none", "output_dir=none", *overrides])


def clip_input(name: str, tmp: Path, num_frames: int = 48):
    """``(video path, reference PosesFile, input person height or None)`` of a clip name.

    ``name`` is a file of ../shared/data/clips, or ``synthetic:<motion>[:<distractor>[:<seed>]]`` (rendered into
    ``tmp`` with ``min_visible=0.5``; the person height is the synthetic one)."""
    from torchpose.eval.datasets import find_reference, load_reference
    from torchpose.eval.synth import SynthConfig, render_clip, write_clip

    if name.startswith("synthetic:"):
        parts = name.split(":")[1:]
        motion = parts[0]
        distractor = parts[1] if len(parts) > 1 else "none"
        seed = int(parts[2]) if len(parts) > 2 else 0
        sc = SynthConfig(motion=motion, distractor=distractor, seed=seed, num_frames=num_frames, min_visible=0.5)
        stem = name.replace(":", "_")
        path = write_clip(render_clip(sc), Path(tmp) / f"{stem}.mp4", truth_path=Path(tmp) / f"{stem}_truth.json")
        return path, load_reference(Path(tmp) / f"{stem}_truth.json"), float(sc.person_height)
    path = DATA / "clips" / name
    return path, load_reference(find_reference(path)), None


def _key(path: Path, cfg, name: str | None) -> str:
    from omegaconf import OmegaConf

    st = Path(path).stat()
    ident = f"{name}:{st.st_size}" if name and name.startswith("synthetic:") else f"{Path(path).resolve()}:{st.st_size}:{st.st_mtime_ns}"
    parts = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in ("build", "body", "processing") if k in cfg}
    blob = json.dumps({"clip": ident, "seed": cfg.get("seed", 0), **parts}, sort_keys=True, default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


def cached_build(path, cfg, name: str | None = None):
    """The :class:`~torchpose.stage1.build.BuildResult` of ``path`` under ``cfg``, built once and then read from the cache.

    ``name``: the clip name (synthetic clips are keyed by it and the file size, since their rendered file is temporary).
    Raises the :class:`~torchpose.core.errors.TorchposeError` that model building raised (cached as well)."""
    import torch

    from torchpose.core.errors import NotFoundError, TorchposeError
    from torchpose.tracker import Tracker

    CACHE.mkdir(parents=True, exist_ok=True)
    stem = (Path(name.replace(":", "_")).name if name else Path(path).stem)
    f = CACHE / f"{stem}-{_key(Path(path), cfg, name)}.pt"
    # one lock per clip: parallel jobs (a --multirun sweep, --jobs 2) of one clip build it once
    with open(CACHE / f"{stem}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if f.exists():
                obj = torch.load(f, weights_only=False)
            else:
                try:
                    _, obj = Tracker(cfg).build(path)
                except TorchposeError as e:
                    obj = {"error": str(e)}
                fd, tmpname = tempfile.mkstemp(dir=CACHE, suffix=".part.pt")
                os.close(fd)
                torch.save(obj, tmpname)
                os.replace(tmpname, f)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    if isinstance(obj, dict) and "error" in obj:
        raise NotFoundError(obj["error"])
    return obj
