"""What the experiment scripts share: clips and their references, the config, model building once per clip
(cached on disk), stage 2 on chosen frames, scores, and the publishing of results tables and figures.

    from experiments.common import clip_input, track_config, cached_build, publish
    path, ref, person_height = clip_input("sports2d_walk_wall.mp4", tmpdir)   # or "synthetic:walk"
    cfg = track_config(["preset=hand_set"])        # the typed ``track`` config (torchpose.core.config.load)
    build = cached_build(path, cfg, "sports2d_walk_wall.mp4")                   # BuildResult, built once
    publish("detection", rows, ["clip", "overall"], docs=("docs/results.md", "README.md"))

**Clips.** A clip name is a file or folder of ../shared/data/clips (its MediaPipe reference is found beside
the data) or ``synthetic:<motion>[:<distractor>[:<seed>]]``, rendered into a temporary folder with its exact
truth (a part hidden more than half is not in it).

**Cache.** :func:`cached_build` keeps each clip's model-building result under experiments/cache/ (ignored by
git; ``TORCHPOSE_CACHE`` moves it; delete it to rebuild). The key is the clip (path, size and modification
time; a synthetic clip by its name and file size), the ``build``, ``body`` and ``processing`` config sections,
the seed, and :func:`code_version`, a hash of every torchpose/**/*.py and conf/**/*.yaml file: a change to
the code builds again. A clip where no stylised pose is found caches the error too, and raises it again.

**Frames** (:func:`load_clip`, for tune.py and learn.py). A trial scores each clip on ``runs`` runs of
``frames // runs`` consecutive frames (default 4 x 8 = 32), spread evenly over the span where the reference
sees the person (all of it when shorter). Consecutive frames keep the temporal variants' motion prior at the
clip's frame rate; each run starts a new sequence (its first frame is detected by the single-frame structure,
as the first frame of a clip is). Detection is the tracker's stage 2 as :meth:`torchpose.tracker.Tracker.track`
runs it (same detector, foreground fusion, generator seed, chunks), restricted to these frames.

**Publishing** (:func:`publish`). A table goes to ``docs/results/<name>.csv`` and ``<name>.md``; the .md begins
with the provenance line (the command, the commit, the date). Every Markdown file of ``docs`` that has the
lines ``<!-- begin: <name> -->`` and ``<!-- end: <name> -->`` gets the provenance line and the table between
them; files without the markers are left alone. Figures go to ``docs/figures/``. ``TORCHPOSE_DOCS=DIR``
publishes into ``DIR`` instead of the repository's docs/ (``DIR/results``, ``DIR/figures``; a target outside
docs/, such as README.md, is read as ``DIR/../README.md``), so that trial runs leave the real tables alone.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import fcntl
import functools
import hashlib
import io
import json
import math
import os
import shlex
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchpose.core.config import DemoConfig, SynthConfig
from torchpose.io.atomic import atomic_path, write_text
from torchpose.tune import choose_frames  # the studies pick their frames as torchpose tune does

REPO = Path(__file__).resolve().parents[1]
#: ../shared/data (``TORCHPOSE_DATA`` moves it, as for the tests).
DATA = Path(os.environ.get("TORCHPOSE_DATA", REPO.parent / "shared" / "data"))
#: The part types of the PCP columns, then ``overall``.
TYPES = ("torso", "head", "upper_arm", "lower_arm", "upper_leg", "lower_leg", "overall")
#: The synthetic clips of the tuning and learning studies (tune.py, learn.py): fast motion with distractors
#: (as in temporal.py) and the walk.
SYNTHETIC = [
    "synthetic:fast:torso_arms:0",
    "synthetic:fast:torso_arms:1",
    "synthetic:fast:puppet:0",
    "synthetic:fast:puppet:1",
    "synthetic:walk",
]
#: The Markdown files a table is published into by default (where they hold its markers).
DOCS = ("docs/results.md", "docs/studies.md")


# -- clips -----------------------------------------------------------------------------------------------------


def real_clips() -> list[str]:
    """The clips of ../shared/data/clips (file and folder names, sorted); empty without the data."""
    folder = DATA / "clips"
    return sorted(p.name for p in folder.iterdir()) if folder.is_dir() else []


def all_clips(synthetic: Sequence[str] = ()) -> list[str]:
    """The clip names ``synthetic``, then every real clip."""
    return list(synthetic) + real_clips()


def available(names: Iterable[str]) -> list[str]:
    """``names`` without the real clips that are not in ../shared/data/clips (each one said on stdout)."""
    out = []
    for name in names:
        if not name.startswith("synthetic:") and not (DATA / "clips" / name).exists():
            print(f"skip {name}: not in {DATA / 'clips'}")
            continue
        out.append(name)
    return out


def clip_input(
    name: str, tmp: Path, num_frames: int = SynthConfig.num_frames, min_visible: float = DemoConfig().synth.min_visible
):
    """``(video path, reference, input person height or None)`` of a clip name.

    ``name`` is a file of ../shared/data/clips, or ``synthetic:<motion>[:<distractor>[:<seed>]]`` (rendered into
    ``tmp``, ``num_frames`` long, its truth with :attr:`SynthConfig.min_visible` ``min_visible``; the person
    height is the synthetic one)."""
    from torchpose.eval.datasets import find_reference, load_reference
    from torchpose.eval.synth import render_clip, write_clip

    if name.startswith("synthetic:"):
        parts = name.split(":")[1:]
        motion = parts[0]
        distractor = parts[1] if len(parts) > 1 else "none"
        seed = int(parts[2]) if len(parts) > 2 else 0
        sc = SynthConfig(
            motion=motion, distractor=distractor, seed=seed, num_frames=num_frames, min_visible=min_visible
        )
        stem = name.replace(":", "_")
        truth = Path(tmp) / f"{stem}_truth.json"
        path = write_clip(render_clip(sc), Path(tmp) / f"{stem}.mp4", truth_path=truth)
        return path, load_reference(truth), float(sc.person_height)
    path = DATA / "clips" / name
    return path, load_reference(find_reference(path)), None


# -- config ----------------------------------------------------------------------------------------------------


def track_config(overrides: Sequence[str] = ()):
    """The typed ``track`` config (:class:`~torchpose.core.config.TrackConfig`) with Hydra ``overrides``, composed
    from the package's conf/ as the command line composes it (no video or output folder)."""
    from torchpose.core.config import load

    return load("track", ["video=none", "output_dir=none", *overrides])


def pipeline(cfg):
    """``cfg`` (a composed config or a dataclass) as a :class:`~torchpose.core.config.PipelineConfig`."""
    from torchpose.core.config import PipelineConfig, typed

    return typed(cfg, PipelineConfig)


# -- model building, cached ------------------------------------------------------------------------------------


def cache_dir() -> Path:
    """Where :func:`cached_build` keeps its files (``TORCHPOSE_CACHE``, else experiments/cache)."""
    return Path(os.environ.get("TORCHPOSE_CACHE", REPO / "experiments" / "cache"))


@functools.lru_cache(maxsize=None)
def code_version() -> str:
    """A hash of the contents of every torchpose/**/*.py and conf/**/*.yaml file (computed once per process)."""
    h = hashlib.sha1()
    files = sorted([*(REPO / "torchpose").rglob("*.py"), *(REPO / "conf").rglob("*.yaml")])
    for f in files:
        h.update(str(f.relative_to(REPO)).encode() + b"\0")
        h.update(f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def cache_key(path: Path, cfg, name: str | None = None) -> str:
    """The cache key of ``path`` under ``cfg``: the clip, the ``build``, ``body`` and ``processing`` sections,
    the seed, ``people`` and :func:`code_version`."""
    st = Path(path).stat()
    if name and name.startswith("synthetic:"):
        ident = f"{name}:{st.st_size}"
    else:
        ident = f"{Path(path).resolve()}:{st.st_size}:{st.st_mtime_ns}"
    c = pipeline(cfg)
    parts = {k: dataclasses.asdict(getattr(c, k)) for k in ("build", "body", "processing")}
    blob = {"clip": ident, "seed": c.seed, "code": code_version(), **parts}
    if str(c.people) != "1":  # one person: the key of the sections alone
        blob["people"] = str(c.people)
    blob = json.dumps(blob, sort_keys=True, default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


def cached_build(path, cfg, name: str | None = None):
    """The :class:`~torchpose.stage1.build.BuildResult` of ``path`` under ``cfg``, built once and then read from
    the cache.

    ``name``: the clip name (synthetic clips are keyed by it and the file size, since their rendered file is
    temporary). Raises the :class:`~torchpose.core.errors.NotFoundError` that model building raised (cached
    as well)."""
    import torch

    from torchpose.core.errors import NotFoundError, TorchposeError
    from torchpose.tracker import Tracker

    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    stem = Path(name.replace(":", "_")).name if name else Path(path).stem
    f = folder / f"{stem}-{cache_key(Path(path), cfg, name)}.pt"
    # one lock per clip: parallel jobs (a --multirun sweep, --jobs 2) of one clip build it once
    with open(folder / f"{stem}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if f.exists():
                obj = torch.load(f, weights_only=False)
            else:
                try:
                    _, obj = Tracker(cfg).build(path)
                except TorchposeError as e:
                    obj = {"error": str(e)}
                fd, tmpname = tempfile.mkstemp(dir=folder, suffix=".part.pt")
                os.close(fd)
                torch.save(obj, tmpname)
                os.replace(tmpname, f)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    if isinstance(obj, dict) and "error" in obj:
        raise NotFoundError(obj["error"])
    return obj


# -- scores ----------------------------------------------------------------------------------------------------


def strict_pcp(pred, ref, digits: int = 3) -> dict[str, float | None]:
    """Side-agnostic strict PCP per part type and ``overall`` of ``pred`` (a Track or PosesFile) against ``ref``
    (``None`` where nothing is counted)."""
    from torchpose.eval.metrics import evaluate

    m = evaluate(pred, ref)
    out = {}
    for t in TYPES:
        v = m["strict"].get(t)
        out[t] = None if v is None or v != v else round(float(v), digits)
    return out


def scores(res, ref) -> dict:
    """:func:`strict_pcp` of a tracker result (:class:`~torchpose.tracker.TrackResult`) against a reference (of the
    tracked person that matches the reference best, :func:`~torchpose.eval.metrics.evaluate`), and
    ``torso_found``: the fraction of all frames with the primary's torso; with several people tracked also
    ``people`` (how many), ``matched`` (the id of the one scored) and ``primary_overall`` (the primary's overall)."""
    from torchpose.eval.metrics import evaluate

    pf = res.poses_file()
    out = {**strict_pcp(pf, ref), "torso_found": round(float(res.track.present[:, 0].float().mean()), 3)}
    if len(res.people) > 1:
        m = evaluate(pf, ref)
        own = [p for p in m.get("people", []) if p["id"] == pf.primary_id]
        out.update(people=len(res.people), matched=m.get("matched_person"))
        if own and own[0]["overall"] is not None:
            out["primary_overall"] = round(float(own[0]["overall"]), 4)
    return out


def track_scored(name: str, path, ref, cfg, build_cfg=None) -> tuple[dict, Any]:
    """Track clip ``name`` (``path``, reference ``ref``) whole under ``cfg``, with model building cached under
    ``build_cfg`` (default ``cfg``): ``(row, result)`` with the row's ``seconds`` (detection), ``frames`` and
    :func:`scores`, or ``({"error": ...}, None)`` when a stage found no one."""
    from torchpose.core.errors import TorchposeError
    from torchpose.tracker import Tracker

    try:
        build = cached_build(path, cfg if build_cfg is None else build_cfg, name)
        t0 = time.perf_counter()
        res = Tracker(cfg).track(path, build=build)
    except TorchposeError as e:
        return {"error": str(e)}, None
    row = {"seconds": round(time.perf_counter() - t0, 1), "frames": len(res.track)}
    return {**row, **scores(res, ref)}, res


def sub_reference(ref, frame_index):
    """The reference restricted to the frames ``frame_index``."""
    import torch

    keep = torch.isin(ref.index, frame_index.to(ref.index))
    names = tuple(n for n, k in zip(ref.frames, keep.tolist()) if k) if ref.frames else ()
    return dataclasses.replace(ref, ends=ref.ends[keep], visible=ref.visible[keep], index=ref.index[keep], frames=names)


# -- stage 2 on chosen frames ----------------------------------------------------------------------------------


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


def load_clip(name: str, tmp: Path, frames: int = 32, runs: int = 4, cfg=None) -> Clip:
    """Reference, model building (cached) and the chosen frames of one clip (``cfg``: default ``track``)."""
    import torch

    from torchpose.core.errors import TorchposeError
    from torchpose.io.video import VideoSource, to_float
    from torchpose.model.foreground import foreground_weight

    path, ref, ph = clip_input(name, Path(tmp))
    cfg = cfg if cfg is not None else track_config()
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
    :class:`torchpose.stage2.filters.PartFilters` is a deterministic function of its arguments (the body's sizes,
    the image size and the filter settings, none of which the studies vary), and building it is about a third
    of a 32-frame trial. Replaces ``torchpose.stage2.detect.PartFilters`` in this process by a memoised
    constructor."""
    import torchpose.stage2.detect as d

    if getattr(d.PartFilters, "_memoised", False):
        return
    orig = d.PartFilters

    def make(body, image_size, **kw):
        key = (
            tuple(body.length.tolist()),
            tuple(body.width.tolist()),
            tuple(int(v) for v in image_size),
            tuple(sorted((k, repr(v)) for k, v in kw.items())),
        )
        if key not in _FILTERS:
            _FILTERS[key] = orig(body, image_size, **kw)
        return _FILTERS[key]

    make._memoised = True
    d.PartFilters = make


def make_detector(clip: Clip, cfg, detector_cls=None, **kw):
    """The stage-2 detector of ``clip`` under the ``track`` config ``cfg``, as the tracker makes it: the
    single-frame detector, wrapped in a :class:`~torchpose.temporal.sequential.SequentialDetector` for the
    temporal variants. ``detector_cls``: a :class:`~torchpose.stage2.detect.Detector` subclass (e.g. with
    learned potentials), ``kw`` its extra arguments."""
    from torchpose.stage2.detect import Detector
    from torchpose.temporal import sequential
    from torchpose.tracker import resolve_device

    c, b = pipeline(cfg), clip.build
    return sequential.make_detector(
        b.body,
        b.appearance,
        tuple(clip.frames.shape[-2:]),
        c.detect,
        resolve_device(c.device),
        c.motion,
        c.variant,
        detector_cls or Detector,
        **kw,
    )


def detect_clip(clip: Clip, cfg, detector=None):
    """Stage 2 on the chosen frames: a :class:`~torchpose.core.types.Track` in input pixels (index = frame index)."""
    import torch

    from torchpose.core.types import Track
    from torchpose.io.video import to_float
    from torchpose.temporal.sequential import SequentialDetector
    from torchpose.temporal.video import VideoDetector
    from torchpose.tracker import resolve_device

    c = pipeline(cfg)
    det = detector if detector is not None else make_detector(clip, c)
    dev = resolve_device(c.device)
    gen = torch.Generator(device=dev).manual_seed(c.seed + 1)
    sequential = isinstance(det, SequentialDetector)
    parts = []
    for a, b in clip.runs:
        state = None
        spans = [(t0, min(b, t0 + c.chunk_size)) for t0 in range(a, b, c.chunk_size)]

        def chunk(t0, t1):
            fg = None if clip.foreground is None else clip.foreground[t0:t1].to(dev)
            return to_float(clip.frames[t0:t1], dev), fg

        if isinstance(det, VideoDetector):  # each run is one video
            dets = det.run((chunk(t0, t1) for t0, t1 in spans), gen)
        else:
            dets = []
            for t0, t1 in spans:
                frames, fg = chunk(t0, t1)
                d = det(frames, fg, gen, state=state) if sequential else det(frames, fg, gen)
                state = d.state
                dets.append(d)
        for (t0, t1), d in zip(spans, dets):
            t = d.track
            parts.append(Track(t.rects, t.score, t.present, clip.frame_index[t0:t1]))
    return Track.cat(parts).to(device="cpu").scale(1.0 / clip.build.scale)


def score(clip: Clip, track) -> dict[str, float | None]:
    """Side-agnostic strict PCP per part type and ``overall`` on the chosen frames (``None``: nothing counted)."""
    return strict_pcp(track, sub_reference(clip.ref, clip.frame_index), digits=4)


# -- running ---------------------------------------------------------------------------------------------------


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)


def run_jobs(fn: Callable, jobs: Sequence, processes: int = 1) -> Iterator:
    """``fn(job)`` of every job, in order: in this process, or in ``processes`` worker processes with one torch
    thread each."""
    if processes > 1:
        with ProcessPoolExecutor(processes, initializer=_one_thread) as ex:
            yield from ex.map(fn, jobs)
    else:
        for job in jobs:
            yield fn(job)


def mean(values: Iterable, digits: int | None = None) -> float | None:
    """The mean of the values that are numbers (not ``None`` or NaN); ``None`` when there are none."""
    xs = [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    if not xs:
        return None
    m = sum(xs) / len(xs)
    return m if digits is None else round(m, digits)


# -- publishing ------------------------------------------------------------------------------------------------


def docs_dir() -> Path:
    """The docs folder results are published into: ``TORCHPOSE_DOCS``, else the repository's docs/."""
    return Path(os.environ.get("TORCHPOSE_DOCS", REPO / "docs"))


def results_dir() -> Path:
    """docs/results (under :func:`docs_dir`)."""
    return docs_dir() / "results"


def figures_dir() -> Path:
    """docs/figures (under :func:`docs_dir`)."""
    return docs_dir() / "figures"


def doc_path(target: str | os.PathLike) -> Path:
    """A repository path of a published Markdown file (``docs/results.md``, ``README.md``) under :func:`docs_dir`:
    ``docs/X`` is ``docs_dir()/X``, anything else is beside that folder."""
    p = Path(target)
    if p.is_absolute():
        return p
    if p.parts and p.parts[0] == "docs":
        return docs_dir().joinpath(*p.parts[1:])
    return docs_dir().parent / p


def command_line(script: str, argv: Sequence[str] | None = None) -> str:
    """``python -m experiments.<script> <argv>`` (``argv``: default ``sys.argv[1:]``), quoted as a shell would."""
    args = list(sys.argv[1:] if argv is None else argv)
    return " ".join(["python", "-m", f"experiments.{script}", *(shlex.quote(str(a)) for a in args)])


def _git(*args: str) -> str | None:
    try:
        p = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return p.stdout.strip() if p.returncode == 0 else None


def provenance(command: str | None = None) -> str:
    """The line "Written by `COMMAND` at commit HASH on DATE." of a published table: the short commit of HEAD,
    with "+local changes" when torchpose/, conf/ or experiments/ differ from it; ``command``: default
    :func:`command_line` of the running script."""
    if command is None:
        command = command_line(Path(sys.argv[0]).stem)
    commit = _git("rev-parse", "--short", "HEAD") or "unknown"
    if _git("status", "--porcelain", "--", "torchpose", "conf", "experiments"):
        commit += "+local changes"
    return f"Written by `{command}` at commit {commit} on {datetime.date.today().isoformat()}."


def _cell(v: Any) -> str:
    return "" if v is None else str(v).replace("|", "\\|").replace("\n", " ")


def columns(rows: Sequence[dict], keys: Sequence[str]) -> list[str]:
    """The columns ``keys`` that any row has, in that order."""
    return [k for k in keys if any(k in r for r in rows)]


def markdown_table(rows: Sequence[dict], keys: Sequence[str]) -> str:
    """A Markdown table of ``rows`` with the columns ``keys`` (an empty cell where a row lacks one)."""
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(_cell(r.get(k)) for k in keys) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def replace_section(path: Path, name: str, body: str) -> bool:
    """Replace what stands between the lines ``<!-- begin: NAME -->`` and ``<!-- end: NAME -->`` of ``path`` by
    ``body`` (every such pair); False (the file untouched) when the file or its markers are absent."""
    path = Path(path)
    if not path.is_file():
        return False
    begin, end = f"<!-- begin: {name} -->", f"<!-- end: {name} -->"
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    out, inside, found = [], False, False
    for ln in lines:
        s = ln.strip()
        if not inside and s == begin:
            out += [ln if ln.endswith("\n") else ln + "\n", "\n", body.rstrip("\n") + "\n", "\n"]
            inside = True
        elif inside and s == end:
            out.append(ln)
            inside, found = False, True
        elif not inside:
            out.append(ln)
    if not found or inside:  # no pair, or a begin without its end: leave the file as it is
        return False
    text = "".join(out)
    if text != "".join(lines):
        write_text(path, text)
    return True


def _publish(
    name: str, section: str, notes: str, command: str | None, docs: Sequence[str], folder: Path | None
) -> Path:
    line = provenance(command)
    md = (Path(folder) if folder is not None else results_dir()) / f"{name}.md"
    write_text(md, f"{line}\n\n{section.rstrip()}\n" + (f"\n{notes.rstrip()}\n" if notes and notes.strip() else ""))
    for target in docs:
        replace_section(doc_path(target), name, f"{line}\n\n{section.rstrip()}")
    return md


def publish(
    name: str,
    rows: Sequence[dict],
    keys: Sequence[str],
    command: str | None = None,
    docs: Sequence[str] = DOCS,
    notes: str = "",
    folder: Path | None = None,
) -> Path:
    """Publish a results table: ``docs/results/<name>.csv`` and ``<name>.md`` (the provenance line, the table,
    then ``notes``), the table printed, and the provenance line and table between the ``<name>`` markers of
    every file of ``docs`` that has them (see the module docstring).

    Args:
        rows: one dict per row; keys: the columns, in order (those that no row has are left out).
        command: the command of the provenance line (default: the running script's, :func:`command_line`).
        docs: repository paths of Markdown files (under :func:`docs_dir` as :func:`doc_path` says).
        notes: Markdown after the table in the .md (summaries), not in the docs' sections.
        folder: the folder of the .csv and .md (default :func:`results_dir`).

    Returns:
        The path of the .md.
    """
    keys = columns(rows, keys)
    table = markdown_table(rows, keys)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    folder = Path(folder) if folder is not None else results_dir()
    write_text(folder / f"{name}.csv", buf.getvalue())
    print(table, end="", flush=True)
    return _publish(name, table, notes, command, docs, folder)


def publish_text(
    name: str, text: str, command: str | None = None, docs: Sequence[str] = DOCS, folder: Path | None = None
) -> Path:
    """Publish Markdown that is not one table (a summary in the thesis's layout) as :func:`publish` publishes a
    table: ``docs/results/<name>.md`` and the ``<name>`` markers of ``docs``."""
    print(text, end="" if text.endswith("\n") else "\n", flush=True)
    return _publish(name, text, "", command, docs, folder)


def figure_path(name: str, folder: Path | None = None) -> Path:
    """``docs/figures/<name>`` (or ``folder/<name>``), its folder made."""
    path = (Path(folder) if folder is not None else figures_dir()) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def save_figure(fig, name: str, folder: Path | None = None, dpi: int = 120) -> Path:
    """Save a matplotlib figure as ``docs/figures/<name>`` (atomically) and close it."""
    import matplotlib.pyplot as plt

    path = figure_path(name, folder)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)
    return path


def bar_chart(
    name: str,
    labels: Sequence[str],
    series: dict[str, Sequence[float | None]],
    ylabel: str,
    title: str | None = None,
    ncol: int = 1,
) -> Path:
    """Grouped bars, one group per label and one bar per series (``None`` = 0), saved as ``docs/figures/<name>``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(len(series), 1)
    fig, ax = plt.subplots(figsize=(max(8, 1.0 * len(labels)), 4))
    w = 0.8 / n
    for k, (label, ys) in enumerate(series.items()):
        ax.bar([i + (k - (n - 1) / 2) * w for i in range(len(labels))], [y or 0.0 for y in ys], w, label=label)
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels([s.replace("synthetic:", "syn:") for s in labels], rotation=30, ha="right", fontsize=7)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.legend(fontsize=7 if n < 6 else 6, ncol=ncol)
    fig.tight_layout()
    return save_figure(fig, name)


def write_still(img, name: str) -> Path:
    """An RGB ``(H, W, 3)`` uint8 image as ``docs/figures/<name>`` (atomically)."""
    import cv2
    import numpy as np

    path = figure_path(name)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(np.asarray(img)[..., ::-1])):
            raise OSError(f"could not write {path}")
    return path
