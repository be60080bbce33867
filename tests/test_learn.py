"""Learned potentials (torchpose/learn.py): log Z against brute-force enumeration, NLL gradients against finite
differences, the symmetry of the learned potential, and recovery of known parameters from sampled data."""

import itertools
import math

import pytest
import torch

from torchpose.core.body import PARTS, Body, Tree
from torchpose.core.types import Rects
from torchpose.model.learn import (
    LearnedKinematics,
    LearnedMotion,
    configuration_score,
    correct_candidates,
    edge_features,
    fit,
    learned_edge,
    learned_pairwise,
    log_partition,
    motion_log_likelihood,
    potential_at,
    reference_rects,
    set_log_likelihood,
    tree_log_likelihood,
)
from torchpose.model.motion import MotionParams

BODY = Body.from_height(120.0)
TORSO, UA, LA = PARTS.index("torso"), PARTS.index("upper_arm_1"), PARTS.index("lower_arm_1")
UL = PARTS.index("upper_leg_1")


def rand_rects(B, K, gen, dtype=torch.float64, spread=20.0, length=20.0):
    c = torch.randn(B, K, 2, generator=gen, dtype=dtype) * spread + 60.0
    a = torch.rand(B, K, generator=gen, dtype=dtype) * 2 * math.pi - math.pi
    return Rects(c, a, torch.full((B, K), length, dtype=dtype), torch.full((B, K), 6.0, dtype=dtype))


def brute_log_z(tree, unary, pairwise, b):
    pos = {n: i for i, n in enumerate(tree.nodes)}
    vals = []
    for x in itertools.product(*[range(unary[n].shape[1]) for n in tree.nodes]):
        s = sum(float(unary[n][b, x[pos[n]]]) for n in tree.nodes)
        s += sum(float(pairwise[c][b, x[pos[c]], x[pos[p]]]) for c, p in zip(tree.nodes[1:], tree.parent[1:]))
        vals.append(s)
    return float(torch.logsumexp(torch.tensor(vals, dtype=torch.float64), 0))


def test_log_partition_matches_enumeration():
    gen = torch.Generator().manual_seed(0)
    tree = BODY.trees["single"]  # 6 nodes
    B, K = 2, 3
    unary = {n: torch.randn(B, K, generator=gen, dtype=torch.float64) for n in tree.nodes}
    unary[tree.nodes[3]][0, 1] = -math.inf  # a padded candidate
    pairwise = {c: torch.randn(B, K, K, generator=gen, dtype=torch.float64) * 2 for c in tree.nodes[1:]}
    pairwise[tree.nodes[2]][1, 0, :] = -math.inf  # a forbidden child candidate
    lz = log_partition(tree, unary, pairwise)
    for b in range(B):
        assert float(lz[b]) == pytest.approx(brute_log_z(tree, unary, pairwise, b), abs=1e-9)
    # every configuration's probability sums to one
    allx = torch.tensor(list(itertools.product(range(K), repeat=len(tree.nodes))))  # (K^6, 6)
    ll = tree_log_likelihood(tree, unary, pairwise, allx[None].expand(B, -1, -1))
    assert torch.allclose(ll, torch.zeros(B, dtype=torch.float64), atol=1e-9)
    one = tree_log_likelihood(tree, unary, pairwise, allx[None, :1].expand(B, -1, -1))
    want = configuration_score(tree, unary, pairwise, allx[None, :1].expand(B, -1, -1))[:, 0] - lz
    assert torch.allclose(one, want)


def test_set_log_likelihood_matches_enumeration():
    gen = torch.Generator().manual_seed(7)
    tree = Tree((TORSO, UA, LA, UL), (-1, TORSO, UA, TORSO))
    B, K = 2, 3
    unary = {n: torch.randn(B, K, generator=gen, dtype=torch.float64) for n in tree.nodes}
    pairwise = {c: torch.randn(B, K, K, generator=gen, dtype=torch.float64) for c in tree.nodes[1:]}
    mask = {n: torch.rand(B, K, generator=gen) < 0.6 for n in tree.nodes}
    for n in tree.nodes:
        mask[n][:, 0] = True
    mask[LA][1] = False  # frame 1: an empty set
    allx = torch.tensor(list(itertools.product(range(K), repeat=len(tree.nodes))))
    ll = tree_log_likelihood(tree, unary, pairwise, allx[None].expand(B, -1, -1).clone())  # all configurations: 0
    assert torch.allclose(ll, torch.zeros(B, dtype=torch.float64), atol=1e-9)
    got = set_log_likelihood(tree, unary, pairwise, mask)
    pos = {n: i for i, n in enumerate(tree.nodes)}
    sc = configuration_score(tree, unary, pairwise, allx[None].expand(B, -1, -1))  # (B, K^4)
    inside = torch.stack([torch.stack([mask[n][b, allx[:, pos[n]]] for n in tree.nodes]).all(0) for b in range(B)])
    want = torch.logsumexp(sc.masked_fill(~inside, -math.inf), 1) - torch.logsumexp(sc, 1)
    assert torch.allclose(got[0], want[0]) and got[1] == -math.inf


def test_correct_candidates_is_pcp_with_direction():
    ends = torch.tensor([[[[0.0, 0.0], [0.0, 20.0]], [[30.0, 0.0], [30.0, 20.0]]]])  # (1, 2 sides, 2, 2)
    c = torch.tensor([[[0.0, 10.0], [0.0, 10.0], [4.0, 10.0], [30.0, 14.0], [15.0, 10.0]]])
    ang = torch.tensor([[math.pi / 2, -math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 2]])
    r = Rects(c, ang, torch.full((1, 5), 20.0), torch.full((1, 5), 5.0))
    ok, err = correct_candidates(r, ends, torch.tensor([[True, True]]))
    assert ok.tolist() == [[True, False, True, True, False]]  # reversed direction and midway fail
    assert (
        err[0, 0] == pytest.approx(0.0, abs=1e-6)
        and err[0, 2] == pytest.approx(0.2)
        and err[0, 3] == pytest.approx(0.2)
    )
    ok2, err2 = correct_candidates(r, ends, torch.tensor([[True, False]]))  # right side not visible
    assert ok2.tolist() == [[True, False, True, False, False]]
    assert correct_candidates(r, ends, torch.tensor([[False, False]]))[1].isinf().all()


def _tiny():
    gen = torch.Generator().manual_seed(1)
    tree = Tree((TORSO, UA, LA), (-1, TORSO, UA))
    B, K = 2, 4
    cand = {n: rand_rects(B, K, gen) for n in tree.nodes}
    unary = {n: torch.randn(B, K, generator=gen, dtype=torch.float64) for n in tree.nodes}
    x = torch.randint(0, K, (B, 2, 3), generator=gen)
    return tree, cand, unary, x


def test_nll_gradient_matches_finite_differences():
    tree, cand, unary, x = _tiny()
    feats = {c: edge_features(cand[c], cand[p], BODY.hinge[c]) for c, p in zip(tree.nodes[1:], tree.parent[1:])}

    def nll(am, ls, mu, lk):
        pw = {c: learned_edge(feats[c], am[i], ls[i], mu[i], lk[i]) for i, c in enumerate(tree.nodes[1:])}
        return -tree_log_likelihood(tree, unary, pw, x).sum()

    g = torch.Generator().manual_seed(2)
    inputs = (
        torch.randn(2, generator=g, dtype=torch.float64) * 0.1,
        torch.randn(2, 2, generator=g, dtype=torch.float64) * 0.3 - 1.0,
        torch.randn(2, generator=g, dtype=torch.float64) * 0.5,
        torch.randn(2, generator=g, dtype=torch.float64) * 0.3,
    )
    inputs = tuple(t.requires_grad_() for t in inputs)
    assert torch.autograd.gradcheck(nll, inputs, eps=1e-6, atol=1e-5)


def test_motion_gradient_matches_finite_differences():
    g = torch.Generator().manual_seed(3)
    prev, cur = rand_rects(3, 1, g), rand_rects(3, 5, g)
    logw = torch.zeros(3, 5, dtype=torch.float64)
    logw[0, 4] = -math.inf
    target = torch.tensor([0, 2, 4])

    def f(ls, lk):
        p = MotionParams("gaussian_von_mises", sigma_x=ls[0].exp(), sigma_y=ls[1].exp(), kappa=lk.exp())
        return motion_log_likelihood(prev, cur, logw, target, p, "torso").sum()

    ls = torch.tensor([math.log(15.0), math.log(25.0)], dtype=torch.float64, requires_grad=True)
    lk = torch.tensor(0.3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (ls, lk), eps=1e-6, atol=1e-6)
    # normalised over the valid candidates
    p = MotionParams("gaussian_von_mises", sigma_x=15.0, sigma_y=25.0, kappa=1.3)
    tot = torch.stack([motion_log_likelihood(prev, cur, logw, torch.full((3,), k), p, "torso") for k in range(5)], 1)
    assert torch.allclose(tot[1:].exp().sum(1), torch.ones(2, dtype=torch.float64))
    assert torch.allclose(tot[0, :4].exp().sum(), torch.tensor(1.0, dtype=torch.float64))


def test_learned_potential_is_mirror_symmetric_and_finite():
    """A person facing left is the mirror image of one facing right: the learned potential must not prefer
    either (x -> -x, angle -> pi - angle)."""
    g = torch.Generator().manual_seed(4)
    child, parent = rand_rects(2, 6, g), rand_rects(2, 5, g)
    mirror = lambda r: Rects(
        r.center * torch.tensor([-1.0, 1.0], dtype=r.center.dtype), math.pi - r.angle, r.length, r.width
    )
    m = LearnedKinematics(Tree((TORSO, UA), (-1, TORSO)), dtype=torch.float64)
    with torch.no_grad():
        m.along_mean.fill_(0.2)
        m.angle_mean.fill_(0.7)
        m.log_kappa.fill_(1.0)
    a = learned_pairwise(BODY, {TORSO: parent, UA: child}, m)[UA]
    b = learned_pairwise(BODY, {TORSO: mirror(parent), UA: mirror(child)}, m)[UA]
    assert a.shape == (2, 6, 5) and torch.isfinite(a).all()
    assert torch.allclose(a, b, atol=1e-9)
    # a child attached at its hinge with the mean angle beats one far away
    torso = Rects(
        torch.tensor([[[0.0, 15.0]]], dtype=torch.float64),
        torch.tensor([[math.pi / 2]], dtype=torch.float64),
        torch.tensor([[30.0]], dtype=torch.float64),
        torch.tensor([[15.0]], dtype=torch.float64),
    )
    hip = torch.tensor([0.0, 30.0], dtype=torch.float64)
    ang = torch.tensor([[math.pi / 2 + 0.7, math.pi / 2 + 0.7]], dtype=torch.float64)
    d = torch.stack([torch.cos(ang), torch.sin(ang)], -1)
    centres = hip + 0.2 * 20.0 * torch.tensor([0.0, 1.0], dtype=torch.float64) + 10.0 * d
    centres[0, 1] += torch.tensor([25.0, 0.0], dtype=torch.float64)
    leg = Rects(
        centres, ang, torch.full((1, 2), 20.0, dtype=torch.float64), torch.full((1, 2), 6.0, dtype=torch.float64)
    )
    m2 = LearnedKinematics(Tree((TORSO, UL), (-1, TORSO)), dtype=torch.float64)
    with torch.no_grad():
        m2.along_mean.fill_(0.2)
        m2.angle_mean.fill_(0.7)
    f = edge_features(leg, torso, BODY.hinge[UL])
    assert torch.allclose(f[0, 0, 0], torch.tensor([0.2, 0.0, 0.7], dtype=torch.float64), atol=1e-9)
    v = learned_pairwise(BODY, {TORSO: torso, UL: leg}, m2)[UL][0, :, 0]
    assert v[0] > v[1] + 5


def test_fit_recovers_kinematic_parameters():
    g = torch.Generator().manual_seed(5)
    tree = Tree((TORSO, UL), (-1, TORSO))
    B, Kp, Kc = 300, 3, 40
    parent = rand_rects(B, Kp, g, dtype=torch.float32, spread=5.0, length=30.0)
    parent = Rects(parent.center, math.pi / 2 + 0.3 * torch.randn(B, Kp, generator=g), parent.length, parent.width)
    hip = parent.ends()[:, :1, 1, :]  # (B, 1, 2) around the first parent's distal end
    ang = torch.rand(B, Kc, generator=g) * 2 * math.pi
    d = torch.stack([torch.cos(ang), torch.sin(ang)], -1)
    centre = hip + torch.randn(B, Kc, 2, generator=g) * 6.0 + 10.0 * d
    child = Rects(centre, ang, torch.full((B, Kc), 20.0), torch.full((B, Kc), 6.0))
    cand = {TORSO: parent, UL: child}
    true = LearnedKinematics(tree)
    with torch.no_grad():
        true.along_mean.fill_(0.1)
        true.log_sigma.copy_(torch.tensor([[math.log(0.15), math.log(0.1)]]))
        true.angle_mean.fill_(0.5)
        true.log_kappa.fill_(math.log(4.0))
        pw = learned_pairwise(BODY, cand, true)[UL]  # (B, Kc, Kp)
        joint = pw.reshape(B, -1)
        flat = torch.multinomial(joint.softmax(1), 1, generator=g).squeeze(1)
    xc, xp = flat // Kp, flat % Kp
    x = torch.stack([xp, xc], -1)[:, None, :]  # (B, 1, 2) in tree.nodes order
    unary = {TORSO: torch.zeros(B, Kp), UL: torch.zeros(B, Kc)}
    feats = edge_features(child, parent, BODY.hinge[UL])
    m = LearnedKinematics(tree)

    def loss():
        p = {UL: learned_edge(feats, *m.edge_params(UL))}
        return -tree_log_likelihood(tree, unary, p, x).mean()

    hist = fit(loss, list(m.parameters()), steps=100)
    assert hist[-1] < hist[0]
    assert float(m.along_mean[0].detach()) == pytest.approx(0.1, abs=0.03)
    assert float(m.log_sigma[0, 0].detach().exp()) == pytest.approx(0.15, rel=0.25)
    assert float(m.log_sigma[0, 1].detach().exp()) == pytest.approx(0.1, rel=0.25)
    assert abs(float(m.angle_mean[0].detach())) == pytest.approx(0.5, abs=0.1)
    assert float(m.log_kappa[0].detach().exp()) == pytest.approx(4.0, rel=0.3)


def test_fit_recovers_motion_parameters():
    g = torch.Generator().manual_seed(6)
    B, K = 400, 60
    prev = Rects(torch.zeros(B, 1, 2), torch.zeros(B, 1), torch.full((B, 1), 20.0), torch.full((B, 1), 6.0))
    cur = Rects(
        (torch.rand(B, K, 2, generator=g) - 0.5) * 80.0,
        (torch.rand(B, K, generator=g) - 0.5) * 2 * math.pi,
        torch.full((B, K), 20.0),
        torch.full((B, K), 6.0),
    )
    logw = torch.zeros(B, K)
    true = MotionParams("gaussian_von_mises", sigma_x=6.0, sigma_y=12.0, kappa=3.0, limb_scale=1.0)  # the leg's own
    from torchpose.model.motion import motion_log_potential

    with torch.no_grad():
        lp = motion_log_potential(prev, cur, true, "upper_leg")[..., 0]
        target = torch.multinomial(lp.softmax(1), 1, generator=g).squeeze(1)
    m = LearnedMotion()
    hist = fit(
        lambda: -motion_log_likelihood(prev, cur, logw, target, m.params("upper_leg"), "upper_leg").mean(),
        list(m.parameters()),
        steps=100,
    )
    assert hist[-1] < hist[0]
    i = 4  # upper_leg
    s = m.log_sigma[i].detach().exp()
    assert float(s[0]) == pytest.approx(6.0, rel=0.25)
    assert float(s[1]) == pytest.approx(12.0, rel=0.25)
    assert float(m.log_kappa[i].detach().exp()) == pytest.approx(3.0, rel=0.3)
    cfg = m.config(scale=2.0)
    assert cfg["per_part"]["upper_leg"]["sigma_x"] == pytest.approx(2 * float(s[0]), rel=1e-3)
    assert cfg["per_part"]["torso"]["sigma_x"] == pytest.approx(20.0, rel=1e-3)  # untouched: the initial 10 x 2
    # the exported config is the model that was fitted, limbs included (no limb_scale on the learned values)
    from torchpose.model.motion import motion_params

    for t in ("torso", "upper_leg", "lower_arm"):
        with torch.no_grad():
            fitted = motion_log_potential(prev, cur, m.params(t), t)
        exported = motion_log_potential(prev, cur, motion_params(m.config(scale=1.0)), t)
        torch.testing.assert_close(exported, fitted, rtol=1e-3, atol=1e-3)


def test_reference_rects_and_potential_at():
    ends = torch.zeros(1, 10, 2, 2)
    ends[0, :, 0] = torch.tensor([10.0, 20.0])
    ends[0, :, 1] = torch.tensor([10.0, 40.0])  # straight down, 20 px
    r = reference_rects(ends, BODY, head_angle=-math.pi / 2)
    assert torch.allclose(r.center[0, 0], torch.tensor([10.0, 30.0]))
    assert float(r.angle[0, 0]) == pytest.approx(math.pi / 2)
    assert float(r.angle[0, 1]) == pytest.approx(-math.pi / 2)
    assert float(r.length[0, 2]) == pytest.approx(float(BODY.length[2]))
    assert float(reference_rects(ends, BODY, length="stick").length[0, 2]) == pytest.approx(20.0)
    pot = torch.zeros(1, 6, 4, 50, 40)
    angles = torch.arange(4) * math.pi / 4
    pot[0, 2, 2, 30, 10] = 7.0  # upper arm, orientation pi/2
    pot[0, 1, 0, 30, 10] = 5.0  # head, orientation 0
    rr = Rects(
        torch.tensor([[[10.2, 29.8], [10.0, 30.0]]]),
        torch.tensor([[-math.pi / 2 + 0.1, 0.0]]),
        torch.ones(1, 2),
        torch.ones(1, 2),
    )
    assert potential_at(pot, 2, rr, angles).tolist() == [[7.0, 0.0]]  # -pi/2 is pi/2 modulo pi
    assert potential_at(pot, 1, rr, angles).tolist() == [[5.0, 5.0]]  # the head has one orientation
