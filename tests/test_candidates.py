"""torchpose.ops.candidates: local maxima against a loop, threshold / top-N / padding, seeded sampling, directions."""

import itertools
import math

import numpy as np
import pytest
import torch

from torchpose.core.types import Candidates
from torchpose.ops.candidates import expand_directions, extract_candidates, local_maxima


def local_maxima_reference(score: np.ndarray, r: int) -> np.ndarray:
    """Loop: > every earlier (raster order) window neighbour, >= every later one, finite."""
    H, W = score.shape
    out = np.zeros((H, W), bool)
    for y in range(H):
        for x in range(W):
            v = score[y, x]
            if not np.isfinite(v):
                continue
            ok = True
            for dy in range(-r, r + 1):
                for dx in range(-r, r + 1):
                    if (dy, dx) == (0, 0) or not (0 <= y + dy < H and 0 <= x + dx < W):
                        continue
                    n = score[y + dy, x + dx]
                    before = dy < 0 or (dy == 0 and dx < 0)
                    ok &= v > n if before else v >= n
            out[y, x] = ok
    return out


@pytest.mark.parametrize("radius", [1, 2])
def test_local_maxima_matches_loop(radius):
    g = torch.Generator().manual_seed(0)
    s = torch.round(torch.rand(2, 17, 19, generator=g) * 6)  # many ties
    s[0, 3, 4] = -math.inf
    s[1, 5:8, 5:8] = 10.0  # a plateau
    peaks = local_maxima(s, radius)
    assert peaks.shape == s.shape and peaks.dtype == torch.bool
    for t in range(2):
        assert np.array_equal(peaks[t].numpy(), local_maxima_reference(s[t].numpy(), radius))
    assert int(peaks[1, 4:9, 4:9].sum()) == 1 and bool(peaks[1, 5, 5])  # one maximum per plateau


def test_local_maxima_shapes_and_errors():
    assert local_maxima(torch.rand(2, 3, 8, 9)).shape == (2, 3, 8, 9)
    assert not local_maxima(torch.full((5, 5), -math.inf)).any()
    assert int(local_maxima(torch.zeros(5, 5)).sum()) == 1
    with pytest.raises(ValueError):
        local_maxima(torch.rand(5))
    with pytest.raises(ValueError):
        local_maxima(torch.rand(5, 5), radius=0)


def peaked_scores(T=2, H=30, W=40, n_peaks=(6, 3), seed=0):
    """Background -20 with isolated peaks of distinct scores; returns (score, angle, list of (x, y, s))."""
    g = torch.Generator().manual_seed(seed)
    score = torch.full((T, H, W), -20.0)
    angle = torch.rand(T, H, W, generator=g) * math.pi
    peaks = []
    for t in range(T):
        pts = []
        for k in range(n_peaks[t]):
            x, y = 3 + 5 * k, 4 + 3 * k
            v = -float(k) - 0.5
            score[t, y, x] = v
            pts.append((x, y, v))
        peaks.append(pts)
    return score, angle, peaks


def test_top_n_threshold_and_padding():
    score, angle, peaks = peaked_scores()
    c = extract_candidates(score, angle, 20.0, 8.0, threshold=-4.0, max_candidates=5, sample=False)
    assert isinstance(c, Candidates)
    # frame 0: peaks -0.5 .. -5.5, threshold keeps 4 (the background plateau is below it); frame 1: 3
    assert c.shape == (2, 4)
    assert c.valid.tolist() == [[True] * 4, [True, True, True, False]]
    assert c.logscore[0].tolist() == [-0.5, -1.5, -2.5, -3.5]
    assert c.logscore[1, :3].tolist() == [-0.5, -1.5, -2.5] and c.logscore[1, 3] == -math.inf
    want = torch.tensor([[x, y] for x, y, _ in peaks[0][:4]], dtype=torch.float32)
    assert torch.equal(c.rects.center[0], want)
    assert torch.equal(c.rects.angle[0], angle[0, want[:, 1].long(), want[:, 0].long()])
    assert (c.rects.length[c.valid] == 20.0).all() and (c.rects.width[c.valid] == 8.0).all()
    assert (c.rects.center[1, 3] == 0).all() and c.rects.length[1, 3] == 0
    # cap: top 2 per frame
    c2 = extract_candidates(score, angle, 20.0, 8.0, threshold=-4.0, max_candidates=2, sample=False)
    assert c2.shape == (2, 2) and c2.valid.all() and c2.logscore[:, 0].tolist() == [-0.5, -0.5]
    # trim=False: exactly max_candidates
    c3 = extract_candidates(score, angle, 20.0, 8.0, threshold=-4.0, max_candidates=7, sample=False, trim=False)
    assert c3.shape == (2, 7) and int(c3.valid.sum()) == 7
    # nothing above the threshold: K = 0
    c4 = extract_candidates(score, angle, 20.0, 8.0, threshold=5.0, sample=False)
    assert c4.shape == (2, 0)


def test_nms_removes_neighbours():
    score = torch.full((1, 10, 10), -5.0)
    score[0, 4, 4], score[0, 4, 5], score[0, 5, 4] = 1.0, 0.9, 0.8  # one blob
    score[0, 8, 8] = 0.5
    c = extract_candidates(score, torch.zeros_like(score), 10.0, 4.0, threshold=0.0, sample=False)
    assert c.rects.center[0].tolist() == [[4.0, 4.0], [8.0, 8.0]]
    c = extract_candidates(score, torch.zeros_like(score), 10.0, 4.0, threshold=0.0, sample=False, radius=0)
    assert c.shape == (1, 4)  # without NMS every pixel above the threshold


def test_sampling_is_seeded_unique_and_favours_high_scores():
    g = torch.Generator().manual_seed(0)
    score = torch.full((3, 40, 40), -50.0)
    ys, xs = torch.meshgrid(torch.arange(2, 40, 4), torch.arange(2, 40, 4), indexing="ij")  # 100 isolated peaks
    vals = torch.rand(3, 10, 10, generator=g) * 3.0
    score[:, ys, xs] = vals
    score[0, 2, 2] = 6.0  # a dominant peak in frame 0
    angle = torch.zeros_like(score)
    kw = dict(length=10.0, width=4.0, threshold=-10.0, max_candidates=20, sample=True)
    a = extract_candidates(score, angle, generator=torch.Generator().manual_seed(7), **kw)
    b = extract_candidates(score, angle, generator=torch.Generator().manual_seed(7), **kw)
    c = extract_candidates(score, angle, generator=torch.Generator().manual_seed(8), **kw)
    assert torch.equal(a.rects.center, b.rects.center) and torch.equal(a.valid, b.valid)
    assert not torch.equal(a.rects.center, c.rects.center)
    assert a.shape[1] <= 20
    for t in range(3):
        pts = a.rects.center[t][a.valid[t]]
        assert 5 <= len(pts) <= 20
        assert len({tuple(p) for p in pts.tolist()}) == len(pts)  # duplicates removed
        x, y = pts[:, 0].long(), pts[:, 1].long()
        assert ((x - 2) % 4 == 0).all() and ((y - 2) % 4 == 0).all()  # only the peaks
        assert torch.equal(a.logscore[t][a.valid[t]], score[t, y, x])
        assert (a.logscore[t][a.valid[t]].diff() <= 0).all()  # sorted, best first
    assert a.rects.center[0, 0].tolist() == [2.0, 2.0]  # p ~ e^6 vs <= e^3 each: drawn with near certainty
    # many draws: frequency follows exp(score)
    hits = 0
    for seed in range(30):
        r = extract_candidates(
            score[:1], angle[:1], 10.0, 4.0, -10.0, max_candidates=1, generator=torch.Generator().manual_seed(seed)
        )
        hits += r.rects.center[0, 0].tolist() == [2.0, 2.0]
    p = math.exp(6.0) / (math.exp(6.0) + torch.exp(vals[0]).sum().item() - math.exp(float(vals[0, 0, 0])))
    assert abs(hits / 30 - p) < 0.3


def test_frames_with_few_maxima_keep_all_when_sampling():
    score, angle, peaks = peaked_scores(n_peaks=(6, 3))
    c = extract_candidates(
        score,
        angle,
        20.0,
        8.0,
        threshold=-10.0,
        max_candidates=4,
        sample=True,
        generator=torch.Generator().manual_seed(0),
    )
    assert c.valid[1].sum() == 3  # 3 <= 4: no sampling, all kept
    assert c.logscore[1, :3].tolist() == [-0.5, -1.5, -2.5]
    assert 1 <= int(c.valid[0].sum()) <= 4


def test_extract_bad_inputs():
    s = torch.rand(1, 5, 5)
    with pytest.raises(ValueError):
        extract_candidates(s[0], s[0], 1.0, 1.0)
    with pytest.raises(ValueError):
        extract_candidates(s, torch.rand(1, 5, 6), 1.0, 1.0)
    with pytest.raises(ValueError):
        extract_candidates(s, s, 1.0, 1.0, max_candidates=0)
    with pytest.raises(TypeError):
        extract_candidates(s.long(), s, 1.0, 1.0)


def test_expand_directions():
    score, angle, _ = peaked_scores()
    c = extract_candidates(score, angle, 20.0, 8.0, threshold=-4.0, sample=False)
    e = expand_directions(c)
    K = c.shape[1]
    assert e.shape == (2, 2 * K)
    assert torch.equal(e.valid, torch.cat([c.valid, c.valid], 1))
    assert torch.equal(e.logscore, torch.cat([c.logscore, c.logscore], 1))
    d = torch.remainder(e.rects.angle[:, K:] - e.rects.angle[:, :K], 2 * math.pi)
    assert torch.allclose(d[c.valid], torch.full_like(d[c.valid], math.pi), atol=1e-5)
    assert (e.rects.angle >= -math.pi).all() and (e.rects.angle < math.pi + 1e-6).all()
    ends_a, ends_b = e.rects.ends()[:, :K], e.rects.ends()[:, K:]
    assert torch.allclose(ends_a[c.valid][:, 0], ends_b[c.valid][:, 1], atol=1e-4)  # proximal <-> distal


def _sparse_inputs(seed=0):
    g = torch.Generator().manual_seed(seed)
    t, P, O, H, W = 2, 6, 3, 13, 17
    score = torch.randn(t, P, O, H, W, generator=g)
    score[0, 2, 1, 4:6, 5:8] = 3.0  # a plateau: one maximum, its first pixel in raster order
    score[1, 4, 0, 0, 0] = float("nan")
    threshold = torch.linspace(0.5, 1.5, P)
    angles = torch.tensor([0.0, 1.0, 2.0])
    lengths, widths = torch.arange(1.0, P + 1) * 4, torch.arange(1.0, P + 1)
    return score, angles, threshold, lengths, widths


def _candidate_set(cands):
    """{(type, frame, x, y, angle, logscore)} of the valid, first-direction candidates."""
    from torchpose.core.body import PART_TYPES

    out = set()
    for n, name in enumerate(PART_TYPES):
        c = cands[name]
        K = c.shape[1] // 2
        for f in range(c.shape[0]):
            for j in range(K):
                if c.valid[f, j]:
                    x, y = c.rects.center[f, j].tolist()
                    out.add(
                        (n, f, int(x), int(y), round(float(c.rects.angle[f, j]), 5), round(float(c.logscore[f, j]), 5))
                    )
    return out


def test_sparse_candidates_match_dense_local_maxima():
    from torchpose.ops.candidates import sparse_candidates

    score, angles, thr, lengths, widths = _sparse_inputs()
    cands = sparse_candidates(score, angles, thr, lengths, widths, max_candidates=10_000)  # no sampling
    # slow reference: dense 3x3 maxima of every (frame, type, orientation) map, thresholded, loops over pixels
    peaks = local_maxima(score)
    ref = set()
    for f, n, o, y, x in itertools.product(*map(range, score.shape)):
        v = float(score[f, n, o, y, x])
        if peaks[f, n, o, y, x] and v >= float(thr[n]):
            ref.add((n, f, x, y, round(float(angles[o]), 5), round(v, 5)))
    got = _candidate_set(cands)
    assert got == ref and len(ref) > 20
    assert (2, 0, 5, 4, 1.0, 3.0) in got and (2, 0, 6, 4, 1.0, 3.0) not in got  # plateau: first pixel only


@pytest.mark.parametrize("scale", [1.0, -0.5])
def test_find_peaks_against_pixel_loop(scale):
    """find_peaks (rows first, then the 8 neighbours in two rounds) against a loop over every pixel with the
    raster-order tie rule, on maps with plateaus, a NaN, rows and a whole map of -inf, and both signs of scale."""
    from torchpose.ops.candidates import find_peaks

    score, _, thr, _, _ = _sparse_inputs(4)
    score = score.round(decimals=1)  # many ties between neighbours
    score[0, 1, 2, 3:5] = -math.inf  # two rows with nothing
    score[1, 3, 0] = -math.inf  # a whole map
    score[1, 0, 1, 6, 6] = float("nan")
    if scale < 0:
        score = score.neg()  # costs: the smaller the better
    H, W = score.shape[-2:]
    s = score * scale
    ref = []
    for f, n, o, y, x in itertools.product(*map(range, score.shape)):
        v = float(s[f, n, o, y, x])
        if not v >= float(thr[n]):
            continue
        peak = True
        for dy, dx in itertools.product((-1, 0, 1), repeat=2):
            yy, xx = y + dy, x + dx
            if (dy, dx) == (0, 0) or not (0 <= yy < H and 0 <= xx < W):
                continue
            nv = float(s[f, n, o, yy, xx])
            earlier = dy < 0 or (dy == 0 and dx < 0)
            peak &= (v > nv) if earlier else (v >= nv)
        if peak:
            ref.append((f, n, o, y, x, v))
    got = find_peaks(score.contiguous(), thr, scale=scale)
    rows = list(zip(*(g.tolist() for g in got)))
    assert [r[:5] for r in rows] == [r[:5] for r in ref]  # the same peaks, in the flat order of score
    assert [r[5] for r in rows] == pytest.approx([r[5] for r in ref])
    assert len(ref) > 20
    # the same from views: a crop of a padded buffer whose gaps hold values that would win (read in place),
    # one with a single orientation, and a transposed layout (made contiguous first)
    t, P, O, H, W = score.shape
    big = torch.full((t, P, O, H + 3, W + 5), 1e6 * scale)
    big[..., :H, :W] = score
    views = [big[..., :H, :W], score.transpose(3, 4).contiguous().transpose(3, 4)]
    for view in views:
        assert not view.is_contiguous()
        assert list(zip(*(g.tolist() for g in find_peaks(view, thr, scale=scale)))) == rows
    one = big[:, :, 1:2, :H, :W]
    want = [r[:2] + (0,) + r[3:] for r in rows if r[2] == 1]
    assert list(zip(*(g.tolist() for g in find_peaks(one, thr, scale=scale)))) == want


def test_find_peaks_with_a_threshold_per_frame():
    """A (t, P) threshold: each frame's peaks are those of that frame's row of thresholds alone."""
    from torchpose.ops.candidates import find_peaks

    score, _, thr, _, _ = _sparse_inputs(4)
    t = score.shape[0]
    per = torch.stack([thr + 0.3 * f for f in range(t)])  # a stricter threshold in each later frame
    got = list(zip(*(g.tolist() for g in find_peaks(score, per))))
    want = []
    for f in range(t):
        rows = list(zip(*(g.tolist() for g in find_peaks(score[f : f + 1], per[f]))))
        want += [(f, *r[1:]) for r in rows]
    assert got == want and len({r[0] for r in got}) == t


def test_sparse_candidates_scale_equals_scaled_copy():
    """Costs passed as they are with ``scale = -1 / k`` give what the negated, divided copy gives (stage 1)."""
    from torchpose.ops.candidates import sparse_candidates

    cost, angles, thr, lengths, widths = _sparse_inputs(1)
    cost = cost.abs() * 3
    k = 2.0
    a = sparse_candidates(-cost / k, angles, -thr / k, lengths, widths, 25, torch.Generator().manual_seed(3))
    b = sparse_candidates(cost, angles, -thr / k, lengths, widths, 25, torch.Generator().manual_seed(3), scale=-1 / k)
    for name in a:
        assert torch.equal(a[name].valid, b[name].valid)
        assert torch.equal(a[name].rects.center, b[name].rects.center)
        torch.testing.assert_close(a[name].logscore, b[name].logscore)
    assert sum(int(c.valid.sum()) for c in a.values()) > 0
    with pytest.raises(ValueError, match="scale"):
        sparse_candidates(cost, angles, thr, lengths, widths, 5, scale=0.0)


def test_sparse_candidates_blocks_equal_separate_calls():
    """Several bodies in one array (``blocks``) give exactly the per-body calls, random sampling included."""
    from torchpose.ops.candidates import sparse_candidates

    a_in, angles, thr, lengths, widths = _sparse_inputs(2)
    b_in = _sparse_inputs(3)[0] * 2
    both = torch.cat([a_in, b_in], 1)
    g = torch.Generator().manual_seed(5)
    sep = [sparse_candidates(x, angles, thr, lengths, widths, 4, g) for x in (a_in, b_in)]
    g = torch.Generator().manual_seed(5)
    one = sparse_candidates(both, angles, thr.repeat(2), lengths.repeat(2), widths.repeat(2), 4, g, blocks=2)
    assert len(one) == 2
    for x, y in zip(sep, one):
        for name in x:
            assert torch.equal(x[name].valid, y[name].valid) and torch.equal(x[name].rects.center, y[name].rects.center)
            assert torch.equal(x[name].logscore, y[name].logscore)
    full = sparse_candidates(a_in, angles, thr, lengths, widths, 10_000)
    assert any(int(c.valid[:, : c.shape[1] // 2].sum(1).max()) > 4 for c in full.values())  # so sampling ran
    with pytest.raises(ValueError, match="blocks"):
        sparse_candidates(both, angles, thr.repeat(2), lengths.repeat(2), widths.repeat(2), 4)
