import math

import numpy as np
import pytest
import torch

from torchpose.core.types import Rects
from torchpose.ops.raster import flank_rects, rect_masks


def _loop_mask(cx, cy, angle, length, width, H, W):
    """Slow reference: test every pixel centre with plain Python floats."""
    ux, uy = math.cos(angle), math.sin(angle)
    out = np.zeros((H, W), dtype=bool)
    for i in range(H):
        for j in range(W):
            rx, ry = j - cx, i - cy
            along = rx * ux + ry * uy
            across = rx * -uy + ry * ux
            out[i, j] = abs(along) <= 0.5 * length and abs(across) <= 0.5 * width
    return out


def _random_rects(n, H, W, seed=0):
    g = torch.Generator().manual_seed(seed)
    c = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([W + 10.0, H + 10.0], dtype=torch.float64) - 5
    a = torch.rand(n, generator=g, dtype=torch.float64) * 2 * math.pi
    length = 2 + torch.rand(n, generator=g, dtype=torch.float64) * 20
    width = 1 + torch.rand(n, generator=g, dtype=torch.float64) * 8
    return Rects(c, a, length, width)


def test_known_axis_aligned():
    r = Rects(torch.tensor([10.0, 10.0]), torch.tensor(0.0), torch.tensor(4.0), torch.tensor(2.0))
    m = rect_masks(r, 20, 30)
    assert m.shape == (20, 30) and m.dtype == torch.bool
    ys, xs = m.nonzero(as_tuple=True)
    assert int(m.sum()) == 15
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (8, 12, 9, 11)


def test_against_pixel_loop():
    H, W = 23, 31
    rects = _random_rects(12, H, W)
    m = rect_masks(rects, H, W)
    assert m.shape == (12, H, W)
    for k in range(12):
        ref = _loop_mask(
            float(rects.center[k, 0]),
            float(rects.center[k, 1]),
            float(rects.angle[k]),
            float(rects.length[k]),
            float(rects.width[k]),
            H,
            W,
        )
        np.testing.assert_array_equal(m[k].numpy(), ref, err_msg=f"rect {k}")
    assert m.any()


def test_agrees_with_rects_contains_batched_shape():
    H, W = 16, 18
    rects = _random_rects(6, H, W, seed=3)
    rects = Rects(
        rects.center.reshape(2, 3, 2), rects.angle.reshape(2, 3), rects.length.reshape(2, 3), rects.width.reshape(2, 3)
    )
    m = rect_masks(rects, H, W)
    assert m.shape == (2, 3, H, W)
    yy, xx = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    pts = torch.stack([xx, yy], -1).reshape(-1, 2).expand(2, 3, -1, 2)
    ref = rects.contains(pts).reshape(2, 3, H, W)
    assert torch.equal(m, ref)


def test_outside_image_and_empty():
    r = Rects(
        torch.tensor([[-50.0, -50.0], [5.0, 5.0]]),
        torch.tensor([0.3, 0.0]),
        torch.tensor([6.0, 200.0]),
        torch.tensor([3.0, 200.0]),
    )
    m = rect_masks(r, 10, 12)
    assert not m[0].any()
    assert m[1].all()  # covers the whole image: clipped, no out-of-range writes
    empty = Rects(torch.zeros(0, 2), torch.zeros(0), torch.zeros(0), torch.zeros(0))
    assert rect_masks(empty, 4, 5).shape == (0, 4, 5)


def test_bad_input():
    r = Rects(torch.tensor([1.0, 1.0]), torch.tensor(0.0), torch.tensor(2.0), torch.tensor(2.0))
    with pytest.raises(ValueError):
        rect_masks(r, 0, 5)
    with pytest.raises(TypeError):
        rect_masks(torch.zeros(4), 5, 5)
    with pytest.raises(TypeError):
        flank_rects(torch.zeros(4))


def test_flank_geometry():
    rects = _random_rects(7, 50, 50, seed=5)
    f = flank_rects(rects)
    assert f.shape == (7, 2)
    # same size and angle
    assert torch.allclose(f.length, rects.length[:, None].expand(7, 2))
    assert torch.allclose(f.width, rects.width[:, None].expand(7, 2))
    assert torch.allclose(f.angle, rects.angle[:, None].expand(7, 2))
    # displaced by one width, perpendicular to the long axis, on opposite sides
    off = f.center - rects.center[:, None]
    assert torch.allclose(torch.linalg.vector_norm(off, dim=-1), rects.width[:, None].expand(7, 2))
    assert torch.allclose((off * rects.direction[:, None]).sum(-1), torch.zeros(7, 2, dtype=off.dtype), atol=1e-9)
    assert torch.allclose(off[:, 0], -off[:, 1])
    # flank 0 is the "left" side of Rects.corners (corners 0 and 1)
    c = rects.corners()
    left_mid = 0.5 * (c[:, 0] + c[:, 1])
    assert torch.allclose(f.center[:, 0], 2 * left_mid - rects.center)  # the long side is shared: mid-way


def test_flanks_touch_but_do_not_overlap():
    r = Rects(torch.tensor([30.3, 25.7]), torch.tensor(0.7), torch.tensor(20.0), torch.tensor(8.0))
    f = flank_rects(r)
    m = rect_masks(Rects.cat([Rects(r.center[None], r.angle[None], r.length[None], r.width[None]), f], 0), 60, 60)
    assert m.shape == (3, 60, 60)
    assert not (m[1] & m[2]).any()
    # part and flanks together cover the 3x-wide rectangle
    wide = rect_masks(Rects(r.center, r.angle, r.length, 3 * r.width), 60, 60)
    union = m.any(0)
    assert int((union ^ wide).sum()) <= 2  # boundary pixels only (floating ties)
    # each flank has about the part's area
    a = m.sum((1, 2)).float()
    assert torch.allclose(a[1:], a[0].expand(2), rtol=0.1)
