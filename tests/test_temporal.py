"""Priors of the two-frame variants (Algorithms 1 and 2): left/right rules, against loops, and inside tree
inference against brute-force enumeration of the joint."""

import itertools
import math
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from scipy import stats

import torchpose.temporal.priors as temporal
from torchpose.core.body import PARTS, Tree
from torchpose.core.errors import ConfigError
from torchpose.core.types import Rects, Track
from torchpose.model.inference import root_log_posterior, sample_tree, upward_messages
from torchpose.model.motion import MotionParams
from torchpose.temporal.priors import VARIANTS, check_variant, mode_parent_prior, sample_marginal_prior

P = {n: i for i, n in enumerate(PARTS)}
# one parameter set for every part (limb_scale 1), as the loops below compute
GVM = MotionParams("gaussian_von_mises", sigma_x=8.0, sigma_y=12.0, kappa=2.0, limb_scale=1.0)
BV = MotionParams("bounded_velocity", v_max=15.0, epsilon=0.05, limb_scale=1.0)


def rects(center, angle=None):
    c = torch.as_tensor(center, dtype=torch.float64)
    a = torch.zeros(c.shape[:-1], dtype=torch.float64) if angle is None else torch.as_tensor(angle, dtype=torch.float64)
    return Rects(
        c, a, torch.full(c.shape[:-1], 20.0, dtype=torch.float64), torch.full(c.shape[:-1], 8.0, dtype=torch.float64)
    )


def rand_rects(B, K, seed, spread=15.0):
    g = torch.Generator().manual_seed(seed)
    c = 50.0 + spread * torch.randn(B, K, 2, generator=g, dtype=torch.float64)
    a = (torch.rand(B, K, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    return rects(c, a)


def formula(prev_c, prev_a, cur_c, cur_a, p: MotionParams):
    """log P(cur | prev) for one pair, from the formulas (scipy densities)."""
    dx, dy = cur_c[0] - prev_c[0], cur_c[1] - prev_c[1]
    if p.model == "bounded_velocity":
        return 0.0 if math.hypot(dx, dy) <= p.v_max else math.log(p.epsilon)
    if p.model == "none":
        return 0.0
    return (
        stats.norm.logpdf(dx, 0, p.sigma_x)
        + stats.norm.logpdf(dy, 0, p.sigma_y)
        + stats.vonmises.logpdf(cur_a, p.kappa, loc=prev_a)
    )


def pair(r_prev, b, j, r_cur, i, p):
    return formula(
        r_prev.center[b, j].tolist(),
        float(r_prev.angle[b, j]),
        r_cur.center[b, i].tolist(),
        float(r_cur.angle[b, i]),
        p,
    )


def make_track(rect_by_part: dict, present_by_part: dict, B: int) -> Track:
    """Track (B, 10) with the given parts' rects ``Rects (B,)`` and presence ``(B,)``, others absent (garbage rects)."""
    g = torch.Generator().manual_seed(123)
    centre = 1000.0 + 100 * torch.rand(B, 10, 2, generator=g, dtype=torch.float64)  # far away: would show if used
    angle = torch.rand(B, 10, generator=g, dtype=torch.float64)
    present = torch.zeros(B, 10, dtype=torch.bool)
    for n, r in rect_by_part.items():
        centre[:, n] = r.center
        angle[:, n] = r.angle
        present[:, n] = torch.as_tensor(present_by_part[n])
    z = torch.full((B, 10), 20.0, dtype=torch.float64)
    return Track(Rects(centre, angle, z, z * 0.4), torch.ones(B, 10, dtype=torch.float64), present, torch.arange(B))


# ------------------------------------------------------------------------------------ Algorithm 1: rules
def test_mode_parent_left_right_rules_explicit():
    """Rows: 0 no previous upper arm, 1 only upper_arm_1, 2 only upper_arm_2, 3 both."""
    B = 4
    arm1 = rects([[20.0, 20.0]] * B, [0.3] * B)
    arm2 = rects([[80.0, 80.0]] * B, [2.0] * B)
    pres1 = [False, True, False, True]
    pres2 = [False, False, True, True]
    track = make_track(
        {P["upper_arm_1"]: arm1, P["upper_arm_2"]: arm2}, {P["upper_arm_1"]: pres1, P["upper_arm_2"]: pres2}, B
    )
    # candidate 0 near arm 1, candidate 1 near arm 2, candidate 2 in between
    cand = rects([[[22.0, 18.0], [78.0, 83.0], [50.0, 50.0]]] * B, [[0.2, 2.1, 1.0]] * B)
    tree = Tree((P["torso"], P["upper_arm_1"]), (-1, P["torso"]))
    cand_all = {"torso": rects([[[50.0, 50.0]]] * B), "upper_arm_1": cand}
    out = mode_parent_prior(track, cand_all, GVM, tree)
    got = out[P["upper_arm_1"]]
    assert got.shape == (B, 3)
    to1 = torch.tensor(
        [formula([20.0, 20.0], 0.3, cand.center[0, i].tolist(), float(cand.angle[0, i]), GVM) for i in range(3)]
    )
    to2 = torch.tensor(
        [formula([80.0, 80.0], 2.0, cand.center[0, i].tolist(), float(cand.angle[0, i]), GVM) for i in range(3)]
    )
    torch.testing.assert_close(got[0], torch.zeros(3, dtype=torch.float64))  # rule 1: potential 1
    torch.testing.assert_close(got[1], to1)  # rule 2: the one present
    torch.testing.assert_close(got[2], to2)  # rule 2: the other arm's mode, although the node is upper_arm_1
    torch.testing.assert_close(got[3], torch.maximum(to1, to2))  # rule 3: the highest value
    # rule 3 really mixes: candidate 0 follows arm 1, candidate 1 follows arm 2
    assert got[3, 0].item() == pytest.approx(to1[0].item()) and got[3, 1].item() == pytest.approx(to2[1].item())
    assert to1[0] > to2[0] + 1 and to2[1] > to1[1] + 1
    # torso absent in the previous frame -> 0
    torch.testing.assert_close(out[P["torso"]], torch.zeros(B, 1, dtype=torch.float64))


def test_mode_parent_torso_head_and_legs_of_stylised_tree():
    B = 2
    tor = rects([[50.0, 40.0], [10.0, 10.0]], [1.5, 0.0])
    head = rects([[50.0, 10.0], [0.0, 0.0]], [-1.5, 0.0])
    leg1 = rects([[40.0, 90.0], [0.0, 0.0]], [1.6, 0.0])
    leg2 = rects([[60.0, 90.0], [0.0, 0.0]], [1.2, 0.0])
    track = make_track(
        {0: tor, 1: head, P["upper_leg_1"]: leg1, P["upper_leg_2"]: leg2},
        {0: [True, False], 1: [True, True], P["upper_leg_1"]: [True, False], P["upper_leg_2"]: [True, True]},
        B,
    )
    tree = Tree((0, 1, P["upper_leg_1"], P["upper_leg_2"]), (-1, 0, 0, 0))
    cand = {n: rand_rects(B, 3, seed=n) for n in tree.nodes}
    out = mode_parent_prior(track, cand, BV, tree)
    for n in tree.nodes:
        for b in range(B):
            for i in range(3):
                prevs = [n] if n in (0, 1) else [P["upper_leg_1"], P["upper_leg_2"]]
                vals = [pair(track.rects, b, m, cand[n], i, BV) for m in prevs if track.present[b, m]]
                want = max(vals) if vals else 0.0
                assert out[n][b, i].item() == pytest.approx(want), (PARTS[n], b, i)
    # both leg nodes see both previous legs in row 0, only leg 2 in row 1
    with pytest.raises(ValueError):
        mode_parent_prior(track[:1], cand, BV, tree)


# ------------------------------------------------------------------------------------ Algorithm 2: loops
def loop_marginal(prev_list, cand_r, p):
    """prev_list: [(rects (B,S), present (B,S), logw (B,S))] pooled; log sum_s w_s P(x|x_s), w normalised."""
    B, K = cand_r.shape
    out = torch.zeros(B, K, dtype=torch.float64)
    for b in range(B):
        terms = []
        for r, pres, lw in prev_list:
            for s in range(r.shape[1]):
                if pres[b, s] and math.isfinite(float(lw[b, s])):
                    terms.append((s, r, float(lw[b, s])))
        if not terms:
            continue
        W = sum(math.exp(w) for _, _, w in terms)
        for i in range(K):
            tot = sum(math.exp(w) / W * math.exp(pair(r, b, s, cand_r, i, p)) for s, r, w in terms)
            out[b, i] = math.log(tot)
    return out


@pytest.mark.parametrize("params", [GVM, BV, MotionParams("none")])
def test_sample_marginal_matches_loop(params):
    B, S, K = 3, 5, 4
    tree = Tree((0, 1, P["upper_arm_1"]), (-1, 0, 0))
    g = torch.Generator().manual_seed(5)
    prev_r = {n: rand_rects(B, S, seed=10 + n) for n in tree.nodes}
    prev_p = {n: torch.rand(B, S, generator=g) < 0.7 for n in tree.nodes}
    prev_p[1][1] = False  # a row without any previous head
    logw = torch.randn(B, S, generator=g, dtype=torch.float64) * 2
    logw[0, 2] = float("-inf")  # weight 0
    cand = {n: rand_rects(B, K, seed=20 + n) for n in tree.nodes}
    out = sample_marginal_prior(prev_r, prev_p, logw, cand, params, tree)
    for n in tree.nodes:
        want = loop_marginal([(prev_r[n], prev_p[n], logw)], cand[n], params)
        torch.testing.assert_close(out[n], want)
    assert (out[1][1] == 0).all()
    if params.model != "none":
        assert (out[0] != 0).any()
    # invariant to a per-row constant in the weights (they are normalised)
    out2 = sample_marginal_prior(
        prev_r, prev_p, logw + torch.tensor([[3.0], [-7.0], [100.0]], dtype=torch.float64), cand, params, tree
    )
    for n in tree.nodes:
        torch.testing.assert_close(out2[n], out[n])


def test_sample_marginal_pools_both_limbs_and_per_part_weights():
    B, S, K = 2, 4, 3
    ul1, ul2 = P["upper_leg_1"], P["upper_leg_2"]
    g = torch.Generator().manual_seed(6)
    prev_r = {ul1: rand_rects(B, S, seed=1), ul2: rand_rects(B, S, seed=2)}
    prev_p = {ul1: torch.rand(B, S, generator=g) < 0.8, ul2: torch.rand(B, S, generator=g) < 0.8}
    prev_p[ul1][1] = False  # row 1: only the other leg's samples
    lw = {
        ul1: torch.randn(B, S, generator=g, dtype=torch.float64),
        ul2: torch.randn(B, S, generator=g, dtype=torch.float64),
    }
    tree = Tree((0, ul1, ul2), (-1, 0, 0))
    cand = {n: rand_rects(B, K, seed=30 + n) for n in tree.nodes}
    out = sample_marginal_prior(prev_r, prev_p, lw, cand, GVM, tree)
    pooled = [(prev_r[ul1], prev_p[ul1], lw[ul1]), (prev_r[ul2], prev_p[ul2], lw[ul2])]
    for n in (ul1, ul2):
        torch.testing.assert_close(out[n], loop_marginal(pooled, cand[n], GVM))
    torch.testing.assert_close(out[0], torch.zeros(B, K, dtype=torch.float64))  # no previous torso samples
    # single-leg tree: only the node's own samples are there, nothing is pooled
    out1 = sample_marginal_prior({ul1: prev_r[ul1]}, {ul1: prev_p[ul1]}, lw, cand, GVM, Tree((0, ul1), (-1, 0)))
    torch.testing.assert_close(out1[ul1], loop_marginal(pooled[:1], cand[ul1], GVM))
    assert not torch.allclose(out1[ul1][0], out[ul1][0])
    torch.testing.assert_close(out1[ul1][1], torch.zeros(K, dtype=torch.float64))


def test_sample_marginal_repeats_equal_counts_and_chunking(monkeypatch):
    """Repeated samples == distinct ones with log-count weights; chunking over rows changes nothing."""
    B, K = 3, 5
    tree = Tree((0,), (-1,))
    distinct = rand_rects(B, 3, seed=3)
    counts = torch.tensor([3, 1, 2])
    rep = Rects.cat([distinct[:, [0]]] * 3 + [distinct[:, [1]]] + [distinct[:, [2]]] * 2, 1)
    cand = {0: rand_rects(B, K, seed=4)}
    lw_d = torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64).expand(B, 3)
    lw_r = torch.tensor([0.5] * 3 + [-1.0] + [2.0] * 2, dtype=torch.float64).expand(B, 6)
    a = sample_marginal_prior({0: rep}, {0: torch.ones(B, 6, dtype=torch.bool)}, lw_r, cand, GVM, tree)[0]
    b = sample_marginal_prior(
        {0: distinct}, {0: torch.ones(B, 3, dtype=torch.bool)}, lw_d + counts.log(), cand, GVM, tree
    )[0]
    torch.testing.assert_close(a, b)
    monkeypatch.setattr(temporal, "CHUNK_ELEMENTS", 7)  # one row per chunk
    c = sample_marginal_prior({0: rep}, {0: torch.ones(B, 6, dtype=torch.bool)}, lw_r, cand, GVM, tree)[0]
    torch.testing.assert_close(c, a)


def test_sample_marginal_gradient_wrt_kappa_and_weights():
    B, S, K = 2, 4, 3
    tree = Tree((0,), (-1,))
    k = torch.tensor(2.0, dtype=torch.float64, requires_grad=True)
    lw = torch.randn(B, S, dtype=torch.float64, requires_grad=True)
    pres = torch.ones(B, S, dtype=torch.bool)
    pres[1, 0] = False
    out = sample_marginal_prior(
        {0: rand_rects(B, S, seed=1)},
        {0: pres},
        lw,
        {0: rand_rects(B, K, seed=2)},
        MotionParams("gaussian_von_mises", kappa=k),
        tree,
    )[0]
    out.sum().backward()
    assert torch.isfinite(k.grad) and k.grad != 0 and torch.isfinite(lw.grad).all()
    assert lw.grad[1, 0] == 0  # an absent sample has no influence


def test_variants_and_their_configs():
    conf = Path(__file__).resolve().parents[1] / "conf" / "variant"
    names = {OmegaConf.load(p).name for p in conf.glob("*.yaml")}
    assert names == set(VARIANTS)
    assert check_variant("mode_parent") == "mode_parent"
    with pytest.raises(ConfigError):
        check_variant("three_frame")


# --------------------------------------------------------------- inside tree inference: brute force
TINY = Tree(nodes=(P["torso"], P["upper_arm_1"], P["lower_arm_1"]), parent=(-1, P["torso"], P["upper_arm_1"]))
SIZES = {P["torso"]: 3, P["upper_arm_1"]: 2, P["lower_arm_1"]: 3}


def tiny_model(B=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    unary = {n: torch.randn(B, SIZES[n], generator=g, dtype=torch.float64) for n in TINY.nodes}
    pairwise = {
        n: torch.randn(B, SIZES[n], SIZES[p], generator=g, dtype=torch.float64)
        for n, p in zip(TINY.nodes[1:], TINY.parent[1:])
    }
    cand = {n: rand_rects(B, SIZES[n], seed=40 + n, spread=12.0) for n in TINY.nodes}
    return unary, pairwise, cand


def tiny_prior(variant, params, cand, B=2):
    if variant == "mode_parent":
        parts = {n: rand_rects(B, 1, seed=60 + n, spread=12.0)[:, 0] for n in (0, 2, 3, 4, 5)}
        pres = {0: [True, True], 2: [True, False], 4: [True, True], 3: [False, False], 5: [True, False]}
        track = make_track(parts, pres, B)
        return mode_parent_prior(track, cand, params, TINY)
    S = 6
    g = torch.Generator().manual_seed(7)
    prev_r = {n: rand_rects(B, S, seed=80 + n, spread=12.0) for n in TINY.nodes}
    prev_p = {n: torch.rand(B, S, generator=g) < 0.75 for n in TINY.nodes}
    logw = torch.randn(B, S, generator=g, dtype=torch.float64)
    return sample_marginal_prior(prev_r, prev_p, logw, cand, params, TINY)


def brute_joint(unary, pairwise, prior, b):
    """{config tuple (in TINY.nodes order): probability} of prod unary * pairwise * prior."""
    w = {}
    for xs in itertools.product(*[range(SIZES[n]) for n in TINY.nodes]):
        x = dict(zip(TINY.nodes, xs))
        s = sum(float(unary[n][b, x[n]]) + float(prior[n][b, x[n]]) for n in TINY.nodes)
        s += sum(float(pairwise[n][b, x[n], x[p]]) for n, p in zip(TINY.nodes[1:], TINY.parent[1:]))
        w[xs] = math.exp(s)
    Z = sum(w.values())
    return {k: v / Z for k, v in w.items()}


def marginal(joint, pos, K):
    m = [0.0] * K
    for xs, p in joint.items():
        m[xs[pos]] += p
    return torch.tensor(m, dtype=torch.float64)


@pytest.mark.parametrize("variant", ["mode_parent", "sample_marginal"])
@pytest.mark.parametrize("params", [GVM, BV], ids=["gvm", "bv"])
def test_variant_on_tiny_tree_matches_brute_force(variant, params):
    B = 2
    unary, pairwise, cand = tiny_model(B)
    prior = tiny_prior(variant, params, cand, B)
    assert set(prior) == set(TINY.nodes) and all(prior[n].shape == (B, SIZES[n]) for n in TINY.nodes)
    msgs = upward_messages(TINY, unary, pairwise, extra_unary=prior)
    root = root_log_posterior(TINY, unary, msgs, extra_unary=prior)
    r, c, l = TINY.nodes
    # the child's marginal from the root posterior and the conditional the sampler uses
    cond = unary[c] + prior[c] + msgs[l]  # (B, Kc)
    cond = torch.log_softmax(cond[:, :, None] + pairwise[c], dim=1)  # (B, Kc, Kr): log P(x_c | x_r)
    child = (cond.exp() * root.logp.exp()[:, None, :]).sum(-1)
    samples = sample_tree(TINY, unary, pairwise, msgs, root, 20000, torch.Generator().manual_seed(0), extra_unary=prior)
    for b in range(B):
        joint = brute_joint(unary, pairwise, prior, b)
        torch.testing.assert_close(root.logp[b].exp(), marginal(joint, 0, SIZES[r]))
        torch.testing.assert_close(child[b], marginal(joint, 1, SIZES[c]))
        # sampling: empirical joint over the 18 configurations
        emp = {k: 0 for k in joint}
        for xs in samples[b].tolist():
            emp[tuple(xs)] += 1
        diff = max(abs(emp[k] / 20000 - joint[k]) for k in joint)
        assert diff < 0.015, diff  # ~4 standard errors of the largest cell
    # the prior matters: without it the brute-force root marginal is clearly different
    zero = {n: torch.zeros_like(prior[n]) for n in TINY.nodes}
    gap = max(
        (
            marginal(brute_joint(unary, pairwise, prior, b), k, SIZES[n])
            - marginal(brute_joint(unary, pairwise, zero, b), k, SIZES[n])
        )
        .abs()
        .max()
        .item()
        for b in range(B)
        for k, n in enumerate(TINY.nodes)
    )
    assert gap > 0.05, gap
