"""Speed of the strided correlations (``conv.FilterBank(stride=s)``) against the full ones, measured in one run.

    python experiments/bench_stride.py                      # 240x320 and 480x640, stride 2, 4 frames, 3 repeats
    python experiments/bench_stride.py --strides 2 3 --frames 8

Two banks, each as the pipeline builds it:

* **potentials**: stage 2's :class:`torchpose.stage2.filters.PartFilters` (61 combined kernels over 6 part maps, the
  balanced flanks of the default), person half the frame height;
* **chamfer**: stage 1's :class:`torchpose.ops.chamfer.ChamferMatcher` streaming one orientation at a time
  (:meth:`~torchpose.ops.chamfer.ChamferMatcher.orientation_costs`, the 5 person heights of ``build.scale_factors``
  and the pruned orientations of the strict tree), on the oriented edges of a synthetic walk.

For each size and stride it prints the best of ``repeats`` wall-clock times per frame, the ratio to stride 1
measured in the same run, and the largest difference between the strided output and the full output at every
s-th pixel (the strided result is exact there, so this is float rounding). Torch's own thread count is used
(``--threads`` to set it).
"""

from __future__ import annotations

import argparse
import math
import time


def _best(fn, repeats: int) -> float:
    fn()  # warm-up (spectra on the device, allocator)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def _max_diff(a, b) -> float:
    import torch

    fin = torch.isfinite(b)
    if not torch.equal(fin, torch.isfinite(a)):
        return math.inf
    return float((a[fin] - b[fin]).abs().max()) if bool(fin.any()) else 0.0


def bench_potentials(H: int, W: int, frames: int, strides, repeats: int) -> list[dict]:
    import torch

    from torchpose.core.body import Body
    from torchpose.stage2.filters import PartFilters

    body = Body.from_height(H / 2)
    prob = torch.rand(frames, 6, H, W, generator=torch.Generator().manual_seed(0))
    full = PartFilters(body, (H, W), flank_weight="balanced")
    ref = full(prob)
    t1 = _best(lambda: full(prob), repeats)
    rows = [{"bank": "potentials", "size": f"{H}x{W}", "stride": 1, "ms": 1e3 * t1 / frames, "ratio": 1.0, "err": 0.0}]
    for s in strides:
        pf = PartFilters(body, (H, W), flank_weight="balanced", stride=s)
        out = pf(prob)
        t = _best(lambda: pf(prob), repeats)
        rows.append({"bank": "potentials", "size": f"{H}x{W}", "stride": s, "ms": 1e3 * t / frames, "ratio": t1 / t,
                     "err": _max_diff(out, ref[..., ::s, ::s])})
    return rows


def bench_chamfer(H: int, W: int, frames: int, strides, repeats: int) -> list[dict]:
    import torch
    from omegaconf import OmegaConf

    from torchpose.core.body import Body
    from torchpose.stage1.stylised import StylisedDetector
    from torchpose.cli import conf_dir
    from torchpose.ops.edges import oriented_edges
    from torchpose.eval.synth import SynthConfig, render_clip

    b = OmegaConf.load(f"{conf_dir()}/build/default.yaml")
    bodies = [Body.from_height(H / 2 * float(f)) for f in b.scale_factors]
    clip = render_clip(SynthConfig(height=H, width=W, num_frames=frames, person_height=H / 2, min_visible=0.5))
    fr = torch.from_numpy(clip.frames).permute(0, 3, 1, 2).float() / 255
    e = b.edges
    edges = oriented_edges(fr, sigma=float(e.sigma), elongation=float(e.elongation), threshold=float(e.threshold),
                           num_bins=int(e.num_bins))

    def make(s):  # model building's own matcher (part sizes, pruned orientations) at this stride
        return StylisedDetector(bodies, (H, W), OmegaConf.merge(b, {"chamfer": {"stride": s}})).matcher

    def run(m):
        return {o: c for o, _, c in m.orientation_costs(edges)}

    m1 = make(1)
    ref = run(m1)
    t1 = _best(lambda: run(m1), repeats)
    rows = [{"bank": "chamfer", "size": f"{H}x{W}", "stride": 1, "ms": 1e3 * t1 / frames, "ratio": 1.0, "err": 0.0}]
    for s in strides:
        m = make(s)
        out = run(m)
        t = _best(lambda: run(m), repeats)
        err = max(_max_diff(out[o], ref[o][..., ::s, ::s]) for o in ref)
        rows.append({"bank": "chamfer", "size": f"{H}x{W}", "stride": s, "ms": 1e3 * t / frames, "ratio": t1 / t,
                     "err": err})
    return rows


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="*", default=["240x320", "480x640"])
    ap.add_argument("--strides", nargs="*", type=int, default=[2])
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None)
    a = ap.parse_args(argv)
    import torch

    from torchpose.runtime import retain_freed_memory

    if a.threads:
        torch.set_num_threads(a.threads)
    retain_freed_memory()  # as the pipeline runs (conf retain_freed_memory: true)
    rows = []
    for size in a.sizes:
        H, W = (int(v) for v in size.lower().split("x"))
        rows += bench_potentials(H, W, a.frames, a.strides, a.repeats)
        rows += bench_chamfer(H, W, a.frames, a.strides, a.repeats)
    print(f"{'bank':>10} {'size':>8} {'stride':>6} {'ms/frame':>9} {'speed-up':>8} {'max diff':>9}"
          f"   ({torch.get_num_threads()} threads)")
    for r in rows:
        print(f"{r['bank']:>10} {r['size']:>8} {r['stride']:>6} {r['ms']:9.1f} {r['ratio']:7.2f}x {r['err']:9.1e}")
    return rows


if __name__ == "__main__":
    main()
