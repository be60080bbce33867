"""Learned potentials, checked leave-one-clip-out: the kinematic (pairwise) potentials of the single-arm
single-leg tree and the motion model, fitted by gradient descent on the log-likelihood of the reference poses
(torchpose/learn.py), then plugged into the full stage 2 and scored on the clip left out.

    python -m experiments.learn                     # every clip (model building cached)
    python -m experiments.learn --clips synthetic:walk sports2d_run.mp4 haggui_walk3

**Data.** Per clip, the frames of the tuning study (:func:`experiments.common.load_clip`: 4 runs of 8
consecutive frames), detected with the default configuration; each tree node keeps ``--top`` candidates (``Z``
runs over these).

* Kinematics, target ``reference``: the best-scoring candidates plus the reference pose
  appended as candidates (centre and angle from the reference stick, size from the body, image score read
  from the part filters' potentials at its place); ``log p(x_ref)`` under the tree, side-agnostic (the tree's
  arm may be either reference arm, its leg either leg), over the frames where the reference sees the torso,
  the head and at least one whole arm and leg.
* Kinematics, target ``correct``: the candidates that match the reference (PCP, direction kept) first, then
  the best-scoring ones; ``log p(every part of a tree sample is correct)``, over the frames where every node
  has a matching candidate. No reference candidate: the model is fitted on what detection will see.
* Motion: ``log p(x_ref,t | x_ref,t-1)`` per part of every consecutive pair of frames where the reference sees
  it, normalised over the frame-``t`` candidates of its type and the reference (``sigma_x``, ``sigma_y``,
  ``kappa`` per part type).

Each fit: L-BFGS on the mean negative log-likelihood plus a weak quadratic pull (``--prior``) towards the
initial values (the hand-set model's sizes), which keeps parameters the data does not determine in place.

**Folds.** Fold ``i`` fits on every clip but ``i`` (warm-started from the fit on all clips) and runs stage 2 on
clip ``i``'s frames with the learned parameters (the learned pairwise replaces ``Prepared.pairwise`` in a
:class:`~torchpose.stage2.detect.Detector` subclass, which the temporal variants wrap as they wrap the
detector). Columns (side-agnostic strict PCP, overall): ``default`` (the shipped defaults or ``--base``, e.g.
``--base preset=hand_set`` for the hand-set thresholds and the single-frame variant), ``handset_gvm``
(``variant=mode_parent``, ``motion=gaussian_von_mises`` at its config values), ``learned_motion`` (the same
with the learned motion parameters), ``smooth_init`` (single frame, the learned potentials' smooth form at its
initial values, not fitted: separates the form from the fit), ``ref_kin`` / ``correct_kin`` (single frame, kinematics
learned with target ``reference`` / ``correct``), ``ref_both`` / ``correct_both`` (mode_parent with learned kinematics
and
learned motion); ``*_frames``: the training frames of the fold.

Publishes docs/results/<name>.{csv,md} (default ``learn``: the table, then the parameters learned on all clips
and the fit diagnostics; markers ``<name>``), docs/figures/<name>.png (per-clip bars) and
docs/results/<name>_params.json (the all-clip fit).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from experiments.common import (
    SYNTHETIC,
    all_clips,
    bar_chart,
    command_line,
    detect_clip,
    load_clip,
    make_detector,
    mean,
    publish,
    results_dir,
    reuse_filters,
    score,
    sub_reference,
    track_config,
)
from torchpose.io.atomic import write_text
from torchpose.stage2.detect import Detector


class LearnedDetector(Detector):
    """The stage-2 detector with the tree's pairwise terms from :func:`torchpose.model.learn.learned_pairwise`
    (``kinematics``) instead of the hand-set :func:`torchpose.model.potentials.general_pairwise`."""

    def __init__(self, *args, kinematics=None, **kw):
        super().__init__(*args, **kw)
        self.kinematics = kinematics

    def prepare(self, prob, i, generator=None, keep_potentials=False):
        from torchpose.model.learn import learned_pairwise

        prep = super().prepare(prob, i, generator, keep_potentials)
        if self.kinematics is not None:
            with torch.no_grad():
                prep.pairwise = learned_pairwise(
                    self.bodies[i], prep.rects, self.kinematics, self.bodies[i].trees["single"]
                )
        return prep


TARGETS = ("reference", "correct")


@dataclass
class KinData:
    """Kinematic training data of one clip and one target (processing pixels).

    Attributes:
        feats: ``{child: (B, K, K, 3)}`` :func:`~torchpose.model.learn.edge_features` of the kept candidates.
        unary: ``{node: (B, K)}`` log image likelihoods of the kept candidates.
        x: target ``reference``: int64 ``(B, 4, N)`` the reference configurations (arm side x leg side; the
            last two candidates of each node are the reference's sides), else ``None``.
        mask: target ``correct``: ``{node: (B, K)}`` the candidates that match the reference, else ``None``.
    """

    feats: dict
    unary: dict
    x: torch.Tensor | None = None
    mask: dict | None = None

    @property
    def frames(self) -> int:
        return int(next(iter(self.unary.values())).shape[0])

    def log_likelihood(self, tree, kin) -> torch.Tensor:
        from torchpose.model.learn import learned_edge, set_log_likelihood, tree_log_likelihood

        pw = {c: learned_edge(f, *kin.edge_params(c)) for c, f in self.feats.items()}
        if self.x is not None:
            return tree_log_likelihood(tree, self.unary, pw, self.x)
        return set_log_likelihood(tree, self.unary, pw, self.mask)


@dataclass
class ClipData:
    """The training data of one clip: ``kin[target]`` (:class:`KinData`), ``motion`` ``{part type: (prev Rects
    (E, 1), cur Rects (E, Kt), logw (E, Kt), target (E,))}`` and ``mass``, the mean share of a node's image
    likelihood mass held by the candidates kept for the reference target."""

    name: str
    kin: dict
    motion: dict
    mass: float


def _take(r, idx):
    """Rects ``(B, K)`` at candidate indices ``idx`` ``(B, M)``."""
    from torchpose.core.types import Rects

    return Rects(
        r.center.gather(1, idx[..., None].expand(-1, -1, 2)),
        r.angle.gather(1, idx),
        r.length.gather(1, idx),
        r.width.gather(1, idx),
    )


def _topk(key, k):
    """Indices of the ``k`` largest ``key`` entries per row (padded by repeating index 0 when a row is shorter)."""
    import torch.nn.functional as F

    kk = min(k, key.shape[1])
    v, i = key.topk(kk, dim=1)
    if kk < k:
        v, i = F.pad(v, (0, k - kk), value=-math.inf), F.pad(i, (0, k - kk), value=0)
    return v, i


def clip_data(clip, cfg, top: int = 64) -> ClipData | None:
    """Training data of a loaded :class:`experiments.common.Clip` under ``cfg`` (the default ``track`` config)."""
    import torch.nn.functional as F

    from torchpose.core.body import PART_TYPES, PARTS, part_type
    from torchpose.core.types import Rects
    from torchpose.io.video import to_float
    from torchpose.model.learn import (
        SIDES,
        configuration_score,
        correct_candidates,
        edge_features,
        potential_at,
        reference_rects,
    )
    from torchpose.stage2.filters import HEAD_ANGLE
    from torchpose.tracker import resolve_device

    b = clip.build
    det = Detector(b.body, b.appearance, tuple(clip.frames.shape[-2:]), cfg.detect, resolve_device(cfg.device))
    body = det.bodies[det.base]
    tree = body.trees["single"]
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    ref = sub_reference(clip.ref, clip.frame_index)
    row = {int(i): k for k, i in enumerate(ref.index.tolist())}
    unit = (lambda v: v) if det.units == "thesis" else (lambda v: v / det.k)
    acc = {
        t: {
            "feats": {c: [] for c in tree.nodes[1:]},
            "unary": {n: [] for n in tree.nodes},
            "x": [],
            "mask": {n: [] for n in tree.nodes},
        }
        for t in TARGETS
    }
    masses = []
    motion: dict[str, list] = {t: [] for t in PART_TYPES}
    for a, b in clip.runs:
        fi = clip.frame_index[a:b].tolist()
        if any(f not in row for f in fi):
            continue
        rr = torch.tensor([row[f] for f in fi])
        ends = ref.ends[rr] * clip.build.scale  # (B, 10, 2, 2) processing px
        vis = ref.visible[rr]  # (B, 10)
        fg = None if clip.foreground is None else clip.foreground[a:b]
        with torch.no_grad():
            prob = det.probability_maps(to_float(clip.frames[a:b], det.device), fg)
            prep = det.prepare(prob, det.base, gen, keep_potentials=True)
        refr = reference_rects(ends, body, "body", HEAD_ANGLE)
        B = b - a
        rects = {t: {} for t in TARGETS}
        for n in tree.nodes:
            t = part_type(PARTS[n])
            c = prep.candidates[t]
            s = c.logscore.masked_fill(~c.valid, -math.inf)
            real = list(SIDES[t])
            # target "reference": the best-scoring candidates plus the reference's sides (torso/head: one)
            sv, si = _topk(s, top)
            sides = real + [real[0]] * (2 - len(real))
            r_side = refr[:, sides]  # (B, 2)
            r_score = potential_at(
                prep.potentials, PART_TYPES.index(t), r_side, det.filters[det.base].angles, det.filters[det.base].stride
            )
            r_ok = vis[:, sides].clone()
            if len(real) == 1:
                r_ok[:, 1] = False
            r_score = r_score.masked_fill(~r_ok, -math.inf)
            kept = _take(c.rects, si)
            rects["reference"][n] = Rects.cat([kept, r_side], 1)
            scl = unit(torch.cat([sv, r_score], 1))
            acc["reference"]["unary"][n].append(torch.log_softmax(scl, 1).nan_to_num(nan=-math.inf, neginf=-math.inf))
            tot = torch.logsumexp(torch.cat([unit(s), unit(r_score)], 1), 1)
            masses.append(float((torch.logsumexp(scl, 1) - tot).exp().nan_to_num(0.0).mean()))
            # target "correct": the candidates matching a reference side first (best match first), then the best
            ok, err = correct_candidates(c.rects, ends[:, real], vis[:, real])
            ok = ok & c.valid
            key = torch.where(ok, 1e6 - err.clamp(max=1e5), s)
            _, ci = _topk(key, top)
            rects["correct"][n] = _take(c.rects, ci)
            cs = s.gather(1, ci)
            acc["correct"]["unary"][n].append(
                torch.log_softmax(unit(cs), 1).nan_to_num(nan=-math.inf, neginf=-math.inf)
            )
            acc["correct"]["mask"][n].append(ok.gather(1, ci) & torch.isfinite(cs))
            # motion examples: every visible part of this type, consecutive frames
            cr = c.rects
            for p in real:
                okp = vis[1:, p] & vis[:-1, p]
                if not bool(okp.any()):
                    continue
                prev = refr[:-1, p : p + 1][okp]
                cur = Rects.cat([cr[1:], refr[1:, p : p + 1]], 1)[okp]
                logw = torch.cat([torch.where(c.valid[1:], 0.0, -math.inf), torch.zeros(B - 1, 1)], 1)[okp]
                motion[t].append((prev, cur, logw))
        for tg in TARGETS:
            for cn, pn in zip(tree.nodes[1:], tree.parent[1:]):
                acc[tg]["feats"][cn].append(edge_features(rects[tg][cn], rects[tg][pn], body.hinge[cn]))
        combos = []
        for sa in (0, 1):
            for sl in (0, 1):
                side = lambda n: (
                    sa
                    if part_type(PARTS[n]) in ("upper_arm", "lower_arm")
                    else sl
                    if part_type(PARTS[n]) in ("upper_leg", "lower_leg")
                    else 0
                )
                combos.append([top + side(n) for n in tree.nodes])
        acc["reference"]["x"].append(torch.tensor(combos)[None].expand(B, -1, -1))
    if not acc["reference"]["x"]:
        return None
    kin = {}
    for tg in TARGETS:
        feats = {c: torch.cat(v) for c, v in acc[tg]["feats"].items()}
        unary = {n: torch.cat(v) for n, v in acc[tg]["unary"].items()}
        if tg == "reference":
            x = torch.cat(acc[tg]["x"])
            zero = {c: torch.zeros(f.shape[:3]) for c, f in feats.items()}
            with torch.no_grad():  # frames with at least one fully visible reference configuration
                keep = torch.isfinite(configuration_score(tree, unary, zero, x)).any(1)
            kin[tg] = KinData({c: f[keep] for c, f in feats.items()}, {n: u[keep] for n, u in unary.items()}, x=x[keep])
        else:
            mask = {n: torch.cat(v) for n, v in acc[tg]["mask"].items()}
            keep = torch.stack([m.any(1) for m in mask.values()]).all(0)  # every node has a matching candidate
            kin[tg] = KinData(
                {c: f[keep] for c, f in feats.items()},
                {n: u[keep] for n, u in unary.items()},
                mask={n: m[keep] for n, m in mask.items()},
            )
    mot = {}
    for t, items in motion.items():
        if not items:
            continue
        K = max(i[1].shape[1] for i in items)
        curs, logws, targets = [], [], []
        for _, cur, logw in items:  # pad the candidates (not the reference, the last column) to K - 1
            k = cur.shape[1]
            p = K - k
            cand = cur[:, : k - 1]
            if p:
                cand = Rects(
                    F.pad(cand.center, (0, 0, 0, p)),
                    F.pad(cand.angle, (0, p)),
                    F.pad(cand.length, (0, p), value=1.0),
                    F.pad(cand.width, (0, p), value=1.0),
                )
            curs.append(Rects.cat([cand, cur[:, k - 1 :]], 1))
            logws.append(torch.cat([F.pad(logw[:, : k - 1], (0, p), value=-math.inf), logw[:, k - 1 :]], 1))
            targets.append(torch.full((cur.shape[0],), K - 1))
        mot[t] = (Rects.cat([i[0] for i in items], 0), Rects.cat(curs, 0), torch.cat(logws), torch.cat(targets))
    return ClipData(clip.name, kin, mot, sum(masses) / max(1, len(masses)))


def kinematic_loss(data: list[KinData], kin, tree, prior: float, init: dict):
    """Mean NLL per frame over ``data`` plus ``prior`` x the squared distance of the parameters from ``init``."""

    def loss():
        tot, n = 0.0, 0
        for d in data:
            ll = d.log_likelihood(tree, kin)
            tot = tot - ll.sum()
            n += ll.shape[0]
        reg = sum(((p - init[k]) ** 2).sum() for k, p in kin.named_parameters())
        return tot / max(n, 1) + prior * reg

    return loss


def motion_loss(data: list[ClipData], mot, prior: float, init: dict):
    from torchpose.model.learn import motion_log_likelihood

    def loss():
        tot, n = 0.0, 0
        for d in data:
            for t, (prev, cur, logw, target) in d.motion.items():
                ll = motion_log_likelihood(prev, cur, logw, target, mot.params(t), t)
                tot = tot - ll.sum()
                n += ll.shape[0]
        reg = sum(((p - init[k]) ** 2).sum() for k, p in mot.named_parameters())
        return tot / max(n, 1) + prior * reg

    return loss


def fit_fold(data: list[ClipData], tree, start: dict | None = None, steps: int = 60, prior: float = 1e-3):
    """``({"motion": LearnedMotion, "reference": LearnedKinematics, "correct": LearnedKinematics}, diagnostics)``
    fitted on ``data`` (from ``start``, a previous fit, else the initial values; the prior pulls towards the
    initial values in either case)."""
    from torchpose.model.learn import LearnedKinematics, LearnedMotion, fit

    models, diag = {"motion": LearnedMotion(), **{t: LearnedKinematics(tree) for t in TARGETS}}, {}
    for name, m in models.items():
        init = {k: v.detach().clone() for k, v in m.named_parameters()}
        if start is not None:
            m.load_state_dict(start[name].state_dict())
        if name == "motion":
            loss = motion_loss(data, m, prior, init)
        else:
            loss = kinematic_loss([d.kin[name] for d in data if d.kin[name].frames], m, tree, prior, init)
        h = fit(loss, list(m.parameters()), steps=steps)
        diag[f"{name}_nll"] = (round(h[0], 4), round(h[-1], 4), len(h))
    models["init"] = LearnedKinematics(tree)  # the learned form at its initial values, not fitted
    return models, diag


#: column -> (variant/motion overrides, learned kinematics target or None, learned motion?)
CONFIGS = {
    "default": ([], None, False),
    "handset_gvm": (["variant=mode_parent", "motion=gaussian_von_mises"], None, False),
    "learned_motion": (["variant=mode_parent", "motion=gaussian_von_mises"], None, True),
    "smooth_init": ([], "init", False),
    "ref_kin": ([], "reference", False),
    "ref_both": (["variant=mode_parent", "motion=gaussian_von_mises"], "reference", True),
    "correct_kin": ([], "correct", False),
    "correct_both": (["variant=mode_parent", "motion=gaussian_von_mises"], "correct", True),
}


def evaluate_clip(clip, models: dict | None, names=tuple(CONFIGS), base=()) -> dict:
    """PCP (overall) of ``clip`` under the configurations ``names`` of :data:`CONFIGS` with ``models`` (``base``:
    Hydra overrides under every configuration)."""
    out = {}
    for name in names:
        ov, target, learned_motion = CONFIGS[name]
        cfg = track_config([*base, *ov])
        cfg.processing.input_person_height = clip.person_height
        if learned_motion:
            cfg.motion.per_part = models["motion"].config()["per_part"]
        det = make_detector(clip, cfg, LearnedDetector, kinematics=models[target] if target else None)
        out[name] = score(clip, detect_clip(clip, cfg, det))["overall"]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", nargs="*", default=None, help="default: experiments.common.SYNTHETIC + every real clip")
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--top", type=int, default=64, help="candidates kept per tree node for the likelihood")
    ap.add_argument("--steps", type=int, default=60, help="L-BFGS iterations per fit")
    ap.add_argument("--prior", type=float, default=1e-3)
    ap.add_argument(
        "--base",
        nargs="*",
        default=[],
        help="Hydra overrides under every configuration and the training detections (e.g. preset=hand_set)",
    )
    ap.add_argument("--name", default="learn", help="the table's name in docs/results")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    reuse_filters()
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        clips, failed, data = [], {}, {}
        for name in a.clips or all_clips(SYNTHETIC):
            t0 = time.perf_counter()
            c = load_clip(name, Path(tmp), a.frames, a.runs)
            if c.error:
                failed[name] = c.error
                print(json.dumps({"clip": name, "error": c.error}), flush=True)
                continue
            cfg = track_config(list(a.base))
            cfg.processing.input_person_height = c.person_height
            d = clip_data(c, cfg, a.top)
            clips.append(c)
            if d is not None:
                data[name] = d
            print(
                json.dumps(
                    {
                        "clip": name,
                        "seconds": round(time.perf_counter() - t0, 1),
                        "frames": {t: 0 if d is None else d.kin[t].frames for t in TARGETS},
                        "motion_pairs": 0 if d is None else {t: int(v[3].shape[0]) for t, v in d.motion.items()},
                        "top_mass": None if d is None else round(d.mass, 3),
                    }
                ),
                flush=True,
            )
        tree = clips[0].build.body.trees["single"]
        t0 = time.perf_counter()
        full, full_diag = fit_fold(list(data.values()), tree, steps=a.steps, prior=a.prior)
        print(json.dumps({"fit": "all", "seconds": round(time.perf_counter() - t0, 1), **full_diag}), flush=True)
        rows = []
        for c in clips:
            t0 = time.perf_counter()
            train = [d for n, d in data.items() if n != c.name]
            models, diag = fit_fold(train, tree, start=full, steps=a.steps, prior=a.prior)
            r = {
                "clip": c.name,
                **{k: None if v is None else round(v, 4) for k, v in evaluate_clip(c, models, base=a.base).items()},
            }
            for t in TARGETS:
                r[f"{t}_frames"] = sum(d.kin[t].frames for d in train)
            rows.append(r)
            print(json.dumps({**r, "seconds": round(time.perf_counter() - t0, 1), **diag}), flush=True)
    rows += [{"clip": n, "error": e} for n, e in failed.items()]
    scored = [r for r in rows if "error" not in r]
    rows.append({"clip": "mean", **{k: mean((r.get(k) for r in scored), 4) for k in CONFIGS}})
    params = {t: full[t].table() for t in TARGETS}
    params["motion"] = full["motion"].config()
    write_text(results_dir() / f"{a.name}_params.json", json.dumps(params, indent=1))
    lines = notes(params, full_diag, data, track_config(list(a.base)))
    lines += ["", f"Run time: {time.perf_counter() - t_start:.0f} s ({a.frames} frames per clip, 1 torch thread)."]
    publish(
        a.name,
        rows,
        ["clip", *CONFIGS, *[f"{t}_frames" for t in TARGETS], "error"],
        command_line("learn", argv),
        notes="\n".join(lines),
    )
    print("\n".join(lines))
    plot(rows, f"{a.name}.png")


def notes(params: dict, diag: dict, data: dict, cfg) -> list[str]:
    """The Markdown after the table: the parameters learned on all clips beside the hand-set ones of ``cfg``, and
    the fit's diagnostics."""
    c, m = cfg.detect.constraints, cfg.motion
    sigma = c.joint_tol / math.sqrt(2 * c.joint_weight) if c.joint_weight > 0 else math.inf
    keys = ("child", "parent", "along_mean", "sigma_along", "sigma_across", "angle_mean_deg", "kappa")
    lines = [
        "Parameters learned on all clips (kinematics: joint offsets in child lengths, angles in degrees; "
        f"hand-set model for comparison: joint term ~ sigma {sigma:.2f}, hard limit {c.joint_tol:g}):"
    ]
    for t in TARGETS:
        lines += ["", f"Target `{t}`:", "", "| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
        lines += ["| " + " | ".join(str(r[k]) for k in keys) + " |" for r in params[t]]
    lines += [
        "",
        f"Motion (processing pixels, person ~{cfg.processing.person_height:g} px; config: sigma_x "
        f"{m.sigma_x:g}, sigma_y {m.sigma_y:g}, kappa {m.kappa:g}):",
        "",
        "| part type | sigma_x | sigma_y | kappa |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {t} | {v['sigma_x']} | {v['sigma_y']} | {v['kappa']} |" for t, v in params["motion"]["per_part"].items()
    ]
    lines += [
        "",
        "Fit on all clips (NLL first -> last, evaluations): "
        + "; ".join(f"{k} {v[0]} -> {v[1]} ({v[2]})" for k, v in diag.items())
        + ". Kept candidates (target reference) hold "
        + ", ".join(f"{n} {d.mass:.2f}" for n, d in data.items())
        + " of the image likelihood mass.",
    ]
    return lines


def plot(rows: list[dict], name: str):
    """Per clip, the PCP of every configuration of :data:`CONFIGS`, as docs/figures/<name>."""
    rows = [r for r in rows if "error" not in r]
    return bar_chart(
        name,
        [r["clip"] for r in rows],
        {k: [r.get(k) for r in rows] for k in CONFIGS},
        "strict PCP (overall, side-agnostic)",
        "Learned potentials, leave-one-clip-out",
        ncol=2,
    )


if __name__ == "__main__":
    main()
