import math

import pytest
import torch

from torchpose.core.types import Candidates, Pose, Rects, Track


def test_from_ends_roundtrip():
    g = torch.Generator().manual_seed(0)
    ends = torch.rand(5, 3, 2, 2, generator=g) * 100
    r = Rects.from_ends(ends, torch.rand(5, 3, generator=g) * 10)
    assert r.shape == (5, 3)
    torch.testing.assert_close(r.ends(), ends, atol=1e-4, rtol=0)


def test_angle_convention_upright_torso():
    # neck above pelvis (y down): the axis points down, angle +90 degrees
    r = Rects.from_ends(torch.tensor([[50.0, 10.0], [50.0, 50.0]]), 20.0)
    assert math.isclose(r.angle.item(), math.pi / 2, abs_tol=1e-6)
    assert r.center.tolist() == [50.0, 30.0] and r.length.item() == 40.0


def test_corners_and_contains():
    r = Rects(torch.tensor([10.0, 20.0]), torch.tensor(0.0), torch.tensor(8.0), torch.tensor(4.0))
    c = r.corners()
    assert c.shape == (4, 2)
    assert c[:, 0].min().item() == pytest.approx(6.0) and c[:, 0].max().item() == pytest.approx(14.0)
    assert c[:, 1].min().item() == pytest.approx(18.0) and c[:, 1].max().item() == pytest.approx(22.0)
    pts = torch.tensor([[10.0, 20.0], [13.9, 21.9], [14.5, 20.0], [10.0, 22.5]])
    assert r.contains(pts).tolist() == [True, True, False, False]


def test_scale_pixel_centres():
    r = Rects(torch.tensor([[0.0, 0.0]]), torch.tensor([0.3]), torch.tensor([10.0]), torch.tensor([4.0]))
    s = r.scale(2.0)
    assert s.center.tolist() == [[0.5, 0.5]] and s.length.item() == 20.0 and s.angle.item() == pytest.approx(0.3)
    back = s.scale(0.5)
    torch.testing.assert_close(back.center, r.center)


def test_bad_shapes():
    with pytest.raises(ValueError):
        Rects(torch.zeros(3, 3), torch.zeros(3), torch.zeros(3), torch.zeros(3))
    with pytest.raises(ValueError):
        Rects.from_ends(torch.zeros(3, 2), 1.0)
    with pytest.raises(ValueError):
        Track(
            Rects(torch.zeros(2, 10, 2), torch.zeros(2, 10), torch.zeros(2, 10), torch.zeros(2, 10)),
            torch.zeros(2, 10),
            torch.zeros(3, 10, dtype=torch.bool),
            torch.arange(2),
        )


def test_to_dtype_keeps_bool_and_index(device):
    t = Track.empty(4).to(device=device, dtype=torch.float64)
    assert t.rects.center.dtype == torch.float64 and t.score.dtype == torch.float64
    assert t.present.dtype == torch.bool and t.index.dtype == torch.int64
    assert t.rects.center.device.type == device.type


def test_track_indexing():
    t = Track.empty(5)
    assert len(t[1:3]) == 2 and t[1:3].index.tolist() == [1, 2]
    p = t[2]
    assert isinstance(p, Pose) and p.index == 2 and p.rects.shape == (10,)
    both = Track.cat([t[:2], t[2:]])
    assert both.index.tolist() == list(range(5))
    assert Track.from_poses([t[0], t[1]]).rects.shape == (2, 10)


def test_candidates_indexing():
    r = Rects(torch.zeros(2, 4, 2), torch.zeros(2, 4), torch.ones(2, 4), torch.ones(2, 4))
    c = Candidates(r, torch.zeros(2, 4), torch.ones(2, 4, dtype=torch.bool))
    assert c.shape == (2, 4) and c[0].shape == (4,) and c[0].rects.shape == (4,)


def test_rects_direct_indexing_matches_the_general_path():
    """Indices of the leading batch dims (ints, slices, adjacent tensors, masks) index the fields directly;
    the result equals indexing ``center`` with its coordinate axis moved first (the general path, which
    Ellipsis, None and non-adjacent tensors still take)."""
    from torchpose.core.types import _leading_index

    g = torch.Generator().manual_seed(0)
    r = Rects(
        torch.rand(4, 5, 6, 2, generator=g),
        torch.rand(4, 5, 6, generator=g),
        torch.rand(4, 5, 6, generator=g),
        torch.rand(4, 5, 6, generator=g),
    )
    bi, j = torch.arange(4)[:, None], torch.randint(0, 5, (4, 3), generator=g)
    m = torch.rand(4, 5, generator=g) > 0.5
    direct = [
        0,
        -1,
        slice(1, 3),
        (slice(None), 2),
        (2, slice(1, 4), 0),
        (bi, j),
        (slice(None), torch.tensor([1, 3])),
        (1, torch.tensor([0, 4])),
        m,
        torch.tensor(2),
    ]
    general = [(Ellipsis, 2), (None, 1), (torch.tensor([0, 1]), slice(None), torch.tensor([2, 3])), (0, 1, 2, 0)]
    for idx in direct + general:
        t = idx if isinstance(idx, tuple) else (idx,)
        assert _leading_index(t, 3) == any(idx is d for d in direct), idx
        if len(t) > 3:
            continue
        got = r[idx]
        want = r.center.movedim(-1, 0)[(slice(None),) + t].movedim(0, -1)
        assert torch.equal(got.center, want) and torch.equal(got.width, r.width[idx]), idx


def test_rects_index_with_ellipsis():
    r = Rects(torch.arange(24.0).reshape(3, 4, 2), torch.zeros(3, 4), torch.ones(3, 4), torch.ones(3, 4))
    assert r[..., 1].shape == (3,) and r[..., 1].center.tolist() == [[2.0, 3.0], [10.0, 11.0], [18.0, 19.0]]
    assert r[1].shape == (4,) and r[:, 2].center.tolist() == [[4.0, 5.0], [12.0, 13.0], [20.0, 21.0]]
    m = torch.tensor([True, False, True])
    assert r[m].shape == (2, 4)
