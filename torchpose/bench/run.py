"""``torchpose bench``: speed of the tracker against a straightforward OpenCV/numpy baseline.

    torchpose bench [sizes=[[240,320],[480,640]]] [frames=250] [repeats=1] [device=cpu|cuda] [threads=N]
                    [output=PATH.json]

For each frame size ``(H, W)`` a synthetic lateral walk of ``frames`` frames is rendered
(:func:`torchpose.eval.synth.render_clip`, written as mp4 by :func:`~torchpose.eval.synth.write_clip`) with the person
``max(person_fraction x H, min_person_height)`` tall (120 px at 240 rows, 240 px at 480 rows; 48 px at 60 rows,
where half the height would be too small for model building to find the stylised pose). The frames are processed
**at their input size**: ``processing.person_height``, ``processing.input_person_height`` and
``body.person_height`` are all set to that height, so the processing scale is exactly 1.0 at every size and the
body model matches the person (model building still searches its ``build.scale_factors`` around it).

Timed, per size, medians over ``repeats`` (wall clock; on CUDA after ``torch.cuda.synchronize``):

* **build** -- :meth:`Tracker.build <torchpose.tracker.Tracker.build>` (stage 1 on the clip) per searched frame
  (:func:`torchpose.stage1.frames.search_indices`: ``build.max_frames`` = 48 of the default 250 frames, every frame of
  a clip of 48 frames or fewer);
* **detect** -- :meth:`Tracker.track <torchpose.tracker.Tracker.track>` given that build result (stage 2 on every
  frame, video decoding included) per frame;
* **track** -- the whole :meth:`Tracker.track <torchpose.tracker.Tracker.track>` (build + detect) per frame.

**torchpose** is the pipeline as it is. **baseline** is the same pipeline with its three hot stages done by
:mod:`torchpose.bench.baseline` instead: the chamfer cost maps (``ChamferMatcher.__call__``), the stage-2 part
log-potentials (``torchpose.stage2.filters.part_potentials``) and the tree messages
(``torchpose.model.inference.upward_messages``, both stages). It is not a separate program: its time is

    baseline(stage) = torchpose(stage) - hot_torchpose(stage) + hot_baseline(stage)

where, in an instrumented second run of build and detect in the same repeat, each hot call of torchpose is timed
and the baseline then runs on the very same inputs (moved to the CPU as numpy outside the timer) and is timed too;
``hot_*(track) = hot_*(build) + hot_*(detect)``. Each baseline result is compared with torchpose's (``err``: the
largest ``|a - b| / (1 + |b|)`` over finite entries of the first frame of each call, plus equal ``-inf`` patterns),
so both sides did the same work. Everything else (edges, candidates, pairwise terms, sampling, modes, I/O) is
torchpose's in both.

Peak memory: ``torch.cuda.max_memory_allocated`` of the uninstrumented track on CUDA; on the CPU the process's
``ru_maxrss`` after it (a high-water mark of the whole process so far, so it never decreases from one size to
the next). It is read after the first repeat's track, before this size's first instrumented run, so this
size's baseline arrays (e.g. its full ``(t, N, O, H, W)`` chamfer costs) never count; on the CPU an earlier
size's can, since ``ru_maxrss`` never decreases.

**video** -- for ``variant=video`` (:mod:`torchpose.temporal.video`), one more detection of the clip given the same
build result: the time of pass 1 (``VideoDetector.evidence``, every chunk), of pass 2 (``VideoDetector.decode``)
and, within pass 2, of the torso chain (``VideoDetector.torso_track``), per frame, and the chain's share of the
whole ``variant=video`` track (this repeat's build plus that detection). One line per size, after the table::

    video <H>x<W>: evidence <X> ms/frame, decode <Y> ms/frame, torso chain <Z> ms/frame (<S> % of the track)

**learned** -- ``detect.part_maps=fused`` with the shipped weights, one more detection of the clip given the same
build result: the part-map network's time per frame and the whole fused track's, against this size's colour
track (the table's ``track``)::

    learned <H>x<W>: network <X> ms/frame, fused track <Y> ms/frame (<+S> % on the colour track)

The output is a table, the video and learned lines, then exactly one line::

    speedup <S> fps240 <F1> fps480 <F2>

``S`` = the sum over sizes of the baseline's whole-track time / the sum of torchpose's; ``F1`` / ``F2`` = frames per
second of torchpose's whole track (model building amortised over the clip plus detection: frames / track time) at
240x320 and at 480x640, or, when a size is not benched, at the benched size nearest to it in pixel count.

Threads: ``threads=N`` sets both torch's and OpenCV's thread counts (default: theirs). On a CPU shared with other
jobs, oversubscribed torch threads slow small operations down many times over, so ``threads=1`` is steadier
there; on an idle machine more threads are faster. Compare only runs made under the same load and thread
count.

Python entry point: :func:`run_bench` (a composed config, e.g. ``compose(["sizes=[[60,80]]", "frames=4"])``).
"""

from __future__ import annotations

import copy
import json
import logging
import math
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from torchpose.core.config import BenchConfig, ChamferConfig, load, typed

log = logging.getLogger("torchpose.bench")

HOT = ("chamfer", "potentials", "messages")


def compose(overrides: Sequence[str] = ()) -> BenchConfig:
    """The ``bench`` config with Hydra ``overrides`` (outside a Hydra app), typed."""
    return load("bench", overrides)


# -- instrumentation -----------------------------------------------------------------------------------------
class _Clock:
    def __init__(self, device):
        import torch

        self.cuda = torch.device(device).type == "cuda"

    def __call__(self) -> float:
        if self.cuda:
            import torch

            torch.cuda.synchronize()
        return time.perf_counter()


def _rel_err(a, b) -> float:
    """``max |a - b| / (1 + |b|)`` over the entries finite in ``b``; ``inf`` if the ``-inf`` patterns differ."""
    import numpy as np

    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or not np.array_equal(np.isfinite(a), np.isfinite(b)):
        return math.inf
    f = np.isfinite(b)
    if not f.any():
        return 0.0
    return float((np.abs(a[f] - b[f]) / (1.0 + np.abs(b[f]))).max())


def _np(x):
    return x.detach().cpu().numpy()


class HotStages:
    """Times torchpose's three hot stages while active and, with ``baseline``, runs the baseline on the same inputs.

    Patches (and restores on exit) ``ChamferMatcher.__call__``, ``torchpose.stage2.filters.part_potentials`` and
    ``torchpose.model.inference.upward_messages`` -- the functions themselves and every ``torchpose.*`` module attribute
    bound to them -- so the pipeline modules are unchanged.

    Attributes:
        torch, base: ``{stage: seconds}``; calls: ``{stage: count}``; err: ``{stage: largest relative error}``.
    """

    def __init__(self, device, baseline: bool = BenchConfig.baseline, check: bool = True):
        self.clock = _Clock(device)
        self.baseline, self.check = bool(baseline), bool(check)
        self.torch = dict.fromkeys(HOT, 0.0)
        self.base = dict.fromkeys(HOT, 0.0)
        self.calls = dict.fromkeys(HOT, 0)
        self.err = dict.fromkeys(HOT, 0.0)
        self._undo: list[Callable[[], None]] = []

    # each wrapper: time torchpose, then (outside that timer) the baseline on the same inputs
    def _chamfer(self, orig):
        from torchpose.bench import baseline as bl

        def wrapped(matcher, edges, reduce=True, frame_chunk=ChamferConfig.frame_chunk):
            t0 = self.clock()
            res = orig(matcher, edges, reduce=reduce, frame_chunk=frame_chunk)
            self.torch["chamfer"] += self.clock() - t0
            self.calls["chamfer"] += 1
            if self.baseline:
                args, active = bl.chamfer_args(matcher, edges)
                t0 = time.perf_counter()
                cost = bl.chamfer_costs(*args, active=active)
                if reduce:
                    cost = cost.min(axis=2)
                st = matcher.stride
                cost = cost[..., ::st, ::st]  # a strided matcher: the full-size costs at its pixels
                self.base["chamfer"] += time.perf_counter() - t0
                if self.check and cost.shape[0]:
                    self._err("chamfer", cost[0], _np(res.cost[0]))
            return res

        return wrapped

    def _orientation_costs(self, orig):
        """Model building's streaming chamfer (one orientation at a time): the generator's own steps are timed
        (not its consumer's), the baseline computes the same active (template, orientation) pairs."""
        from torchpose.bench import baseline as bl

        def wrapped(matcher, edges):
            gen = orig(matcher, edges)
            self.calls["chamfer"] += 1
            base = None
            if self.baseline:
                args, active = bl.chamfer_args(matcher, edges)
                t0 = time.perf_counter()
                base = bl.chamfer_costs(*args, active=active)
                self.base["chamfer"] += time.perf_counter() - t0
            while True:
                t0 = self.clock()
                try:
                    o, idx, cost = next(gen)
                except StopIteration:
                    self.torch["chamfer"] += self.clock() - t0
                    return
                self.torch["chamfer"] += self.clock() - t0
                if base is not None and self.check and cost.shape[0]:
                    st = matcher.stride
                    self._err("chamfer", base[0][_np(idx), o][..., ::st, ::st], _np(cost[0]))
                yield o, idx, cost

        return wrapped

    def _potentials(self, orig):
        from torchpose.bench import baseline as bl

        def wrapped(prob_maps, bank, divide=None):
            t0 = self.clock()
            out = orig(prob_maps, bank, divide)
            self.torch["potentials"] += self.clock() - t0
            self.calls["potentials"] += 1
            if self.baseline:
                args = (_np(prob_maps), _np(bank.bank.combined), _np(bank.constant), bank.binarize)
                dv = None if divide is None else _np(divide)
                t0 = time.perf_counter()
                pot = bl.part_potentials(*args, divide=dv)[
                    ..., :: bank.stride, :: bank.stride
                ]  # strided: at its pixels
                self.base["potentials"] += time.perf_counter() - t0
                if self.check and pot.shape[0]:
                    self._err("potentials", pot[0], _np(out[0]))
            return out

        return wrapped

    def _messages(self, orig):
        from torchpose.bench import baseline as bl

        def wrapped(tree, unary, pairwise, extra_unary=None):
            t0 = self.clock()
            msgs = orig(tree, unary, pairwise, extra_unary)
            self.torch["messages"] += self.clock() - t0
            self.calls["messages"] += 1
            if self.baseline:
                conv = lambda d: None if d is None else {k: _np(v) for k, v in d.items()}
                args = (tree, conv(unary), conv(pairwise), conv(extra_unary))
                t0 = time.perf_counter()
                ref = bl.upward_messages(*args)
                self.base["messages"] += time.perf_counter() - t0
                if self.check:
                    for j, m in msgs.items():
                        if m.shape[0]:
                            self._err("messages", ref[j][0], _np(m[0]))
            return msgs

        return wrapped

    def _err(self, stage: str, a, b) -> None:
        self.err[stage] = max(self.err[stage], _rel_err(a, b))

    def _patch_function(self, module_name: str, name: str, make) -> None:
        import importlib

        mod = importlib.import_module(module_name)
        orig = getattr(mod, name)
        new = make(orig)
        for m in [m for k, m in sys.modules.items() if k == "torchpose" or k.startswith("torchpose.")]:
            if m is None or m.__name__.startswith("torchpose.bench"):
                continue
            for attr, val in list(vars(m).items()):
                if val is orig:
                    setattr(m, attr, new)
                    self._undo.append(lambda m=m, attr=attr: setattr(m, attr, orig))

    def __enter__(self) -> "HotStages":
        # load the pipeline's modules before patching (every module attribute bound to a patched function)
        from torchpose import tracker  # noqa: F401
        from torchpose.model import inference  # noqa: F401
        from torchpose.ops.chamfer import ChamferMatcher
        from torchpose.stage1 import build  # noqa: F401
        from torchpose.stage2 import detect, filters  # noqa: F401

        orig = ChamferMatcher.__call__
        ChamferMatcher.__call__ = self._chamfer(orig)
        self._undo.append(lambda: setattr(ChamferMatcher, "__call__", orig))
        orig_oc = ChamferMatcher.orientation_costs
        ChamferMatcher.orientation_costs = self._orientation_costs(orig_oc)
        self._undo.append(lambda: setattr(ChamferMatcher, "orientation_costs", orig_oc))
        self._patch_function("torchpose.stage2.filters", "part_potentials", self._potentials)
        self._patch_function("torchpose.model.inference", "upward_messages", self._messages)
        return self

    def __exit__(self, *exc) -> None:
        while self._undo:
            self._undo.pop()()


class VideoPasses:
    """Times ``VideoDetector.evidence``, ``decode`` and ``torso_track`` while active (patched on the class, restored
    on exit); ``seconds``: ``{"evidence", "decode", "torso_chain"}``."""

    def __init__(self, device):
        self.clock = _Clock(device)
        self.seconds = {"evidence": 0.0, "decode": 0.0, "torso_chain": 0.0}
        self._undo: list[Callable[[], None]] = []

    def _timed(self, cls, name: str, key: str) -> None:
        orig = getattr(cls, name)

        def wrapped(*a, **kw):
            t0 = self.clock()
            try:
                return orig(*a, **kw)
            finally:
                self.seconds[key] += self.clock() - t0

        setattr(cls, name, wrapped)
        self._undo.append(lambda: setattr(cls, name, orig))

    def __enter__(self) -> "VideoPasses":
        from torchpose.temporal.video import VideoDetector

        self._timed(VideoDetector, "evidence", "evidence")
        self._timed(VideoDetector, "decode", "decode")
        self._timed(VideoDetector, "torso_track", "torso_chain")
        return self

    def __exit__(self, *exc) -> None:
        while self._undo:
            self._undo.pop()()


def video_times(cfg: Any, video: Path, build: Any, build_seconds: float) -> dict:
    """``variant=video`` on ``video`` given ``build`` (timed as ``build_seconds``): seconds of pass 1, pass 2 and
    the torso chain, and the whole track's (build + detection) seconds."""
    import dataclasses

    from torchpose.tracker import Tracker

    c = copy.deepcopy(cfg)
    c.variant = dataclasses.replace(c.variant, name="video")
    tracker = Tracker(c)
    clock = _Clock(tracker.device)
    with VideoPasses(tracker.device) as vp:
        t0 = clock()
        tracker.track(video, build=build)
        t_detect = clock() - t0
    return {**vp.seconds, "detect": t_detect, "track": build_seconds + t_detect}


def learned_times(cfg: Any, video: Path, build: Any, build_seconds: float) -> dict:
    """``detect.part_maps=fused`` (the shipped weights) on ``video`` given ``build``: seconds of the part-map
    network (:func:`torchpose.model.partnet.part_probabilities`, every call) and the whole track's (build +
    detection)."""
    import dataclasses

    import torchpose.stage2.detect as detect_module
    from torchpose.tracker import Tracker

    c = copy.deepcopy(cfg)
    c.detect = dataclasses.replace(c.detect, part_maps="fused")
    tracker = Tracker(c)
    clock = _Clock(tracker.device)
    spent = {"network": 0.0}
    orig = detect_module.part_probabilities

    def timed(*a, **kw):
        t0 = clock()
        try:
            return orig(*a, **kw)
        finally:
            spent["network"] += clock() - t0

    detect_module.part_probabilities = timed
    try:
        t0 = clock()
        tracker.track(video, build=build)
        t_detect = clock() - t0
    finally:
        detect_module.part_probabilities = orig
    return {"network": spent["network"], "detect": t_detect, "track": build_seconds + t_detect}


def learned_line(row: dict) -> str:
    """``learned HxW: network X ms/frame, fused track Y ms/frame (+S % on the colour track)``."""
    v, n = row["learned"], row["frames"]
    colour = row["seconds"]["track"]
    more = 100.0 * (v["track"] - colour) / colour if colour > 0 else math.nan
    return (
        f"learned {row['size'][0]}x{row['size'][1]}: network {1e3 * v['network'] / n:.3g} ms/frame, fused track "
        f"{1e3 * v['track'] / n:.3g} ms/frame ({more:+.2g} % on the colour track)"
    )


def video_line(row: dict) -> str:
    """``video HxW: evidence X ms/frame, decode Y ms/frame, torso chain Z ms/frame (S % of the track)``."""
    v, n = row["video"], row["frames"]
    share = 100.0 * v["torso_chain"] / v["track"] if v["track"] > 0 else math.nan
    return (
        f"video {row['size'][0]}x{row['size'][1]}: evidence {1e3 * v['evidence'] / n:.3g} ms/frame, "
        f"decode {1e3 * v['decode'] / n:.3g} ms/frame, torso chain {1e3 * v['torso_chain'] / n:.3g} ms/frame "
        f"({share:.2g} % of the track)"
    )


# -- one size ------------------------------------------------------------------------------------------------
def size_config(cfg: Any, person_height: float) -> Any:
    """``cfg`` with the person ``person_height`` px tall in the input and frames processed at scale 1.0."""
    c = copy.deepcopy(cfg)
    c.processing.person_height = float(person_height)
    c.processing.input_person_height = float(person_height)
    c.body.person_height = float(person_height)
    return c


def render(
    folder: Path, height: int, width: int, frames: int, person_height: float, seed: int = BenchConfig.seed
) -> Path:
    """A synthetic lateral-walk clip ``folder/clip_HxW.mp4`` (and its truth beside it)."""
    from torchpose.eval.synth import SynthConfig, render_clip, write_clip

    folder.mkdir(parents=True, exist_ok=True)
    clip = render_clip(
        SynthConfig(
            height=int(height),
            width=int(width),
            num_frames=int(frames),
            person_height=float(person_height),
            motion="walk",
            seed=int(seed),
            min_visible=0.5,
        )
    )
    return write_clip(clip, folder / f"clip_{height}x{width}.mp4", truth_path=folder / f"truth_{height}x{width}.json")


def _peak_reset(device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)


def _peak_mib(device) -> float:
    import resource

    import torch

    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def bench_size(
    cfg: Any, height: int, width: int, video: Path, repeats: int, baseline: bool = BenchConfig.baseline
) -> dict:
    """Times of one size (see the module docstring): a row of the table, seconds per frame and frames/s."""
    from torchpose.io.video import VideoSource
    from torchpose.stage1.frames import search_indices
    from torchpose.tracker import Tracker

    tracker = Tracker(cfg)
    dev = tracker.device
    clock = _Clock(dev)
    n_frames = VideoSource(video).num_frames
    n_search = len(search_indices(n_frames, cfg.build))
    keys = ("build", "detect", "track", "base_build", "base_detect", "base_track")
    runs: dict[str, list[float]] = {k: [] for k in keys}
    videos: list[dict] = []
    learned: list[dict] = []
    hot_t, hot_b = {s: [] for s in HOT}, {s: [] for s in HOT}
    err = dict.fromkeys(HOT, 0.0)
    calls = dict.fromkeys(HOT, 0)
    peak = 0.0
    for r in range(int(repeats)):
        t0 = clock()
        _, build = tracker.build(video)
        t_build = clock() - t0
        t0 = clock()
        tracker.track(video, build=build)
        t_detect = clock() - t0
        _peak_reset(dev)
        t0 = clock()
        tracker.track(video)
        t_track = clock() - t0
        if r == 0:  # before this size's first instrumented run: later repeats would count the baseline's arrays
            peak = _peak_mib(dev)
        videos.append(video_times(cfg, video, build, t_build))  # after the peak: it holds every chunk's evidence
        learned.append(learned_times(cfg, video, build, t_build))
        # instrumented: the hot stages of torchpose and of the baseline on the same inputs
        with HotStages(dev, baseline=baseline) as hb:
            _, b2 = tracker.build(video)
        with HotStages(dev, baseline=baseline) as hd:
            tracker.track(video, build=b2)
        tb, bb = sum(hb.torch.values()), sum(hb.base.values())
        td, bd = sum(hd.torch.values()), sum(hd.base.values())
        runs["build"].append(t_build)
        runs["detect"].append(t_detect)
        runs["track"].append(t_track)
        runs["base_build"].append(t_build - tb + bb)
        runs["base_detect"].append(t_detect - td + bd)
        runs["base_track"].append(t_track - (tb + td) + (bb + bd))
        for s in HOT:
            hot_t[s].append(hb.torch[s] + hd.torch[s])
            hot_b[s].append(hb.base[s] + hd.base[s])
            err[s] = max(err[s], hb.err[s], hd.err[s])
            calls[s] = max(calls[s], hb.calls[s] + hd.calls[s])
        log.info(
            "%dx%d repeat %d: build %.2fs, detect %.2fs, track %.2fs (baseline track %.2fs)",
            height,
            width,
            r + 1,
            t_build,
            t_detect,
            t_track,
            runs["base_track"][-1],
        )
    med = {k: statistics.median(v) for k, v in runs.items()}
    return {
        "size": [int(height), int(width)],
        "device": str(dev),
        "frames": n_frames,
        "searched": n_search,
        "seconds": med,
        "per_frame": {
            "build": med["build"] / n_search,
            "detect": med["detect"] / n_frames,
            "track": med["track"] / n_frames,
            "base_build": med["base_build"] / n_search,
            "base_detect": med["base_detect"] / n_frames,
            "base_track": med["base_track"] / n_frames,
        },
        "fps": n_frames / med["track"],
        "base_fps": n_frames / med["base_track"] if med["base_track"] > 0 else math.inf,
        "hot": {
            s: {
                "torchpose": statistics.median(hot_t[s]),
                "baseline": statistics.median(hot_b[s]),
                "calls": calls[s],
                "err": err[s],
            }
            for s in HOT
        },
        "peak_mib": peak,
        "video": {k: statistics.median(v[k] for v in videos) for k in videos[0]},
        "learned": {k: statistics.median(v[k] for v in learned) for k in learned[0]},
    }


# -- report --------------------------------------------------------------------------------------------------
def _nearest(rows: list[dict], pixels: int) -> dict:
    return min(rows, key=lambda r: abs(math.log(r["size"][0] * r["size"][1] / pixels)))


def summary_line(rows: list[dict]) -> str:
    """``speedup S fps240 F1 fps480 F2`` (see the module docstring)."""
    speedup = sum(r["seconds"]["base_track"] for r in rows) / sum(r["seconds"]["track"] for r in rows)
    f240 = _nearest(rows, 240 * 320)["fps"]
    f480 = _nearest(rows, 480 * 640)["fps"]
    return f"speedup {speedup:.3g} fps240 {f240:.3g} fps480 {f480:.3g}"


def format_table(rows: list[dict]) -> str:
    """Per size: ms per frame of build / detect / track for both, frames/s, peak memory; then the hot stages."""
    mem = "peak MiB" + (" (cuda)" if rows and rows[0]["device"].startswith("cuda") else " (rss)")
    head = (
        f"{'size':>9} {'frames':>6} {'':>9} {'build ms/f':>10} {'detect ms/f':>11} {'track ms/f':>10} "
        f"{'fps':>6} {mem:>16}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        pf, size = r["per_frame"], f"{r['size'][0]}x{r['size'][1]}"
        lines.append(
            f"{size:>9} {r['frames']:>6} {'torchpose':>9} {1e3 * pf['build']:10.1f} "
            f"{1e3 * pf['detect']:11.1f} {1e3 * pf['track']:10.1f} {r['fps']:6.2f} {r['peak_mib']:16.0f}"
        )
        lines.append(
            f"{'':>9} {'':>6} {'baseline':>9} {1e3 * pf['base_build']:10.1f} "
            f"{1e3 * pf['base_detect']:11.1f} {1e3 * pf['base_track']:10.1f} {r['base_fps']:6.2f} {'':>16}"
        )
        lines.append(
            f"{'':>9} {'':>6} {'speedup':>9} {pf['base_build'] / pf['build']:9.2f}x "
            f"{pf['base_detect'] / pf['detect']:10.2f}x {pf['base_track'] / pf['track']:9.2f}x"
        )
    lines.append("")
    head2 = (
        f"{'size':>9} {'hot stage':>10} {'calls':>6} {'torchpose s':>11} {'baseline s':>10} {'speedup':>8} "
        f"{'max err':>9}"
    )
    lines += [head2, "-" * len(head2)]
    for r in rows:
        size = f"{r['size'][0]}x{r['size'][1]}"
        for s in HOT:
            h = r["hot"][s]
            sp = h["baseline"] / h["torchpose"] if h["torchpose"] > 0 else math.nan
            lines.append(
                f"{size:>9} {s:>10} {h['calls']:>6} {h['torchpose']:11.3f} {h['baseline']:10.3f} "
                f"{sp:7.2f}x {h['err']:9.1e}"
            )
            size = ""
    return "\n".join(lines)


def run_bench(cfg: Any, echo: bool = True) -> dict:
    """Run the benchmark of the composed ``bench`` config; print the table and the summary line (``echo``).

    Returns:
        ``{"rows": [...per size...], "table": str, "video": [one line per size], "line": "speedup ... fps240 ...
        fps480 ..."}``.
    """
    import cv2
    import torch

    cfg = typed(cfg, BenchConfig)
    sizes = [tuple(int(v) for v in s) for s in cfg.sizes]
    frames, repeats = int(cfg.frames), int(cfg.repeats)
    frac = float(cfg.person_fraction)
    threads, prev = cfg.threads, (torch.get_num_threads(), cv2.getNumThreads())
    if threads is not None:  # torch's intra-op threads and OpenCV's (the baseline's) alike
        torch.set_num_threads(int(threads))
        cv2.setNumThreads(int(threads))
    try:
        rows = _run_sizes(cfg, sizes, frames, repeats, frac)
    finally:
        torch.set_num_threads(prev[0])
        cv2.setNumThreads(prev[1])
    table, line = format_table(rows), summary_line(rows)
    videos = [video_line(r) for r in rows] + [learned_line(r) for r in rows]
    if echo:
        print(table)
        print("\n".join(videos))
        print(line, flush=True)
    out = cfg.output
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps({"rows": rows, "video": videos, "line": line}, indent=1))
    return {"rows": rows, "table": table, "video": videos, "line": line}


def _run_sizes(cfg: Any, sizes: list[tuple[int, int]], frames: int, repeats: int, frac: float) -> list[dict]:
    import torch

    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="torchpose-bench-") as tmp:
        for H, W in sizes:
            ph = max(frac * H, float(cfg.min_person_height))
            video = render(Path(tmp), H, W, frames, ph, cfg.seed)
            c = size_config(cfg, ph)
            if cfg.warmup and not rows:  # one untimed short run: imports, kernels, caches
                from torchpose.tracker import Tracker

                short = render(Path(tmp) / "warmup", H, W, min(frames, 4), ph, cfg.seed)
                try:
                    Tracker(c).track(short)
                except Exception as e:  # noqa: BLE001 - only a warm-up; the timed runs report real errors
                    log.warning("bench warm-up failed: %s", e)
            log.info(
                "bench %dx%d: %d frames, person %.0f px, %d repeats, torch threads %d",
                H,
                W,
                frames,
                ph,
                repeats,
                torch.get_num_threads(),
            )
            rows.append(bench_size(c, H, W, video, repeats, baseline=cfg.baseline))
    return rows
