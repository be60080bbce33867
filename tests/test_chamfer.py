"""torchpose.ops.templates and torchpose.ops.chamfer: rotated templates, orientation-selected distance transforms,
chamfer costs against loops of cv2.distanceTransform + cv2.filter2D, and recovery of a drawn rectangle."""

import math

import cv2
import numpy as np
import pytest
import torch
from scipy import ndimage

from torchpose.core.types import Rects
from torchpose.ops.chamfer import (
    ChamferMatcher,
    ChamferResult,
    chamfer_cost,
    distance_transform,
    orientation_distance_maps,
    orientation_masks,
    rects_from_index,
    select_bins,
)
from torchpose.ops.edges import Edges, oriented_edges
from torchpose.ops.templates import (
    canvas_size,
    orientations,
    rect_bank,
    rect_filled,
    rect_outline,
    rotate_bank,
)


# ----------------------------------------------------------------------------------------------- templates
def moments(t: torch.Tensor):
    """Centroid and covariance of a template's mass, image coordinates (x right, y down)."""
    k = t.shape[-1]
    yy, xx = torch.meshgrid(torch.arange(k, dtype=t.dtype), torch.arange(k, dtype=t.dtype), indexing="ij")
    m = t.sum()
    cx, cy = (t * xx).sum() / m, (t * yy).sum() / m
    sxx = (t * (xx - cx) ** 2).sum() / m
    syy = (t * (yy - cy) ** 2).sum() / m
    sxy = (t * (xx - cx) * (yy - cy)).sum() / m
    return float(cx), float(cy), float(sxx), float(syy), float(sxy)


def analytic_outline(length, width, angle, size, samples=8):
    """Long-side outline rendered directly at ``angle`` (y down): coordinates rotated into the template frame."""
    c = (size - 1) / 2
    o = (np.arange(samples) + 0.5) / samples - 0.5
    yy, xx = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    acc = np.zeros((size, size))
    ca, sa = math.cos(angle), math.sin(angle)
    for dy in o:
        for dx in o:
            x, y = xx + dx - c, yy + dy - c
            u, v = x * ca + y * sa, -x * sa + y * ca
            acc += (np.abs(np.abs(v) - width / 2) <= 0.5) & (np.abs(u) <= length / 2)
    return torch.from_numpy(acc / samples**2).float()


def test_orientations_and_canvas():
    assert torch.allclose(orientations(4), torch.tensor([0, math.pi / 4, math.pi / 2, 3 * math.pi / 4]))
    assert torch.allclose(orientations(4, half_turn=False), torch.tensor([0, math.pi / 2, math.pi, 3 * math.pi / 2]))
    assert canvas_size(36, 18) % 2 == 1 and canvas_size(36, 18) >= math.hypot(36, 18) + 2
    with pytest.raises(ValueError):
        orientations(0)


def test_rect_templates_mass_shape_and_axis():
    t = rect_outline(30, 10)
    assert t.shape[0] == t.shape[1] and t.shape[0] % 2 == 1
    assert float(t.sum()) == pytest.approx(2 * 30 * 1.0, rel=0.02)
    assert float(rect_outline(30, 10, short_sides=True).sum()) == pytest.approx(2 * 30 + 2 * 10, rel=0.05)
    f = rect_filled(30, 10, size=41)
    assert f.shape == (41, 41) and float(f.sum()) == pytest.approx(300.0, rel=1e-3)
    cx, cy, sxx, syy, _ = moments(t)
    assert cx == pytest.approx(t.shape[0] // 2, abs=1e-4) and cy == pytest.approx(t.shape[0] // 2, abs=1e-4)
    assert sxx == pytest.approx(30**2 / 12, rel=0.02) and syy == pytest.approx(25.0, rel=0.02)  # along +x
    # the long sides sit at +-width/2 from the centre row
    c = t.shape[0] // 2
    assert float(t[c - 5, c]) == pytest.approx(1.0) and float(t[c + 5, c]) == pytest.approx(1.0)
    assert float(t[c, c]) == 0.0
    with pytest.raises(ValueError):
        rect_outline(30, 10, size=40)  # even canvas
    with pytest.raises(ValueError):
        rect_filled(-1, 10)


def test_rotate_bank_sign_convention():
    base = rect_filled(31, 5, size=41)
    bank = rotate_bank(base[None], torch.tensor([0.0, math.pi / 2, math.pi / 4, -math.pi / 4]), supersample=4)
    assert bank.shape == (1, 4, 41, 41)
    _, _, sxx, syy, sxy = moments(bank[0, 0])
    assert sxx > 10 * syy
    _, _, sxx, syy, sxy = moments(bank[0, 1])  # pi/2: vertical
    assert syy > 10 * sxx
    cx, cy, sxx, syy, sxy = moments(bank[0, 2])  # pi/4: along (1, 1), the down-right diagonal (y down)
    assert sxy > 0.8 * math.sqrt(sxx * syy)
    assert cx == pytest.approx(20, abs=0.05) and cy == pytest.approx(20, abs=0.05)  # rotated about the centre
    _, _, sxx, syy, sxy = moments(bank[0, 3])  # -pi/4: up-right diagonal
    assert sxy < -0.8 * math.sqrt(sxx * syy)
    # pixel check: the distal end of the pi/4 rectangle is down-right of the centre
    assert float(bank[0, 2, 20 + 8, 20 + 8]) > 0.9 and float(bank[0, 2, 20 - 8, 20 + 8]) < 0.1


@pytest.mark.parametrize("deg", [15, 30, 45, 60, 105, 150])
def test_rotate_bank_matches_analytic_rendering(deg):
    size = canvas_size(30, 10, 1.5)
    rot = rotate_bank(rect_outline(30, 10, size=size), torch.tensor([math.radians(deg)]), supersample=4)[0]
    ref = analytic_outline(30, 10, math.radians(deg), size)
    assert float((rot - ref).abs().sum()) < 0.35 * float(ref.sum())  # blur of the resampling, right place
    wrong = analytic_outline(30, 10, -math.radians(deg), size)  # the opposite sign convention
    assert float((rot - wrong).abs().sum()) > 1.0 * float(ref.sum())


@pytest.mark.parametrize("length,width", [(36, 18), (20, 6), (30, 10)])
def test_rotate_bank_mass_preservation_with_supersampling(length, width):
    size = canvas_size(length, width, 1.5)
    t = rect_outline(length, width, size=size)
    angles = orientations(24, half_turn=False)
    m0 = float(t.sum())
    ss = rotate_bank(t, angles, supersample=4)
    plain = rotate_bank(t, angles, supersample=1)
    assert float((ss.sum(dim=(-1, -2)) / m0 - 1).abs().max()) < 0.05
    nearest = rotate_bank(t, angles, supersample=1, mode="nearest").sum(dim=(-1, -2)) / m0
    assert float((nearest - 1).abs().max()) > 0.2  # nearest-neighbour rotation drops ~30% of a 1-px line at 45 deg
    ref = torch.stack([analytic_outline(length, width, float(a), size) for a in angles[:12]])
    err_ss = (ss[:12] - ref).abs().sum(dim=(-1, -2)) / ref.sum(dim=(-1, -2))
    err_plain = (plain[:12] - ref).abs().sum(dim=(-1, -2)) / ref.sum(dim=(-1, -2))
    assert float(err_ss.max()) < 0.1 and float(err_ss.mean()) < float(err_plain.mean())
    assert torch.allclose(rotate_bank(t, torch.zeros(1), supersample=4)[0], t, atol=1e-5)  # angle 0 is exact


def test_rotate_bank_and_rect_bank_inputs():
    with pytest.raises(ValueError):
        rotate_bank(torch.zeros(2, 10, 10), torch.zeros(3))  # even canvas
    with pytest.raises(ValueError):
        rotate_bank(torch.zeros(2, 9, 11), torch.zeros(3))
    bank = rect_bank([30, 20], [10, 6], orientations(6))
    assert bank.shape[:2] == (2, 6) and bank.shape[-1] == canvas_size(30, 10, 1.5)
    filled = rect_bank([30], [10], orientations(3), kind="filled")
    assert float(filled[0, 1].sum()) == pytest.approx(300, rel=0.02)
    with pytest.raises(ValueError):
        rect_bank([30], [10, 5], orientations(3))


# ------------------------------------------------------------------------------------ orientation selection
def test_select_bins():
    assert select_bins(torch.tensor([0.0])).nonzero()[:, 1].tolist() == [5, 6, 7, 17, 18, 19]
    assert sorted(select_bins(torch.tensor([math.pi / 2])).nonzero()[:, 1].tolist()) == [0, 1, 11, 12, 13, 23]
    assert select_bins(torch.tensor([math.pi / 6]), tolerance_bins=0).nonzero()[:, 1].tolist() == [8, 20]
    s = select_bins(orientations(12), 24, 1)
    assert s.shape == (12, 24) and (s.sum(1) == 6).all() and (s.sum(0) == 3).all()
    with pytest.raises(ValueError):
        select_bins(torch.zeros(1), 24, 6)
    with pytest.raises(ValueError):
        select_bins(torch.zeros(1), 25, 1)


def random_edges(T=2, H=40, W=50, density=0.05, seed=0) -> Edges:
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(T, H, W, generator=g) < density
    ori = (torch.rand(T, H, W, generator=g) * 2 - 1) * math.pi
    bins = torch.where(mask, torch.round(ori / (math.pi / 12)).long() % 24, torch.full((T, H, W), -1))
    return Edges(magnitude=mask.float(), orientation=ori, bins=bins, mask=mask)


def test_orientation_masks_match_isin_loop():
    e = random_edges()
    angles = orientations(12)
    kept = orientation_masks(e, angles, 1)
    sel = select_bins(angles, 24, 1)
    assert kept.shape == (2, 12, 40, 50)
    for t in range(2):
        for o in range(12):
            ref = np.isin(e.bins[t].numpy(), np.nonzero(sel[o].numpy())[0])
            assert np.array_equal(kept[t, o].numpy(), ref)


# ------------------------------------------------------------------------------------- distance transforms
def test_distance_maps_match_cv2_loop_and_scipy():
    e = random_edges(density=0.02, seed=1)
    angles = orientations(12)
    d = orientation_distance_maps(e, angles, max_distance=None, backend="cv2")
    assert d.shape == (2, 12, 40, 50) and d.dtype == torch.float32
    kept = orientation_masks(e, angles, 1)
    for t in range(2):
        for o in range(12):
            k = kept[t, o].numpy()
            if not k.any():
                continue
            ref = cv2.distanceTransform(np.where(k, 0, 1).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            np.testing.assert_allclose(d[t, o].numpy(), ref, atol=1e-4)
            np.testing.assert_allclose(d[t, o].numpy(), ndimage.distance_transform_edt(~k), atol=1e-4)


@pytest.mark.parametrize("max_distance", [5.0, 8.5, None])
def test_torch_edt_matches_cv2(max_distance):
    g = torch.Generator().manual_seed(2)
    feats = torch.rand(3, 4, 37, 45, generator=g) < 0.01
    feats[0, 0] = False  # an empty map
    feats[0, 1] = True  # all features
    a = distance_transform(feats, max_distance, backend="cv2")
    b = distance_transform(feats, max_distance, backend="torch")
    assert a.shape == b.shape == (3, 4, 37, 45)
    np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-4)
    cap = max_distance if max_distance is not None else math.hypot(37, 45)
    assert torch.allclose(b[0, 0], torch.full((37, 45), cap))
    assert (b[0, 1] == 0).all()
    exact = torch.from_numpy(np.stack([ndimage.distance_transform_edt(~f) for f in feats.reshape(-1, 37, 45).numpy()]))
    exact = exact.reshape(3, 4, 37, 45).float().clamp(max=cap)
    ok = feats.flatten(-2).any(-1)  # scipy is undefined on empty maps
    np.testing.assert_allclose(b[ok].numpy(), exact[ok].numpy(), atol=1e-4)


def test_cv2_edt_is_the_same_every_call_and_correctly_rounded():
    # cv2.distanceTransform's square root is one ulp off at some pixels depending on where its output buffer
    # lies (seen: 2 different results in 50 calls on one map, OpenCV 4.14 and 5.1), which moved stage 1's
    # chosen pose from run to run. The cv2 backend recomputes sqrt(round(d^2)).
    g = torch.Generator().manual_seed(3)
    feats = torch.rand(4, 72, 96, generator=g) < 0.02
    first = distance_transform(feats, None, backend="cv2")
    for _ in range(30):
        assert torch.equal(distance_transform(feats, None, backend="cv2"), first)
    exact = np.stack([ndimage.distance_transform_edt(~f) for f in feats.numpy()]).astype(np.float32)
    assert np.array_equal(first.numpy(), exact)  # float64 sqrt rounded to float32 = the IEEE float32 sqrt
    # truncated (the in-place path: every map rounded and capped in one pass), including a map without features
    # and distances whose square roots torch's vectorised float32 sqrt rounds the other way (sqrt(34))
    feats[3] = False
    capped = distance_transform(feats, 16.0, backend="cv2")
    exact[3] = 16.0
    assert np.array_equal(capped.numpy(), np.minimum(exact, np.float32(16.0)))
    assert bool((capped == np.float32(math.sqrt(34))).any())


def test_distance_transform_bad_inputs():
    with pytest.raises(TypeError):
        distance_transform(torch.zeros(3, 3))
    with pytest.raises(ValueError):
        distance_transform(torch.zeros(3, 3, dtype=torch.bool), backend="scipy")
    with pytest.raises(ValueError):
        distance_transform(torch.zeros(3, 3, dtype=torch.bool), max_distance=0)


# ---------------------------------------------------------------------------------------------- chamfer
def chamfer_reference(e: Edges, lengths, widths, num_orient=12, tol=1, R=16.0, short_sides=False):
    """Loop over frames, orientations and parts: select bins, cv2.distanceTransform, truncate, pad with R,
    cv2.filter2D with the same rotated templates, divide by the template mass."""
    angles = orientations(num_orient)
    m = ChamferMatcher(lengths, widths, e.shape[-2:], num_orient, tol, R, short_sides=short_sides)
    T, H, W = e.shape
    N = len(lengths)
    k = m.templates.shape[-1]
    p = k // 2
    out = np.zeros((T, N, num_orient, H, W))

    def dt(t, angle):
        sel = np.nonzero(select_bins(torch.tensor([angle]), 24, tol)[0].numpy())[0]
        kept = np.isin(e.bins[t].numpy(), sel)
        d = cv2.distanceTransform(np.where(kept, 0, 1).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        d = np.minimum(d, R).astype(np.float64)
        return cv2.copyMakeBorder(d, p, p, p, p, cv2.BORDER_CONSTANT, value=R)

    for t in range(T):
        for o in range(num_orient):
            a = float(angles[o])
            d_long = dt(t, a)
            d_short = dt(t, a + math.pi / 2) if short_sides else None
            for n in range(N):
                kl = m.templates[n, o].double().numpy()
                acc = cv2.filter2D(d_long, -1, kl, borderType=cv2.BORDER_CONSTANT)
                mass = kl.sum()
                if short_sides:
                    ks = m.short_templates[n, o].double().numpy()
                    acc = acc + cv2.filter2D(d_short, -1, ks, borderType=cv2.BORDER_CONSTANT)
                    mass += ks.sum()
                out[t, n, o] = acc[p:-p, p:-p] / mass
    return out


def textured_frames(T=2, H=60, W=72, seed=0):
    rng = np.random.default_rng(seed)
    fr = [cv2.GaussianBlur(rng.random((H, W, 3)).astype(np.float32), (0, 0), 1.2) for _ in range(T)]
    return torch.from_numpy(np.stack(fr)).permute(0, 3, 1, 2).contiguous()


@pytest.mark.parametrize("short_sides", [False, True])
def test_chamfer_cost_matches_loop_reference(short_sides):
    e = oriented_edges(textured_frames(), threshold=0.05)
    lengths, widths = [24.0, 15.0, 11.0], [10.0, 6.0, 4.5]
    ref = chamfer_reference(e, lengths, widths, short_sides=short_sides)
    full = chamfer_cost(e, lengths, widths, reduce=False, short_sides=short_sides)
    assert isinstance(full, ChamferResult) and full.cost.shape == (2, 3, 12, 60, 72) and full.index is None
    np.testing.assert_allclose(full.cost.numpy(), ref, atol=2e-4)
    best = chamfer_cost(e, lengths, widths, reduce=True, short_sides=short_sides)
    assert best.cost.shape == best.index.shape == (2, 3, 60, 72)
    np.testing.assert_allclose(best.cost.numpy(), ref.min(axis=2), atol=2e-4)
    picked = np.take_along_axis(ref, best.index.numpy()[:, :, None], axis=2)[:, :, 0]
    np.testing.assert_allclose(picked, ref.min(axis=2), atol=5e-4)  # argmin up to near-ties
    assert torch.allclose(best.angle, orientations(12)[best.index])
    assert 0 <= float(best.cost.min()) and float(best.cost.max()) <= 16.0 + 1e-4


def test_chamfer_backends_and_methods_agree():
    e = oriented_edges(textured_frames(T=1), threshold=0.05)
    a = chamfer_cost(e, [24.0, 11.0], [10.0, 4.5], backend="cv2", method="fft")
    b = chamfer_cost(e, [24.0, 11.0], [10.0, 4.5], backend="torch", method="direct")
    np.testing.assert_allclose(a.cost.numpy(), b.cost.numpy(), atol=2e-4)


def test_chamfer_frame_chunks_and_empty_edges():
    e = oriented_edges(textured_frames(T=3), threshold=0.05)
    m = ChamferMatcher([20.0], [8.0], (60, 72))
    one = m(e, frame_chunk=1)
    allf = m(e, frame_chunk=8)
    assert torch.allclose(one.cost, allf.cost) and torch.equal(one.index, allf.index)
    none = Edges(e.magnitude, e.orientation, torch.full_like(e.bins, -1), torch.zeros_like(e.mask))
    assert torch.allclose(m(none).cost, torch.full((3, 1, 60, 72), 16.0))  # no edges: everything at the cap
    with pytest.raises(ValueError):
        ChamferMatcher([20.0], [8.0], (61, 72))(e)
    with pytest.raises(TypeError):
        chamfer_cost(e.mask, [20.0], [8.0])
    with pytest.raises(ValueError):
        chamfer_cost(e, [20.0, 10.0], [8.0])


def draw_rectangle_frame(angle_deg, cx, cy, length=60.0, width=20.0, H=120, W=160, seed=0):
    """A filled rectangle (cv2.fillConvexPoly, anti-aliased) on a textured background."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random((H, W, 3)).astype(np.float32), (0, 0), 2.0) * 0.6 + 0.2
    r = Rects(
        torch.tensor([[cx, cy]]), torch.tensor([math.radians(angle_deg)]), torch.tensor([length]), torch.tensor([width])
    )
    pts = np.round(r.corners()[0].numpy() * 16).astype(np.int32)
    cv2.fillConvexPoly(img, pts, (0.9, 0.3, 0.2), lineType=cv2.LINE_AA, shift=4)
    return torch.from_numpy(img).permute(2, 0, 1)[None].contiguous()


def _best_match(frames, short_sides):
    e = oriented_edges(frames)
    res = chamfer_cost(e, [60.0], [20.0], short_sides=short_sides)
    W = frames.shape[-1]
    i = int(res.cost[0, 0].argmin())
    y, x = divmod(i, W)
    return x, y, int(res.index[0, 0, y, x]), res


def _bin_error(index, angle_deg, num_orient=12):
    step = 180 / num_orient
    d = (index * step - angle_deg) % 180
    return min(d, 180 - d) / step


CASES = [
    (30, 80, 60),
    (135, 90, 65),
    (0, 60, 50),
    (90, 75, 60),
    (37, 85, 62),
    (52, 75, 58),
    (100, 70, 55),
    (172, 80, 60),
]


@pytest.mark.parametrize("angle,cx,cy", CASES)
def test_drawn_rectangle_is_the_best_match(angle, cx, cy):
    """On and between the 15-degree orientation steps. With the short sides the best match is at the centre;
    the long sides alone fix the orientation and the position across the axis, but only loosely the position
    along it (the two lines can slide along themselves)."""
    frames = draw_rectangle_frame(angle, cx, cy)
    x, y, idx, res = _best_match(frames, short_sides=True)
    assert math.hypot(x - cx, y - cy) <= 2.0
    assert _bin_error(idx, angle) <= 1.0
    assert float(res.cost[0, 0, cy, cx]) < 0.5 * float(res.cost[0, 0].median())
    x, y, idx, _ = _best_match(frames, short_sides=False)
    u = (math.cos(math.radians(angle)), math.sin(math.radians(angle)))
    across = abs(-(x - cx) * u[1] + (y - cy) * u[0])
    along = abs((x - cx) * u[0] + (y - cy) * u[1])
    assert across <= 2.0 and along <= 12.0 and _bin_error(idx, angle) <= 1.0


def test_rects_from_index():
    angles = orientations(12)
    r = rects_from_index(torch.tensor([3, 10]), torch.tensor([5, 7]), torch.tensor([0, 6]), angles, 20.0, 8.0)
    assert r.shape == (2,)
    assert r.center.tolist() == [[3.0, 5.0], [10.0, 7.0]]
    assert r.angle.tolist() == pytest.approx([0.0, math.pi / 2])
    assert torch.allclose(r.ends()[1], torch.tensor([[10.0, -3.0], [10.0, 17.0]]), atol=1e-5)  # vertical, length 20


@pytest.mark.parametrize("short_sides", [False, True])
def test_active_pairs_and_orientation_stream_match_loop_reference(short_sides):
    """``active`` skips (template, orientation) pairs (+inf there) and the streaming
    :meth:`ChamferMatcher.orientation_costs` yields exactly the slow reference's active maps."""
    e = oriented_edges(textured_frames(), threshold=0.05)
    lengths, widths = [24.0, 15.0, 11.0], [10.0, 6.0, 4.5]
    ref = chamfer_reference(e, lengths, widths, short_sides=short_sides)  # (T, N, O, H, W)
    active = torch.zeros(3, 12, dtype=torch.bool)
    active[0, 4:8] = True
    active[1] = True
    active[2, ::3] = True
    active[:, 11] = False  # an orientation with no template at all
    m = ChamferMatcher(lengths, widths, (60, 72), short_sides=short_sides, active=active)
    full = m(e, reduce=False).cost.numpy()
    a = active.numpy()[None, :, :, None, None].repeat(2, 0).repeat(60, 3).repeat(72, 4)
    np.testing.assert_allclose(full[a], ref[a], atol=2e-4)
    assert np.isinf(full[~a]).all()
    seen = []
    for o, idx, cost in m.orientation_costs(e):
        seen.append(o)
        assert cost.shape == (2, len(idx), 60, 72)
        # a view of the padded FFT output (rows of Q > 72 entries), never copied into a (2, n, 60, 72) array
        assert cost.stride(-2) == m.banks[o][1].fft_shape[1] and not cost.is_contiguous()
        assert torch.equal(idx, active[:, o].nonzero().squeeze(1))
        np.testing.assert_allclose(cost.numpy(), ref[:, idx.numpy(), o], atol=2e-4)
    assert seen == [o for o in range(12) if active[:, o].any()]
    # without a mask the stream covers every pair
    m2 = ChamferMatcher(lengths, widths, (60, 72), short_sides=short_sides)
    n = 0
    for o, _idx, cost in m2.orientation_costs(e):
        np.testing.assert_allclose(cost.numpy(), ref[:, :, o], atol=2e-4)
        n += 1
    assert n == 12 and m2.active is None
    with pytest.raises(ValueError, match="active"):
        ChamferMatcher(lengths, widths, (60, 72), active=torch.ones(2, 12, dtype=torch.bool))


@pytest.mark.parametrize("short_sides", [False, True])
def test_strided_matcher_is_the_loop_reference_at_every_other_pixel(short_sides):
    """``stride=2``: every path (reduced, full, streamed, with and without active pairs) gives the slow reference's
    costs at (2 y, 2 x); the distance maps stay full size."""
    e = oriented_edges(textured_frames(H=61, W=72), threshold=0.05)
    lengths, widths = [24.0, 15.0], [10.0, 6.0]
    ref = chamfer_reference(e, lengths, widths, short_sides=short_sides)[..., ::2, ::2]  # (T, N, O, 31, 36)
    active = torch.ones(2, 12, dtype=torch.bool)
    active[0, :6] = False
    for act in (None, active):
        m = ChamferMatcher(lengths, widths, (61, 72), short_sides=short_sides, active=act, stride=2)
        assert m.out_size == (31, 36)
        full = m(e, reduce=False).cost.numpy()
        a = (
            np.ones(ref.shape, bool)
            if act is None
            else act.numpy()[None, :, :, None, None].repeat(2, 0).repeat(31, 3).repeat(36, 4)
        )
        assert full.shape == ref.shape
        np.testing.assert_allclose(full[a], ref[a], atol=2e-4)
        best = m(e, reduce=True).cost.numpy()
        np.testing.assert_allclose(best, np.where(a, ref, np.inf).min(axis=2), atol=2e-4)
        for o, idx, cost in m.orientation_costs(e):
            assert cost.shape == (2, len(idx), 31, 36)
            np.testing.assert_allclose(cost.numpy(), ref[:, idx.numpy(), o], atol=2e-4)
    with pytest.raises(ValueError, match="stride"):
        ChamferMatcher(lengths, widths, (61, 72), stride=0)
