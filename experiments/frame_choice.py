"""How model building's choice of frame and person height (``build.scale_by``) does, against the best it could do.

For every clip, model building runs once at the default settings (cached by experiments/cache.py) and keeps every
searched frame's stylised pose at every height. This script scores each found (frame, height) pose against the
truth (synthetic) or the MediaPipe reference (real clips), strict one-arm PCP as experiments/model_building.py,
and reports which pose each choice rule would keep, using :func:`torchpose.stage1.frames.choose_frame` itself:

- ``frame_score``: the best frame score (the thesis's 4.3.3; the default);
- ``rank_sum``: the smallest rank by frame score plus rank by the pose's image likelihood;
- ``loglik``: the image likelihood alone (for reference; not a config value);
- ``best``: the best PCP among the found poses (an upper bound for any rule).

    python experiments/frame_choice.py            # 30 synthetic clips + every real clip
    python experiments/frame_choice.py --clips synthetic:fast:lookalike:4 haggui_walk1
    python experiments/frame_choice.py --clips davis_parkour -- build.foreground.moving_camera=off

Writes experiments/results/frame_choice.{csv,md}.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cache import cached_build  # noqa: E402
from detection import RESULTS, compose  # noqa: E402
from tables import write_rows  # noqa: E402
from temporal import all_clips, load_clip  # noqa: E402

SYNTHETIC = ([f"synthetic:walk:none:{s}" for s in range(4)] + [f"synthetic:mixed:none:{s}" for s in range(4)]
             + [f"synthetic:fast:none:{s}" for s in range(2)] + [f"synthetic:walk:puppet:{s}" for s in range(2)]
             + [f"synthetic:fast:puppet:{s}" for s in range(2)] + [f"synthetic:fast:lookalike:{s}" for s in range(8)]
             + [f"synthetic:fast:torso_arms:{s}" for s in range(8)])
RULES = ("frame_score", "rank_sum", "loglik")


def pose_pcps(build, ref) -> dict[tuple[int, float], float]:
    """Strict one-arm PCP of every found stylised pose ``{(input frame, person height): pcp}`` over the frames
    where the reference sees the person."""
    from torchpose.eval.metrics import pcp_one_arm, sticks_from_track

    ridx = ref.index.tolist()
    out = {}
    for h, (index, det) in build.detections.items():
        for k, fi in enumerate(index.tolist()):
            if not bool(det.found[k]) or fi not in ridx or not ref.visible[ridx.index(fi)].any():
                continue
            i = ridx.index(fi)
            pe, pp = sticks_from_track(det.track[k:k + 1].scale(1.0 / build.scale))
            out[(fi, round(float(h), 3))] = pcp_one_arm(pe, pp, ref.ends[i:i + 1], ref.visible[i:i + 1]).overall
    return out


def run_clip(name: str, overrides: list[str] | tuple = ()) -> dict:
    import torch
    from omegaconf import OmegaConf

    from torchpose.stage1.frames import choose_frame
    from torchpose.core.errors import TorchposeError

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose(list(overrides))
        path, ref = load_clip(name, cfg, Path(tmp))
        try:
            build = cached_build(path, cfg, name)
        except TorchposeError as e:
            return {"clip": name, "error": str(e)}
    pcp = pose_pcps(build, ref)
    rows = [r for r in build.frame_scores if r["found"] and (r["index"], round(r["person_height"], 3)) in pcp]
    row = {"clip": name, "found": len(rows)}
    if not rows:
        return row
    for rule in RULES:
        if rule == "loglik":
            pick = max(rows, key=lambda r: r["loglik"])
        else:
            b = OmegaConf.merge(cfg.build, {"scale_by": rule})
            pick = choose_frame(rows, build.detections, b)[1]
        key = (pick["index"], round(pick["person_height"], 3))
        row[rule] = round(pcp[key], 3)
        row[f"{rule}_height"] = round(pick["person_height"], 1)
    row["best"] = round(max(pcp.values()), 3)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", nargs="*", default=None)
    ap.add_argument("--out", default=str(RESULTS / "frame_choice"))
    ap.add_argument("overrides", nargs="*", help="Hydra overrides (after --), e.g. build.foreground.moving_camera=off")
    a = ap.parse_args(argv)
    names = a.clips or SYNTHETIC + [c for c in all_clips() if not c.startswith("synthetic:")]
    rows = []
    for n in names:
        rows.append(run_clip(n, a.overrides))
        print(rows[-1], flush=True)
    cols = ["clip", "found", *[c for r in RULES for c in (r, f"{r}_height")], "best", "error"]
    groups = {"synthetic": [r for r in rows if r["clip"].startswith("synthetic:")],
              "real": [r for r in rows if not r["clip"].startswith("synthetic:")]}
    for g, rs in groups.items():
        rs = [r for r in rs if "best" in r]
        if rs:
            mean = {"clip": f"mean over {len(rs)} {g} clips"}
            for c in (*RULES, "best"):
                mean[c] = round(sum(r[c] for r in rs) / len(rs), 3)
            rows.append(mean)
            print(mean)
    write_rows(rows, Path(a.out), cols)


if __name__ == "__main__":
    main()
