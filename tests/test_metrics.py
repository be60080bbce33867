"""Tests of torchpose.eval.metrics: PCP (strict/loose/side-agnostic), PCK, candidate precision, box and mask scores.

Known values on a hand-made stick figure, and every batched op against a slow per-frame Python loop.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchpose.core.body import JOINT_NAMES, PARTNER, joints_from_sticks
from torchpose.core.errors import InputError
from torchpose.core.types import Rects, Track
from torchpose.eval.metrics import (
    ARMS,
    LEGS,
    TYPE_PARTS,
    align_frames,
    box_hit_rate,
    candidate_correct,
    candidate_precision,
    evaluate,
    evaluation_table,
    mask_coverage,
    pck,
    pcp,
    rasterize_rects,
    stick_match,
    sticks_from_track,
    torso_scale,
)
from torchpose.io.poses import PosesFile, from_dict, to_dict

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])

# a stick person (x right, y down) with limbs far enough apart that one side never matches the other
FIGURE = torch.tensor(
    [
        [[100, 100], [100, 160]],  # torso: neck -> pelvis
        [[100, 100], [100, 70]],  # head
        [[90, 105], [80, 135]],  # upper_arm_1
        [[80, 135], [75, 165]],  # lower_arm_1
        [[110, 105], [120, 135]],  # upper_arm_2
        [[120, 135], [125, 165]],  # lower_arm_2
        [[85, 160], [75, 200]],  # upper_leg_1
        [[75, 200], [70, 240]],  # lower_leg_1
        [[115, 160], [125, 200]],  # upper_leg_2
        [[125, 200], [130, 240]],  # lower_leg_2
    ],
    dtype=torch.float32,
)


def figure(T: int = 3, device: str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """T copies of FIGURE translated by 7 px per frame, all visible."""
    shift = torch.arange(T, dtype=torch.float32)[:, None, None, None] * torch.tensor([7.0, 3.0])
    ends = FIGURE[None] + shift
    return ends.to(device), torch.ones(T, 10, dtype=torch.bool, device=device)


def outward_normal(ends: torch.Tensor) -> torch.Tensor:
    """``(..., 2)`` per stick: perpendicular to it, as long as it, pointing away from the body's axis x = 100."""
    d = ends[..., 1, :] - ends[..., 0, :]
    n = torch.stack([-d[..., 1], d[..., 0]], -1)
    away = (ends.mean(-2)[..., 0] - 100.0 - 7.0 * torch.arange(ends.shape[0])[:, None]) * n[..., 0] < 0
    return torch.where(away[..., None], -n, n)


# -- PCP known values ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("strict", [True, False])
@pytest.mark.parametrize("agnostic", [True, False])
def test_perfect_prediction_scores_one(device, strict, agnostic):
    ends, vis = figure(4, device)
    r = pcp(ends, vis, ends, vis, strict=strict, side_agnostic=agnostic)
    assert r.overall == 1.0
    assert all(v == 1.0 for v in r.rates.values())
    assert r.correct.shape == (4, 10) and r.counted.all()
    assert r.correct.device.type == device
    assert r.num_counted["overall"] == 40 and r.num_counted["upper_arm"] == 8


def test_shift_by_one_limb_length_scores_zero():
    ends, vis = figure(3)
    shifted = ends + outward_normal(ends)[..., None, :]  # every stick moved by its own length
    for strict in (True, False):
        for agnostic in (True, False):
            r = pcp(shifted, vis, ends, vis, strict=strict, side_agnostic=agnostic)
            assert r.overall == 0.0, (strict, agnostic)
            assert not r.correct.any()


def test_swapped_sides_side_agnostic_vs_not():
    ends, vis = figure(3)
    perm = torch.tensor(PARTNER)
    swapped = ends[:, perm]
    r = pcp(swapped, vis, ends, vis, strict=True, side_agnostic=True)
    assert r.overall == 1.0
    assert r.swapped_arms.all() and r.swapped_legs.all()
    plain = pcp(swapped, vis, ends, vis, strict=True, side_agnostic=False)
    assert plain.overall < 1.0
    assert plain.rates["upper_arm"] == 0.0 and plain.rates["lower_arm"] == 0.0
    assert plain.rates["torso"] == 1.0 and plain.rates["head"] == 1.0
    assert not plain.swapped_arms.any()


def test_arms_and_legs_assigned_independently():
    ends, vis = figure(2)
    pred = ends.clone()
    pred[:, list(ARMS)] = ends[:, [4, 5, 2, 3]]  # arms swapped, legs as they are
    r = pcp(pred, vis, ends, vis)
    assert r.overall == 1.0
    assert r.swapped_arms.all() and not r.swapped_legs.any()


def test_reversed_endpoint_order_still_correct():
    ends, vis = figure(3)
    for strict in (True, False):
        r = pcp(ends.flip(-2), vis, ends, vis, strict=strict, side_agnostic=False)
        assert r.overall == 1.0


def test_missing_part_is_incorrect():
    ends, vis = figure(3)
    present = vis.clone()
    present[0, 3] = False  # lower_arm_1 of frame 0 not found
    r = pcp(ends, present, ends, vis)
    assert not r.correct[0, 3] and r.counted[0, 3]
    assert r.rates["lower_arm"] == pytest.approx(5 / 6)
    assert r.overall == pytest.approx(29 / 30)
    # NaN ends of a missing part must not matter either
    nan_ends = ends.clone()
    nan_ends[0, 3] = float("nan")
    assert pcp(nan_ends, present, ends, vis).overall == pytest.approx(29 / 30)


def test_invisible_reference_part_not_counted():
    ends, vis = figure(3)
    ref_vis = vis.clone()
    ref_vis[1, 1] = False  # head of frame 1 unknown
    pred = ends.clone()
    pred[1, 1] += 500.0  # a wrong head there must not count against the prediction
    r = pcp(pred, vis, ends, ref_vis)
    assert not r.counted[1, 1] and not r.correct[1, 1]
    assert r.rates["head"] == 1.0 and r.num_counted["head"] == 2
    assert r.overall == 1.0 and r.num_counted["overall"] == 29


def test_strict_and_loose_differ_on_designed_case():
    ends, vis = figure(1)
    pred = ends.clone()
    L = 60.0  # torso length
    pred[0, 0, 0] += torch.tensor([0.7 * L, 0.0])  # neck end 0.7 L off (perpendicular)
    pred[0, 0, 1] += torch.tensor([0.1 * L, 0.0])  # pelvis end 0.1 L off: mean 0.4 L
    assert not stick_match(pred[0, 0], ends[0, 0], strict=True)
    assert stick_match(pred[0, 0], ends[0, 0], strict=False)
    s = pcp(pred, vis, ends, vis, strict=True)
    lo = pcp(pred, vis, ends, vis, strict=False)
    assert s.rates["torso"] == 0.0 and lo.rates["torso"] == 1.0


def test_threshold_scales_with_stick_length():
    ends, vis = figure(1)
    pred = ends + 0.4 * outward_normal(ends)[..., None, :]  # every end 0.4 stick lengths off
    assert pcp(pred, vis, ends, vis, thresh=0.5).overall == 1.0
    assert pcp(pred, vis, ends, vis, thresh=0.3).overall == 0.0


def test_pcp_rejects_bad_shapes():
    ends, vis = figure(2)
    with pytest.raises(ValueError):
        pcp(ends[:, :9], vis[:, :9], ends[:, :9], vis[:, :9])
    with pytest.raises(ValueError):
        pcp(ends, vis[:, :5], ends, vis)
    with pytest.raises(ValueError):
        pcp(ends[:1], vis[:1], ends, vis)
    with pytest.raises(ValueError):
        pcp(ends, vis, ends, vis, thresh=0.0)


def test_pcp_result_table_and_dict_nothing_counted():
    ends, vis = figure(2)
    r = pcp(ends, vis, ends, torch.zeros_like(vis))
    assert math.isnan(r.overall)
    d = r.to_dict()
    assert d["rates"]["overall"] is None and d["counted"]["overall"] == 0
    table = r.table()
    assert "overall" in table and "upper_arm" in table and "strict" in table
    r2 = pcp(ends, vis, ends, vis, strict=False)
    assert "1.000" in r2.table() and r2.to_dict()["criterion"] == "loose"


# -- PCP against a slow reference ------------------------------------------------------------------------------


def _slow_match(p, r, strict, thresh):
    """One part by plain Python floats."""
    L = math.dist(r[0], r[1])
    t = thresh * L
    same = (math.dist(p[0], r[0]), math.dist(p[1], r[1]))
    cross = (math.dist(p[1], r[0]), math.dist(p[0], r[1]))
    if strict:
        return (same[0] <= t and same[1] <= t) or (cross[0] <= t and cross[1] <= t)
    return min(sum(same), sum(cross)) / 2 <= t


def _slow_pcp(pred, present, ref, visible, strict, thresh):
    """Per frame, per limb group: try both assignments, keep the one with more correct parts (ties: as is)."""
    T = pred.shape[0]
    correct = np.zeros((T, 10), dtype=bool)
    for f in range(T):

        def ok(pi, ri):
            return (
                bool(present[f, pi])
                and bool(visible[f, ri])
                and _slow_match(pred[f, pi].tolist(), ref[f, ri].tolist(), strict, thresh)
            )

        for p in (0, 1):
            correct[f, p] = ok(p, p)
        for group in (ARMS, LEGS):
            as_is = [ok(p, p) for p in group]
            swap = [ok(PARTNER[p], p) for p in group]
            chosen = swap if sum(swap) > sum(as_is) else as_is
            for p, c in zip(group, chosen):
                correct[f, p] = c
    return correct


@pytest.mark.parametrize("strict", [True, False])
def test_side_agnostic_matches_bruteforce_loop(strict):
    g = torch.Generator().manual_seed(0)
    T = 60
    ref = FIGURE[None] + torch.randn(T, 1, 1, 2, generator=g) * 20 + torch.randn(T, 10, 2, 2, generator=g) * 3
    noise = torch.rand(T, 10, 1, 1, generator=g) * 25  # from near-perfect to far off
    pred = ref + torch.randn(T, 10, 2, 2, generator=g) * noise
    swap_arms = torch.rand(T, generator=g) < 0.5
    swap_legs = torch.rand(T, generator=g) < 0.5
    perm = torch.tensor(PARTNER)
    pred = torch.where(
        swap_arms[:, None, None, None] & torch.isin(torch.arange(10), torch.tensor(ARMS))[None, :, None, None],
        pred[:, perm],
        pred,
    )
    pred = torch.where(
        swap_legs[:, None, None, None] & torch.isin(torch.arange(10), torch.tensor(LEGS))[None, :, None, None],
        pred[:, perm],
        pred,
    )
    flip = torch.rand(T, 10, generator=g) < 0.3
    pred = torch.where(flip[..., None, None], pred.flip(-2), pred)
    present = torch.rand(T, 10, generator=g) > 0.15
    visible = torch.rand(T, 10, generator=g) > 0.15
    r = pcp(pred, present, ref, visible, strict=strict, side_agnostic=True)
    slow = _slow_pcp(pred, present, ref, visible, strict, 0.5)
    assert np.array_equal(r.correct.numpy(), slow)
    assert 0.2 < r.overall < 0.95  # a mix, so the test can tell assignments apart
    assert r.swapped_arms.any() and (~r.swapped_arms).any()
    for t, idx in TYPE_PARTS.items():
        n = visible[:, list(idx)].sum().item()
        assert r.rates[t] == pytest.approx(slow[:, list(idx)].sum() / n)
    plain = pcp(pred, present, ref, visible, strict=strict, side_agnostic=False)
    assert plain.overall <= r.overall
    expected_plain = np.array(
        [
            [
                bool(present[f, p])
                and bool(visible[f, p])
                and _slow_match(pred[f, p].tolist(), ref[f, p].tolist(), strict, 0.5)
                for p in range(10)
            ]
            for f in range(T)
        ]
    )
    assert np.array_equal(plain.correct.numpy(), expected_plain)


# -- joints and PCK --------------------------------------------------------------------------------------------


def test_joints_from_sticks_known_values():
    ends, vis = figure(1)
    vis = vis.clone()
    vis[0, 3] = False  # lower_arm_1 unknown: elbow_1 from the upper arm alone, wrist_1 unknown
    lower = ends.clone()
    lower[0, 2, 1] += torch.tensor([2.0, 0.0])  # upper arm ends 2 px off the lower arm start
    j, jv = joints_from_sticks(lower, vis)
    assert j.shape == (1, len(JOINT_NAMES), 2) and jv.shape == (1, len(JOINT_NAMES))
    name = {n: i for i, n in enumerate(JOINT_NAMES)}
    assert torch.allclose(j[0, name["elbow_1"]], torch.tensor([82.0, 135.0]))
    assert not jv[0, name["wrist_1"]] and jv[0, name["elbow_1"]]
    assert torch.allclose(j[0, name["neck"]], torch.tensor([100.0, 100.0]))
    assert torch.allclose(j[0, name["head_top"]], torch.tensor([100.0, 70.0]))
    vis[0, 2] = False
    j2, jv2 = joints_from_sticks(lower, vis)
    assert not jv2[0, name["elbow_1"]] and j2[0, name["elbow_1"]].abs().sum() == 0
    # both sources: the mean
    j3, _ = joints_from_sticks(lower, torch.ones(1, 10, dtype=torch.bool))
    assert torch.allclose(j3[0, name["elbow_1"]], torch.tensor([81.0, 135.0]))


def test_pck_known_values():
    ref = torch.zeros(2, 3, 2)
    scale = torch.tensor([10.0, float("nan")])  # frame 1 has no scale: not counted
    pred = ref.clone()
    pred[0, 1, 0] = 1.0  # 0.1 scale
    pred[0, 2, 1] = 3.0  # 0.3 scale
    vis = torch.ones(2, 3, dtype=torch.bool)
    r = pck(pred, ref, vis, alpha=0.2, ref_scale=scale)
    assert r.rate == pytest.approx(2 / 3)
    assert r.counted[0].all() and not r.counted[1].any()
    assert pck(pred, ref, vis, alpha=0.5, ref_scale=scale).rate == 1.0
    missing = torch.tensor([[True, False, True], [True, True, True]])
    assert pck(pred, ref, vis, 0.5, scale, pred_visible=missing).rate == pytest.approx(2 / 3)
    assert pck(pred, ref, vis, 0.2, 10.0).rate == pytest.approx(5 / 6)  # frame 1 counted, all exact
    with pytest.raises(ValueError):
        pck(pred, ref[:, :2], vis, 0.2, scale)
    with pytest.raises(ValueError):
        pck(pred, ref, vis, 0.2, torch.ones(3))


def test_pck_on_sticks_and_torso_scale():
    ends, vis = figure(2)
    s = torso_scale(ends, vis)
    assert torch.allclose(s, torch.tensor([60.0, 60.0]))
    vis2 = vis.clone()
    vis2[1, 0] = False
    assert torch.isnan(torso_scale(ends, vis2)[1])
    j, jv = joints_from_sticks(ends, vis)
    assert pck(j, j, jv, 0.1, s).rate == 1.0
    assert pck(j + 7.0, j, jv, 0.1, s).rate == 0.0  # 9.9 px off > 6 px


# -- candidate precision, boxes, masks -------------------------------------------------------------------------


def _rects(center, angle, length, width):
    return Rects(
        torch.as_tensor(center, dtype=torch.float32),
        torch.as_tensor(angle, dtype=torch.float32),
        torch.as_tensor(length, dtype=torch.float32),
        torch.as_tensor(width, dtype=torch.float32),
    )


def test_candidate_precision_known_values():
    true = _rects([[0.0, 0.0]], [0.0], [30.0], [40.0])  # diagonal 50: 0.4 x 50 = 20 px
    cand = _rects([[[19.0, 0.0], [0.0, 21.0], [3.0, 3.0], [100.0, 0.0]]], torch.zeros(1, 4), 30.0, 40.0)
    valid = torch.tensor([[True, True, True, False]])
    precision, num_correct, num_total = candidate_precision(cand, valid, true)
    assert (num_correct, num_total) == (2, 3) and precision == pytest.approx(2 / 3)
    correct, counted = candidate_correct(cand, valid, true)
    assert correct.tolist() == [[True, False, True, False]] and counted.tolist() == valid.tolist()
    assert candidate_precision(cand, valid, true, fraction=0.1).num_correct == 1
    r0 = candidate_precision(cand, valid, true, true_present=torch.tensor([False]))
    assert r0.num_total == 0 and math.isnan(r0.precision)
    with pytest.raises(ValueError):
        candidate_precision(cand, valid[:, :2], true)


def test_candidate_precision_matches_loop():
    g = torch.Generator().manual_seed(1)
    T, K = 5, 40
    true = _rects(
        torch.rand(T, 2, generator=g) * 100,
        torch.rand(T, generator=g) * 6,
        20 + torch.rand(T, generator=g) * 20,
        5 + torch.rand(T, generator=g) * 10,
    )
    cand = _rects(true.center[:, None] + torch.randn(T, K, 2, generator=g) * 12, torch.zeros(T, K), 1.0, 1.0)
    valid = torch.rand(T, K, generator=g) > 0.2
    r = candidate_precision(cand, valid, true, fraction=0.4)
    nc = nt = 0
    for t in range(T):
        diag = math.hypot(float(true.length[t]), float(true.width[t]))
        for k in range(K):
            if not valid[t, k]:
                continue
            nt += 1
            nc += math.dist(cand.center[t, k].tolist(), true.center[t].tolist()) < 0.4 * diag
    assert (r.num_correct, r.num_total) == (nc, nt)
    assert 0 < nc < nt


def test_box_hit_rate_known_and_loop():
    centers = torch.tensor([[5.0, 5.0], [50.0, 5.0], [5.0, 5.0], [10.0, 10.0], [0.0, 0.0]])
    present = torch.tensor([True, True, False, True, True])
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0]] * 5)
    valid = torch.tensor([True, True, True, True, False])
    r = box_hit_rate(centers, present, boxes, valid)
    # frame 0 hit, 1 outside, 2 missing torso (miss), 3 on the edge (hit), 4 no box (not counted)
    assert r.hit.tolist() == [True, False, False, True, False]
    assert r.rate == pytest.approx(2 / 4)
    g = torch.Generator().manual_seed(2)
    T = 200
    c = torch.rand(T, 2, generator=g) * 100
    p = torch.rand(T, generator=g) > 0.2
    xy0 = torch.rand(T, 2, generator=g) * 60
    b = torch.cat([xy0, xy0 + 20 + torch.rand(T, 2, generator=g) * 40], 1)
    v = torch.rand(T, generator=g) > 0.1
    hits = sum(
        bool(v[t]) and bool(p[t]) and b[t, 0] <= c[t, 0] <= b[t, 2] and b[t, 1] <= c[t, 1] <= b[t, 3] for t in range(T)
    )
    assert box_hit_rate(c, p, b, v).rate == pytest.approx(hits / int(v.sum()))
    with pytest.raises(ValueError):
        box_hit_rate(c, p, b[:, :3], v)


def _slow_raster(rects: Rects, present, H, W):
    """Point in a convex polygon (the 4 corners) by cross products, pixel by pixel (numpy)."""
    out = np.zeros((rects.shape[0], H, W), dtype=bool)
    corners = rects.corners().numpy().astype(np.float64)
    ys, xs = np.mgrid[0:H, 0:W]
    pts = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
    for t in range(rects.shape[0]):
        for p in range(rects.shape[1]):
            if not present[t, p]:
                continue
            c = corners[t, p]
            signs = []
            for i in range(4):
                a, b = c[i], c[(i + 1) % 4]
                signs.append((b[0] - a[0]) * (pts[:, 1] - a[1]) - (b[1] - a[1]) * (pts[:, 0] - a[0]))
            s = np.stack(signs, 1)
            inside = (s >= -1e-9).all(1) | (s <= 1e-9).all(1)
            out[t] |= inside.reshape(H, W)
    return out


def test_rasterize_matches_polygon_loop():
    g = torch.Generator().manual_seed(3)
    T, P, H, W = 3, 4, 30, 40
    rects = _rects(
        torch.rand(T, P, 2, generator=g) * torch.tensor([W, H]),
        torch.rand(T, P, generator=g) * 6.3,
        4 + torch.rand(T, P, generator=g) * 20,
        2 + torch.rand(T, P, generator=g) * 8,
    )
    present = torch.rand(T, P, generator=g) > 0.2
    fast = rasterize_rects(rects, present, H, W)
    slow = _slow_raster(rects, present, H, W)
    assert fast.shape == (T, H, W)
    assert np.array_equal(fast.numpy(), slow)
    assert slow.any()


def test_mask_coverage_known_and_loop():
    # axis-aligned 5 x 3 px rectangle: x 8..12, y 9..11; silhouette covers x <= 10 -> 9 of 15 pixels
    rects = _rects([[[10.0, 10.0]]], [[0.0]], [[4.0]], [[2.0]])
    masks = torch.zeros(1, 20, 20, dtype=torch.bool)
    masks[:, :, :11] = True
    r = mask_coverage(rects, torch.ones(1, 1, dtype=torch.bool), masks)
    assert int(r.area[0]) == 15 and int(r.inside[0]) == 9 and r.mean == pytest.approx(0.6)

    g = torch.Generator().manual_seed(4)
    T, P, H, W = 6, 10, 24, 32
    rects = _rects(
        torch.rand(T, P, 2, generator=g) * torch.tensor([W, H]),
        torch.rand(T, P, generator=g) * 6.3,
        3 + torch.rand(T, P, generator=g) * 15,
        2 + torch.rand(T, P, generator=g) * 6,
    )
    present = torch.rand(T, P, generator=g) > 0.3
    present[2] = False  # a frame without puppet: NaN, left out of the mean
    masks = torch.rand(T, H, W, generator=g) > 0.5
    r = mask_coverage(rects, present, masks)
    small = mask_coverage(rects, present, masks.to(torch.uint8) * 255, chunk_pixels=1000)  # chunked, uint8 masks
    slow = _slow_raster(rects, present, H, W)
    per = []
    for t in range(T):
        a = slow[t].sum()
        per.append((slow[t] & masks[t].numpy()).sum() / a if a else float("nan"))
    assert np.allclose(r.per_frame.numpy(), per, equal_nan=True)
    assert torch.equal(r.area, small.area) and torch.equal(r.inside, small.inside)
    assert math.isnan(float(r.per_frame[2]))
    assert r.mean == pytest.approx(np.nanmean(per))
    with pytest.raises(ValueError):
        mask_coverage(rects, present, masks[:2])


# -- evaluate --------------------------------------------------------------------------------------------------


def _track(ends, present, index, width=10.0):
    rects = Rects.from_ends(ends, torch.full(ends.shape[:2], width))
    return Track(rects, present.float(), present, torch.as_tensor(index, dtype=torch.int64))


def test_evaluate_matches_frames_by_index():
    ends, vis = figure(3)
    truth = PosesFile(_track(ends, vis, [5, 6, 7]), truth=True)
    # the prediction lists frames 7 and 5 (out of order), lacks 6 and has an extra frame 9
    pred_ends = torch.stack([ends[2], ends[0], ends[0] + 300.0])
    pred = PosesFile(_track(pred_ends, torch.ones(3, 10, dtype=torch.bool), [7, 5, 9]))
    m = evaluate(pred, truth)
    assert m["frames"] == 3 and m["frames_matched"] == 2
    assert m["strict"]["overall"] == pytest.approx(2 / 3) and m["loose"]["overall"] == pytest.approx(2 / 3)
    assert m["counts"]["overall"] == 30 and m["correct"]["strict"]["overall"] == 20
    assert set(m["strict"]) == {"torso", "head", "upper_arm", "lower_arm", "upper_leg", "lower_leg", "overall"}
    assert "overall" in evaluation_table(m)
    # through the JSON form, as the CLI reads files
    m2 = evaluate(from_dict(to_dict(pred)), from_dict(to_dict(truth)))
    assert m2["strict"]["overall"] == pytest.approx(2 / 3)


def test_evaluate_accepts_reference_sticks_and_rejects_duplicates():
    ends, vis = figure(2)

    class Sticks:
        pass

    ref = Sticks()
    ref.ends, ref.visible, ref.index = ends, vis, torch.tensor([0, 1])
    perm = torch.tensor(PARTNER)
    pred = PosesFile(_track(ends[:, perm], vis, [0, 1]))
    assert evaluate(pred, ref)["strict"]["overall"] == 1.0
    assert evaluate(pred, ref, side_agnostic=False)["strict"]["overall"] < 1.0
    dup = PosesFile(_track(ends, vis, [1, 1]))
    with pytest.raises(InputError):
        evaluate(dup, ref)
    with pytest.raises(TypeError):
        evaluate(pred, object())


def test_align_frames_empty_prediction():
    ends, vis = figure(2)
    e, p, found = align_frames(ends[:0], vis[:0], torch.zeros(0, dtype=torch.int64), torch.tensor([3, 4]))
    assert e.shape == (2, 10, 2, 2) and not p.any() and not found.any()


def test_sticks_from_track_roundtrip():
    ends, vis = figure(2)
    e, p = sticks_from_track(_track(ends, vis, [0, 1]))
    assert torch.allclose(e, ends, atol=1e-4) and torch.equal(p, vis)


def test_pcp_one_arm_matches_either_arm_and_ignores_the_other():
    from torchpose.eval.metrics import pcp_one_arm

    g = torch.Generator().manual_seed(3)
    ref = torch.rand(4, 10, 2, 2, generator=g) * 100
    vis = torch.ones(4, 10, dtype=torch.bool)
    pred = ref.clone()
    present = torch.ones(4, 10, dtype=torch.bool)
    present[:, 4:6] = False  # the stylised pose has one arm
    pred[1, 2:4] = ref[1, 4:6]  # frame 1: the predicted arm is the reference's right arm
    pred[2, 2:4] = ref[2, 2:4] + 500  # frame 2: the arm is wrong
    r = pcp_one_arm(pred, present, ref, vis)
    assert r.counted.sum().item() == 4 * 8  # torso, head, one arm, two legs per frame
    assert r.correct[:, [0, 1, 6, 7, 8, 9]].all()
    assert r.correct[[0, 1, 3]][:, 2:4].all() and not r.correct[2, 2:4].any()
    assert r.overall == pytest.approx(30 / 32)
    # plain PCP counts the missing second arm as wrong
    assert pcp(pred, present, ref, vis).overall < r.overall
    # a hidden left arm is not preferred when the prediction matches neither arm
    vis2 = vis.clone()
    vis2[2, 2:4] = False
    r2 = pcp_one_arm(pred, present, ref, vis2)
    assert r2.counted[2, 2:4].all() and not r2.correct[2, 2:4].any()
