"""The summary of experiments/scale_gate.py (where the gated scale search looks) on a hand-made record."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
from scale_gate import summary  # noqa: E402


def test_gate_searches_the_low_evidence_frames_and_keeps_the_best_factor():
    # 4 frames seen by the reference, 1 not (ignored). Factor 1.0 is right on frames 0-1 (evidence -0.5) and
    # wrong on frames 2-3 (evidence -1.2, and -inf: nothing found); factor 1.4 is right on 2-3 with -0.9.
    vis = [True, True, True, True, False]
    data = {"clip": {
        "1.0": {"evidence": [-0.5, -0.5, -1.2, None, -0.1], "hit": [True, True, False, False, True], "vis": vis},
        "1.4": {"evidence": [-0.7, -0.4, -0.9, -0.9, -0.1], "hit": [False, False, True, True, True], "vis": vis},
    }}
    lines = summary(data, gates=[-1.0, 0.0]).splitlines()
    assert lines[0].startswith("clip: 4 frames") and "1: 0.50" in lines[0] and "1.4: 0.50" in lines[0]
    assert "right at some factor 1.00" in lines[0]
    # every frame searched: frame 1 goes to 1.4 (-0.4 > -0.5), which is wrong there
    assert lines[2] == "  every frame searched: torso 0.75"
    assert lines[3] == "  gate -1: 50% of frames searched, torso 1.00"  # frames 2 and 3 only
    assert lines[4] == "  gate 0: 100% of frames searched, torso 0.75"
