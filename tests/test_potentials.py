"""Kinematic potentials: a hand-built puppet scores high, broken ones -inf, and every batched potential
agrees with a plain Python loop over candidate pairs."""

import math

import pytest
import torch

from torchpose.core.body import PARTS, Body, Tree, part_type
from torchpose.core.types import Rects
from torchpose.model.inference import sample_posterior
from torchpose.model.potentials import (
    GeneralParams,
    StylisedParams,
    away_preference,
    distal_separation,
    general_pairwise,
    joint_potential,
    stylised_pairwise,
    stylised_sibling,
    torso_upright,
    wrist_shoulder_penalty,
)

NEG = float("-inf")
IDX = {n: i for i, n in enumerate(PARTS)}
BODY = Body.from_height(120.0)
DOWN = math.pi / 2


def part_rect(part, start, angle, body=BODY, dtype=torch.float64):
    """Rects () of ``part`` with its proximal end at ``start`` and direction ``angle``."""
    L, W = body.size(part)
    s = torch.tensor(start, dtype=dtype)
    d = torch.tensor([math.cos(angle), math.sin(angle)], dtype=dtype)
    return Rects.from_ends(torch.stack([s, s + L * d]), torch.tensor(W, dtype=dtype))


def puppet(
    body=BODY, neck=(100.0, 40.0), torso_angle=DOWN, ul1=0.35, ul2=-0.35, ll1=0.5, ll2=-0.15, ua=0.2, la=0.3, head=None
):
    """A lateral walking pose with exact joints: {part index: Rects ()}; leg/arm angles relative to straight down."""
    r = {}
    r[IDX["torso"]] = part_rect("torso", neck, torso_angle, body)
    t = r[IDX["torso"]]
    head_angle = torso_angle + math.pi if head is None else head
    for name, ang in (
        ("head", head_angle),
        ("upper_arm_1", DOWN + ua),
        ("upper_leg_1", DOWN + ul1),
        ("upper_leg_2", DOWN + ul2),
    ):
        r[IDX[name]] = part_rect(name, body.joint(t, IDX[name]).tolist(), ang, body)
    r[IDX["lower_arm_1"]] = part_rect(
        "lower_arm_1", body.joint(r[IDX["upper_arm_1"]], IDX["lower_arm_1"]).tolist(), DOWN + la, body
    )
    r[IDX["lower_leg_1"]] = part_rect(
        "lower_leg_1", body.joint(r[IDX["upper_leg_1"]], IDX["lower_leg_1"]).tolist(), DOWN + ll1, body
    )
    r[IDX["lower_leg_2"]] = part_rect(
        "lower_leg_2", body.joint(r[IDX["upper_leg_2"]], IDX["lower_leg_2"]).tolist(), DOWN + ll2, body
    )
    # the other arm (general tree with all parts)
    r[IDX["upper_arm_2"]] = part_rect("upper_arm_2", body.joint(t, IDX["upper_arm_2"]).tolist(), DOWN - 0.3, body)
    r[IDX["lower_arm_2"]] = part_rect(
        "lower_arm_2", body.joint(r[IDX["upper_arm_2"]], IDX["lower_arm_2"]).tolist(), DOWN - 0.4, body
    )
    return r


def stack(rs):
    """list of Rects () -> Rects (1, K)."""
    return Rects.stack(rs, 0)[None]


def moved(r, dx=0.0, dy=0.0, dangle=0.0):
    return Rects(r.center + torch.tensor([dx, dy], dtype=r.center.dtype), r.angle + dangle, r.length, r.width)


def flipped(r):
    """The same rectangle with proximal and distal ends swapped."""
    return Rects(r.center, r.angle + math.pi, r.length, r.width)


# ---------------------------------------------------------------------------------------------- loop references
def ends(r):
    cx, cy, a, L = float(r.center[0]), float(r.center[1]), float(r.angle), float(r.length)
    return (cx - 0.5 * L * math.cos(a), cy - 0.5 * L * math.sin(a)), (
        cx + 0.5 * L * math.cos(a),
        cy + 0.5 * L * math.sin(a),
    )


def hinge_pt(r, h):
    p0, p1 = ends(r)
    return p0[0] + h * (p1[0] - p0[0]), p0[1] + h * (p1[1] - p0[1])


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def ref_joint(c, p, h, tol, w):
    q = ends(c)[0]
    j = hinge_pt(p, h)
    d2 = (q[0] - j[0]) ** 2 + (q[1] - j[1]) ** 2
    r2 = (tol * float(c.length)) ** 2
    return d2 <= r2, -w * d2 / r2


def ref_stylised(cp, pp, c, p, prm: StylisedParams):
    ct, pt = part_type(PARTS[cp]), part_type(PARTS[pp])
    h = float(BODY.hinge[cp])
    ok, soft = ref_joint(c, p, h, prm.joint_tol, prm.joint_weight)
    ac, ap = float(c.angle), float(p.angle)
    if ct == "head":
        ok &= abs(wrap(ac - ap - math.pi)) <= prm.head_tol + 1e-9
    if ct == "lower_arm":
        ok &= abs(wrap(ac - ap)) <= prm.elbow_tol + 1e-9
    if ct == "upper_leg":
        s = wrap(ac - DOWN)
        ok &= abs(s) <= prm.upper_leg_max
        ok &= (s >= -prm.side_margin) if cp == IDX["upper_leg_1"] else (s <= prm.side_margin)
    if ct == "lower_leg":
        s, sp = wrap(ac - DOWN), wrap(ap - DOWN)
        ok &= abs(s) <= prm.lower_leg_max
        if sp > 0:
            ok &= s >= -prm.same_side_tol
        elif sp < 0:
            ok &= s <= prm.same_side_tol
    if pt == "torso":
        ok &= abs(wrap(ap - DOWN)) <= prm.torso_tol + 1e-9
    return soft if ok else NEG


def ref_general(cp, pp, c, p, prm: GeneralParams):
    ct, pt = part_type(PARTS[cp]), part_type(PARTS[pp])
    h = float(BODY.hinge[cp])
    ok, soft = ref_joint(c, p, h, prm.joint_tol, prm.joint_weight)
    ac, ap = float(c.angle), float(p.angle)
    if ct == "head":
        cosd = math.cos(ac - ap - math.pi)
        ok &= cosd >= math.cos(prm.head_tol)
        soft += prm.head_weight * (cosd - 1)
    if (ct in ("upper_arm", "upper_leg") and pt == "torso") or ct == "lower_leg":
        w = prm.away_weight if ct != "lower_leg" else prm.lower_leg_away_weight
        j = hinge_pt(p, h)
        vx, vy = float(p.center[0]) - j[0], float(p.center[1]) - j[1]
        n = math.hypot(vx, vy)
        dot = (math.cos(ac) * vx + math.sin(ac) * vy) / n if n > 1e-6 else 0.0
        soft += w * (1 - dot) / 2
    if ct == "lower_arm":
        wr, sh = ends(c)[1], ends(p)[0]
        d2 = (wr[0] - sh[0]) ** 2 + (wr[1] - sh[1]) ** 2
        r2 = (prm.wrist_radius * float(p.length)) ** 2
        soft -= prm.wrist_weight * max(0.0, 1 - d2 / r2)
    return soft if ok else NEG


def random_candidates(tree, B=2, K=6, seed=0, dtype=torch.float64):
    """Candidates that half the time sit near a joint of a random parent candidate (both branches of the
    hard constraints get exercised), angles in 15 degree steps plus noise."""
    g = torch.Generator().manual_seed(seed)
    cand = {}
    for n, p in zip(tree.nodes, tree.parent):
        L, W = BODY.size(n)
        ang = (torch.randint(0, 24, (B, K), generator=g) * (math.pi / 12) + 0.05 * torch.randn(B, K, generator=g)).to(
            dtype
        )
        if p < 0:
            ang = torch.where(
                torch.rand(B, K, generator=g) < 0.6, DOWN + 0.3 * torch.randn(B, K, generator=g, dtype=dtype), ang
            )
            start = 100 + 20 * torch.randn(B, K, 2, generator=g, dtype=dtype)
        else:
            pr = cand[p]
            pick = torch.randint(0, K, (B, K), generator=g)
            j = BODY.joint(
                Rects(
                    pr.center[torch.arange(B)[:, None], pick],
                    pr.angle[torch.arange(B)[:, None], pick],
                    pr.length[torch.arange(B)[:, None], pick],
                    pr.width[torch.arange(B)[:, None], pick],
                ),
                n,
            )
            jitter = torch.randn(B, K, 2, generator=g, dtype=dtype) * 0.15 * L
            start = j + jitter
            mid = -DOWN if part_type(PARTS[n]) == "head" else DOWN
            ang = torch.where(
                torch.rand(B, K, generator=g) < 0.6, mid + (torch.rand(B, K, generator=g, dtype=dtype) - 0.5) * 2.5, ang
            )
        d = torch.stack([torch.cos(ang), torch.sin(ang)], -1)
        e = torch.stack([start, start + L * d], -2)
        cand[n] = Rects.from_ends(e, torch.tensor(W, dtype=dtype))
    return cand


def all_parts_tree():
    return Tree.from_edges(
        [
            ("head", "torso"),
            ("upper_arm_1", "torso"),
            ("lower_arm_1", "upper_arm_1"),
            ("upper_arm_2", "torso"),
            ("lower_arm_2", "upper_arm_2"),
            ("upper_leg_1", "torso"),
            ("lower_leg_1", "upper_leg_1"),
            ("upper_leg_2", "torso"),
            ("lower_leg_2", "upper_leg_2"),
        ]
    )


# ---------------------------------------------------------------------------------------------- tests
def test_puppet_is_valid_and_broken_puppets_are_not():
    pup = puppet()
    tree = BODY.trees["stylised"]
    # per part: [correct, disconnected (proximal end moved by 0.6 of the length), flipped (upside down)]
    cand = {}
    for n in tree.nodes:
        L = float(BODY.length[n])
        cand[n] = stack([pup[n], moved(pup[n], dx=0.6 * L), flipped(pup[n])])
    pw = stylised_pairwise(BODY, cand)
    assert set(pw) == set(tree.nodes[1:])
    for c, p in zip(tree.nodes[1:], tree.parent[1:]):
        v = pw[c][0]
        assert v.shape == (3, 3)
        assert v[0, 0] == 0.0, PARTS[c]  # finite and the maximum (strict model: 0 / -inf)
        assert v[1, 0] == NEG, PARTS[c]  # disconnected child
        assert v[2, 0] == NEG, PARTS[c]  # upside-down child
        if p == IDX["torso"]:
            assert (v[:, 2] == NEG).all()  # upside-down torso rules out every child
    sib = stylised_sibling(BODY, cand)
    assert sib[(IDX["upper_leg_1"], IDX["upper_leg_2"])][0, 0, 0] == 0.0
    assert sib[(IDX["lower_leg_1"], IDX["lower_leg_2"])][0, 0, 0] == 0.0
    # the same pose through general constraints: finite, and higher than the disconnected ones
    single = BODY.trees["single"]
    gp = general_pairwise(BODY, cand)
    for c in single.nodes[1:]:
        assert torch.isfinite(gp[c][0, 0, 0]) and gp[c][0, 1, 0] == NEG and gp[c][0, 0, 0] > -1.0


def test_stylised_rejects_each_broken_constraint():
    pup = puppet()
    tree = BODY.trees["stylised"]
    # a) tilted torso (45 degrees)
    bad = puppet(torso_angle=DOWN + math.radians(45))
    cand = {n: stack([pup[n], bad[n]]) for n in tree.nodes}
    pw = stylised_pairwise(BODY, cand)
    for c in tree.children(IDX["torso"]):
        assert pw[c][0, 1, 1] == NEG and pw[c][0, 0, 0] == 0.0
    # b) bent elbow (90 degrees), c) leg 1 pointing to the image right, d) lower leg on the other side,
    # e) head sideways, f) legs pointing up
    cases = {
        "lower_arm_1": puppet(la=0.2 + math.pi / 2),
        "upper_leg_1": puppet(ul1=-0.35),
        "upper_leg_2": puppet(ul2=0.35),
        "lower_leg_1": puppet(ll1=-0.6),
        "head": puppet(head=0.0),
    }
    absolute = StylisedParams(side_margin=0.0)  # the thesis's step 5: each upper leg strictly on its side
    for name, bp in cases.items():
        n = IDX[name]
        cand = {m: stack([pup[m]]) for m in tree.nodes}
        cand[n] = stack([pup[n], bp[n]])
        v = stylised_pairwise(BODY, cand, absolute)[n][0]
        assert v[0, 0] == 0.0 and v[1, 0] == NEG, name
    up = puppet(ul1=math.pi)  # upper leg 1 pointing straight up (but connected)
    cand = {m: stack([pup[m]]) for m in tree.nodes}
    cand[IDX["upper_leg_1"]] = stack([pup[IDX["upper_leg_1"]], up[IDX["upper_leg_1"]]])
    assert stylised_pairwise(BODY, cand)[IDX["upper_leg_1"]][0, 1, 0] == NEG
    # g) both lower legs ending at the same place -> sibling -inf
    same = puppet(ll2=0.5, ul2=0.35)
    cand = {
        IDX["lower_leg_1"]: stack([pup[IDX["lower_leg_1"]]]),
        IDX["lower_leg_2"]: stack([same[IDX["lower_leg_2"]], pup[IDX["lower_leg_2"]]]),
        IDX["upper_leg_1"]: stack([pup[IDX["upper_leg_1"]]]),
        IDX["upper_leg_2"]: stack([same[IDX["upper_leg_2"]], pup[IDX["upper_leg_2"]]]),
    }
    sib = stylised_sibling(BODY, cand)
    assert sib[(IDX["lower_leg_1"], IDX["lower_leg_2"])][0, :, 0].tolist() == [NEG, 0.0]
    assert sib[(IDX["upper_leg_1"], IDX["upper_leg_2"])][0, :, 0].tolist() == [NEG, 0.0]


def test_unoriented_head():
    pup = puppet()
    head = pup[IDX["head"]]
    square = Rects(head.center, torch.zeros((), dtype=torch.float64), head.length, head.width)  # angle 0, thesis 5.1
    cand = {IDX["torso"]: stack([pup[IDX["torso"]]]), IDX["head"]: stack([square, moved(square, dy=15.0)])}
    tree = Tree.from_edges([("head", "torso")])
    v = stylised_pairwise(BODY, cand, StylisedParams(head_oriented=False), tree)[IDX["head"]][0, :, 0]
    assert v.tolist() == [0.0, NEG]
    assert stylised_pairwise(BODY, cand, StylisedParams(), tree)[IDX["head"]][0, 0, 0] == NEG  # oriented: sideways
    g = general_pairwise(BODY, cand, GeneralParams(head_oriented=False), tree)[IDX["head"]][0, :, 0]
    assert torch.isfinite(g[0]) and g[1] == NEG


def test_general_soft_preferences():
    pup = puppet()
    t = stack([pup[IDX["torso"]]])
    # upper leg continuing the torso beats one folded up along it (both connected)
    ul = pup[IDX["upper_leg_1"]]
    folded = part_rect("upper_leg_1", BODY.joint(pup[IDX["torso"]], IDX["upper_leg_1"]).tolist(), -DOWN + 0.2)
    v = away_preference(stack([ul, folded]), t, float(BODY.hinge[IDX["upper_leg_1"]]), 1.0)[0, :, 0]
    assert v[0] > 0.9 and v[1] < 0.1
    # upper arm pointing away (up/out) beats one hanging down along the torso
    sh = BODY.joint(pup[IDX["torso"]], IDX["upper_arm_1"]).tolist()
    hang, out = part_rect("upper_arm_1", sh, DOWN), part_rect("upper_arm_1", sh, 0.0)
    v = away_preference(stack([hang, out]), t, float(BODY.hinge[IDX["upper_arm_1"]]), 1.0)[0, :, 0]
    assert v[0] < 0.01 and v[1] == pytest.approx(0.5, abs=0.01)
    # wrist on the shoulder is penalised, a straight arm is not
    ua = pup[IDX["upper_arm_1"]]
    elbow = BODY.joint(ua, IDX["lower_arm_1"]).tolist()
    straight = part_rect("lower_arm_1", elbow, float(ua.angle))
    back = part_rect("lower_arm_1", elbow, float(ua.angle) + math.pi)
    v = wrist_shoulder_penalty(stack([straight, back]), stack([ua]), 0.5, 2.0)[0, :, 0]
    assert v[0] == 0.0 and v[1] < -1.0
    gp = general_pairwise(
        BODY,
        {IDX["lower_arm_1"]: stack([straight, back]), IDX["upper_arm_1"]: stack([ua])},
        tree=Tree.from_edges([("lower_arm_1", "upper_arm_1")]),
    )
    assert gp[IDX["lower_arm_1"]][0, 0, 0] > gp[IDX["lower_arm_1"]][0, 1, 0] > NEG


@pytest.mark.parametrize("kind", ["stylised", "general"])
def test_batched_against_loop(kind):
    tree = all_parts_tree()
    cand = random_candidates(tree, B=2, K=10, seed=1 if kind == "stylised" else 2)
    if kind == "stylised":
        prm = StylisedParams(joint_weight=0.7, side_margin=0.05)
        pw = stylised_pairwise(BODY, cand, prm, tree)
        ref = ref_stylised
    else:
        prm = GeneralParams()
        pw = general_pairwise(BODY, cand, prm, tree)
        ref = ref_general
    for c, p in zip(tree.nodes[1:], tree.parent[1:]):
        B, Kc = cand[c].shape
        Kp = cand[p].shape[1]
        want = torch.empty(B, Kc, Kp, dtype=torch.float64)
        for b in range(B):
            for i in range(Kc):
                for j in range(Kp):
                    want[b, i, j] = ref(c, p, cand[c][b, i], cand[p][b, j], prm)
        assert pw[c].shape == (B, Kc, Kp) and pw[c].dtype == torch.float64
        torch.testing.assert_close(pw[c], want, msg=lambda m, c=c: f"{PARTS[c]}: {m}")
        # both branches exercised on every edge
        assert torch.isfinite(want).any() and (want == NEG).any(), PARTS[c]


def test_sibling_against_loop():
    tree = all_parts_tree()
    cand = random_candidates(tree, B=2, K=7, seed=3)
    prm = StylisedParams(knee_sep=0.6, ankle_sep=0.8)
    sib = stylised_sibling(BODY, cand, prm)
    for (a, b), frac in (
        ((IDX["upper_leg_1"], IDX["upper_leg_2"]), 0.6),
        ((IDX["lower_leg_1"], IDX["lower_leg_2"]), 0.8),
    ):
        t = sib[(a, b)]
        assert t.shape == (2, 7, 7)
        for bb in range(2):
            for i in range(7):
                for j in range(7):
                    pa, pb = ends(cand[a][bb, j])[1], ends(cand[b][bb, i])[1]
                    ok = math.dist(pa, pb) >= frac * float(cand[b].length[bb, i])
                    assert t[bb, i, j] == (0.0 if ok else NEG)
        assert (t == 0).any() and (t == NEG).any()


def test_float32_and_device(device):
    tree = BODY.trees["stylised"]
    cand = {n: r.to(device, torch.float32) for n, r in random_candidates(tree, B=1, K=5, seed=4).items()}
    pw = stylised_pairwise(BODY, cand)
    gp = general_pairwise(BODY, cand, tree=tree)
    for c in tree.nodes[1:]:
        assert pw[c].dtype == torch.float32 and pw[c].device.type == torch.device(device).type
        assert not torch.isnan(pw[c]).any() and not torch.isnan(gp[c]).any()
    assert torso_upright(cand[0]).shape == (1, 5)


def test_gradients_flow_to_rects_and_weights():
    pup = puppet()
    tree = BODY.trees["single"]
    cand = {}
    for n in tree.nodes:
        r = stack([pup[n], moved(pup[n], dx=1.5, dy=-1.0, dangle=0.1)])
        cand[n] = Rects(r.center.clone().requires_grad_(True), r.angle.clone().requires_grad_(True), r.length, r.width)
    w = torch.tensor(1.3, dtype=torch.float64, requires_grad=True)
    pw = general_pairwise(BODY, cand, GeneralParams(away_weight=w, joint_weight=w))
    loss = sum(torch.where(torch.isfinite(v), v, torch.zeros_like(v)).sum() for v in pw.values())
    loss.backward()
    assert w.grad is not None and torch.isfinite(w.grad) and w.grad != 0
    for n in tree.nodes:
        assert torch.isfinite(cand[n].center.grad).all() and cand[n].center.grad.abs().sum() > 0


def test_gradcheck_soft_terms():
    g = torch.Generator().manual_seed(0)
    c_center = (
        torch.randn(1, 3, 2, generator=g, dtype=torch.float64) * 2 + torch.tensor([0.0, 30.0], dtype=torch.float64)
    ).requires_grad_(True)
    c_angle = (DOWN + 0.3 * torch.randn(1, 3, generator=g, dtype=torch.float64)).requires_grad_(True)
    p_center = (torch.randn(1, 2, 2, generator=g, dtype=torch.float64)).requires_grad_(True)
    p_angle = (DOWN + 0.3 * torch.randn(1, 2, generator=g, dtype=torch.float64)).requires_grad_(True)

    def f(cc, ca, pc, pa):
        child = Rects(cc, ca, torch.tensor(20.0, dtype=torch.float64), torch.tensor(6.0, dtype=torch.float64))
        parent = Rects(pc, pa, torch.tensor(30.0, dtype=torch.float64), torch.tensor(15.0, dtype=torch.float64))
        return torch.cat(
            [
                away_preference(child, parent, 1.0, 1.0).flatten(),
                wrist_shoulder_penalty(child, parent, 3.0, 2.0).flatten(),
                joint_potential(child, parent, 1.0, tol=100.0, weight=1.0).flatten(),
            ]
        )

    assert torch.autograd.gradcheck(f, (c_center, c_angle, p_center, p_angle), eps=1e-6, atol=1e-5)


def test_bad_input():
    pup = puppet()
    r = stack([pup[0]])
    with pytest.raises(ValueError):
        joint_potential(r[0], r, 0.0)  # (K,) is not (B, K)
    with pytest.raises(ValueError):
        joint_potential(Rects.cat([r, r], 0), r, 0.0)  # batch mismatch
    with pytest.raises(TypeError):
        joint_potential(torch.zeros(1, 2), r, 0.0)
    with pytest.raises(ValueError, match="no candidates"):
        stylised_pairwise(BODY, {0: r})
    with pytest.raises(ValueError):
        distal_separation(r, Rects.cat([r, r], 0), 0.5)


def test_puppet_is_recovered_by_inference():
    """End to end on the strict model: the puppet hidden among shuffled distractors is the only full pose."""
    pup = puppet()
    tree = BODY.trees["stylised"]
    g = torch.Generator().manual_seed(0)
    cand, truth = {}, {}
    for n in tree.nodes:
        L = float(BODY.length[n])
        distract = [
            moved(
                pup[n],
                dx=float(torch.randn(1, generator=g)) * 2 * L,
                dy=float(torch.randn(1, generator=g)) * 2 * L,
                dangle=float(torch.randint(1, 12, (1,), generator=g)) * math.pi / 6,
            )
            for _ in range(30)
        ]
        order = torch.randperm(31, generator=g)
        rs = [pup[n]] + distract
        cand[n] = stack([rs[i] for i in order])
        truth[n] = int((order == 0).nonzero())
    pw = stylised_pairwise(BODY, cand)
    sib = stylised_sibling(BODY, cand)
    unary = {n: torch.zeros(1, 31, dtype=torch.float64) for n in tree.nodes}
    samples, root, _ = sample_posterior(
        tree, unary, pw, 200, sibling_pairwise=sib, generator=torch.Generator().manual_seed(0)
    )
    assert root.logp[0, truth[0]] > math.log(0.5)
    hit = torch.tensor([truth[n] for n in tree.nodes])
    assert (samples[0] == hit).all(-1).float().mean() > 0.5


def test_float32_distances_at_image_scale():
    from torchpose.model.potentials import _pair_d2

    g = torch.Generator().manual_seed(0)
    a = torch.rand(2, 300, 2, generator=g, dtype=torch.float64) * torch.tensor([1280.0, 720.0], dtype=torch.float64)
    b = a[:, :200] + torch.randn(2, 200, 2, generator=g, dtype=torch.float64) * 3
    ref = ((a[:, :, None] - b[:, None]) ** 2).sum(-1)
    got = _pair_d2(a.float(), b.float())
    err = (got.double() - ref).abs()
    # absolute error ~0.1 px^2 even across a 1280 px image: a distance error of ~0.01 px at a 5 px tolerance
    assert err[ref < 2500].max() < 0.2 and (err / ref.clamp(min=100.0)).max() < 1e-3
    assert (got >= 0).all()
    # the exact puppet far from the origin still connects in float32
    pup = {n: r.to(dtype=torch.float32) for n, r in puppet(neck=(1100.0, 600.0)).items()}
    tree = BODY.trees["stylised"]
    pw = stylised_pairwise(BODY, {n: stack([pup[n]]) for n in tree.nodes})
    assert all(v.item() == 0.0 for v in pw.values())
