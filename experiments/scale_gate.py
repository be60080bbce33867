"""Where the gated per-frame scale search (``detect.scale_search_below``) looks: per clip, the evidence of every
frame at each scale factor alone and whether its torso is right, and what a gate would search and keep.

    python experiments/scale_gate.py                                   # walk_wall, davis_parkour, synthetic walk
    python experiments/scale_gate.py --clips davis_parkour --factors 0.7 1.0 1.4
    python experiments/scale_gate.py --report experiments/results/scale_gate.json   # summary of a saved run

For each factor ``f`` the whole tracker runs with ``detect.scale_factors=[f]`` (default preset otherwise:
mode_parent with the bounded-velocity prior; model building cached by experiments/cache.py). Per frame where
the reference sees the torso it records the evidence (:attr:`torchpose.stage2.detect.Detection.evidence`: the best
sample's mean part score) and a strict torso hit. The summary prints, per clip, the torso rate of each factor
alone, the evidence at factor 1.0 (10th / 50th / 90th percentile), and for each gate the fraction of frames it
searches and the torso rate when the searched frames keep the factor of highest evidence (the factors' own
tracks combined offline: in the tracker the temporal prior then follows the picked pose).

Writes experiments/results/scale_gate.json (``--out``; not with ``--report``) and the summary beside it
(``scale_gate.md``), and prints the summary.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cache import cached_build, compose  # noqa: E402
from detection import DATA, RESULTS, synthetic  # noqa: E402

CLIPS = ["sports2d_walk_wall.mp4", "davis_parkour", "synthetic:walk"]
FACTORS = [0.7, 0.85, 1.0, 1.2, 1.4]
GATES = [-0.6, -0.8, -0.9, -1.0, -1.1]


def measure(name: str, factors: list[float]) -> dict:
    """``{factor: {"evidence": [...], "hit": [...], "vis": [...], "seconds": s}}`` over the reference frames."""
    import torch

    from torchpose.eval.datasets import find_reference, load_reference
    from torchpose.eval.metrics import align_frames, stick_match
    from torchpose.tracker import Tracker

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        ph = None
        if name.startswith("synthetic:"):
            path, ref, ph = synthetic(name.split(":", 1)[1], Path(tmp))
        else:
            path = DATA / "clips" / name
            ref = load_reference(find_reference(path))
        base = compose([])
        if ph is not None:
            base.processing.input_person_height = ph
        build = cached_build(path, base, name)
        for f in factors:
            cfg = compose([f"detect.scale_factors=[{f}]"])
            if ph is not None:
                cfg.processing.input_person_height = ph
            t0 = time.perf_counter()
            res = Tracker(cfg).track(path, keep_samples=True, build=build)
            ev = torch.cat([d.evidence for d in res.stages["detect"]])
            ends, present, _ = align_frames(res.track.rects.ends(), res.track.present, res.track.index, ref.index)
            hit = stick_match(ends[:, 0], ref.ends[:, 0]) & present[:, 0]
            pos = {int(i): k for k, i in enumerate(res.track.index.tolist())}
            out[str(f)] = {"evidence": [float(ev[pos[int(i)]]) if int(i) in pos else None for i in ref.index.tolist()],
                           "hit": hit.tolist(), "vis": ref.visible[:, 0].tolist(),
                           "seconds": round(time.perf_counter() - t0, 1)}
            print(f"{name} factor {f}: {out[str(f)]['seconds']} s", file=sys.stderr, flush=True)
    return out


def summary(data: dict, gates=GATES) -> str:
    import numpy as np

    lines = []
    for name, per in data.items():
        fs = list(per)
        f = np.array([float(x) for x in fs])
        vis = np.array(per[fs[0]]["vis"], dtype=bool)
        H = np.array([per[x]["hit"] for x in fs], dtype=bool)[:, vis]
        E = np.array([[-np.inf if e is None else e for e in per[x]["evidence"]] for x in fs])[:, vis]
        cols = np.arange(H.shape[1])
        lines.append(f"{name}: {H.shape[1]} frames; torso per factor " +
                     ", ".join(f"{a:g}: {h:.2f}" for a, h in zip(f, H.mean(1))) +
                     f"; right at some factor {H.any(0).mean():.2f}")
        if 1.0 not in f:
            continue
        i1 = int(np.flatnonzero(f == 1.0)[0])
        e1 = E[i1][np.isfinite(E[i1])]
        if e1.size:
            p = np.percentile(e1, [10, 50, 90])
            lines.append(f"  evidence at 1.0, 10/50/90th percentile: {p[0]:.2f} / {p[1]:.2f} / {p[2]:.2f}")
        pick = E.argmax(0)
        lines.append(f"  every frame searched: torso {H[pick, cols].mean():.2f}")
        for g in gates:
            low = E[i1] < g
            chosen = np.where(low, pick, i1)
            lines.append(f"  gate {g:g}: {low.mean():.0%} of frames searched, torso {H[chosen, cols].mean():.2f}")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", nargs="*", default=CLIPS)
    ap.add_argument("--factors", nargs="*", type=float, default=FACTORS)
    ap.add_argument("--out", default=str(RESULTS / "scale_gate.json"))
    ap.add_argument("--report", default=None, help="summarise a saved JSON instead of running")
    a = ap.parse_args(argv)
    if a.report:
        data = json.loads(Path(a.report).read_text())
    else:
        import torch

        torch.set_num_threads(1)
        data = {name: measure(name, a.factors) for name in a.clips}
        out = Path(a.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(data))
        tmp.replace(out)
    text = summary(data)
    md = Path(a.out).with_suffix(".md")
    md.write_text("```\n" + text + "\n```\n")
    print(text)


if __name__ == "__main__":
    main()
