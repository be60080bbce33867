"""Training the learned part maps (:class:`torchpose.model.partnet.PartNet`) on clips with reference poses.

**Examples** (:func:`clip_examples`). A clip's frames are read at the scale where the reference person is
``person_height`` (120, ``processing.person_height``) pixels tall -- the scale the tracker processes at -- every
``step``-th frame where the reference sees the torso, with the reference sticks in those pixels.

**Augmentation** (:func:`augment`). Each example is a ``crop`` x ``crop`` window warped out of its frame by one
affine map (kornia's ``warp_affine``): centred on the person (jittered; a quarter of the windows anywhere in
the frame), scaled by a log-uniform factor in ``scale_range`` (the tracker's person height is a search over
factors 0.7-1.4), rotated by up to ``rotate`` degrees and mirrored half the time; the sticks go through the same
map. Then kornia's colour jitter. The targets are rasterised after the warp
(:func:`~torchpose.model.partnet.part_targets`).

**Two losses.** First ``pixel_steps`` steps of the class-balanced per-pixel cross-entropy
(:func:`~torchpose.model.partnet.pixel_loss`, the warm start). Then ``tree_steps`` steps through the detector's
own pieces on un-scaled windows (:class:`TreeLoss`): the part filters' potentials of the maps
(:class:`~torchpose.stage2.filters.PartFilters`, all orientations, ``detect`` settings), the candidates above
the thresholds (:func:`~torchpose.stage2.filters.candidates_from_potentials`; positions fixed, their scores read
back from the potentials with gradient, :func:`~torchpose.model.learn.potential_at`), the tree's image
likelihood (:func:`~torchpose.stage2.detect.detect_unary`) and the hand-set kinematics (their hard limits a
finite penalty), and the loss is ``-log p(every part of a tree sample is correct)``
(:func:`~torchpose.model.learn.set_log_likelihood`: the candidates that match the reference by PCP; the tree's
arm may match either reference arm, its leg either leg; a node without a correct candidate in the window is left
free), plus ``tree_pixel_weight`` times the pixel loss (it keeps the maps calibrated where the tree's loss is
silent). AdamW, with the learning rate decayed by a cosine.

Every random choice comes from one seeded generator, so a training run is repeatable on one machine.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import kornia
import torch
from torch import Tensor

from torchpose.core.body import PART_TYPES, PARTS, Body, part_type
from torchpose.core.config import DetectConfig, ProcessingConfig
from torchpose.eval.datasets import Reference
from torchpose.io.video import VideoSource
from torchpose.model.learn import correct_candidates, potential_at, set_log_likelihood
from torchpose.model.partnet import PartNet, part_targets, pixel_loss
from torchpose.model.potentials import GeneralParams, general_pairwise
from torchpose.stage2.detect import detect_unary
from torchpose.stage2.filters import PartFilters, candidates_from_potentials

_TORSO = PARTS.index("torso")


@dataclass
class ClipExamples:
    """One clip's training frames.

    Attributes:
        name: the clip.
        frames: ``(N, 3, H, W)`` uint8 RGB at the scale where the person is ``person_height`` tall.
        ends: ``(N, 10, 2, 2)`` float32 reference sticks in those pixels (PARTS order, proximal end first).
        visible: ``(N, 10)`` bool.
        index: ``(N,)`` int64 frame indices in the clip.
        scale: processing pixels per input pixel.
    """

    name: str
    frames: Tensor
    ends: Tensor
    visible: Tensor
    index: Tensor
    scale: float

    def __len__(self) -> int:
        return int(self.frames.shape[0])


@dataclass
class TrainConfig:
    """Settings of :func:`train_partnet` (the defaults train the shipped network: about 10 minutes on a 2-core
    CPU); :data:`QUICK` is a setting for tests and a first look."""

    #: steps of the per-pixel loss (the warm start)
    pixel_steps: int = 1000
    #: steps of the tree's loss after them
    tree_steps: int = 80
    #: windows per step (pixel loss) and per tree step
    batch: int = 8
    tree_batch: int = 2
    #: window side (processing pixels); the tree's windows are ``tree_crop``
    crop: int = 128
    tree_crop: int = 160
    lr: float = 3e-3
    tree_lr: float = 5e-4
    weight_decay: float = 1e-4
    #: log-uniform scale augmentation
    scale_range: tuple[float, float] = (0.7, 1.4)
    #: rotation augmentation, degrees either way
    rotate: float = 15.0
    #: std of the window centre's jitter around the person, processing pixels
    jitter: float = 30.0
    #: fraction of windows placed anywhere in the frame
    background: float = 0.25
    #: weight of the pixel loss during the tree steps
    tree_pixel_weight: float = 0.5
    #: network width
    width: int = 24
    #: the person height of the examples (``processing.person_height``)
    person_height: float = ProcessingConfig.person_height
    seed: int = 0
    #: stop after this many seconds (None: no limit)
    max_seconds: float | None = None


#: a setting for tests and a first look: a minute or less on a 2-core CPU
QUICK = TrainConfig(pixel_steps=120, tree_steps=10, batch=4, crop=112, tree_crop=144, width=16)


def reference_height(ref: Reference) -> float:
    """The median over frames of the reference's vertical extent (every stick end), times 1.05 (feet and the top
    of the head lie beyond the sticks); NaN without a frame that sees the torso and a leg."""
    hs = []
    for e, v in zip(ref.ends, ref.visible):
        if not bool(v[_TORSO]) or not bool(v[6:].any()):
            continue
        pts = e[v].reshape(-1, 2)
        hs.append(float(pts[:, 1].max() - pts[:, 1].min()))
    return 1.05 * float(torch.tensor(hs).median()) if hs else math.nan


def clip_examples(
    path: str | Path,
    ref: Reference,
    person_height: float = TrainConfig.person_height,
    step: int = 2,
    name: str | None = None,
    max_frames: int | None = None,
) -> ClipExamples:
    """The training frames of one clip (see the module docstring); ``max_frames`` keeps that many, evenly spread."""
    h = reference_height(ref)
    if not math.isfinite(h) or h <= 0:
        raise ValueError(f"{path}: the reference never sees a torso and a leg")
    scale = float(person_height) / h
    keep = [k for k, v in enumerate(ref.visible.tolist()) if v[_TORSO]][:: max(1, int(step))]
    if max_frames is not None and len(keep) > max_frames:
        keep = [keep[round(i * (len(keep) - 1) / max(1, max_frames - 1))] for i in range(max_frames)]
    src = VideoSource(path)
    idx = [int(ref.index[k]) for k in keep if 0 <= int(ref.index[k]) < src.num_frames]
    keep = [k for k in keep if 0 <= int(ref.index[k]) < src.num_frames]
    chunk = src.read(idx, scale)
    order = {int(i): r for r, i in enumerate(chunk.index.tolist())}
    rows = torch.tensor([order[i] for i in idx], dtype=torch.long)
    # the chunk's own scale (rounded sizes): sticks follow the pixels
    sy = chunk.frames.shape[-2] / src.height
    sx = chunk.frames.shape[-1] / src.width
    ends = ref.ends[keep].clone().float()
    ends[..., 0] *= sx
    ends[..., 1] *= sy
    return ClipExamples(
        name or Path(path).name,
        chunk.frames[rows].contiguous(),
        ends,
        ref.visible[keep].clone(),
        torch.tensor(idx, dtype=torch.long),
        float(sx),
    )


def _affine(centre: Tensor, a: Tensor, theta: Tensor, flip: Tensor, size: int) -> Tensor:
    """``(B, 2, 3)`` maps of source pixels to window pixels: ``dst = F (a R(theta) (src - centre)) + size / 2``."""
    c, s = torch.cos(theta), torch.sin(theta)
    R = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2) * a[:, None, None]  # (B, 2, 2)
    fl = torch.where(flip, -1.0, 1.0)
    R = R * torch.stack([fl, torch.ones_like(fl)], -1)[:, :, None]  # mirror the window's x
    t = size / 2.0 - (R @ centre[:, :, None])[..., 0]
    return torch.cat([R, t[:, :, None]], -1)


def _apply(M: Tensor, pts: Tensor) -> Tensor:
    """Points ``(B, ..., 2)`` through the maps ``(B, 2, 3)``."""
    sh = pts.shape
    p = pts.reshape(sh[0], -1, 2)
    out = p @ M[:, :, :2].transpose(1, 2) + M[:, None, :, 2]
    return out.reshape(sh)


def augment(
    examples: Sequence[ClipExamples],
    count: int,
    crop: int,
    cfg: TrainConfig,
    generator: torch.Generator,
    geometric: bool = True,
    jitter_colour: Callable | None = None,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``count`` augmented windows: ``(frames (B, 3, crop, crop) float in [0, 1], ends (B, 10, 2, 2), visible
    (B, 10), scale (B,))``. Clips are drawn uniformly, then a frame of the clip. ``geometric=False``: no scale or
    rotation (the tree's windows: the part filters have the body's one size)."""
    g = generator
    imgs, ends, vis, scales = [], [], [], []
    for _ in range(count):
        ex = examples[int(torch.randint(len(examples), (1,), generator=g))]
        k = int(torch.randint(len(ex), (1,), generator=g))
        fr = ex.frames[k : k + 1].float() / 255.0
        e, v = ex.ends[k], ex.visible[k]
        H, W = fr.shape[-2:]
        if float(torch.rand((), generator=g)) < cfg.background:
            centre = torch.stack([torch.rand((), generator=g) * W, torch.rand((), generator=g) * H])
        else:
            pts = e[v].reshape(-1, 2)
            centre = pts.mean(0) + torch.randn(2, generator=g) * cfg.jitter
        if geometric:
            lo, hi = (math.log(x) for x in cfg.scale_range)
            a = torch.exp(lo + (hi - lo) * torch.rand((), generator=g))
            theta = (2 * torch.rand((), generator=g) - 1) * math.radians(cfg.rotate)
        else:
            a, theta = torch.tensor(1.0), torch.tensor(0.0)
        flip = torch.rand((), generator=g) < 0.5
        M = _affine(centre[None], a.reshape(1), theta.reshape(1), flip.reshape(1), crop)
        imgs.append(kornia.geometry.transform.warp_affine(fr, M, (crop, crop), mode="bilinear", padding_mode="zeros"))
        ends.append(_apply(M, e[None]))
        vis.append(v[None])
        scales.append(a.reshape(1))
    x = torch.cat(imgs)
    if jitter_colour is not None:
        x = jitter_colour(x)
    return x.clamp(0, 1), torch.cat(ends), torch.cat(vis), torch.cat(scales).float()


def colour_jitter(seed: int) -> Callable:
    """kornia's ``ColorJitter`` (brightness, contrast, saturation 0.3, hue 0.05, p = 0.8), seeded."""
    aug = kornia.augmentation.ColorJitter(0.3, 0.3, 0.3, 0.05, p=0.8)
    state = {"seed": int(seed)}

    def run(x: Tensor) -> Tensor:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(state["seed"])
            state["seed"] += 1
            return aug(x)

    return run


class TreeLoss:
    """``-log p(every part of a sample is correct)`` of part maps through the detector's pieces (module docstring).

    Args:
        body: the part sizes of the windows (processing pixels).
        size: ``(H, W)`` of the windows.
        cfg: the ``detect`` settings (units, k, orientations, stride, thresholds, constraints, max_candidates).
        partial: a node of the tree with no correct candidate in a window is left free, and the loss asks the
            others to be correct (``log p(x_i in S_i for the nodes i with S_i non-empty)``); False: only the
            windows where every node has a correct candidate count.
        floor: the kinematic log-potentials are clamped at this (the hand-set model's hard limits are ``-inf``: a
            window whose candidates admit no configuration would have no gradient); None: as detection has them.

    ``loss(prob, ends, visible)``: ``prob`` ``(B, 6, H, W)``, the reference ``ends`` ``(B, 10, 2, 2)`` and
    ``visible`` ``(B, 10)`` -> ``(loss, used)``: the mean over the windows that count (with ``partial``, those
    where some node has a correct candidate) of the single-arm single-leg tree's ``-log p(correct)`` (a
    differentiable scalar; 0 when none), and how many windows counted.
    """

    def __init__(
        self,
        body: Body,
        size: tuple[int, int],
        cfg: DetectConfig | None = None,
        partial: bool = True,
        floor: float | None = -30.0,
    ):
        cfg = cfg or DetectConfig()
        self.partial = bool(partial)
        self.floor = None if floor is None else float(floor)
        self.cfg, self.body = cfg, body
        self.k = float(cfg.k)
        self.pf = PartFilters(
            body,
            size,
            num_orient=cfg.num_orient,
            flank_weight=cfg.flank_weight,
            k=(self.k if cfg.units == "thesis" else 1.0),
            spread=cfg.spread,
            stride=cfg.stride,
        )
        thr = torch.tensor([float(getattr(cfg.thresholds, t)) for t in PART_TYPES])
        self.log_thresholds = thr if cfg.units == "thesis" else -thr / self.k
        self.params = GeneralParams.from_config(cfg.constraints)
        self.tree = body.trees["single"]

    def potentials(self, prob: Tensor) -> Tensor:
        d = None
        if self.cfg.units == "relative":
            d = self.pf.constant.to(prob).clamp_min(1e-12) * self.k
        return self.pf(prob, divide=d)

    def __call__(self, prob: Tensor, ends: Tensor, visible: Tensor) -> tuple[Tensor, int]:
        pot = self.potentials(prob)
        with torch.no_grad():
            cands = candidates_from_potentials(
                pot.detach(),
                self.pf.angles,
                self.body,
                self.log_thresholds.to(pot),
                int(self.cfg.max_candidates),
                stride=self.pf.stride,
            )
        unary, rects, masks = {}, {}, {}
        for p in self.tree.nodes:
            t = part_type(PARTS[p])
            c = cands[t]
            score = potential_at(pot, PART_TYPES.index(t), c.rects, self.pf.angles, self.pf.stride)
            score = torch.where(c.valid, score, torch.full_like(score, -math.inf))
            c2 = dataclasses.replace(c, logscore=score)
            unary[p] = detect_unary(c2, self.k, self.cfg.units)
            rects[p] = c.rects
            # the tree's one arm (leg) may be either reference arm (leg)
            same = [i for i, n in enumerate(PARTS) if part_type(n) == t]
            ok, _ = correct_candidates(c.rects, ends[:, same], visible[:, same])
            masks[p] = ok & c.valid
        if self.partial:  # a node without a correct candidate is left free (the others must be correct)
            held = torch.stack([m.any(1) for m in masks.values()], 1)  # (B, nodes)
            for p, m in masks.items():
                masks[p] = torch.where(m.any(1, keepdim=True), m, unary[p].isfinite())
        else:
            held = torch.ones(prob.shape[0], len(masks), dtype=torch.bool, device=prob.device)
        pairwise = general_pairwise(self.body, rects, self.params, self.tree)
        if self.floor is not None:  # hard kinematic limits -> a large finite penalty: Z stays finite
            pairwise = {c: w.clamp_min(self.floor) for c, w in pairwise.items()}
        if self.partial:
            unary, pairwise, masks = _absent_nodes(self.tree, unary, pairwise, masks)
        ll = set_log_likelihood(self.tree, unary, pairwise, masks)
        good = torch.isfinite(ll) & held.all(1) if not self.partial else torch.isfinite(ll) & held.any(1)
        if not bool(good.any()):
            return prob.sum() * 0.0, 0
        return -ll[good].mean(), int(good.sum())


def _absent_nodes(tree, unary: dict, pairwise: dict, masks: dict) -> tuple[dict, dict, dict]:
    """A node with no valid candidate in a frame is marginalised out there: its first candidate slot becomes an
    "absent" state with unary 0 and kinematic terms 0 to its parent and children (so ``log Z`` stays finite
    and the other nodes keep their tree)."""
    unary, pairwise, masks = dict(unary), dict(pairwise), dict(masks)
    for n in tree.nodes:
        empty = ~unary[n].isfinite().any(1)  # (B,)
        if not bool(empty.any()):
            continue
        first = torch.zeros_like(unary[n], dtype=torch.bool)
        first[:, 0] = True
        hole = empty[:, None] & first  # (B, K)
        unary[n] = torch.where(hole, torch.zeros_like(unary[n]), unary[n])
        masks[n] = masks[n] | hole
        if n in pairwise:  # the edge to its parent: (B, K_n, K_parent)
            pairwise[n] = torch.where(hole[:, :, None], torch.zeros_like(pairwise[n]), pairwise[n])
        for c in tree.children(n):  # the edges of its children: (B, K_c, K_n)
            pairwise[c] = torch.where(hole[:, None, :], torch.zeros_like(pairwise[c]), pairwise[c])
    return unary, pairwise, masks


@dataclass
class History:
    """What a training run did: per logged step ``(step, phase, loss)``, and the seconds it took."""

    steps: list = field(default_factory=list)
    seconds: float = 0.0
    tree_windows: int = 0

    def as_dict(self) -> dict:
        return {"steps": self.steps, "seconds": round(self.seconds, 1), "tree_windows": self.tree_windows}


def train_partnet(
    examples: Sequence[ClipExamples],
    cfg: TrainConfig | None = None,
    net: PartNet | None = None,
    detect: DetectConfig | None = None,
    log: Callable[[str], None] | None = None,
    log_every: int = 50,
) -> tuple[PartNet, History]:
    """Train (or go on training) a :class:`PartNet` on ``examples`` (module docstring); returns it in eval mode
    with its :class:`History`."""
    cfg = cfg or TrainConfig()
    if not examples or not any(len(e) for e in examples):
        raise ValueError("train_partnet: no training frames")
    examples = [e for e in examples if len(e)]
    g = torch.Generator().manual_seed(int(cfg.seed))
    torch.manual_seed(int(cfg.seed))
    net = net if net is not None else PartNet(width=cfg.width)
    net.train()
    body = Body.from_height(float(cfg.person_height))
    jit = colour_jitter(cfg.seed)
    hist = History()
    t0 = time.perf_counter()

    def out_of_time() -> bool:
        return cfg.max_seconds is not None and time.perf_counter() - t0 > cfg.max_seconds

    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(1, cfg.pixel_steps))
    run = 0.0
    for step in range(int(cfg.pixel_steps)):
        x, e, v, a = augment(examples, cfg.batch, cfg.crop, cfg, g, jitter_colour=jit)
        target, weight = part_targets(e, v, body, cfg.crop, cfg.crop, scale=a)
        loss = pixel_loss(net(x), target, weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        run = 0.9 * run + 0.1 * loss.item() if step else loss.item()
        if (step + 1) % log_every == 0 or step + 1 == cfg.pixel_steps:
            hist.steps.append((step + 1, "pixel", round(run, 4)))
            if log:
                log(f"pixel step {step + 1}/{cfg.pixel_steps}: loss {run:.4f}")
        if out_of_time():
            break
    if cfg.tree_steps > 0 and not out_of_time():
        tl = TreeLoss(body, (cfg.tree_crop, cfg.tree_crop), detect)
        opt = torch.optim.AdamW(net.parameters(), lr=cfg.tree_lr, weight_decay=cfg.weight_decay)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(1, cfg.tree_steps))
        run = None
        every = max(1, log_every // 5)
        for step in range(int(cfg.tree_steps)):
            x, e, v, a = augment(examples, cfg.tree_batch, cfg.tree_crop, cfg, g, geometric=False, jitter_colour=jit)
            logits = net(x)
            target, weight = part_targets(e, v, body, cfg.tree_crop, cfg.tree_crop, scale=a)
            tree, used = tl(torch.sigmoid(logits), e, v)
            loss = tree + cfg.tree_pixel_weight * pixel_loss(logits, target, weight)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
            opt.step()
            sched.step()
            hist.tree_windows += used
            if used:
                run = tree.item() if run is None else 0.9 * run + 0.1 * tree.item()
            if ((step + 1) % every == 0 or step + 1 == cfg.tree_steps) and run is not None:
                hist.steps.append((cfg.pixel_steps + step + 1, "tree", round(run, 4)))
                if log:
                    log(f"tree step {step + 1}/{cfg.tree_steps}: -log p(correct) {run:.4f}")
            if out_of_time():
                break
    hist.seconds = time.perf_counter() - t0
    return net.eval(), hist


def evaluate_pixels(net: PartNet, examples: Sequence[ClipExamples], cfg: TrainConfig | None = None) -> dict:
    """Per part type, the mean over ``examples``' frames of the balanced pixel loss and of the AUC-like
    separation ``P(p_inside > p_outside)`` (from 2000 random pixel pairs per frame and type), on whole frames."""
    cfg = cfg or TrainConfig()
    body = Body.from_height(float(cfg.person_height))
    g = torch.Generator().manual_seed(0)
    losses, aucs = [], {t: [] for t in PART_TYPES}
    net.eval()
    with torch.no_grad():
        for ex in examples:
            for k in range(len(ex)):
                x = ex.frames[k : k + 1].float() / 255.0
                logit = net(x)
                tgt, w = part_targets(ex.ends[k : k + 1], ex.visible[k : k + 1], body, *x.shape[-2:])
                losses.append(float(pixel_loss(logit, tgt, w)))
                for i, t in enumerate(PART_TYPES):
                    pos = logit[0, i][(tgt[0, i] > 0.5)]
                    neg = logit[0, i][(tgt[0, i] < 0.5) & (w[0, i] > 0)]
                    if pos.numel() and neg.numel():
                        a = pos[torch.randint(pos.numel(), (2000,), generator=g)]
                        b = neg[torch.randint(neg.numel(), (2000,), generator=g)]
                        aucs[t].append(float((a > b).float().mean() + 0.5 * (a == b).float().mean()))
    return {
        "loss": round(sum(losses) / max(1, len(losses)), 4),
        **{f"auc_{t}": (round(sum(v) / len(v), 3) if v else None) for t, v in aucs.items()},
    }
