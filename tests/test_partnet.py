"""The learned part maps (torchpose/model/partnet.py, torchpose/train/partmaps.py): the network's shapes and
gradients, gradcheck through the part filters and the tree's log-partition with learned maps, the targets, the
weights file and its errors, fusion, the tree's training loss, and a short training run that must lower the loss
and raise PCP on a synthetic clip."""

import dataclasses
import math

import pytest
import torch
from cli_run import one_error_line, run

from torchpose.core.body import PART_TYPES, PARTS, Body, part_type
from torchpose.core.config import SynthConfig
from torchpose.core.errors import InputError
from torchpose.eval.synth import render_clip
from torchpose.model.learn import log_partition, potential_at
from torchpose.model.partnet import (
    SHIPPED,
    PartNet,
    cached_partnet,
    fuse_maps,
    load_partnet,
    part_probabilities,
    part_targets,
    pixel_loss,
    save_partnet,
)
from torchpose.model.potentials import general_pairwise
from torchpose.ops.raster import rect_masks
from torchpose.stage2.detect import detect_unary
from torchpose.stage2.filters import PartFilters, candidates_from_potentials
from torchpose.train.partmaps import QUICK, ClipExamples, TreeLoss, augment, train_partnet


def _clip(T=4, H=120, W=160, ph=60.0, seed=0):
    clip = render_clip(SynthConfig(height=H, width=W, num_frames=T, person_height=ph, seed=seed))
    frames = torch.from_numpy(clip.frames).permute(0, 3, 1, 2).float() / 255
    return clip, frames, clip.truth.rects.ends(), clip.truth.present


def test_partnet_shapes_dtype_and_gradients(device):
    net = PartNet(width=8).to(device)
    x = torch.rand(2, 3, 50, 70, device=device, requires_grad=True)
    y = net(x)
    assert y.shape == (2, 6, 50, 70) and y.device.type == torch.device(device).type
    y.sum().backward()
    assert x.grad is not None and float(x.grad.abs().sum()) > 0
    assert all(p.grad is not None for p in net.parameters())
    p = part_probabilities(net, torch.rand(3, 3, 40, 40, device=device), chunk=2)
    assert p.shape == (3, 6, 40, 40) and bool(((p > 0) & (p < 1)).all())
    net64 = PartNet(width=8).double()
    assert net64(torch.rand(1, 3, 32, 32, dtype=torch.float64)).dtype == torch.float64
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        net(torch.rand(2, 4, 8, 8, device=device))


def test_gradcheck_learned_maps_through_the_potentials_and_the_log_partition():
    """d log Z / d (the network's output layer) through PartNet -> PartFilters -> the candidates' scores -> the
    tree's log-partition, in float64."""
    torch.manual_seed(0)
    body = Body.from_height(24.0)
    H = W = 28
    net = PartNet(width=8).double()
    pf = PartFilters(body, (H, W), num_orient=4, dtype=torch.float64, stride=2)
    x = torch.rand(1, 3, H, W, dtype=torch.float64)
    with torch.no_grad():
        pot = pf(torch.sigmoid(net(x)))
    thr = torch.full((6,), -1e9, dtype=torch.float64)  # every local maximum is a candidate
    cands = candidates_from_potentials(pot, pf.angles, body, thr, 4, stride=2)
    tree = body.trees["single"]
    rects = {p: cands[part_type(PARTS[p])].rects for p in tree.nodes}
    pair = {c: w.clamp_min(-30.0) for c, w in general_pairwise(body, rects).items()}
    params = dict(net.named_parameters())

    def f(weight, bias):
        logits = torch.func.functional_call(net, {**params, "head.weight": weight, "head.bias": bias}, (x,))
        p = pf(torch.sigmoid(logits))
        unary = {}
        for n in tree.nodes:
            t = part_type(PARTS[n])
            c = cands[t]
            s = potential_at(p, PART_TYPES.index(t), c.rects, pf.angles, pf.stride)
            unary[n] = detect_unary(
                dataclasses.replace(c, logscore=torch.where(c.valid, s, -math.inf)), 0.5, "relative"
            )
        return log_partition(tree, unary, pair)

    w0 = net.head.weight.detach().clone().requires_grad_()
    b0 = net.head.bias.detach().clone().requires_grad_()
    assert torch.isfinite(f(w0, b0)).all()
    assert torch.autograd.gradcheck(f, (w0, b0), eps=1e-6, atol=1e-5)


def test_gradcheck_fuse_maps_and_pixel_loss():
    g = torch.Generator().manual_seed(1)
    a = torch.rand(1, 6, 5, 5, dtype=torch.float64, generator=g).clamp(0.05, 0.95).requires_grad_()
    b = torch.rand(1, 6, 5, 5, dtype=torch.float64, generator=g).clamp(0.05, 0.95).requires_grad_()
    assert torch.autograd.gradcheck(lambda u, v: fuse_maps(u, v, 0.3), (a, b))
    tgt = (torch.rand(1, 6, 5, 5, dtype=torch.float64, generator=g) > 0.7).double()
    w = torch.ones_like(tgt)
    logit = torch.randn(1, 6, 5, 5, dtype=torch.float64, generator=g, requires_grad=True)
    assert torch.autograd.gradcheck(lambda z: pixel_loss(z, tgt, w), (logit,))


def test_fuse_maps_ends_and_product_of_experts():
    c = torch.tensor([0.2, 0.5, 0.9])
    ll = torch.tensor([0.8, 0.5, 0.1])
    assert torch.allclose(fuse_maps(c, ll, 0.0), c, atol=1e-5)
    assert torch.allclose(fuse_maps(c, ll, 1.0), ll, atol=1e-5)
    # equal weights of opposite odds cancel
    assert torch.allclose(fuse_maps(c, ll, 0.5), torch.full((3,), 0.5), atol=1e-5)


def test_part_targets_rasterise_visible_parts_and_ignore_hidden_ones():
    _, _, ends, seen = _clip(T=2)
    body = Body.from_height(60.0)
    seen = seen.clone()
    la = PARTS.index("lower_arm_1")
    seen[0, la] = False
    tgt, w = part_targets(ends, seen, body, 120, 160)
    assert tgt.shape == w.shape == (2, 6, 120, 160)
    torso = PART_TYPES.index("torso")
    d = ends[..., 1, :] - ends[..., 0, :]
    from torchpose.core.types import Rects

    r = Rects(
        ends.mean(-2),
        torch.atan2(d[..., 1], d[..., 0]),
        torch.linalg.vector_norm(d, dim=-1),
        body.width[None].expand(2, -1),
    )
    m = rect_masks(r, 120, 160)
    assert torch.equal(tgt[:, torso] > 0.5, m[:, PARTS.index("torso")])
    t_la = PART_TYPES.index("lower_arm")
    hidden = m[0, la] & ~m[0, PARTS.index("lower_arm_2")]
    assert bool(hidden.any()) and bool((w[0, t_la][hidden] == 0).all())  # hidden: no loss there
    assert bool((w[1, t_la] == 1).all())


def test_weights_round_trip_and_bad_files_are_one_error(tmp_path):
    net = PartNet(width=8)
    p = save_partnet(net, tmp_path / "w.pt", {"trained_on": ["x"]})
    back, meta = load_partnet(p)
    assert meta == {"trained_on": ["x"]}
    x = torch.rand(1, 3, 24, 24)
    assert torch.allclose(back(x), net.eval()(x))
    assert cached_partnet(p) is cached_partnet(p)
    with pytest.raises(InputError, match="not found"):
        load_partnet(tmp_path / "missing.pt")
    (tmp_path / "bad.pt").write_bytes(b"not a torch file")
    with pytest.raises(InputError, match="cannot be read"):
        load_partnet(tmp_path / "bad.pt")
    torch.save({"something": 1}, tmp_path / "foreign.pt")
    with pytest.raises(InputError, match="not a torchpose part-map file"):
        load_partnet(tmp_path / "foreign.pt")
    obj = torch.load(p, weights_only=True)
    obj["state"]["head.bias"][0] = float("nan")
    torch.save(obj, tmp_path / "nan.pt")
    with pytest.raises(InputError, match="non-finite"):
        load_partnet(tmp_path / "nan.pt")


def test_shipped_weights_load_and_are_small():
    assert SHIPPED.is_file(), "the package ships torchpose/weights/partnet.pt"
    assert SHIPPED.stat().st_size <= 5_000_000
    net, meta = load_partnet(None)
    assert net(torch.rand(1, 3, 40, 40)).shape == (1, 6, 40, 40)
    names = meta["trained_on"]
    assert names and not any(n.startswith(("davis", "jhmdb")) for n in names)  # redistributable data only


def test_tree_loss_is_low_on_true_maps_and_high_on_wrong_ones():
    _, _, ends, seen = _clip()
    body = Body.from_height(60.0)
    tgt, _ = part_targets(ends, seen, body, 120, 160)
    tl = TreeLoss(body, (120, 160))
    good, n_good = tl(0.05 + 0.9 * tgt, ends, seen)
    shifted = torch.roll(tgt, shifts=(0, 40), dims=(2, 3))  # the part maps 40 px off the person
    bad, n_bad = tl(0.05 + 0.9 * shifted, ends, seen)
    assert n_good == 4 and float(good) < 0.1
    assert n_bad == 0 or float(bad) > float(good) + 1.0
    strict = TreeLoss(body, (120, 160), partial=False, floor=None)
    s, n = strict(0.05 + 0.9 * tgt, ends, seen)
    assert n == 4 and float(s) < 0.1


def test_augment_keeps_sticks_on_the_person():
    _, frames, ends, seen = _clip(T=3)
    ex = ClipExamples("c", (frames * 255).to(torch.uint8), ends, seen, torch.arange(3), 1.0)
    cfg = dataclasses.replace(QUICK, background=0.0, jitter=0.0)
    g = torch.Generator().manual_seed(0)
    x, e, v, a = augment([ex], 6, 96, cfg, g)
    assert x.shape == (6, 3, 96, 96) and e.shape == (6, 10, 2, 2)
    # the warped torso stick still has the torso colour under it: the image moved with the sticks
    body = Body.from_height(60.0)
    tgt, _ = part_targets(e, v, body, 96, 96, scale=a)
    inside = x.permute(0, 2, 3, 1)[tgt[:, 0] > 0.5]
    outside = x.permute(0, 2, 3, 1)[tgt.amax(1) < 0.5]
    ref = frames.permute(0, 2, 3, 1)[part_targets(ends, seen, body, 120, 160)[0][:, 0] > 0.5].mean(0)
    assert (inside.mean(0) - ref).abs().max() < (outside.mean(0) - ref).abs().max()


@pytest.mark.slow
def test_training_lowers_the_loss_and_raises_pcp(tmp_path):
    """A short training on two synthetic clips; the trained network's maps, through detection, beat the
    untrained network's on a third clip it never saw (the test fails if training does nothing)."""
    from torchpose.core.config import load
    from torchpose.eval.datasets import load_reference
    from torchpose.eval.metrics import evaluate
    from torchpose.eval.synth import write_clip
    from torchpose.tracker import Tracker
    from torchpose.train.partmaps import clip_examples

    exs = []
    for seed in (0, 1):
        clip = render_clip(SynthConfig(num_frames=12, seed=seed))
        path = write_clip(clip, tmp_path / f"c{seed}.mp4", truth_path=tmp_path / f"c{seed}.json")
        exs.append(clip_examples(path, load_reference(tmp_path / f"c{seed}.json"), step=1))
    cfg = dataclasses.replace(QUICK, pixel_steps=400, tree_steps=10, seed=0)
    untrained = PartNet(width=cfg.width)
    save_partnet(untrained, tmp_path / "untrained.pt")
    net, hist = train_partnet(exs, cfg, net=PartNet(width=cfg.width))
    pixel = [v for _, p, v in hist.steps if p == "pixel"]
    assert pixel[-1] < 0.7 * pixel[0]
    assert hist.tree_windows > 0
    save_partnet(net, tmp_path / "trained.pt")
    test = render_clip(SynthConfig(num_frames=8, seed=5))
    video = write_clip(test, tmp_path / "test.mp4", truth_path=tmp_path / "test.json")
    scores = {}
    for name in ("untrained", "trained"):
        c = load(
            "track",
            [
                "video=none",
                "variant=single_frame",
                "people=1",
                "detect.part_maps=learned",
                f"detect.learned.weights={tmp_path / name}.pt",
                "detect.num_samples=200",
                "processing.input_person_height=120",
            ],
        )
        res = Tracker(c).track(video)
        m = evaluate(res.poses_file(), load_reference(tmp_path / "test.json"))["strict"]
        scores[name] = (m["overall"] or 0.0, m["torso"] or 0.0)
    assert scores["trained"][0] > scores["untrained"][0] + 0.15, scores
    assert scores["trained"][1] >= 0.5, scores


@pytest.fixture(scope="module")
def small_video(tmp_path_factory):
    from torchpose.eval.synth import write_clip

    d = tmp_path_factory.mktemp("pm")
    clip = render_clip(SynthConfig(num_frames=6, height=160, width=200, person_height=80.0))
    return write_clip(clip, d / "w.mp4", truth_path=d / "w.json")


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["missing", "corrupt"])
def test_bad_weights_file_is_one_error_line_and_nothing_written(tmp_path, small_video, kind):
    w = tmp_path / "w.pt"
    if kind == "corrupt":
        w.write_bytes(b"\x00garbage")
    out = tmp_path / "o"
    p = run(
        "track", f"video={small_video}", f"output_dir={out}", "detect.part_maps=fused", f"detect.learned.weights={w}"
    )
    one_error_line(p)
    assert "part-map weights" in p.stderr
    assert not (out / "poses.json").exists()


@pytest.mark.slow
@pytest.mark.parametrize("maps", ["learned", "fused"])
def test_track_with_the_shipped_weights(tmp_path, small_video, maps):
    """detect.part_maps=learned|fused runs on a fresh clone with nothing downloaded (the shipped weights)."""
    import json

    out = tmp_path / "o"
    p = run(
        "track",
        f"video={small_video}",
        f"output_dir={out}",
        f"detect.part_maps={maps}",
        "processing.input_person_height=80",
        "overlay=false",
        f"truth={small_video.with_suffix('.json')}",
    )
    assert p.returncode == 0, p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["strict"]["overall"] is not None


def test_keep_best_gives_every_part_type_a_candidate_in_every_frame():
    """With learned maps and detect.learned.keep_best, a frame whose maps miss a part type still gets candidates
    of it (its best local maximum), so the tree still has a pose; without it, that frame has none."""
    from torchpose.core.config import DetectConfig, LearnedMapsConfig
    from torchpose.stage2.detect import Detector

    _, frames, ends, seen = _clip(T=2)
    body = Body.from_height(60.0)
    tgt, _ = part_targets(ends, seen, body, 120, 160)
    prob = 0.02 + 0.96 * tgt
    prob[1, PART_TYPES.index("lower_leg")] = 0.02  # frame 1: no lower leg anywhere
    counts = {}
    for keep in (False, True):
        cfg = DetectConfig(part_maps="learned", learned=LearnedMapsConfig(keep_best=keep), num_samples=100)
        det = Detector.__new__(Detector)  # the pieces only: no appearance needed for given maps
        det.cfg, det.log_thresholds = (
            cfg,
            torch.tensor([-float(getattr(cfg.thresholds, t)) / cfg.k for t in PART_TYPES]),
        )
        pf = PartFilters(body, (120, 160), stride=2)
        pot = pf(prob, divide=pf.constant.clamp_min(1e-12) * cfg.k)
        thr = det.frame_thresholds(pot)
        c = candidates_from_potentials(pot, pf.angles, body, thr, 50, stride=2)
        counts[keep] = c["lower_leg"].valid.sum(1).tolist()
        assert thr.shape == ((2, 6) if keep else (6,))
    assert counts[False][0] > 0 and counts[False][1] == 0
    assert counts[True][0] == counts[False][0] and counts[True][1] > 0
