"""The summary of experiments/temporal.py (the temporal comparison) on a hand-made table."""

from experiments.temporal import group, summarise


def row(clip, variant, motion, overall=None, error=None):
    return {"clip": clip, "variant": variant, "motion": motion, "overall": overall, "error": error}


def test_summary_means_differences_and_counts_per_group():
    a, b, r = "synthetic:fast:lookalike:0", "synthetic:fast:lookalike:1", "haggui_walk1"
    rows = [
        row(a, "single_frame", "none", 0.50),
        row(a, "mode_parent", "bounded_velocity", 0.60),
        row(b, "single_frame", "none", 0.70),
        row(b, "mode_parent", "bounded_velocity", 0.698),  # within tol
        row(r, "single_frame", "none", 0.30),
        row(r, "mode_parent", "bounded_velocity", 0.20),
        row("davis_parkour", "single_frame", "none", error="no stylised pose found"),
        row("davis_parkour", "mode_parent", "bounded_velocity", error="no stylised pose found"),
    ]
    assert group(a) == "synthetic:fast:lookalike" and group(r) == "real"
    lines = summarise(rows).splitlines()
    assert len(lines) == 2 + 4  # header + 2 groups x 2 combinations (the failed clip is left out)
    got = {
        tuple(c.strip() for c in ln.strip("|").split("|")[:3]): [c.strip() for c in ln.strip("|").split("|")[3:]]
        for ln in lines[2:]
    }
    assert got[("synthetic:fast:lookalike", "mode_parent", "bounded_velocity")] == ["2", "0.649", "+0.049", "1", "0"]
    assert got[("synthetic:fast:lookalike", "single_frame", "none")] == ["2", "0.600", "+0.000", "0", "0"]
    assert got[("real", "mode_parent", "bounded_velocity")] == ["1", "0.200", "-0.100", "0", "1"]
