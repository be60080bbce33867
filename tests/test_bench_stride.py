"""experiments/bench_stride.py: the strided banks' timing script reports every size and stride, with the strided
outputs equal to the full ones at every s-th pixel."""

import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

import bench_stride  # noqa: E402


def test_bench_stride_rows_and_exactness(capsys):
    rows = bench_stride.main(["--sizes", "96x128", "--strides", "2", "3", "--frames", "1", "--repeats", "1"])
    assert [(r["bank"], r["stride"]) for r in rows] == [("potentials", 1), ("potentials", 2), ("potentials", 3),
                                                      ("chamfer", 1), ("chamfer", 2), ("chamfer", 3)]
    for r in rows:
        assert r["size"] == "96x128" and math.isfinite(r["ms"]) and r["ms"] > 0 and r["ratio"] > 0
        assert r["err"] < 1e-3, r  # exact up to float rounding (inf if the -inf patterns differed)
    assert [r["ratio"] for r in rows if r["stride"] == 1] == [1.0, 1.0]
    printed = capsys.readouterr().out.splitlines()
    assert len(printed) == 1 + len(rows) and "speed-up" in printed[0]
