"""The benchmark's OpenCV/numpy baseline does torchpose's maths (same outputs), and ``torchpose bench`` runs."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch

from torchpose.bench import baseline as bl
from torchpose.core.body import Body, Tree
from torchpose.model.inference import sample_posterior, upward_messages
from torchpose.ops.chamfer import ChamferMatcher, select_bins
from torchpose.ops.edges import oriented_edges
from torchpose.ops.templates import orientations
from torchpose.stage2.filters import PartFilters


def _close(out: np.ndarray, ref: np.ndarray, rtol: float = 1e-3) -> None:
    """Same ``-inf`` pattern, finite entries within ``rtol`` of the largest magnitude."""
    assert out.shape == ref.shape
    fin = np.isfinite(ref)
    np.testing.assert_array_equal(np.isfinite(out), fin)
    np.testing.assert_array_equal(out[~fin], ref[~fin])
    if fin.any():
        scale = max(1.0, float(np.abs(ref[fin]).max()))
        np.testing.assert_allclose(out[fin], ref[fin], rtol=rtol, atol=rtol * scale)


def _edges(T=2, H=40, W=56, seed=0):
    g = torch.Generator().manual_seed(seed)
    img = torch.nn.functional.avg_pool2d(torch.rand(T, 3, H, W, generator=g), 3, 1, 1)
    img[:, :, 10:30, 14:22] = 0.9  # a bar with long vertical sides
    return oriented_edges(img, threshold=0.02)


@pytest.mark.parametrize("num", [12, 7, 24])
def test_select_bins_match(num):
    a = orientations(num)
    ref = select_bins(a, 24, 1).numpy()
    out = bl.select_bins(a.numpy(), 24, 1)
    for o in range(num):
        np.testing.assert_array_equal(out[o], np.flatnonzero(ref[o]))


@pytest.mark.parametrize("short_sides,max_distance", [(False, 16.0), (True, 16.0), (False, 6.0), (False, None)])
def test_chamfer_costs_match_matcher(short_sides, max_distance):
    e = _edges()
    assert e.mask.any()
    m = ChamferMatcher([20.0, 12.0, 9.0], [8.0, 5.0, 7.0], (40, 56), short_sides=short_sides, max_distance=max_distance)
    ref = m(e, reduce=False).cost.numpy()  # (T, N, O, H, W)
    out = bl.chamfer_costs_like(m, e)
    _close(out, ref)
    # and the best over orientations, as the matcher reduces it
    red = m(e, reduce=True)
    _close(out.min(axis=2), red.cost.numpy())


def test_chamfer_costs_no_edges():
    e = _edges(T=1)
    e = type(e)(e.magnitude, e.orientation, torch.full_like(e.bins, -1), torch.zeros_like(e.mask), e.num_bins)
    m = ChamferMatcher([20.0], [8.0], (40, 56))
    _close(bl.chamfer_costs_like(m, e), m(e, reduce=False).cost.numpy())


@pytest.mark.parametrize("binarize,flank", [(None, "balanced"), (0.5, "thesis")])
def test_part_potentials_match_filters(binarize, flank):
    g = torch.Generator().manual_seed(1)
    pf = PartFilters(Body.from_height(40.0), (36, 48), flank_weight=flank, k=0.7, binarize=binarize)
    prob = torch.rand(2, 6, 36, 48, generator=g)
    prob[:, :, 5:20, 10:30] = 0.95  # structure, so the potentials vary
    ref = pf(prob).numpy()
    out = bl.part_potentials_like(pf, prob)
    assert np.isneginf(out[:, 1, 1:]).all() and np.isfinite(out[:, 1, 0]).all()
    _close(out, ref)
    d = torch.rand(6, pf.num_orient, generator=g) + 0.5  # the detector's relative units divide inside
    _close(bl.part_potentials_like(pf, prob, d), pf(prob, divide=d).numpy())
    _close(pf(prob, divide=d).numpy(), ref / d.numpy()[None, :, :, None, None])


def _random_inputs(tree: Tree, B: int, seed: int, empty: int | None = None):
    g = torch.Generator().manual_seed(seed)
    K = {n: int(torch.randint(1, 12, (1,), generator=g)) for n in tree.nodes}
    if empty is not None:
        K[empty] = 0
    unary = {n: 3 * torch.randn(B, K[n], generator=g) for n in tree.nodes}
    leaf = tree.nodes[-1]
    unary[leaf][0] = -math.inf  # a frame where one part has no valid candidate
    pairwise = {}
    for n, p in zip(tree.nodes[1:], tree.parent[1:]):
        w = torch.randn(B, K[n], K[p], generator=g)
        pairwise[n] = torch.where(torch.rand(B, K[n], K[p], generator=g) < 0.4, -math.inf, w)
    extra = {tree.nodes[1]: torch.randn(B, K[tree.nodes[1]], generator=g)}
    return unary, pairwise, extra


@pytest.mark.parametrize("which", ["single", "stylised"])
def test_upward_messages_match(which):
    tree = Body.from_height(100.0).trees[which]
    unary, pairwise, extra = _random_inputs(tree, B=3, seed=2)
    for ex in (None, extra):
        ref = upward_messages(tree, unary, pairwise, ex)
        out = bl.messages_like(tree, unary, pairwise, ex)
        assert set(out) == set(ref)
        for j in ref:
            _close(out[j], ref[j].numpy())
    # the leaf's frame 0 is all -inf: its message is all -inf too (no NaN)
    assert np.isneginf(out[tree.nodes[-1]][0]).all()


def test_upward_messages_empty_candidates():
    tree = Body.from_height(100.0).trees["single"]
    unary, pairwise, _ = _random_inputs(tree, B=2, seed=3, empty=tree.nodes[2])
    ref = upward_messages(tree, unary, pairwise)
    out = bl.messages_like(tree, unary, pairwise)
    for j in ref:
        _close(out[j], ref[j].numpy())


def test_hot_stages_patch_time_and_restore():
    from torchpose.bench.run import HotStages
    from torchpose.model import inference

    tree = Body.from_height(100.0).trees["single"]
    unary, pairwise, _ = _random_inputs(tree, B=2, seed=4)
    orig = inference.upward_messages
    with HotStages("cpu") as h:
        assert inference.upward_messages is not orig
        sample_posterior(tree, unary, pairwise, 10)
    assert inference.upward_messages is orig
    assert h.calls["messages"] == 1 and h.calls["chamfer"] == 0
    assert h.torch["messages"] > 0 and h.base["messages"] > 0
    assert h.err["messages"] < 1e-4


def test_summary_line_nearest_sizes():
    from torchpose.bench.run import summary_line

    rows = [
        {"size": [240, 320], "fps": 2.0, "seconds": {"track": 8.0, "base_track": 16.0}},
        {"size": [480, 640], "fps": 0.5, "seconds": {"track": 32.0, "base_track": 64.0}},
    ]
    assert summary_line(rows) == "speedup 2 fps240 2 fps480 0.5"
    assert summary_line(rows[:1]) == "speedup 2 fps240 2 fps480 2"


LINE = re.compile(r"^speedup (\S+) fps240 (\S+) fps480 (\S+)$")
VIDEO = re.compile(
    r"^video 60x80: evidence (\S+) ms/frame, decode (\S+) ms/frame, torso chain (\S+) ms/frame "
    r"\((\S+) % of the track\)$"
)
LEARNED = re.compile(
    r"^learned 60x80: network (\S+) ms/frame, fused track (\S+) ms/frame \((\S+) % on the colour track\)$"
)


@pytest.mark.slow
@pytest.mark.parametrize("strides", [[], ["build.chamfer.stride=2", "detect.stride=2"]])
def test_bench_tiny_run(capsys, strides):
    from torchpose.bench.run import compose, run_bench

    # plumbing only: one thread, one person height in model building and fewer samples keep it fast on a busy CPU;
    # with strides, the baseline's full-size outputs are compared at the strided pixels
    cfg = compose(
        [
            "sizes=[[60,80]]",
            "frames=4",
            "repeats=1",
            "device=cpu",
            "warmup=false",
            "threads=1",
            "build.scale_factors=[1.0]",
            "build.num_samples=200",
            "detect.num_samples=200",
        ]
        + strides
    )
    threads_before = torch.get_num_threads()
    res = run_bench(cfg)
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed[-1] == res["line"]
    video, learned = res["video"]  # the video variant's passes and the learned maps', the lines before the last
    assert printed[-3:-1] == [video, learned]
    lm = LEARNED.match(learned)
    assert lm, learned
    net_ms, fused_ms, more = (float(x) for x in lm.groups())
    assert 0 < net_ms < fused_ms and math.isfinite(more)
    assert res["rows"][0]["learned"]["network"] > 0
    v = VIDEO.match(video)
    assert v, video
    ev, dec, chain, share = (float(x) for x in v.groups())
    assert ev > 0 and dec > 0 and 0 < chain <= dec and 0 < share < 100
    times = res["rows"][0]["video"]
    assert times["torso_chain"] <= times["decode"] and times["track"] > times["detect"] > 0
    m = LINE.match(res["line"])
    assert m, res["line"]
    nums = [float(v) for v in m.groups()]
    assert all(math.isfinite(v) and v > 0 for v in nums)
    (row,) = res["rows"]
    assert row["size"] == [60, 80] and row["frames"] == 4
    for s in ("chamfer", "potentials", "messages"):  # every hot stage ran, and the baseline agreed
        assert row["hot"][s]["calls"] > 0
        assert row["hot"][s]["err"] < 1e-3
    assert nums[1] == pytest.approx(4 / row["seconds"]["track"], rel=1e-2)
    assert torch.get_num_threads() == threads_before  # the bench's thread setting does not leak
