"""torchpose.stage2.filters: the colour part potentials of thesis 5.1 (eqs. 5.1.2-5.1.7), against cv2.filter2D loops."""

import math

import cv2
import numpy as np
import pytest
import torch

from torchpose.core.body import PART_TYPES, Body
from torchpose.core.types import Rects
from torchpose.ops.raster import flank_rects, rect_masks
from torchpose.ops.templates import orientations
from torchpose.stage2.filters import (
    HEAD_ANGLE,
    PartFilters,
    candidates_from_potentials,
    head_filters,
    limb_filters,
    part_filter_bank,
    part_potentials,
    type_sizes,
)

HEAD = PART_TYPES.index("head")
LIMBS = [n for n in range(6) if n != HEAD]


def _gauss_mass(spread_std: float) -> float:
    """Mean over [-1/2, 1/2] of exp(-u^2 / (2 s^2)) (s in units of the size): one axis of the limb Gaussian."""
    s = spread_std
    return math.sqrt(2 * math.pi) * s * math.erf(0.5 / (s * math.sqrt(2)))


@pytest.fixture(scope="module")
def body():
    return Body.from_height(60.0)


@pytest.fixture(scope="module")
def banks(body):
    return {fw: part_filter_bank(body, flank_weight=fw) for fw in ("thesis", "balanced")}


# ------------------------------------------------------------------------------------------------ filters


def test_limb_filters_known_sums_and_symmetry():
    L, W = 24.0, 8.0
    inner, outer = limb_filters(L, W)
    assert inner.shape == outer.shape and inner.shape[-1] % 2 == 1
    # thesis reading: variance 0.2 size^2 -> std sqrt(0.2) size
    m = _gauss_mass(math.sqrt(0.2)) ** 2
    assert float(inner.sum()) == pytest.approx(L * W * m, rel=2e-3)
    assert float(outer.sum()) == pytest.approx(2 * L * W, rel=1e-4)  # two flanks of the part's size
    c = (inner.shape[-1] - 1) // 2
    assert float(inner[c, c]) == pytest.approx(1.0, abs=0.01)  # peak A / (L W) = 1
    assert float(inner[c, c]) == float(inner.max())
    # long axis along +x: the Gaussian spreads further along x than along y
    assert float(inner[c, c + 8]) > float(inner[c + 3, c])
    # flanks: across the width (rows), not along the length; part pixels are not flank pixels
    assert float(outer[c, c]) == 0 and float(outer[c + 8, c]) == 1 and float(outer[c, c + 13]) == 0
    assert float(inner[outer == 1].abs().max()) == 0
    for f in (inner, outer):  # symmetric under both mirror axes
        torch.testing.assert_close(f, f.flip(-1))
        torch.testing.assert_close(f, f.flip(-2))
    # the std reading concentrates the Gaussian: std 0.2 size
    inner_std, _ = limb_filters(L, W, spread="std")
    assert float(inner_std.sum()) == pytest.approx(L * W * _gauss_mass(0.2) ** 2, rel=3e-3)
    with pytest.raises(ValueError):
        limb_filters(L, W, spread="sigma")
    with pytest.raises(ValueError):
        limb_filters(0.0, W)
    with pytest.raises(ValueError):
        limb_filters(L, W, size=40)


def test_head_filters_difference_of_gaussians():
    w = 10.0
    f1, f2 = head_filters(w)
    assert f1.shape == (41, 41)  # 4 w + 1
    c = 20
    assert float(f1[c, c]) == pytest.approx(0.5)  # A1 - A2
    assert float((f1 * f2).abs().max()) == 0 and float(f1.min()) >= 0 and float(f2.min()) >= 0
    yy, xx = torch.meshgrid(torch.arange(41.0) - c, torch.arange(41.0) - c, indexing="ij")
    r = (xx**2 + yy**2).sqrt()
    r0 = w * math.sqrt(math.log(2))  # zero crossing of exp(-r^2/(0.5 w^2)) - 0.5 exp(-r^2/w^2)
    assert bool((f1[r < r0 - 0.5] > 0).all()) and bool((f1[r > r0 + 0.5] == 0).all())
    assert bool((f2[(r > r0 + 0.5) & (r < 2 * w)] > 0).all())
    for f in (f1, f2):  # rotation invariant on the grid
        torch.testing.assert_close(f, f.T)
        torch.testing.assert_close(f, f.flip(-1))
    # A1 s1 = A2 s2: the DoG integrates to ~0 (up to the canvas truncation of the exterior ring)
    assert float(f2.sum()) == pytest.approx(float(f1.sum()), rel=0.06)
    g1, g2 = head_filters(w, spread="std")  # the other reading is not balanced: exterior ~2x the interior
    assert float(g2.sum()) > 1.8 * float(g1.sum())


def test_bank_shapes_symmetry_and_sums(body, banks):
    bank = banks["thesis"]
    O = 12
    k = bank.interior.shape[-1]
    assert bank.interior.shape == bank.exterior.shape == bank.combined.shape == (6, O, k, k)
    assert bank.constant.shape == (6, O)
    torch.testing.assert_close(bank.angles, orientations(12))
    assert math.degrees(float(bank.angles[1] - bank.angles[0])) == pytest.approx(15.0)
    lengths, widths = type_sizes(body)
    torch.testing.assert_close(lengths, body.length[[0, 1, 2, 3, 6, 7]])
    for n in LIMBS:
        base_i, base_e = limb_filters(float(lengths[n]), float(widths[n]), size=k)
        for f, base in ((bank.interior[n], base_i), (bank.exterior[n], base_e)):
            torch.testing.assert_close(f, f.flip(-1, -2), atol=1e-5, rtol=0)  # half-turn symmetric
            torch.testing.assert_close(f[0], base, atol=1e-5, rtol=0)  # angle 0 = unrotated
            torch.testing.assert_close(f.sum((-2, -1)), base.sum().expand(O), rtol=0.02, atol=0)  # mass kept
    f1, f2 = head_filters(float(widths[HEAD]))
    p = (k - f1.shape[-1]) // 2
    torch.testing.assert_close(bank.interior[HEAD, 0, p : k - p, p : k - p], f1)
    torch.testing.assert_close(bank.exterior[HEAD], bank.exterior[HEAD, :1].expand(O, k, k))
    # constant = interior total / k; combined = (interior - exterior) / k
    bank2 = part_filter_bank(body, flank_weight="thesis", k=2.5)
    torch.testing.assert_close(bank2.constant, bank.interior.sum((-2, -1)) / 2.5)
    torch.testing.assert_close(bank2.combined, (bank.interior - bank.exterior) / 2.5)


def test_orientation_sign_matches_rects(body, banks):
    """Angle a puts the long axis along (cos a, sin a), y down (types.Rects): pi/2 is vertical."""
    bank = banks["thesis"]
    k = bank.interior.shape[-1]
    c = (k - 1) / 2
    ys, xs = torch.meshgrid(torch.arange(k) - c, torch.arange(k) - c, indexing="ij")
    n = PART_TYPES.index("upper_leg")
    L, W = (float(v[n]) for v in type_sizes(body))
    for o, a in enumerate(bank.angles.tolist()):
        r = Rects(torch.tensor([c, c]), torch.tensor(a), torch.tensor(L), torch.tensor(W))
        g = bank.interior[n, o]
        assert float(g[rect_masks(r, k, k)].sum()) > 0.9 * float(g.sum())
        e = bank.exterior[n, o]
        assert float(e[rect_masks(flank_rects(r), k, k).any(0)].sum()) > 0.85 * float(e.sum())
    vert = bank.interior[n, 6]  # pi / 2
    assert float((vert * ys**2).sum()) > 3 * float((vert * xs**2).sum())
    diag = bank.interior[n, 3]  # pi / 4: down-right in image coordinates
    assert float((diag * xs * ys).sum()) > 0.2 * float((diag * ys**2).sum())


def test_flank_weight_options(body, banks):
    thesis, bal = banks["thesis"], banks["balanced"]
    torch.testing.assert_close(bal.exterior.sum((-2, -1)), bal.interior.sum((-2, -1)), rtol=1e-5, atol=0)
    torch.testing.assert_close(bal.interior, thesis.interior)
    # balanced is the thesis's exterior rescaled, per type and orientation
    ratio = bal.exterior.sum((-2, -1)) / thesis.exterior.sum((-2, -1))
    torch.testing.assert_close(bal.exterior, thesis.exterior * ratio[..., None, None])
    # as written the limb flanks weigh ~2.9x the interior
    r = thesis.exterior.sum((-2, -1)) / thesis.interior.sum((-2, -1))
    assert bool(((r[LIMBS] > 2.8) & (r[LIMBS] < 3.3)).all())  # 2 / 0.68 = 2.94, up to sampling
    torch.testing.assert_close(part_filter_bank(body, flank_weight=0.5).exterior, 0.5 * thesis.exterior)
    per = part_filter_bank(body, flank_weight=[1, 2, 1, 1, 1, 0]).exterior
    torch.testing.assert_close(per[1], 2 * thesis.exterior[1])
    assert float(per[5].abs().max()) == 0
    for bad in ("spec", -1.0, [1.0, 2.0], float("nan"), None):
        with pytest.raises(ValueError):
            part_filter_bank(body, flank_weight=bad)
    with pytest.raises(ValueError):
        part_filter_bank(body, k=0.0)
    with pytest.raises(TypeError):
        part_filter_bank("body")


# ------------------------------------------------------------------------------------------------ potentials


def _filter2d(img: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    kh, kw = kernel.shape
    return cv2.filter2D(img, -1, kernel, anchor=((kw - 1) // 2, (kh - 1) // 2), borderType=cv2.BORDER_CONSTANT)


def two_filter_reference(I: torch.Tensor, bank) -> np.ndarray:
    """The thesis's formula, literally: -[(1 - I) * H1 + I * H2] / k per type and orientation, a Python loop of
    cv2.filter2D on I zero-padded by the kernel radius (off-image pixels are background), cropped back."""
    x = I.double().numpy()
    T, P, H, W = x.shape
    h1, h2 = bank.interior.double().numpy(), bank.exterior.double().numpy()
    O, k = h1.shape[1], h1.shape[-1]
    r = (k - 1) // 2
    out = np.full((T, P, O, H, W), -np.inf)
    for t in range(T):
        for p in range(P):
            pad = np.pad(x[t, p], r)
            for o in range(O if p != HEAD else 1):
                cost = _filter2d(1.0 - pad, h1[p, o]) + _filter2d(pad, h2[p, o])
                out[t, p, o] = -cost[r : r + H, r : r + W] / bank.k
    return out


def combined_reference(I: torch.Tensor, bank) -> np.ndarray:
    """I * K - c with K = (H1 - H2) / k, c = sum(H1) / k: the one-filter form, cv2.filter2D, zero border."""
    x = I.double().numpy()
    T, P, H, W = x.shape
    K, c = bank.combined.double().numpy(), bank.constant.double().numpy()
    out = np.full((T, P, K.shape[1], H, W), -np.inf)
    for t in range(T):
        for p in range(P):
            for o in range(K.shape[1] if p != HEAD else 1):
                out[t, p, o] = _filter2d(x[t, p], K[p, o]) - c[p, o]
    return out


@pytest.mark.parametrize("flank_weight", ["thesis", "balanced"])
def test_combined_filter_equals_two_filters(body, flank_weight):
    bank = part_filter_bank(body, flank_weight=flank_weight, k=3.0, dtype=torch.float64)
    I = torch.rand(1, 6, 30, 38, generator=torch.Generator().manual_seed(0))
    two, one = two_filter_reference(I, bank), combined_reference(I, bank)
    fin = np.isfinite(two)
    assert np.array_equal(fin, np.isfinite(one)) and fin.sum() == 30 * 38 * (5 * 12 + 1)
    np.testing.assert_allclose(one[fin], two[fin], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("flank_weight", ["thesis", "balanced"])
def test_part_potentials_matches_loop(body, flank_weight):
    g = torch.Generator().manual_seed(1)
    I = torch.rand(2, 6, 41, 53, generator=g)
    pf = PartFilters(body, (41, 53), flank_weight=flank_weight, k=2.0)
    assert pf.conv.method == "fft"
    pot = part_potentials(I, pf)
    assert pot.shape == (2, 6, 12, 41, 53) and pot.dtype == torch.float32
    ref = two_filter_reference(I, pf.bank)
    assert bool(torch.isneginf(pot[:, HEAD, 1:]).all())
    fin = np.isfinite(ref)
    np.testing.assert_array_equal(torch.isfinite(pot).numpy(), fin)
    scale = np.abs(ref[fin]).max()
    np.testing.assert_allclose(pot.numpy()[fin], ref[fin], atol=2e-5 * scale, rtol=1e-5)
    assert float(pot[torch.isfinite(pot)].max()) <= 1e-3  # log Phi <= 0 for I in [0, 1]
    torch.testing.assert_close(pf(I), pot)


def test_direct_method_and_binarize(body):
    I = torch.rand(1, 6, 25, 31, generator=torch.Generator().manual_seed(2))
    fft = PartFilters(body, (25, 31), k=2.0)
    direct = PartFilters(body, (25, 31), k=2.0, method="direct")
    pot = fft(I)
    torch.testing.assert_close(direct(I), pot, atol=1e-3, rtol=1e-5)
    binar = PartFilters(body, (25, 31), k=2.0, binarize=0.5)  # the thesis's binary indicator
    torch.testing.assert_close(binar(I), fft((I > 0.5).float()))
    assert not torch.allclose(binar(I)[torch.isfinite(pot)], pot[torch.isfinite(pot)])


def test_part_potentials_bad_input(body):
    pf = PartFilters(body, (20, 24))
    with pytest.raises(ValueError):
        pf(torch.rand(1, 5, 20, 24))
    with pytest.raises(ValueError):
        pf(torch.rand(6, 20, 24))
    with pytest.raises(ValueError):
        pf(torch.rand(1, 6, 21, 24))  # not the bank's image size
    with pytest.raises(TypeError):
        pf(torch.ones(1, 6, 20, 24, dtype=torch.uint8))
    with pytest.raises(TypeError):
        part_potentials(torch.rand(1, 6, 20, 24), pf.bank)
    with pytest.raises(ValueError):
        PartFilters(body, (20, 24), binarize=1.5)
    assert pf(torch.rand(0, 6, 20, 24)).shape == (0, 6, 12, 20, 24)


@pytest.mark.parametrize("method", ["auto", "direct"])
def test_part_potentials_gradient_is_the_kernel(method):
    """log Phi is affine in I: d logPhi[t, i, o, y, x] / d I[t, i] is the combined kernel centred at (y, x).
    Both methods (the direct one subtracts the constant in place, inside FilterBank)."""
    body = Body.from_height(30.0)
    pf = PartFilters(body, (20, 24), k=2.0, dtype=torch.float64, method=method)
    I = torch.rand(1, 6, 20, 24, dtype=torch.float64, requires_grad=True)
    pot = pf(I)
    torch.testing.assert_close(pot.detach(), pf(I.detach()))
    pot[0, 0, 3, 10, 12].backward()
    K = pf.bank.combined[0, 3].double()
    c = (K.shape[-1] - 1) // 2
    ref = torch.zeros(20, 24, dtype=torch.float64)
    ref[max(0, 10 - c) : 10 + c + 1, max(0, 12 - c) : 12 + c + 1] = K[max(0, c - 10) : c + 10, max(0, c - 12) : c + 12]
    torch.testing.assert_close(I.grad[0, 0], ref)
    assert float(I.grad[0, 1:].abs().max()) == 0


# ------------------------------------------------------------------------------------------------ synthetic parts


def _draw(shape, rect: Rects, value: float = 1.0, img=None) -> np.ndarray:
    img = np.zeros(shape, np.float32) if img is None else img
    pts = np.round(rect.corners().numpy() * 16).astype(np.int32)  # 4 fractional bits
    cv2.fillConvexPoly(img, pts, value, lineType=cv2.LINE_8, shift=4)
    return img


def _angle_gap(a: float, b: float) -> float:
    d = abs(a - b) % math.pi
    return min(d, math.pi - d)


@pytest.mark.parametrize("flank_weight", ["thesis", "balanced"])
def test_bright_rectangle_peaks_at_its_pose(body, flank_weight):
    H, W = 96, 120
    pf = PartFilters(body, (H, W), flank_weight=flank_weight)
    lengths, widths = type_sizes(body)
    cases = {
        "torso": ((58.0, 47.0), 1.75),
        "upper_arm": ((61.0, 45.0), 0.64),
        "lower_leg": ((55.0, 50.0), 2.6),
        "upper_leg": ((63.0, 49.0), 0.0),
    }
    I = torch.zeros(len(cases), 6, H, W)
    for t, (name, (centre, angle)) in enumerate(cases.items()):
        n = PART_TYPES.index(name)
        r = Rects(torch.tensor(centre), torch.tensor(angle), lengths[n], widths[n])
        I[t, n] = torch.from_numpy(_draw((H, W), r))
    Lh = float(widths[HEAD])
    cv2.circle(img := np.zeros((H, W), np.float32), (70, 40), int(round(Lh / 2)), 1.0, -1)
    I[0, HEAD] = torch.from_numpy(img)
    pot = pf(I)
    for t, (name, (centre, angle)) in enumerate(cases.items()):
        n = PART_TYPES.index(name)
        o, y, x = np.unravel_index(int(pot[t, n].argmax()), pot[t, n].shape)
        assert math.hypot(x - centre[0], y - centre[1]) <= 2.0, (name, x, y)
        assert _angle_gap(float(pf.angles[o]), angle) <= math.radians(15.0) + 1e-6, (name, o)
    o, y, x = np.unravel_index(int(pot[0, HEAD].argmax()), pot[0, HEAD].shape)
    assert o == 0 and math.hypot(x - 70, y - 40) <= 2.0


def test_balanced_flanks_lift_a_limb_beside_its_twin():
    """Two same-coloured legs side by side (each fills one of the other's flanks) and a weak isolated blob:
    as written the blob beats the legs; balanced flanks rank the true leg first."""
    body = Body.from_height(50.0, sizes={"upper_leg": {"length": 23.0, "width": 9.0}})
    n = PART_TYPES.index("upper_leg")
    H, W = 96, 80
    I = torch.zeros(1, 6, H, W)
    I[0, n, 26:35, 29:52] = 1.0  # leg A, centre (x=40, y=30), horizontal (angle 0), 23 x 9
    I[0, n, 35:44, 29:52] = 1.0  # leg B touching A across its width
    I[0, n, 66:75, 29:52] = 0.3  # distractor: right shape, weak colour evidence, clean flanks
    ranks, gap, empty, pots = {}, {}, {}, {}
    for fw in ("thesis", "balanced"):
        pot = pots[fw] = PartFilters(body, (H, W), flank_weight=fw)(I)[0, n]
        a, d = float(pot[0, 30, 40]), float(pot[0, 70, 40])
        gap[fw], empty[fw] = a - d, a - float(pot[0, 10, 10])
        ranks[fw] = 1 + int((pot > a + 1e-3 * abs(a)).sum())  # among all 12 x 96 x 80 placements
    assert gap["thesis"] < 0 < gap["balanced"]
    # as written the leg even loses to empty background (interior all missing: sum(g) = 0.68 L W < L W)
    assert empty["thesis"] < 0 < empty["balanced"]
    # balanced: only tilted placements straddling the two-leg blob beat it
    assert ranks["balanced"] <= 100 and ranks["thesis"] > 50 * ranks["balanced"]
    # known values: as written leg A pays one full flank (207 px at weight 1)
    assert float(pots["thesis"][0, 30, 40]) == pytest.approx(-207.0, rel=1e-4)


def test_candidates_from_potentials(body):
    H, W = 80, 96
    pf = PartFilters(body, (H, W), flank_weight="balanced")
    lengths, widths = type_sizes(body)
    n = PART_TYPES.index("upper_leg")
    I = torch.zeros(1, 6, H, W)
    I[0, n] = torch.from_numpy(
        _draw((H, W), Rects(torch.tensor([50.0, 40.0]), torch.tensor(math.pi / 2), lengths[n], widths[n]))
    )
    cv2.circle(img := np.zeros((H, W), np.float32), (30, 30), int(round(float(widths[HEAD]) / 2)), 1.0, -1)
    I[0, HEAD] = torch.from_numpy(img)
    pot = pf(I)
    thr = torch.tensor([-5.0, -5.0, -5.0, -5.0, -10.0, -5.0])
    cands = candidates_from_potentials(pot, pf.angles, body, thr, 50, torch.Generator().manual_seed(0))
    assert set(cands) == set(PART_TYPES)
    leg = cands["upper_leg"]
    assert leg.valid.any() and bool((leg.logscore[leg.valid] >= -10.0).all())
    best = int(leg.logscore[0].argmax())
    assert float(leg.logscore[0, best]) == pytest.approx(float(pot[0, n].max()))
    assert math.dist(leg.rects.center[0, best].tolist(), [50.0, 40.0]) <= 1.5
    assert _angle_gap(float(leg.rects.angle[0, best]), math.pi / 2) < 1e-6
    assert float(leg.rects.length[0, best]) == pytest.approx(float(lengths[n]))
    K = leg.shape[1] // 2  # both directions of every limb rectangle
    torch.testing.assert_close(leg.logscore[:, K:], leg.logscore[:, :K])
    head = cands["head"]
    hv = head.valid[0]
    assert hv.any()
    assert bool((head.rects.angle[0, hv] == HEAD_ANGLE).all())  # one orientation, upright, no reversed copies
    centres = {tuple(c) for c in head.rects.center[0, hv].tolist()}
    assert len(centres) == int(hv.sum())
    best = int(head.logscore[0].argmax())
    assert head.rects.center[0, best].tolist() == [30.0, 30.0]
    # a potential whose head slab is replicated over orientations gives the same head candidates
    rep = pot.clone()
    rep[:, HEAD, 1:] = pot[:, HEAD, :1]
    again = candidates_from_potentials(rep, pf.angles, body, thr, 50, torch.Generator().manual_seed(0))["head"]
    torch.testing.assert_close(again.rects.center, head.rects.center)
    torch.testing.assert_close(again.logscore, head.logscore)
    with pytest.raises(ValueError):
        candidates_from_potentials(pot[:, :5], pf.angles, body, thr, 50)
    with pytest.raises(ValueError):
        candidates_from_potentials(pot, pf.angles[:6], body, thr, 50)
    with pytest.raises(ValueError):
        candidates_from_potentials(pot, pf.angles, body, thr[:3], 50)


@pytest.mark.parametrize("method", ["fft", "direct"])
def test_strided_potentials_are_the_full_ones_at_every_other_pixel(body, method):
    """``stride=2``: the potentials at (2 y, 2 x) of the full ones (exact, not a resampling), gradient included."""
    g = torch.Generator().manual_seed(3)
    I = torch.rand(2, 6, 41, 53, generator=g)
    full = PartFilters(body, (41, 53), flank_weight="balanced", k=2.0, method=method)(I)
    pf = PartFilters(body, (41, 53), flank_weight="balanced", k=2.0, method=method, stride=2)
    assert pf.stride == 2 and pf.out_size == (21, 27)
    pot = pf(I)
    ref = full[..., ::2, ::2]
    assert pot.shape == ref.shape == (2, 6, 12, 21, 27)
    np.testing.assert_array_equal(torch.isfinite(pot).numpy(), torch.isfinite(ref).numpy())
    fin = torch.isfinite(ref)
    torch.testing.assert_close(pot[fin], ref[fin], atol=1e-4, rtol=1e-5)
    if method == "fft":  # the differentiable path folds the same way
        Ig = I[:1].clone().requires_grad_(True)
        pg = pf(Ig)
        torch.testing.assert_close(pg.detach()[fin[:1]], pot[:1][fin[:1]], atol=1e-4, rtol=1e-5)
        pg[0, 0, 3, 10, 12].backward()
        If = I[:1].clone().requires_grad_(True)
        PartFilters(body, (41, 53), flank_weight="balanced", k=2.0)(If)[0, 0, 3, 20, 24].backward()
        torch.testing.assert_close(Ig.grad, If.grad, atol=1e-6, rtol=1e-5)


def test_strided_candidates_are_in_image_pixels(body):
    """Candidates of strided potentials: the local maxima on the coarse grid, centres scaled back by the stride."""
    H, W = 80, 96
    lengths, widths = type_sizes(body)
    n = PART_TYPES.index("upper_leg")
    I = torch.zeros(1, 6, H, W)
    I[0, n] = torch.from_numpy(
        _draw((H, W), Rects(torch.tensor([50.0, 40.0]), torch.tensor(math.pi / 2), lengths[n], widths[n]))
    )
    pf = PartFilters(body, (H, W), flank_weight="balanced", stride=2)
    pot = pf(I)
    thr = torch.full((6,), -5.0)
    coarse = candidates_from_potentials(pot, pf.angles, body, thr, 50, torch.Generator().manual_seed(0))
    fine = candidates_from_potentials(pot, pf.angles, body, thr, 50, torch.Generator().manual_seed(0), stride=2)
    for t in PART_TYPES:
        torch.testing.assert_close(fine[t].rects.center, coarse[t].rects.center * 2)
        torch.testing.assert_close(fine[t].logscore, coarse[t].logscore)
    leg = fine["upper_leg"]
    best = int(leg.logscore[0].argmax())
    assert leg.valid[0].any()
    assert math.dist(leg.rects.center[0, best].tolist(), [50.0, 40.0]) <= 2.0
