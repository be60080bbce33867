"""The package's benchmark (``torchpose bench``, :mod:`torchpose.bench.run`) published as a results table: per
frame size, the milliseconds per frame of model building, detection and the whole track for torchpose and for
the OpenCV/numpy baseline of its hot stages, the speedup of the whole track, frames per second and peak memory.

    python -m experiments.benchmark                                # the bench config's sizes and frames
    python -m experiments.benchmark repeats=3 threads=1            # any override of the bench config
    python -m experiments.benchmark sizes=[[60,80]] frames=4 repeats=1 warmup=false   # a quick check

The arguments are Hydra overrides of the ``bench`` config (:class:`torchpose.core.config.BenchConfig`). Publishes
docs/results/benchmark.{csv,md} (markers ``benchmark``) into docs/benchmark.md and README.md, with the bench's
summary line (``speedup S fps240 F1 fps480 F2``) after the table in the .md.
"""

from __future__ import annotations

import logging
import sys

from experiments.common import command_line, publish

DOCS = ("docs/benchmark.md", "README.md")
KEYS = [
    "size",
    "device",
    "frames",
    "searched",
    "build_ms",
    "detect_ms",
    "track_ms",
    "base_build_ms",
    "base_detect_ms",
    "base_track_ms",
    "speedup",
    "fps",
    "base_fps",
    "peak_mib",
]


def table_rows(rows: list[dict]) -> list[dict]:
    """The table's rows (:data:`KEYS`) of :func:`torchpose.bench.run.run_bench`'s per-size rows: ``*_ms`` =
    milliseconds per frame (per searched frame for build), ``base_*`` the baseline's, ``speedup`` = the
    baseline's whole-track time over torchpose's, ``fps`` / ``base_fps`` = frames per second of the whole track."""
    out = []
    for r in rows:
        pf = r["per_frame"]
        row = {
            "size": f"{r['size'][0]}x{r['size'][1]}",
            "device": r["device"],
            "frames": r["frames"],
            "searched": r["searched"],
        }
        for k in ("build", "detect", "track", "base_build", "base_detect", "base_track"):
            row[f"{k}_ms"] = round(1e3 * pf[k], 1)
        row["speedup"] = round(pf["base_track"] / pf["track"], 2) if pf["track"] > 0 else None
        row["fps"] = round(r["fps"], 2)
        row["base_fps"] = round(r["base_fps"], 2)
        row["peak_mib"] = round(r["peak_mib"])
        out.append(row)
    return out


def main(argv=None):
    from torchpose.bench.run import compose, run_bench

    args = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in args):
        print(__doc__)
        return
    logging.basicConfig(level=logging.WARNING)
    res = run_bench(compose(args))
    publish(
        "benchmark", table_rows(res["rows"]), KEYS, command_line("benchmark", args), docs=DOCS, notes=f"`{res['line']}`"
    )


if __name__ == "__main__":
    main()
