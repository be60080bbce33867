"""How model building's choice of frame and person height (``build.scale_by``) does, against the best it could do.

For every clip, model building runs once at the default settings (:func:`experiments.common.cached_build`) and
keeps every searched frame's stylised pose at every height. This script scores each found (frame, height) pose
against the truth (synthetic) or the MediaPipe reference (real clips), strict one-arm PCP as
experiments/model_building.py, and reports which pose each choice rule would keep, using
:func:`torchpose.stage1.frames.choose_frame` itself:

- ``frame_score``: the best frame score (the thesis's 4.3.3; the default);
- ``rank_sum``: the smallest rank by frame score plus rank by the pose's image likelihood;
- ``loglik``: the image likelihood alone (for reference; not a config value);
- ``best``: the best PCP among the found poses (an upper bound for any rule).

    python -m experiments.frame_choice            # 30 synthetic clips + every real clip
    python -m experiments.frame_choice --clips synthetic:fast:lookalike:4 haggui_walk1
    python -m experiments.frame_choice --clips davis_parkour --name frame_choice_moving_off \
        -- build.foreground.moving_camera=off

Publishes docs/results/<name>.{csv,md} (default ``frame_choice``; markers of the same name).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

from experiments.common import cached_build, clip_input, command_line, mean, publish, real_clips, track_config

SYNTHETIC = (
    [f"synthetic:walk:none:{s}" for s in range(4)]
    + [f"synthetic:mixed:none:{s}" for s in range(4)]
    + [f"synthetic:fast:none:{s}" for s in range(2)]
    + [f"synthetic:walk:puppet:{s}" for s in range(2)]
    + [f"synthetic:fast:puppet:{s}" for s in range(2)]
    + [f"synthetic:fast:lookalike:{s}" for s in range(8)]
    + [f"synthetic:fast:torso_arms:{s}" for s in range(8)]
)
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
            pe, pp = sticks_from_track(det.track[k : k + 1].scale(1.0 / build.scale))
            out[(fi, round(float(h), 3))] = pcp_one_arm(pe, pp, ref.ends[i : i + 1], ref.visible[i : i + 1]).overall
    return out


def run_clip(name: str, overrides: list[str] | tuple = ()) -> dict:
    import torch

    from torchpose.core.errors import TorchposeError
    from torchpose.stage1.frames import choose_frame

    torch.set_num_threads(1)
    cfg = track_config(list(overrides))
    with tempfile.TemporaryDirectory() as tmp:
        path, ref, ph = clip_input(name, Path(tmp))
        cfg.processing.input_person_height = ph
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
            pick = choose_frame(rows, build.detections, dataclasses.replace(cfg.build, scale_by=rule))[1]
        key = (pick["index"], round(pick["person_height"], 3))
        row[rule] = round(pcp[key], 3)
        row[f"{rule}_height"] = round(pick["person_height"], 1)
    row["best"] = round(max(pcp.values()), 3)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", nargs="*", default=None)
    ap.add_argument("--name", default="frame_choice", help="the table's name in docs/results")
    ap.add_argument("overrides", nargs="*", help="Hydra overrides (after --), e.g. build.foreground.moving_camera=off")
    a = ap.parse_args(argv)
    names = a.clips or SYNTHETIC + real_clips()
    rows = []
    for n in names:
        rows.append(run_clip(n, a.overrides))
        print(rows[-1], flush=True)
    cols = ["clip", "found", *[c for r in RULES for c in (r, f"{r}_height")], "best", "error"]
    groups = {
        "synthetic": [r for r in rows if r["clip"].startswith("synthetic:")],
        "real": [r for r in rows if not r["clip"].startswith("synthetic:")],
    }
    for g, rs in groups.items():
        rs = [r for r in rs if "best" in r]
        if rs:
            rows.append(
                {"clip": f"mean over {len(rs)} {g} clips", **{c: mean((r[c] for r in rs), 3) for c in (*RULES, "best")}}
            )
    publish(a.name, rows, cols, command_line("frame_choice", argv))


if __name__ == "__main__":
    main()
