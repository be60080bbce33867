"""Tree belief propagation and sampling against brute-force enumeration of every joint configuration."""

import itertools
import math

import pytest
import torch

from torchpose.core.body import Body, Tree
from torchpose.model.inference import (
    RootPosterior,
    best_sample,
    logsumexp_safe,
    normalise_log,
    normalise_potentials,
    root_log_posterior,
    sample_posterior,
    sample_tree,
    upward_messages,
)

NEG = float("-inf")

# root 0; children 1 and 2; 2 -> 3; 1 -> 4  (part indices are arbitrary labels here)
TREE = Tree(nodes=(0, 1, 2, 3, 4), parent=(-1, 0, 0, 2, 1))
SIZES = {0: 3, 1: 4, 2: 3, 3: 2, 4: 4}
# the shape of the stylised tree's legs: root 0, two chains 6 -> 7 and 8 -> 9
LEGS = Tree(nodes=(0, 6, 7, 8, 9), parent=(-1, 0, 6, 0, 8))
LEG_SIZES = {0: 3, 6: 3, 7: 3, 8: 3, 9: 3}


def random_model(tree, sizes, B=2, dtype=torch.float64, device="cpu", seed=0, scale=1.0):
    g = torch.Generator().manual_seed(seed)
    unary = {n: (scale * torch.randn(B, sizes[n], generator=g, dtype=dtype)).to(device) for n in tree.nodes}
    pairwise = {
        n: (scale * torch.randn(B, sizes[n], sizes[p], generator=g, dtype=dtype)).to(device)
        for n, p in zip(tree.nodes[1:], tree.parent[1:])
    }
    return unary, pairwise


# ---------------------------------------------------------------------------------------------- brute force
def configs(tree, sizes, nodes=None):
    nodes = tree.nodes if nodes is None else nodes
    for xs in itertools.product(*[range(sizes[n]) for n in nodes]):
        yield dict(zip(nodes, xs))


def joint_log(tree, unary, pairwise, b, x, nodes=None):
    """Sum of unary and pairwise terms of the nodes in ``nodes`` (default all) for configuration ``x``."""
    nodes = set(tree.nodes if nodes is None else nodes)
    s = sum(float(unary[n][b, x[n]]) for n in nodes)
    for n, p in zip(tree.nodes[1:], tree.parent[1:]):
        if n in nodes:
            s += float(pairwise[n][b, x[n], x[p]])
    return s


def descendants(tree, n):
    out, frontier = [], [n]
    while frontier:
        m = frontier.pop()
        for c in tree.children(m):
            out.append(c)
            frontier.append(c)
    return out


def subtree_weight(tree, sizes, unary, pairwise, b, n, xn):
    """sum over the descendants of n of exp(unaries of n's subtree + pairwise terms below n), given x_n."""
    desc = descendants(tree, n)
    total = 0.0
    for x in configs(tree, sizes, desc) if desc else [{}]:
        x = {**x, n: xn}
        s = float(unary[n][b, xn]) + sum(
            float(unary[d][b, x[d]]) + float(pairwise[d][b, x[d], x[dict(zip(tree.nodes, tree.parent))[d]]])
            for d in desc
        )
        total += math.exp(s)
    return total


def brute_marginals(tree, sizes, unary, pairwise, b):
    """{node: [P(x_n = k)]} of the full tree posterior."""
    w = {n: [0.0] * sizes[n] for n in tree.nodes}
    Z = 0.0
    for x in configs(tree, sizes):
        e = math.exp(joint_log(tree, unary, pairwise, b, x))
        Z += e
        for n in tree.nodes:
            w[n][x[n]] += e
    return {n: [v / Z for v in w[n]] for n in tree.nodes}


def brute_mixture(tree, sizes, unary, pairwise, b, comps):
    """Mixture root of thesis 5.2.1 by enumeration: P(x_r, i, x_sub) ∝ u(x_r) G_i(x_r, x_sub) / Z'_i, with
    G_i the product of the pairwise and unary terms of the subtrees of the children in S_i and Z'_i its sum
    over (x_r, x_sub) -- each component normalised without the root's unary, as the thesis does.

    Returns (root posterior [Kr], P(i | x_r) [Kr][M], marginals {node: [P(x_n=k)] + [P(absent)]})."""
    r = tree.root
    Kr = sizes[r]
    comp_w = []  # per component: list over configs (x, weight without root unary)
    for s in comps:
        nodes = [r] + [d for c in sorted(s) for d in [c] + descendants(tree, c)]
        sub = [n for n in nodes if n != r]
        rows = []
        for x in configs(tree, sizes, nodes):
            g = joint_log(tree, unary, pairwise, b, x, sub) if sub else 0.0
            rows.append((x, math.exp(g)))
        Zi = sum(w for _, w in rows)
        comp_w.append([(x, w / Zi) for x, w in rows])
    post = [[0.0] * len(comps) for _ in range(Kr)]
    marg = {n: [0.0] * (sizes[n] + 1) for n in tree.nodes}
    Z = 0.0
    for i, rows in enumerate(comp_w):
        for x, w in rows:
            e = math.exp(float(unary[r][b, x[r]])) * w
            post[x[r]][i] += e
            Z += e
            for n in tree.nodes:
                marg[n][x[n] if n in x else sizes[n]] += e
    root = [sum(p) / Z for p in post]
    cond = [[v / sum(p) for v in p] for p in post]
    return root, cond, {n: [v / Z for v in m] for n, m in marg.items()}


def brute_sequential(tree, sizes, unary, pairwise, sibling, b):
    """Distribution of the sequential sampler with sibling factors (see sample_tree's docstring):
    P(x) = b(x_r) prod_i q_i(x_i | x_pi(i), x_a), q_i ∝ W_i(x_i) exp(psi_i + sigma) renormalised over x_i,
    W_i the brute-force subtree weight. Returns {node: [P(x_n = k)]} and the joint of the sibling pair."""
    par = dict(zip(tree.nodes, tree.parent))
    sib = {bb: (a, t) for (a, bb), t in sibling.items()}
    W = {n: [subtree_weight(tree, sizes, unary, pairwise, b, n, k) for k in range(sizes[n])] for n in tree.nodes}
    r = tree.root
    Zr = sum(W[r])
    marg = {n: [0.0] * sizes[n] for n in tree.nodes}
    pair = {key: torch.zeros(sizes[key[0]], sizes[key[1]], dtype=torch.float64) for key in sibling}
    for x in configs(tree, sizes):
        p = W[r][x[r]] / Zr
        for n in tree.nodes[1:]:

            def f(k, n=n, x=x):
                v = W[n][k] * math.exp(float(pairwise[n][b, k, x[par[n]]]))
                if n in sib:
                    a, t = sib[n]
                    v *= math.exp(float(t[b, k, x[a]]))
                return v

            p *= f(x[n]) / sum(f(k) for k in range(sizes[n]))
        for n in tree.nodes:
            marg[n][x[n]] += p
        for a, bb in sibling:
            pair[(a, bb)][x[a], x[bb]] += p
    return marg, pair


def empirical(samples, tree, sizes, b, absent=False):
    out = {}
    for i, n in enumerate(tree.nodes):
        x = samples[b, :, i].cpu()
        K = sizes[n]
        x = torch.where(x < 0, torch.full_like(x, K), x)
        c = torch.bincount(x, minlength=K + 1).double() / x.numel()
        out[n] = c if absent else c[:K]
    return out


# ---------------------------------------------------------------------------------------------- numerics
def test_logsumexp_safe_matches_torch_and_handles_all_inf(device):
    x = torch.randn(4, 7, dtype=torch.float64, device=device) * 30
    x[1, :3] = NEG
    x[2] = NEG
    got = logsumexp_safe(x, 1)
    torch.testing.assert_close(got, torch.logsumexp(x, 1))
    assert got[2] == NEG
    torch.testing.assert_close(logsumexp_safe(x, (0, 1)), torch.logsumexp(x.flatten(), 0))
    assert logsumexp_safe(x, 1, keepdim=True).shape == (4, 1)
    # no NaN in the gradient of an all -inf row
    xg = x.clone().requires_grad_(True)
    logsumexp_safe(xg, 1)[:2].sum().backward()
    assert torch.isfinite(xg.grad).all() and (xg.grad[2] == 0).all()
    torch.testing.assert_close(xg.grad[0], torch.softmax(x[0], 0))


def test_normalise_potentials_known_values(device):
    phi = torch.tensor([[0.0, 1.0, float("inf")]], device=device)
    p = normalise_potentials(phi, k=1.0).exp()
    torch.testing.assert_close(
        p, torch.tensor([[1 / (1 + math.e**-1), math.e**-1 / (1 + math.e**-1), 0.0]], device=device)
    )
    # scores: opposite sign; annealing flattens
    s = torch.tensor([[2.0, 0.0]], device=device)
    torch.testing.assert_close(normalise_potentials(s, 2.0, kind="score"), torch.log_softmax(s / 2, -1))
    torch.testing.assert_close(normalise_potentials(s, 2.0, kind="cost"), torch.log_softmax(-s / 2, -1))
    assert (
        normalise_potentials(s, 10.0, kind="score").exp().max() < normalise_potentials(s, 1.0, kind="score").exp().max()
    )
    # pairwise over all pairs; an all-forbidden frame stays -inf without NaN
    psi = torch.randn(3, 4, 5, device=device)
    psi[1] = float("inf")
    q = normalise_potentials(psi, 0.5, event_dims=2)
    torch.testing.assert_close(q[[0, 2]].exp().sum((1, 2)), torch.ones(2, device=device))
    assert (q[1] == NEG).all() and not torch.isnan(q).any()


def test_normalise_potentials_bad_input():
    with pytest.raises(ValueError):
        normalise_potentials(torch.zeros(2, 3), kind="energy")
    with pytest.raises(ValueError):
        normalise_potentials(torch.zeros(2, 3), k=0.0)
    with pytest.raises(ValueError):
        normalise_potentials(torch.zeros(2, 3), event_dims=3)


# ---------------------------------------------------------------------------------------------- messages
def test_messages_and_root_against_brute_force(device):
    unary, pairwise = random_model(TREE, SIZES, device=device)
    msgs = upward_messages(TREE, unary, pairwise)
    assert set(msgs) == {1, 2, 3, 4}
    for n, p in zip(TREE.nodes[1:], TREE.parent[1:]):
        assert msgs[n].shape == (2, SIZES[p])
        torch.testing.assert_close(msgs[n].exp().sum(-1), torch.ones(2, dtype=torch.float64, device=device))
    root = root_log_posterior(TREE, unary, msgs)
    assert isinstance(root, RootPosterior) and root.component_logp is None
    for b in range(2):
        ref = brute_marginals(TREE, SIZES, unary, pairwise, b)
        torch.testing.assert_close(root.logp[b].exp().cpu(), torch.tensor(ref[0], dtype=torch.float64))
        # each message is proportional to the brute-force sum over the child's subtree
        for n, p in zip(TREE.nodes[1:], TREE.parent[1:]):
            m = torch.tensor(
                [
                    sum(
                        subtree_weight(TREE, SIZES, unary, pairwise, b, n, k) * math.exp(float(pairwise[n][b, k, xp]))
                        for k in range(SIZES[n])
                    )
                    for xp in range(SIZES[p])
                ],
                dtype=torch.float64,
            )
            torch.testing.assert_close(msgs[n][b].exp().cpu(), m / m.sum())


def test_extra_unary_equals_adding_to_unary(device):
    unary, pairwise = random_model(TREE, SIZES, device=device)
    extra = {
        0: torch.randn(2, 3, dtype=torch.float64, device=device),
        3: torch.randn(2, 2, dtype=torch.float64, device=device),
    }
    summed = {n: unary[n] + extra[n] if n in extra else unary[n] for n in unary}
    m1 = upward_messages(TREE, unary, pairwise, extra_unary=extra)
    m2 = upward_messages(TREE, summed, pairwise)
    for n in m1:
        torch.testing.assert_close(m1[n], m2[n])
    torch.testing.assert_close(
        root_log_posterior(TREE, unary, m1, extra_unary=extra).logp, root_log_posterior(TREE, summed, m2).logp
    )
    r1 = root_log_posterior(TREE, unary, m1, extra_unary=extra)
    r2 = root_log_posterior(TREE, summed, m2)
    s1 = sample_tree(
        TREE, unary, pairwise, m1, r1, 300, torch.Generator(device=device).manual_seed(4), extra_unary=extra
    )
    s2 = sample_tree(TREE, summed, pairwise, m2, r2, 300, torch.Generator(device=device).manual_seed(4))
    torch.testing.assert_close(s1, s2)
    s3 = sample_tree(TREE, unary, pairwise, m1, r1, 300, torch.Generator(device=device).manual_seed(4))
    assert (s3 != s1).any()  # the extra term does reach the children's conditionals


def test_mixture_root_against_brute_force(device):
    unary, pairwise = random_model(TREE, SIZES, device=device, seed=3)
    comps = [{1}, {1, 2}]  # component 1 has no subtree of node 2 (the "arm")
    msgs = upward_messages(TREE, unary, pairwise)
    root = root_log_posterior(TREE, unary, msgs, mixture=comps)
    assert root.component_logp.shape == (2, 3, 2) and root.components == (frozenset({1}), frozenset({1, 2}))
    for b in range(2):
        ref_root, ref_cond, _ = brute_mixture(TREE, SIZES, unary, pairwise, b, comps)
        torch.testing.assert_close(root.logp[b].exp().cpu(), torch.tensor(ref_root, dtype=torch.float64))
        torch.testing.assert_close(root.component_logp[b].exp().cpu(), torch.tensor(ref_cond, dtype=torch.float64))
    # the mixture differs from the plain tree (the test can fail)
    plain = root_log_posterior(TREE, unary, msgs).logp
    assert (plain - root.logp).abs().max() > 1e-3


def test_mixture_bad_component():
    unary, pairwise = random_model(TREE, SIZES)
    msgs = upward_messages(TREE, unary, pairwise)
    with pytest.raises(ValueError, match="not children of the root"):
        root_log_posterior(TREE, unary, msgs, mixture=[{1}, {3}])
    with pytest.raises(ValueError):
        root_log_posterior(TREE, unary, msgs, mixture=[])


def test_bad_inputs():
    unary, pairwise = random_model(TREE, SIZES)
    with pytest.raises(ValueError, match="unary has no entry"):
        upward_messages(TREE, {n: u for n, u in unary.items() if n != 3}, pairwise)
    with pytest.raises(ValueError, match="pairwise"):
        upward_messages(TREE, unary, {**pairwise, 3: pairwise[3].transpose(1, 2)})
    with pytest.raises(ValueError, match="pairwise has no entry"):
        upward_messages(TREE, unary, {n: p for n, p in pairwise.items() if n != 4})
    with pytest.raises(ValueError, match="batch"):
        upward_messages(TREE, {**unary, 4: unary[4][:1]}, pairwise)
    with pytest.raises(ValueError, match="topological"):
        upward_messages(Tree((0, 3, 2), (-1, 2, 0)), {0: unary[0], 2: unary[2], 3: unary[3]}, {})
    with pytest.raises(ValueError, match="extra_unary"):
        upward_messages(TREE, unary, pairwise, extra_unary={9: unary[0]})
    msgs = upward_messages(TREE, unary, pairwise)
    root = root_log_posterior(TREE, unary, msgs)
    with pytest.raises(ValueError, match="num_samples"):
        sample_tree(TREE, unary, pairwise, msgs, root, 0)
    with pytest.raises(ValueError, match="sampled before"):
        sample_tree(TREE, unary, pairwise, msgs, root, 5, sibling_pairwise={(3, 1): torch.zeros(2, 4, 2)})
    with pytest.raises(ValueError, match="K_b, K_a"):
        sample_tree(TREE, unary, pairwise, msgs, root, 5, sibling_pairwise={(1, 3): torch.zeros(2, 4, 2)})


def test_gradcheck_messages_and_root():
    unary, pairwise = random_model(TREE, {0: 3, 1: 2, 2: 3, 3: 2, 4: 2}, B=1, seed=5)
    names = [("u", n) for n in unary] + [("p", n) for n in pairwise]
    inputs = tuple(([unary[n] for n in unary] + [pairwise[n] for n in pairwise]))
    inputs = tuple(t.clone().requires_grad_(True) for t in inputs)

    def f(*ts):
        u = {n: t for (k, n), t in zip(names, ts) if k == "u"}
        p = {n: t for (k, n), t in zip(names, ts) if k == "p"}
        m = upward_messages(TREE, u, p)
        r = root_log_posterior(TREE, u, m)
        mix = root_log_posterior(TREE, u, m, mixture=[{1}, {1, 2}])
        return torch.cat(
            [m[n].flatten() for n in sorted(m)] + [r.logp.flatten(), mix.logp.flatten(), mix.component_logp.flatten()]
        )

    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5)


def test_no_nan_gradient_with_impossible_candidates(device):
    unary, pairwise = random_model(TREE, SIZES, device=device)
    unary[3] = unary[3].clone()
    unary[3][0] = NEG  # frame 0: node 3 has no valid candidate -> nodes 2, 0 impossible in frame 0
    pairwise[4] = pairwise[4].clone()
    pairwise[4][1, :, 0] = NEG  # frame 1: root-side candidate 0 of node 1 has no compatible child
    leaves = {n: t.clone().requires_grad_(True) for n, t in unary.items()}
    pl = {n: t.clone().requires_grad_(True) for n, t in pairwise.items()}
    msgs = upward_messages(TREE, leaves, pl)
    root = root_log_posterior(TREE, leaves, msgs, mixture=[{1}, {1, 2}])
    assert (msgs[3][0] == NEG).all() and (msgs[2][0] == NEG).all()
    assert msgs[4][1, 0] == NEG and torch.isfinite(msgs[4][1, 1:]).all()
    assert not torch.isnan(root.logp).any() and not torch.isnan(root.component_logp).any()
    lp = root.logp
    torch.where(torch.isfinite(lp), lp, torch.zeros_like(lp)).sum().backward()
    for t in list(leaves.values()) + list(pl.values()):
        assert torch.isfinite(t.grad).all()
    # frame 0's mixture falls back to the no-"arm" component entirely
    assert torch.allclose(root.component_logp[0, :, 0].exp(), torch.ones(3, dtype=torch.float64, device=device))


# ---------------------------------------------------------------------------------------------- sampling
S = 20000


def test_samples_match_brute_force_marginals(device):
    unary, pairwise = random_model(TREE, SIZES, device=device, seed=1)
    g = torch.Generator(device=device).manual_seed(0)
    samples, root, msgs = sample_posterior(TREE, unary, pairwise, S, generator=g)
    assert samples.shape == (2, S, 5) and samples.dtype == torch.int64
    assert (samples >= 0).all()
    for b in range(2):
        ref = brute_marginals(TREE, SIZES, unary, pairwise, b)
        emp = empirical(samples, TREE, SIZES, b)
        for n in TREE.nodes:
            assert (emp[n] - torch.tensor(ref[n], dtype=torch.float64)).abs().max() < 0.02, (b, n)
    # reproducible with the same generator seed
    again = sample_tree(TREE, unary, pairwise, msgs, root, 50, torch.Generator(device=device).manual_seed(7))
    torch.testing.assert_close(
        again, sample_tree(TREE, unary, pairwise, msgs, root, 50, torch.Generator(device=device).manual_seed(7))
    )


def test_per_frame_generators_make_a_frame_independent_of_its_batch(device):
    """With one generator per frame, a frame sampled in a batch or alone (or in another order) gives the same
    samples (mixture root included); the draws still follow the posterior."""
    unary, pairwise = random_model(TREE, SIZES, device=device, seed=4)
    comps = [{1}, {1, 2}]

    def gens(*seeds):
        return [torch.Generator(device=device).manual_seed(s) for s in seeds]

    both, _, _ = sample_posterior(TREE, unary, pairwise, 300, mixture=comps, generator=gens(11, 12))
    for b, seed in ((0, 11), (1, 12)):
        one = {n: t[b : b + 1] for n, t in unary.items()}
        pw = {n: t[b : b + 1] for n, t in pairwise.items()}
        alone, _, _ = sample_posterior(TREE, one, pw, 300, mixture=comps, generator=gens(seed))
        assert torch.equal(alone[0], both[b])
    swapped, _, _ = sample_posterior(TREE, unary, pairwise, 300, mixture=comps, generator=gens(12, 11))
    assert not torch.equal(swapped, both)  # the frame's own generator decides
    samples, _, _ = sample_posterior(TREE, unary, pairwise, S, mixture=comps, generator=gens(1, 2))
    for b in range(2):
        _, _, ref = brute_mixture(TREE, SIZES, unary, pairwise, b, comps)
        emp = empirical(samples, TREE, SIZES, b, absent=True)
        for n in TREE.nodes:
            assert (emp[n] - torch.tensor(ref[n], dtype=torch.float64)).abs().max() < 0.02, (b, n)
    with pytest.raises(ValueError, match="per-frame generators"):
        sample_posterior(TREE, unary, pairwise, 10, generator=gens(1, 2, 3))


def test_samples_with_mixture_match_brute_force(device):
    unary, pairwise = random_model(TREE, SIZES, device=device, seed=4)
    comps = [{1}, {1, 2}]
    g = torch.Generator(device=device).manual_seed(1)
    samples, root, _ = sample_posterior(TREE, unary, pairwise, S, mixture=comps, generator=g)
    # nodes 2 and 3 (the "arm") are absent together, everything else always present
    assert ((samples[..., 2] < 0) == (samples[..., 3] < 0)).all()
    assert (samples[..., [0, 1, 4]] >= 0).all()
    for b in range(2):
        _, _, ref = brute_mixture(TREE, SIZES, unary, pairwise, b, comps)
        emp = empirical(samples, TREE, SIZES, b, absent=True)
        for n in TREE.nodes:
            assert (emp[n] - torch.tensor(ref[n], dtype=torch.float64)).abs().max() < 0.02, (b, n)
        assert 0.05 < float(emp[2][-1]) < 0.95  # both components are actually drawn


@pytest.mark.slow
def test_samples_with_sibling_coupling_match_sequential_distribution(device):
    unary, pairwise = random_model(LEGS, LEG_SIZES, device=device, seed=2)
    gs = torch.Generator().manual_seed(9)
    sibling = {
        (6, 8): (2.0 * torch.randn(2, 3, 3, generator=gs, dtype=torch.float64)).to(device),
        (7, 9): (2.0 * torch.randn(2, 3, 3, generator=gs, dtype=torch.float64)).to(device),
    }
    g = torch.Generator(device=device).manual_seed(2)
    samples, _, _ = sample_posterior(LEGS, unary, pairwise, S, sibling_pairwise=sibling, generator=g)
    plain = sample_posterior(LEGS, unary, pairwise, S, generator=torch.Generator(device=device).manual_seed(2))[0]
    for b in range(2):
        ref, pair = brute_sequential(LEGS, LEG_SIZES, unary, pairwise, sibling, b)
        emp = empirical(samples, LEGS, LEG_SIZES, b)
        for n in LEGS.nodes:
            assert (emp[n] - torch.tensor(ref[n], dtype=torch.float64)).abs().max() < 0.02, (b, n)
        for (a, bb), t in pair.items():
            xa, xb = samples[b, :, LEGS.nodes.index(a)].cpu(), samples[b, :, LEGS.nodes.index(bb)].cpu()
            e = torch.bincount(xa * 3 + xb, minlength=9).double().reshape(3, 3) / S
            assert (e - t).abs().max() < 0.02
        # the coupling changes the distribution (the test can fail): the sibling pair's joint moves
        xa, xb = plain[b, :, 1].cpu(), plain[b, :, 3].cpu()
        e_plain = torch.bincount(xa * 3 + xb, minlength=9).double().reshape(3, 3) / S
        assert (e_plain - pair[(6, 8)]).abs().max() > 0.03


def test_hard_sibling_can_remove_a_part(device):
    unary, pairwise = random_model(LEGS, LEG_SIZES, device=device, seed=2)
    sib = torch.zeros(2, 3, 3, dtype=torch.float64, device=device)
    sib[:, :, 0] = NEG  # nothing of node 8 is allowed next to candidate 0 of node 6
    sib[:, 1, 1:] = NEG  # candidate 1 of node 8 is never allowed next to candidates 1, 2 of node 6
    samples, _, _ = sample_posterior(
        LEGS,
        unary,
        pairwise,
        4000,
        sibling_pairwise={(6, 8): sib},
        generator=torch.Generator(device=device).manual_seed(0),
    )
    x6, x8, x9 = samples[..., 1], samples[..., 3], samples[..., 4]
    assert ((x6 == 0) == (x8 < 0)).all() and ((x8 < 0) == (x9 < 0)).all()
    assert (x6 == 0).any() and not ((x6 > 0) & (x8 == 1)).any()


def test_invalid_candidates_never_sampled(device):
    B, K = 3, 50
    tree = Body.from_height(100).trees["single"]
    g = torch.Generator().manual_seed(0)
    unary = {n: torch.randn(B, K, generator=g).to(device) for n in tree.nodes}
    pairwise = {n: torch.randn(B, K, K, generator=g).to(device) for n in tree.nodes[1:]}
    invalid = {n: (torch.rand(B, K, generator=g) < 0.5).to(device) for n in tree.nodes}
    for n in tree.nodes:
        unary[n] = unary[n].masked_fill(invalid[n], NEG)
    forbid = {n: (torch.rand(B, K, K, generator=g) < 0.7).to(device) for n in tree.nodes[1:]}
    for n in tree.nodes[1:]:
        pairwise[n] = pairwise[n].masked_fill(forbid[n], NEG)
    unary[tree.nodes[-1]][2] = NEG  # frame 2: the last leaf has no candidate -> nothing is possible
    samples, root, _ = sample_posterior(
        tree,
        unary,
        pairwise,
        3000,
        mixture=[{1, 6}, {1, 6, 2}],
        generator=torch.Generator(device=device).manual_seed(3),
    )
    parent = dict(zip(tree.nodes, tree.parent))
    for i, n in enumerate(tree.nodes):
        x = samples[:2, :, i]
        ok = x >= 0
        assert not torch.gather(invalid[n][:2], 1, x.clamp(min=0))[ok].any()
        if i:
            xp = samples[:2, :, tree.nodes.index(parent[n])]
            v = pairwise[n][:2][torch.arange(2, device=device)[:, None], x.clamp(min=0), xp.clamp(min=0)]
            assert torch.isfinite(v[ok]).all()
    assert (samples[2] == -1).all() and (root.logp[2] == NEG).all()


def test_sampling_ignores_autograd(device):
    unary, pairwise = random_model(TREE, SIZES, device=device)
    u = {n: t.clone().requires_grad_(True) for n, t in unary.items()}
    s, root, msgs = sample_posterior(TREE, u, pairwise, 10)
    assert not s.requires_grad and root.logp.requires_grad


def test_plain_tensor_root_accepted(device):
    unary, pairwise = random_model(TREE, SIZES, device=device)
    msgs = upward_messages(TREE, unary, pairwise)
    root = root_log_posterior(TREE, unary, msgs)
    a = sample_tree(TREE, unary, pairwise, msgs, root.logp, 20, torch.Generator(device=device).manual_seed(0))
    b = sample_tree(TREE, unary, pairwise, msgs, root, 20, torch.Generator(device=device).manual_seed(0))
    torch.testing.assert_close(a, b)


def test_best_sample_against_loop(device):
    B, Sn = 3, 40
    unary, _ = random_model(TREE, SIZES, B=B, device=device, seed=8)
    g = torch.Generator().manual_seed(1)
    samples = torch.stack([torch.randint(0, SIZES[n], (B, Sn), generator=g) for n in TREE.nodes], -1).to(device)
    samples[0, :, 2:4] = torch.where(torch.rand(Sn, 1, generator=g).to(device) < 0.5, -1, samples[0, :, 2:4])
    idx, score = best_sample(TREE, samples, unary)
    assert idx.shape == (B, 5) and score.shape == (B,)
    for b in range(B):
        scores = [
            sum(
                float(unary[n][b, samples[b, s, i]]) if samples[b, s, i] >= 0 else 0.0 for i, n in enumerate(TREE.nodes)
            )
            for s in range(Sn)
        ]
        s_best = max(range(Sn), key=lambda s: scores[s])
        assert idx[b].tolist() == samples[b, s_best].tolist()
        assert float(score[b]) == pytest.approx(scores[s_best])
    with pytest.raises(ValueError):
        best_sample(TREE, samples[..., :3], unary)


def test_normalise_log_all_inf_row():
    x = torch.tensor([[1.0, 2.0], [NEG, NEG]])
    y = normalise_log(x)
    torch.testing.assert_close(y[0].exp().sum(), torch.tensor(1.0))
    assert (y[1] == NEG).all()


@pytest.mark.parametrize(
    "num_rows,num_draws", [(4, 40000), (20000, 40000)]
)  # searchsorted on one sequence / on gathered rows
def test_draw_matches_softmax_on_both_paths(num_rows, num_draws):
    from torchpose.model.inference import _draw

    base = torch.tensor(
        [[0.0, NEG, 1.0, -0.5, NEG, 2.0], [NEG] * 6, [NEG, NEG, NEG, NEG, NEG, 0.0], [-90.0, 0.0, NEG, 0.0, 0.0, -0.2]]
    )
    logits = base.repeat(num_rows // 4, 1)
    g = torch.Generator().manual_seed(0)
    row = torch.randint(0, num_rows, (num_draws,), generator=g)
    x = _draw(logits, row, g)
    kind = row % 4
    assert (x[kind == 1] == -1).all() and (x[kind == 2] == 5).all()
    for k in (0, 3):
        xs = x[kind == k]
        emp = torch.bincount(xs, minlength=6).double() / xs.numel()
        ref = torch.softmax(base[k].double(), 0)
        ref[ref < 1e-30] = 0  # 90 nats below the max: treated as impossible
        assert (emp - ref).abs().max() < 0.015
        assert (emp[ref == 0] == 0).all()
    # one draw per row (row=None)
    y = _draw(base, None, g)
    assert y[1] == -1 and y[2] == 5 and y[0] in (0, 2, 3, 5)


def test_empty_candidate_sets(device):
    sizes = {**SIZES, 3: 0}  # node 3 has no candidates at all
    unary, pairwise = random_model(TREE, sizes, device=device)
    samples, root, msgs = sample_posterior(TREE, unary, pairwise, 50, mixture=[{1}, {1, 2}])
    assert (msgs[3] == NEG).all() and (msgs[2] == NEG).all()
    assert torch.isfinite(root.logp).all()  # the component without node 2 carries the root
    assert (samples[..., 2] == -1).all() and (samples[..., 3] == -1).all() and (samples[..., [0, 1, 4]] >= 0).all()
    sizes = {**SIZES, 0: 0}  # no root candidate: nothing at all
    unary, pairwise = random_model(TREE, sizes, device=device)
    samples, root, _ = sample_posterior(TREE, unary, pairwise, 5)
    assert root.logp.shape == (2, 0) and (samples == -1).all()
