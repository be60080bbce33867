"""Mean shift and first/second modes against per-point loops and synthetic samples with known answers."""

import math

import numpy as np
import pytest
import torch

from torchpose.core.body import PARTS, Body
from torchpose.core.types import Rects, Track
from torchpose.model.modes import (
    find_modes,
    mean_shift,
    modes_from_samples,
    pool_neighbours,
    pool_samples,
    rect_features,
)

I = {n: i for i, n in enumerate(PARTS)}


# ---------------------------------------------------------------------------------------------- references
def ref_mean_shift(points, weights, h, max_iter=50, tol=1e-3, start=None):
    """One start point at a time, plain numpy: move to the weighted mean of the points within h."""
    P = points.double().numpy()
    W = np.ones(P.shape[:2]) if weights is None else weights.double().numpy()
    Y0 = P if start is None else start.double().numpy()
    hs = np.broadcast_to(np.asarray(h, dtype=np.float64), (P.shape[0],))
    out = np.empty_like(Y0)
    for b in range(P.shape[0]):
        for q in range(Y0.shape[1]):
            y = Y0[b, q].copy()
            for _ in range(max_iter):
                d = np.sqrt(((P[b] - y) ** 2).sum(1))
                inside = (d <= hs[b]) & (W[b] > 0)
                if W[b][inside].sum() == 0:
                    break
                new = (W[b][inside, None] * P[b][inside]).sum(0) / W[b][inside].sum()
                step = np.sqrt(((new - y) ** 2).sum())
                y = new
                if step <= tol:
                    break
            out[b, q] = y
    return torch.from_numpy(out)


def placement(cx, cy, angle, length=26.4, width=10.0):
    return (cx, cy, angle, length, width)


def jittered(base, n, g, pos=2.0, ang=0.06):
    """``n`` distinct candidates around ``base`` = (cx, cy, angle, length, width)."""
    cx, cy, a, L, W = base
    c = torch.tensor([cx, cy]) + pos * (2 * torch.rand(n, 2, generator=g) - 1)
    return c, a + ang * (2 * torch.rand(n, generator=g) - 1), torch.full((n,), L), torch.full((n,), W)


def candidate_set(bases, n_each, g):
    """Candidates around each base, concatenated: Rects (K,), and the cluster of each candidate."""
    parts = [jittered(b, n_each, g) for b in bases]
    r = Rects(*[torch.cat([p[k] for p in parts]) for k in range(4)])
    return r, torch.arange(len(bases)).repeat_interleave(n_each)


def draw(cluster_of, fractions, S, g):
    """S candidate indices: a fraction of them from each cluster (exact counts), uniformly within it."""
    counts = [int(round(f * S)) for f in fractions]
    counts[-1] = S - sum(counts[:-1])
    idx = []
    for c, n in enumerate(counts):
        members = (cluster_of == c).nonzero().squeeze(-1)
        idx.append(members[torch.randint(len(members), (n,), generator=g)])
    out = torch.cat(idx)
    return out[torch.randperm(S, generator=g)]


# ---------------------------------------------------------------------------------------------- mean shift
@pytest.mark.parametrize("D", [2, 4])
@pytest.mark.parametrize("weighted", [False, True])
def test_mean_shift_matches_loop(D, weighted):
    g = torch.Generator().manual_seed(D + 10 * weighted)
    B, M = 3, 70
    pts = 100 * torch.rand(B, M, D, generator=g, dtype=torch.float64)
    w = None
    if weighted:
        w = torch.randint(0, 5, (B, M), generator=g).double()  # some zero weights: ignored points
    h = torch.tensor([18.0, 25.0, 40.0], dtype=torch.float64) * (1.0 if D == 2 else 1.5)
    got = mean_shift(pts, w, h)
    want = ref_mean_shift(pts, w, h)
    assert got.shape == (B, M, D)
    torch.testing.assert_close(got, want, atol=1e-4, rtol=0)
    # explicit start points, some far from all data
    start = torch.cat(
        [100 * torch.rand(B, 5, D, generator=g, dtype=torch.float64), torch.full((B, 1, D), 1e4, dtype=torch.float64)],
        1,
    )
    got = mean_shift(pts, w, h, start=start)
    torch.testing.assert_close(got, ref_mean_shift(pts, w, h, start=start), atol=1e-4, rtol=0)
    torch.testing.assert_close(got[:, -1], start[:, -1])


def test_mean_shift_float32_matches_loop():
    g = torch.Generator().manual_seed(3)
    pts = 300 + 200 * torch.rand(2, 100, 4, generator=g)  # image-scale coordinates
    got = mean_shift(pts, None, 45.0)
    want = ref_mean_shift(pts, None, 45.0).float()
    torch.testing.assert_close(got, want, atol=1e-3, rtol=0)


def test_mean_shift_lone_point_stays():
    pts = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [50.0, 50.0]]])
    modes, mass = mean_shift(pts, None, 5.0, return_mass=True)
    torch.testing.assert_close(modes[0, 3], pts[0, 3])
    assert mass[0].tolist() == [3.0, 3.0, 3.0, 1.0]
    torch.testing.assert_close(modes[0, :3], torch.tensor([1 / 3, 1 / 3]).expand(3, 2))


def test_mean_shift_two_clusters_give_their_means():
    g = torch.Generator().manual_seed(1)
    a = torch.tensor([10.0, 10.0, 30.0, 40.0]) + 3 * torch.randn(40, 4, generator=g)
    b = torch.tensor([120.0, 60.0, 150.0, 90.0]) + 3 * torch.randn(25, 4, generator=g)
    pts = torch.cat([a, b])[None]
    modes = mean_shift(pts, None, 30.0)
    torch.testing.assert_close(modes[0, :40], a.mean(0).expand(40, 4), atol=1e-4, rtol=0)
    torch.testing.assert_close(modes[0, 40:], b.mean(0).expand(25, 4), atol=1e-4, rtol=0)


def test_mean_shift_weighted_unique_equals_dense():
    g = torch.Generator().manual_seed(2)
    B, K = 2, 40
    uniq = 80 * torch.rand(B, K, 4, generator=g, dtype=torch.float64)
    counts = torch.randint(1, 30, (B, K), generator=g)
    m_u, mass_u = mean_shift(uniq, counts.double(), 30.0, return_mass=True)
    for b in range(B):
        dense = uniq[b].repeat_interleave(counts[b], 0)[None]
        m_d, mass_d = mean_shift(dense, None, 30.0, return_mass=True)
        torch.testing.assert_close(m_d[0], m_u[b].repeat_interleave(counts[b], 0), atol=1e-6, rtol=0)
        torch.testing.assert_close(mass_d[0], mass_u[b].repeat_interleave(counts[b], 0))


def test_mean_shift_zero_weights_and_empty():
    pts = torch.rand(1, 5, 2)
    torch.testing.assert_close(mean_shift(pts, torch.zeros(1, 5), 1.0), pts)
    assert mean_shift(torch.zeros(2, 0, 3), None, 1.0).shape == (2, 0, 3)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(points=torch.rand(5, 2)),
        dict(points=torch.rand(1, 5, 2), bandwidth=-1.0),
        dict(points=torch.rand(1, 5, 2), bandwidth=torch.ones(2)),
        dict(points=torch.rand(1, 5, 2), weights=torch.ones(1, 4)),
        dict(points=torch.rand(1, 5, 2), weights=-torch.ones(1, 5)),
        dict(points=torch.rand(1, 5, 2), start=torch.rand(1, 3, 3)),
        dict(points=torch.randint(0, 3, (1, 5, 2))),
    ],
)
def test_mean_shift_bad_input(kwargs):
    kwargs.setdefault("bandwidth", 1.0)
    with pytest.raises(ValueError):
        mean_shift(**kwargs)


# ---------------------------------------------------------------------------------------------- find_modes
A = placement(100.0, 150.0, math.pi / 2)  # a leg hanging down
B_ = placement(180.0, 140.0, math.pi / 2 - 0.6)  # the other leg, swung forward
H = 36.0  # torso length = bandwidth


def synthetic(S=1000, fractions=(0.7, 0.3), seed=0, absent=0):
    g = torch.Generator().manual_seed(seed)
    cands, cluster = candidate_set([A, B_], 12, g)
    idx = draw(cluster, fractions, S, g)
    if absent:
        idx[torch.randperm(S, generator=g)[:absent]] = -1
    return cands, cluster, idx


def sample_rects(cands, idx):
    r = cands[idx.clamp(min=0)]
    return Rects(r.center[None], r.angle[None], r.length[None], r.width[None]), (idx >= 0)[None]


def cluster_mean(cands, cluster, idx, c):
    sel = idx[(idx >= 0)]
    sel = sel[cluster[sel] == c]
    return rect_features(cands[sel]).mean(0)


def test_find_modes_70_30():
    cands, cluster, idx = synthetic()
    r, p = sample_rects(cands, idx)
    m = find_modes(r, p, H, 0.2)
    assert m.present[0].tolist() == [True, True]
    torch.testing.assert_close(m.points[0, 0], cluster_mean(cands, cluster, idx, 0), atol=1e-3, rtol=0)
    torch.testing.assert_close(m.points[0, 1], cluster_mean(cands, cluster, idx, 1), atol=1e-3, rtol=0)
    torch.testing.assert_close(m.support[0], torch.tensor([0.7, 0.3]))
    assert (m.rects.center[0, 0] - torch.tensor(A[:2])).norm() < 2.5
    assert (m.rects.center[0, 1] - torch.tensor(B_[:2])).norm() < 2.5
    assert abs(m.rects.angle[0, 1].item() - B_[2]) < 0.07
    torch.testing.assert_close(m.rects.length[0], torch.tensor([26.4, 26.4]))
    torch.testing.assert_close(m.rects.width[0], torch.tensor([10.0, 10.0]))
    # representatives are samples of the right clusters
    assert cluster[idx[m.sample[0, 0]]] == 0 and cluster[idx[m.sample[0, 1]]] == 1
    # the threshold of the thesis rejects a weak second limb
    m4 = find_modes(r, p, H, 0.4)
    assert m4.present[0].tolist() == [True, False]
    assert m4.sample[0, 1] == -1 and m4.rects.length[0, 1] == 0
    torch.testing.assert_close(m4.points[0, 0], m.points[0, 0])
    # no second mode requested
    assert find_modes(r, p, H).present[0].tolist() == [True, False]
    # snap: the representative sample itself
    ms = find_modes(r, p, H, 0.2, snap=True)
    torch.testing.assert_close(ms.rects.center[0], r.center[0, m.sample[0]])
    torch.testing.assert_close(ms.rects.angle[0], r.angle[0, m.sample[0]])


def test_find_modes_direction_matters():
    # the same segments with reversed direction are a different cluster
    cands, cluster, idx = synthetic(fractions=(1.0, 0.0))
    r, p = sample_rects(cands, idx)
    flip = Rects(r.center, r.angle + math.pi, r.length, r.width)
    both = Rects.cat([r, flip[:, :400]], 1)
    m = find_modes(both, torch.ones(both.shape, dtype=torch.bool), H, 0.2)
    assert m.present[0].tolist() == [True, True]
    d = torch.atan2(
        torch.sin(m.rects.angle[0, 1] - m.rects.angle[0, 0]), torch.cos(m.rects.angle[0, 1] - m.rects.angle[0, 0])
    )
    assert abs(abs(d.item()) - math.pi) < 0.1
    torch.testing.assert_close(m.rects.center[0, 0], m.rects.center[0, 1], atol=1.0, rtol=0)


def test_find_modes_ignores_absent():
    cands, cluster, idx = synthetic(absent=150)
    r, p = sample_rects(cands, idx)
    # garbage in the absent slots: a big cluster elsewhere, which would be the first mode if counted
    far = Rects(torch.tensor([400.0, 50.0]), torch.tensor(0.0), torch.tensor(26.4), torch.tensor(10.0))
    absent = ~p[0]
    center = r.center.clone()
    center[0, absent] = far.center
    angle = r.angle.clone()
    angle[0, absent] = 0.0
    garbage = Rects(center, angle, r.length, r.width)
    m = find_modes(garbage, p, H, 0.2)
    keep = p[0]
    compact = Rects(r.center[:, keep], r.angle[:, keep], r.length[:, keep], r.width[:, keep])
    mc = find_modes(compact, torch.ones(compact.shape, dtype=torch.bool), H, 0.2, num_samples=1000)
    torch.testing.assert_close(m.points, mc.points)
    torch.testing.assert_close(m.support, mc.support)
    assert m.present.tolist() == mc.present.tolist() == [[True, True]]
    # supports are fractions of all S samples by default, of the present ones on request
    frac_all = m.support[0, 0].item()
    m_p = find_modes(garbage, p, H, 0.2, num_samples=p.sum(1))
    assert m_p.support[0, 0].item() == pytest.approx(frac_all * 1000 / 850, rel=1e-6)
    # nothing present: nothing found
    none = find_modes(garbage, torch.zeros_like(p), H, 0.2)
    assert none.present.tolist() == [[False, False]] and none.sample.tolist() == [[-1, -1]]


def test_find_modes_batch_equals_separate_and_ids():
    rows, hs = [], [30.0, 36.0, 45.0, 36.0]
    for b, (f, ab) in enumerate([((0.7, 0.3), 0), ((0.5, 0.5), 100), ((0.9, 0.1), 0), ((0.2, 0.8), 500)]):
        cands, cluster, idx = synthetic(fractions=f, seed=b, absent=ab)
        r, p = sample_rects(cands, idx)
        rows.append((r, p, idx))
    R = Rects.cat([r for r, _, _ in rows], 0)
    P = torch.cat([p for _, p, _ in rows], 0)
    ids = torch.stack([i.clamp(min=0) for _, _, i in rows])
    frac = torch.tensor([0.2, 0.2, 0.05, math.inf])
    mb = find_modes(R, P, torch.tensor(hs), frac)
    mi = find_modes(R, P, torch.tensor(hs), frac, ids=ids)
    for b in range(4):
        ms = find_modes(rows[b][0], rows[b][1], hs[b], frac[b].item())
        for m in (mb, mi):
            torch.testing.assert_close(m.points[b], ms.points[0], atol=1e-4, rtol=0)
            torch.testing.assert_close(m.rects.center[b], ms.rects.center[0], atol=1e-4, rtol=0)
            torch.testing.assert_close(m.rects.length[b], ms.rects.length[0])
            torch.testing.assert_close(m.support[b], ms.support[0])
            assert m.present[b].tolist() == ms.present[0].tolist()
    assert mb.present[:, 1].tolist() == [True, True, True, False]  # inf: no second mode in that row
    assert mb.sample.tolist() == mi.sample.tolist() or torch.equal(
        rect_features(R[torch.arange(4)[:, None], mb.sample.clamp(min=0)]),
        rect_features(R[torch.arange(4)[:, None], mi.sample.clamp(min=0)]),
    )


def test_find_modes_device(device):
    cands, cluster, idx = synthetic(absent=50)
    r, p = sample_rects(cands, idx)
    want = find_modes(r, p, H, 0.2)
    got = find_modes(r.to(device), p.to(device), H, 0.2)
    torch.testing.assert_close(got.points.cpu(), want.points, atol=1e-3, rtol=0)
    assert got.present.cpu().tolist() == want.present.tolist()


def test_find_modes_bad_input():
    cands, cluster, idx = synthetic()
    r, p = sample_rects(cands, idx)
    with pytest.raises(ValueError):
        find_modes(r[0], p[0], H)
    with pytest.raises(ValueError):
        find_modes(r, p.float(), H)
    with pytest.raises(ValueError):
        find_modes(r, p, torch.ones(3))
    with pytest.raises(ValueError):
        find_modes(r, p, H, torch.ones(2))
    with pytest.raises(ValueError):
        find_modes(r, p, H, ids=torch.zeros(1, 5, dtype=torch.long))
    with pytest.raises(ValueError):
        find_modes(r, p, H, ids=torch.full(p.shape, -1))


# ---------------------------------------------------------------------------------------------- pooling
def _set(seed, B=2, S=5):
    g = torch.Generator().manual_seed(seed)
    r = Rects(torch.rand(B, S, 2, generator=g), torch.rand(B, S, generator=g), torch.ones(B, S), torch.ones(B, S))
    return r, torch.rand(B, S, generator=g) > 0.2, torch.randint(0, 4, (B, S), generator=g)


def test_pool_samples():
    prev, cur, nxt = _set(0), _set(1), _set(2)
    out = pool_samples(prev, cur, nxt)
    assert out.rects.shape == (2, 15) and out.present.shape == (2, 15)
    torch.testing.assert_close(out.rects.center[:, 5:10], cur[0].center)
    torch.testing.assert_close(out.rects.center[:, 10:], nxt[0].center)
    assert torch.equal(out.present[:, :5], prev[1])
    assert out.num_samples.tolist() == [15.0, 15.0]
    assert torch.equal(out.ids // 3, torch.cat([prev[2], cur[2], nxt[2]], 1))
    assert torch.equal(out.ids % 3, torch.tensor([0, 1, 2]).repeat_interleave(5).expand(2, 15))
    only = pool_samples(None, cur[:2], None)
    assert only.rects.shape == (2, 5) and only.ids is None
    with pytest.raises(ValueError):
        pool_samples(prev, None, nxt)


def test_pool_neighbours_equals_pool_samples():
    r, p, ids = _set(3, B=4, S=6)
    out = pool_neighbours(r, p, ids)
    assert out.rects.shape == (4, 18)
    assert out.num_samples.tolist() == [12.0, 18.0, 18.0, 12.0]
    for t in (1, 2):
        ref = pool_samples(
            (r[t - 1 : t], p[t - 1 : t], ids[t - 1 : t]),
            (r[t : t + 1], p[t : t + 1], ids[t : t + 1]),
            (r[t + 1 : t + 2], p[t + 1 : t + 2], ids[t + 1 : t + 2]),
        )
        torch.testing.assert_close(out.rects.center[t], ref.rects.center[0])
        torch.testing.assert_close(out.rects.angle[t], ref.rects.angle[0])
        assert torch.equal(out.present[t], ref.present[0]) and torch.equal(out.ids[t], ref.ids[0])
    assert not out.present[0, :6].any() and not out.present[3, 12:].any()
    assert torch.equal(out.present[0, 6:], torch.cat([p[0], p[1]]))
    assert pool_neighbours(r[:1], p[:1]).num_samples.tolist() == [6.0]


# ---------------------------------------------------------------------------------------------- tree samples
BODY = Body.from_height(120.0)
TREE = BODY.trees["single"]  # torso, head, upper_arm_1, lower_arm_1, upper_leg_1, lower_leg_1


def _chain_candidates(g):
    """Candidates per tree part with two placements for each limb; lower limbs attached to their upper."""
    torso = placement(150.0, 100.0, math.pi / 2, 36.0, 18.0)
    head = placement(150.0, 71.0, -math.pi / 2, 21.6, 14.0)
    ua = [placement(130.0, 95.0, 2.0, 19.8, 6.3), placement(175.0, 95.0, 1.0, 19.8, 6.3)]

    def lower_of(u, angle, L):
        cx, cy, a, Lu, _ = u
        dx, dy = cx + 0.5 * Lu * math.cos(a), cy + 0.5 * Lu * math.sin(a)
        return placement(dx + 0.5 * L * math.cos(angle), dy + 0.5 * L * math.sin(angle), angle, L, 5.2)

    la = [lower_of(ua[0], 2.6, 17.4), lower_of(ua[1], 0.3, 17.4)]
    ul = [placement(135.0, 130.0, 2.0, 26.4, 10.0), placement(170.0, 130.0, 1.1, 26.4, 10.0)]
    ll = [lower_of(ul[0], 1.6, 26.4), lower_of(ul[1], 1.9, 26.4)]
    bases = {
        "torso": [torso],
        "head": [head],
        "upper_arm_1": ua,
        "lower_arm_1": la,
        "upper_leg_1": ul,
        "lower_leg_1": ll,
    }
    return {k: candidate_set(v, 8, g) for k, v in bases.items()}, bases


def test_modes_from_samples_second_modes_and_pairing():
    g = torch.Generator().manual_seed(5)
    Bf, S = 2, 1000
    cand, bases = _chain_candidates(g)
    fractions = {
        "torso": (1.0,),
        "head": (1.0,),
        "upper_arm_1": (0.65, 0.35),
        "lower_arm_1": (0.4, 0.6),
        "upper_leg_1": (0.7, 0.3),
        "lower_leg_1": (0.7, 0.3),
    }
    samples = torch.stack(
        [torch.stack([draw(cand[PARTS[n]][1], fractions[PARTS[n]], S, g) for n in TREE.nodes], -1) for _ in range(Bf)]
    )  # (B, S, 6)
    # the arm is absent in 10% of the samples (mixture root), its lower arm with it
    gone = torch.rand(Bf, S, generator=g) < 0.1
    for name in ("upper_arm_1", "lower_arm_1"):
        samples[:, :, TREE.nodes.index(I[name])][gone] = -1
    cand_rects = {
        name: Rects(*(t[None].expand(Bf, *t.shape) for t in (c.center, c.angle, c.length, c.width)))
        for name, (c, _) in cand.items()
    }
    track = modes_from_samples(TREE, samples, cand_rects, 36.0, {"arm": 0.2, "leg": 0.4})
    assert isinstance(track, Track) and track.rects.shape == (Bf, 10)
    want_present = {
        "torso": True,
        "head": True,
        "upper_arm_1": True,
        "lower_arm_1": True,
        "upper_arm_2": True,
        "lower_arm_2": True,
        "upper_leg_1": True,
        "lower_leg_1": True,
        "upper_leg_2": False,
        "lower_leg_2": False,
    }
    assert track.present.tolist() == [[want_present[n] for n in PARTS]] * Bf

    def near(part, base, tol=3.0):
        c = track.rects.center[:, I[part]]
        assert (c - torch.tensor(base[:2])).norm(dim=-1).max() < tol, (part, c, base)

    near("torso", bases["torso"][0])
    near("head", bases["head"][0])
    near("upper_arm_1", bases["upper_arm_1"][0])
    near("upper_arm_2", bases["upper_arm_1"][1])
    # the first lower-arm mode (60%) hangs from the second upper arm: the pairing moves it to lower_arm_2
    near("lower_arm_1", bases["lower_arm_1"][0])
    near("lower_arm_2", bases["lower_arm_1"][1])
    near("upper_leg_1", bases["upper_leg_1"][0])
    near("lower_leg_1", bases["lower_leg_1"][0])
    # supports: fractions of all S samples (the arm's absent samples count in the total)
    sc = track.score
    assert torch.all(sc[:, I["lower_arm_2"]] > sc[:, I["lower_arm_1"]])
    assert sc[:, I["upper_leg_1"]].tolist() == pytest.approx([0.7, 0.7], abs=1e-6)
    assert torch.all((sc[:, I["upper_arm_1"]] - 0.65 * 0.9).abs() < 0.04)
    torch.testing.assert_close(track.rects.length[0, I["lower_arm_2"]], torch.tensor(17.4))
    assert track.index.tolist() == [0, 1]
    # a lower threshold for legs accepts the second leg, paired to its upper leg
    track2 = modes_from_samples(TREE, samples, cand_rects, 36.0, {"upper_arm": 0.2, "lower_arm": 0.2, "leg": 0.25})
    assert track2.present[:, I["upper_leg_2"]].all() and track2.present[:, I["lower_leg_2"]].all()
    c = track2.rects.center[:, I["lower_leg_2"]]
    assert (c - torch.tensor(bases["lower_leg_1"][1][:2])).norm(dim=-1).max() < 3.0
    # the same per frame
    one = modes_from_samples(
        TREE, samples[1:], {k: v[1:] for k, v in cand_rects.items()}, 36.0, {"arm": 0.2, "leg": 0.4}
    )
    torch.testing.assert_close(one.rects.center[0], track.rects.center[1], atol=1e-4, rtol=0)
    assert one.present[0].tolist() == track.present[1].tolist()
    with pytest.raises(ValueError):
        modes_from_samples(TREE, samples, cand_rects, 36.0, {"arm": 0.2})  # no leg threshold
    with pytest.raises(ValueError):
        modes_from_samples(TREE, samples[:, :, :5], cand_rects, 36.0, {"arm": 0.2, "leg": 0.4})


def test_modes_from_samples_pool_smooths_outlier_frame():
    g = torch.Generator().manual_seed(7)
    T, S = 5, 200
    cand, bases = _chain_candidates(g)
    # torso candidates: cluster 0 at the true place, cluster 1 far away
    far = placement(300.0, 100.0, math.pi / 2, 36.0, 18.0)
    tc, tcl = candidate_set([bases["torso"][0], far], 8, g)
    cand["torso"] = (tc, tcl)
    samples = torch.stack(
        [
            torch.stack(
                [
                    draw(cand[PARTS[n]][1], (1.0, 0.0) if cand[PARTS[n]][1].max() > 0 else (1.0,), S, g)
                    for n in TREE.nodes
                ],
                -1,
            )
            for _ in range(T)
        ]
    )
    # frame 2's torso samples all sit on the far cluster (a one-frame outlier)
    samples[2, :, 0] = draw(tcl, (0.0, 1.0), S, g)
    cand_rects = {
        name: Rects(*(t[None].expand(T, *t.shape) for t in (c.center, c.angle, c.length, c.width)))
        for name, (c, _) in cand.items()
    }
    plain = modes_from_samples(TREE, samples, cand_rects, 36.0, {"arm": 0.2, "leg": 0.2})
    pooled = modes_from_samples(TREE, samples, cand_rects, 36.0, {"arm": 0.2, "leg": 0.2}, pool=True)
    assert plain.rects.center[2, 0, 0] > 290
    assert (pooled.rects.center[:, 0] - torch.tensor(bases["torso"][0][:2])).norm(dim=-1).max() < 3.0
    assert pooled.score[:, 0].tolist() == pytest.approx([1.0, 2 / 3, 2 / 3, 2 / 3, 1.0], abs=1e-6)


def test_find_modes_chunked_rows_equal(monkeypatch):
    import torchpose.model.modes as modes

    rows = [
        sample_rects(*synthetic(fractions=f, seed=s)[::2]) for s, f in enumerate([(0.7, 0.3), (0.4, 0.6), (0.8, 0.2)])
    ]
    R, P = Rects.cat([r for r, _ in rows], 0), torch.cat([p for _, p in rows], 0)
    whole = find_modes(R, P, H, 0.2)
    monkeypatch.setattr(modes, "CHUNK_ELEMENTS", 1)  # one row per chunk
    chunked = find_modes(R, P, H, 0.2)
    torch.testing.assert_close(chunked.points, whole.points, atol=1e-4, rtol=0)
    assert chunked.present.tolist() == whole.present.tolist() == [[True, True]] * 3


def test_mean_shift_with_and_without_packing_matches_loop_and_each_other(monkeypatch):
    """Packing the moving starts (PACK_MIN_PAIRS = 0: always) and stepping every start with the settled ones
    masked (10**9: never) follow the same trajectories: equal to the loop reference, and bit-identical to
    each other, on rows whose starts settle after different numbers of steps (the packing's sort runs), as
    the stage-2 trees use both (small rows unpacked, large ones packed)."""
    import torchpose.model.modes as modes

    g = torch.Generator().manual_seed(7)
    B, M, D = 4, 60, 4
    pts = torch.cat([100 * torch.rand(B, M // 2, D, generator=g), 5 * torch.randn(B, M // 2, D, generator=g) + 50], 1)
    w = torch.randint(0, 4, (B, M), generator=g).float()
    h = torch.tensor([6.0, 15.0, 30.0, 60.0])
    want = ref_mean_shift(pts.double(), w.double(), h.double()).float()
    sorts, sort = [0], torch.sort

    def counting_sort(*a, **k):
        sorts[0] += 1
        return sort(*a, **k)

    monkeypatch.setattr(torch, "sort", counting_sort)
    out = {}
    for pack_min in (0, 10**9):
        monkeypatch.setattr(modes, "PACK_MIN_PAIRS", pack_min)
        sorts[0] = 0
        out[pack_min] = mean_shift(pts, w, h, return_mass=True)
        assert (sorts[0] > 0) == (pack_min == 0)  # packed steps happened, and only when asked for
        torch.testing.assert_close(out[pack_min][0], want, atol=1e-3, rtol=0)
    assert torch.equal(out[0][0], out[10**9][0]) and torch.equal(out[0][1], out[10**9][1])
