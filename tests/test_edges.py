"""torchpose.ops.edges: elongated derivatives, anisotropy correction, NMS against a per-pixel loop, bins, threshold."""

import math

import cv2
import numpy as np
import pytest
import torch

from torchpose.ops.edges import (
    Edges,
    derivative_kernels,
    gradient_polar,
    image_gradients,
    nonmax_suppression,
    orientation_bins,
    oriented_edges,
)


def step_image(angle_deg: float, size: int = 81, contrast: float = 0.5, offset: float = 0.3, samples: int = 8):
    """Anti-aliased step edge through the centre whose normal (towards the bright side) is at ``angle_deg``."""
    c = (size - 1) / 2
    o = (np.arange(samples) + 0.5) / samples - 0.5
    yy, xx = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    acc = np.zeros((size, size))
    a = math.radians(angle_deg)
    for dy in o:
        for dx in o:
            acc += (xx + dx - c) * math.cos(a) + (yy + dy - c) * math.sin(a) > offset
    return torch.from_numpy(0.2 + contrast * acc / samples**2).float()[None, None]


def nms_reference(mag: np.ndarray, ori: np.ndarray, interpolate: bool) -> np.ndarray:
    """Per-pixel loop: compare with the (interpolated) neighbours ahead and behind along the gradient."""
    H, W = mag.shape

    def val(y, x):
        return mag[y, x] if 0 <= y < H and 0 <= x < W else 0.0

    keep = np.zeros((H, W), bool)
    for y in range(H):
        for x in range(W):
            m, c, s = mag[y, x], math.cos(ori[y, x]), math.sin(ori[y, x])
            if interpolate:
                sx = 1 if c >= 0 else -1
                sy = 1 if s >= 0 else -1
                if abs(c) >= abs(s):
                    w = abs(s) / max(abs(c), 1e-12)
                    ahead = (1 - w) * val(y, x + sx) + w * val(y + sy, x + sx)
                    behind = (1 - w) * val(y, x - sx) + w * val(y - sy, x - sx)
                else:
                    w = abs(c) / max(abs(s), 1e-12)
                    ahead = (1 - w) * val(y + sy, x) + w * val(y + sy, x + sx)
                    behind = (1 - w) * val(y - sy, x) + w * val(y - sy, x - sx)
            else:
                k = int(round(ori[y, x] / (math.pi / 4))) % 8
                ox, oy = int(round(math.cos(k * math.pi / 4))), int(round(math.sin(k * math.pi / 4)))
                ahead, behind = val(y + oy, x + ox), val(y - oy, x - ox)
            tol = 1e-5 * m  # ties within a relative 1e-5
            keep[y, x] = m > 0 and m >= ahead - tol and m > behind + tol
    return keep


def test_shapes_dtypes_and_grayscale():
    frames = torch.rand(2, 3, 20, 24)
    e = oriented_edges(frames)
    assert isinstance(e, Edges)
    assert e.magnitude.shape == e.orientation.shape == e.bins.shape == e.mask.shape == (2, 20, 24)
    assert e.bins.dtype == torch.int64 and e.mask.dtype == torch.bool and e.magnitude.dtype == torch.float32
    assert e.shape == (2, 20, 24) and e.num_bins == 24
    g = oriented_edges(frames.mean(1, keepdim=True))
    assert g.mask.shape == (2, 20, 24)
    assert e[1:].mask.shape == (1, 20, 24)  # tensor dataclass indexing
    e64 = oriented_edges(frames.double())
    assert e64.magnitude.dtype == torch.float64


def test_flat_image_has_no_edges_and_finite_magnitude():
    for frames in (torch.zeros(1, 3, 16, 16), torch.full((1, 1, 16, 16), 0.5)):
        e = oriented_edges(frames, threshold=0.0)
        assert torch.isfinite(e.magnitude).all() and torch.isfinite(e.orientation).all()
        assert not e.mask.any() and (e.bins == -1).all()


def test_bad_inputs():
    with pytest.raises(ValueError):
        oriented_edges(torch.rand(3, 20, 20))
    with pytest.raises(TypeError):
        oriented_edges(torch.zeros(1, 3, 8, 8, dtype=torch.uint8))
    with pytest.raises(ValueError):
        oriented_edges(torch.rand(1, 3, 8, 8), num_bins=23)
    with pytest.raises(ValueError):
        oriented_edges(torch.rand(1, 3, 8, 8), weight=torch.ones(1, 8, 9))
    with pytest.raises(ValueError):
        oriented_edges(torch.rand(1, 3, 8, 8), sigma=0.0)
    with pytest.raises(ValueError):
        nonmax_suppression(torch.rand(4, 4), torch.rand(4, 4))


def test_derivative_kernels_normalisation():
    d, s = derivative_kernels(1.0, 3.0, dtype=torch.float64)
    assert d.numel() == s.numel() == 19  # R = ceil(3 * 3 * 1)
    n = d.numel() // 2
    assert float(d[n + 1 :].sum()) == pytest.approx(1.0)
    assert torch.allclose(d, -d.flip(0))
    assert float(s.sum()) == pytest.approx(1.0)
    assert int(s.argmax()) == n


def test_gradients_match_filter2d_with_outer_product_kernel():
    g = torch.Generator().manual_seed(0)
    frames = torch.rand(1, 2, 25, 31, generator=g, dtype=torch.float64)
    d, s = derivative_kernels(1.3, 2.5, dtype=torch.float64)
    gx, gy = image_gradients(frames, 1.3, 2.5)
    kx = np.outer(s.numpy(), d.numpy())  # rows: smooth along y; columns: derivative along x
    for c in range(2):
        img = frames[0, c].numpy()
        rx = cv2.filter2D(img, -1, kx, borderType=cv2.BORDER_REPLICATE)
        ry = cv2.filter2D(img, -1, kx.T, borderType=cv2.BORDER_REPLICATE)
        np.testing.assert_allclose(gx[0, c].numpy(), rx, atol=1e-12)
        np.testing.assert_allclose(gy[0, c].numpy(), ry, atol=1e-12)


def test_gradients_filtered_a_few_planes_at_a_time_are_the_same(monkeypatch):
    """The CPU path filters the padded planes in blocks that fit the cache: any block size (one plane, a few,
    all) gives bit-identical gradients, and they match cv2.filter2D."""
    import torchpose.ops.edges as edges

    g = torch.Generator().manual_seed(1)
    frames = torch.rand(3, 3, 40, 52, generator=g)
    d, s = derivative_kernels(1.0, 3.0)
    kx = np.outer(s.numpy(), d.numpy())
    results = []
    for budget in (1, 4 * 58 * 70, 1 << 30):  # one plane per block, 4 (blocks 4, 4, 1), all at once
        monkeypatch.setattr(edges, "_PLANE_BUDGET", budget)
        results.append(image_gradients(frames, 1.0, 3.0))
    for gx, gy in results[1:]:
        assert torch.equal(gx, results[0][0]) and torch.equal(gy, results[0][1])
    for t in range(3):
        for c in range(3):
            img = frames[t, c].numpy()
            np.testing.assert_allclose(
                results[0][0][t, c].numpy(), cv2.filter2D(img, -1, kx, borderType=cv2.BORDER_REPLICATE), atol=1e-5
            )
            np.testing.assert_allclose(
                results[0][1][t, c].numpy(), cv2.filter2D(img, -1, kx.T, borderType=cv2.BORDER_REPLICATE), atol=1e-5
            )


@pytest.mark.parametrize("angle", [0, 10, 20, 30, 45, 60, 75, 90, 120, 160, 200, 250, 300, 340])
def test_corrected_direction_and_magnitude_of_rotated_step(angle):
    img = step_image(angle, contrast=0.5)
    gx, gy = image_gradients(img, 1.0, 3.0)
    mag, ori = gradient_polar(gx, gy, 3.0)
    m, o = mag[0, 0, 25:56, 25:56], ori[0, 0, 25:56, 25:56]
    i = int(m.argmax())
    err = (math.degrees(float(o.flatten()[i])) - angle + 180) % 360 - 180
    assert abs(err) < 1.0
    assert 0.45 < float(m.max()) < 0.6  # ~ the contrast at every angle


def test_uncorrected_elongated_filters_are_biased():
    """Without the correction a 30-degree normal reads ~21 degrees and a diagonal edge ~half as strong."""
    gx, gy = image_gradients(step_image(30), 1.0, 3.0)
    mag, ori = gradient_polar(gx, gy, 1.0)
    i = int(mag[0, 0, 25:56, 25:56].argmax())
    assert math.degrees(float(ori[0, 0, 25:56, 25:56].flatten()[i])) < 25
    gx, gy = image_gradients(step_image(45), 1.0, 3.0)
    assert float(torch.hypot(gx, gy)[..., 20:61, 20:61].max()) < 0.3
    e_raw = oriented_edges(step_image(45), correct=False, threshold=0.3)
    e_cor = oriented_edges(step_image(45), correct=True, threshold=0.3)
    assert int(e_raw.mask[:, 20:61, 20:61].sum()) == 0 and int(e_cor.mask[:, 20:61, 20:61].sum()) > 40


@pytest.mark.parametrize("interpolate", [True, False])
def test_nms_matches_per_pixel_loop(interpolate):
    g = torch.Generator().manual_seed(1)
    frames = torch.nn.functional.avg_pool2d(torch.rand(2, 3, 28, 30, generator=g), 3, 1, 1)
    gx, gy = image_gradients(frames, 1.0, 3.0)
    mag, ori = gradient_polar(gx, gy, 3.0)
    mag, best = mag.max(1)
    ori = ori.gather(1, best[:, None])[:, 0]
    # a few exact ties, to exercise the >= / > rule
    mag[0, 5, 5:9] = mag[0, 5, 5]
    keep = nonmax_suppression(mag, ori, interpolate=interpolate)
    for t in range(2):
        ref = nms_reference(mag[t].double().numpy(), ori[t].double().numpy(), interpolate)
        mismatch = (keep[t].numpy() != ref).sum()
        assert mismatch <= 2, mismatch  # float32 vs float64 interpolation at near-ties
    assert 0.05 < keep.float().mean() < 0.5


@pytest.mark.parametrize(
    "region,row_or_col,expected_bin",
    [("lower", 15, 6), ("upper", 16, 18), ("right", 15, 0), ("left", 16, 12)],
)
def test_step_edge_is_one_pixel_with_its_bin(region, row_or_col, expected_bin):
    img = torch.full((1, 3, 32, 32), 0.2)
    sl = {
        "lower": (slice(16, None), slice(None)),
        "upper": (slice(None, 16), slice(None)),
        "right": (slice(None), slice(16, None)),
        "left": (slice(None), slice(None, 16)),
    }[region]
    img[0, :, sl[0], sl[1]] = 0.7
    e = oriented_edges(img)
    if region in ("lower", "upper"):
        rows = e.mask[0, 4:-4].nonzero()[:, 0].unique() + 4
        assert rows.tolist() == [row_or_col]
        assert e.mask[0, row_or_col].all()
    else:
        cols = e.mask[0, :, 4:-4].nonzero()[:, 1].unique() + 4
        assert cols.tolist() == [row_or_col]
    assert set(e.bins[e.mask].tolist()) == {expected_bin}
    assert float(e.magnitude[e.mask].mean()) == pytest.approx(0.5, abs=0.01)  # calibrated: the contrast


def test_bins_labels_and_full_turn():
    frames = torch.rand(1, 3, 30, 30, generator=torch.Generator().manual_seed(2))
    e = oriented_edges(frames, threshold=0.05)
    assert (e.bins[~e.mask] == -1).all()
    assert ((e.bins[e.mask] >= 0) & (e.bins[e.mask] < 24)).all()
    assert torch.equal(e.bins[e.mask], orientation_bins(e.orientation, 24)[e.mask])
    # bin k is centred on k * 15 degrees
    ang = torch.deg2rad(torch.tensor([0.0, 7.4, 7.6, 89.0, 180.0, -7.4, -8.0, 352.6]))
    assert orientation_bins(ang, 24).tolist() == [0, 0, 1, 6, 12, 0, 23, 0]
    assert len(set(e.bins[e.mask].tolist())) > 18  # random image: (nearly) every bin of the full turn


def test_threshold_absolute_relative_and_weight():
    img = torch.full((1, 1, 32, 40), 0.1)
    img[0, 0, :, 10:] = 0.4  # contrast 0.3 edge
    img[0, 0, :, 25:] = 0.5  # contrast 0.1 edge
    e = oriented_edges(img, threshold=0.2)
    assert e.mask[0, 8:-8].nonzero()[:, 1].unique().tolist() == [9]
    e = oriented_edges(img, threshold=0.05)
    assert e.mask[0, 8:-8].nonzero()[:, 1].unique().tolist() == [9, 24]
    e = oriented_edges(img, threshold=0.5, relative=True)  # half of the strongest (0.3): keeps only 0.3
    assert e.mask[0, 8:-8].nonzero()[:, 1].unique().tolist() == [9]
    w = torch.ones(1, 32, 40)
    w[:, :, :20] = 0.0
    e = oriented_edges(img, threshold=0.05, weight=w)
    assert e.mask[0, 8:-8].nonzero()[:, 1].unique().tolist() == [24]
    e_half = oriented_edges(img, threshold=0.05, weight=torch.full((1, 32, 40), 0.5))
    e_one = oriented_edges(img, threshold=0.05)
    assert torch.allclose(e_half.magnitude, 0.5 * e_one.magnitude)


def test_edges_and_foreground_in_frame_blocks_are_the_same(monkeypatch):
    """The CPU paths of oriented_edges and foreground_probability run over blocks of whole frames
    (edges.FRAME_BLOCK_PIXELS): one frame per block, a few, or all at once give bit-identical results."""
    import torchpose.ops.edges as edges
    from torchpose.model.foreground import background_model, foreground_probability

    g = torch.Generator().manual_seed(2)
    scene = torch.rand(1, 3, 30, 40, generator=g)  # a still background, a little noise, a moving square
    frames = (scene + 0.01 * torch.randn(5, 3, 30, 40, generator=g)).clamp(0, 1)
    for t in range(5):
        frames[t, :, 8:20, 4 + 6 * t : 14 + 6 * t] = torch.tensor([1.0, 0.2, 0.1])[:, None, None]
    weight = torch.rand(5, 30, 40, generator=g)
    bg = background_model(frames)
    results = []
    for budget in (1, 2 * 30 * 40, 1 << 30):  # blocks of 1, of 2 (2, 2, 1), all 5 frames
        monkeypatch.setattr(edges, "FRAME_BLOCK_PIXELS", budget)
        assert edges.frames_per_block(5, 30, 40, "cpu") == max(1, budget // (30 * 40))
        results.append((oriented_edges(frames, 1.0, 3.0, 0.02, 24, weight=weight), foreground_probability(frames, bg)))
    first_e, first_p = results[0]
    assert first_e.mask.any() and (first_p > 0.5).any() and (first_p < 0.5).any()
    for e, p in results[1:]:
        for k in ("magnitude", "orientation", "bins", "mask"):
            assert torch.equal(getattr(e, k), getattr(first_e, k)), k
        assert torch.equal(p, first_p)
    assert edges.frames_per_block(5, 30, 40, "meta") == 5  # not the CPU: all frames at once
