import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from torchpose.model.foreground import Background, background_model, foreground_probability

H, W = 96, 128


def data_root() -> Path:
    env = os.environ.get("TORCHPOSE_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"


def texture(seed=0, h=H, w=W):
    rng = np.random.default_rng(seed)
    img = cv2.resize(
        rng.uniform(0.1, 0.9, (h // 6, w // 6, 3)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC
    )
    return np.clip(img, 0, 1)


def static_sequence(n=12, seed=0):
    """Static textured background, sensor noise, a red rectangle moving 9 px per frame."""
    rng = np.random.default_rng(seed + 1)
    bg = texture(seed)
    frames, boxes = [], []
    for t in range(n):
        f = bg + rng.normal(0, 0.01, bg.shape).astype(np.float32)
        x0 = 5 + 9 * t
        cv2.rectangle(f, (x0, 30), (x0 + 12, 70), (0.95, 0.05, 0.05), -1)
        frames.append(np.clip(f, 0, 1))
        boxes.append((x0, 30, x0 + 12, 70))
    x = torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).contiguous()
    return x, torch.from_numpy(bg).permute(2, 0, 1), boxes


def test_static_background_and_foreground():
    frames, bg_true, boxes = static_sequence()
    bg = background_model(frames)
    assert isinstance(bg, Background)
    assert bg.median.shape == (3, H, W) and bg.mad.shape == (3, H, W)
    assert not bg.camera_moving and bg.motion_score < 0.1
    assert (bg.median - bg_true).abs().max() < 0.05  # the moving rectangle is not in the median
    assert bg.mad.median() < 0.03
    p = foreground_probability(frames, bg)
    assert p.shape == (12, H, W) and p.min() >= 0 and p.max() <= 1
    inside = torch.zeros(12, H, W, dtype=torch.bool)
    for t, (x0, y0, x1, y1) in enumerate(boxes):
        inside[t, y0 : y1 + 1, x0 : x1 + 1] = True
    assert p[inside].mean() > 0.9
    assert p[~inside].mean() < 0.1
    assert (p[~inside] > 0.5).float().mean() < 0.01


def test_panning_is_detected_and_switches_off():
    tex = texture(3, H, W + 80)
    frames = np.stack([np.roll(tex, 5 * t, axis=1)[:, :W] for t in range(12)])
    x = torch.from_numpy(frames).permute(0, 3, 1, 2).contiguous()
    bg = background_model(x)
    assert bg.camera_moving and bg.motion_score > 0.5
    p = foreground_probability(x[:3], bg)
    assert p.shape == (3, H, W) and torch.all(p == 1)


def test_motion_threshold_is_an_argument():
    frames, _, _ = static_sequence()
    bg = background_model(frames, moving_threshold=0.0)  # the moving rectangle alone exceeds a zero threshold
    assert bg.camera_moving and bg.motion_score > 0
    assert not background_model(frames, change_threshold=10.0).camera_moving


def test_mad_and_probability_known_values():
    vals = torch.tensor([0.2, 0.3, 0.5, 0.9, 0.4])
    frames = vals[:, None, None, None].expand(5, 3, 2, 2).contiguous()
    bg = background_model(frames, moving_threshold=1.0)  # every pixel changes here: keep the model on
    med = np.median(vals.numpy())
    mad = 1.4826 * np.median(np.abs(vals.numpy() - med))
    assert torch.allclose(bg.median, torch.full((3, 2, 2), float(med)))
    assert torch.allclose(bg.mad, torch.full((3, 2, 2), float(mad)), atol=1e-6)
    # p = 1 - exp(-d^2 / (2 k^2)), d^2 summed over the 3 channels in units of max(mad, floor)
    test = (bg.median + 0.1)[None]
    p = foreground_probability(test, bg, sigma_scale=2.0, floor=0.01)
    d2 = 3 * (0.1 / mad) ** 2
    assert torch.allclose(p, torch.full((1, 2, 2), float(1 - np.exp(-d2 / 8))), atol=1e-5)
    # the floor acts where the spread is tiny
    flat = background_model(torch.full((4, 3, 2, 2), 0.5))
    assert torch.all(flat.mad == 0)
    p = foreground_probability(torch.full((1, 3, 2, 2), 0.52), flat, sigma_scale=1.0, floor=0.02)
    assert torch.allclose(p, torch.full((1, 2, 2), float(1 - np.exp(-1.5))), atol=1e-5)


def test_bad_input():
    frames, _, _ = static_sequence(4)
    with pytest.raises(ValueError):
        background_model(frames[:2])
    with pytest.raises(ValueError):
        background_model(frames[:, :2])
    bg = background_model(frames)
    with pytest.raises(ValueError):
        foreground_probability(frames[:, :, :10], bg)
    with pytest.raises(ValueError):
        foreground_probability(frames, bg, sigma_scale=0)


def _read_video(path: Path, n: int, width: int = 320):
    cap = cv2.VideoCapture(str(path))
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    want = set(np.linspace(0, total - 1, n).round().astype(int).tolist())
    out, i = [], 0
    while len(out) < len(want):
        ok, im = cap.read()
        if not ok:
            break
        if i in want:
            out.append(cv2.resize(im, (width, round(im.shape[0] * width / im.shape[1])), interpolation=cv2.INTER_AREA))
        i += 1
    cap.release()
    return out


def _to_tensor(ims):
    return torch.from_numpy(np.stack([im[:, :, ::-1] for im in ims]).copy()).permute(0, 3, 1, 2).float() / 255


@pytest.mark.slow
def test_real_clips_static_and_moving():
    root = data_root() / "clips"
    wall, parkour = root / "sports2d_walk_wall.mp4", root / "davis_parkour" / "frames"
    if not wall.is_file() or not parkour.is_dir():
        pytest.skip(f"real clips not found under {root} (set TORCHPOSE_DATA)")
    static = _to_tensor(_read_video(wall, 10))
    files = sorted(parkour.iterdir())
    pick = [files[i] for i in np.linspace(0, len(files) - 1, 10).round().astype(int)]
    moving = _to_tensor([cv2.resize(cv2.imread(str(f)), (320, 180), interpolation=cv2.INTER_AREA) for f in pick])
    b_static, b_moving = background_model(static), background_model(moving)
    assert not b_static.camera_moving, b_static.motion_score
    assert b_moving.camera_moving, b_moving.motion_score
    p = foreground_probability(static[3:4], b_static)
    assert p.mean() < 0.2  # a plain wall and one person


def test_frame_shifts_and_aligned_background():
    from torchpose.model.foreground import (
        background_model,
        foreground_probability,
        frame_shifts,
        shift_images,
    )

    g = torch.Generator().manual_seed(0)
    base = torch.nn.functional.avg_pool2d(torch.rand(1, 3, 80, 110, generator=g), 5, 1, 2)  # smooth texture
    base = (base - base.min()) / (base.max() - base.min())
    true = torch.tensor([[0, 0], [3, -2], [6, -4], [-4, 5], [9, 1], [-7, -3], [2, 7]], dtype=torch.float32)
    frames, _ = shift_images(base.expand(len(true), -1, -1, -1), true)
    est = frame_shifts(frames, frames[0])
    assert torch.equal(est, true - true[0])
    # a moving square on the drifting texture: aligned background finds it, the plain one calls the camera moving
    frames = frames.clone()
    for t in range(len(true)):
        frames[t, :, 30:45, 10 + 12 * t : 25 + 12 * t] = torch.tensor([1.0, 0.0, 0.0])[:, None, None]
    plain = background_model(frames)
    aligned = background_model(frames, align=True, max_shift=0.2)
    assert plain.camera_moving and not aligned.camera_moving and 10 <= aligned.max_shift <= 14
    p = foreground_probability(frames[3:4], aligned)[0]
    assert p[32:43, 48:58].mean() > 0.9 and p[60:, 20:90].mean() < 0.3
    # a pan larger than max_shift still counts as moving
    assert background_model(frames, align=True, max_shift=0.05).camera_moving


def test_foreground_weight_only_for_a_still_camera():
    """The stages' weight: the probability for a still camera's background, None without one or when it moves."""
    import dataclasses

    from torchpose.model.foreground import foreground_weight

    g = torch.Generator().manual_seed(0)
    frames = torch.rand(6, 3, 12, 16, generator=g) * 0.02 + 0.5
    bg = background_model(frames)
    assert not bg.camera_moving
    probe = frames[:2].clone()
    probe[:, :, 4:8, 4:8] = 0.9
    w = foreground_weight(probe, bg)
    assert torch.equal(w, foreground_probability(probe, bg)) and float(w[:, 5, 5].min()) > 0.9
    assert foreground_weight(probe, None) is None
    assert foreground_weight(probe, dataclasses.replace(bg, camera_moving=True)) is None


def _homography_sequence(n=7, h=120, w=160, seed=5):
    """A textured plane seen by a rotating (panning, slightly zooming) camera, and a red square walking over it.

    Returns uint8 frames (n, 3, h, w), the true homographies H[t] mapping frame-0 coordinates to frame t, and
    the square's box per frame."""
    rng = np.random.default_rng(seed)
    big = cv2.resize(
        rng.uniform(0, 255, (h // 4, w // 4, 3)).astype(np.float32), (2 * w, 2 * h), interpolation=cv2.INTER_CUBIC
    )
    big = np.clip(big + rng.uniform(-40, 40, big.shape), 0, 255).astype(np.uint8)  # fine texture for features
    frames, homs, boxes = [], [], []
    for t in range(n):
        a = 0.01 * (t - n // 2)
        hmat = np.array([[1.0 + 0.005 * t, a, 40.0 + 6 * t], [-a, 1.0, 30.0 - 2 * t], [1e-5 * t, 0.0, 1.0]])
        img = cv2.warpPerspective(big, np.linalg.inv(hmat), (w, h), flags=cv2.INTER_LINEAR)
        x0 = 10 + 16 * t
        img[40:75, x0 : x0 + 14] = (230, 20, 20)
        frames.append(img)
        homs.append(hmat)
        boxes.append((x0, 40, x0 + 14, 75))
    x = torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).contiguous()
    return x, homs, boxes


def test_neighbour_homographies_recover_the_camera():
    from torchpose.model.foreground import neighbour_homographies

    frames, homs, _ = _homography_sequence()
    t, nbs = 3, [0, 1, 5, 6]
    est, ok = neighbour_homographies(frames[t : t + 1], frames[nbs][None])
    assert est.shape == (1, 4, 3, 3) and ok.shape == (1, 4) and bool(ok.all())
    pts = np.array([[20, 20, 1], [140, 20, 1], [20, 100, 1], [140, 100, 1.0]]).T
    for k, n in enumerate(nbs):
        true = np.linalg.inv(homs[t]) @ homs[n]  # neighbour n's pixel -> frame t's pixel
        a, b = true @ pts, est[0, k].double().numpy() @ pts
        err = np.abs(a[:2] / a[2] - b[:2] / b[2]).max()
        assert err < 2.5 and np.abs(a[:2] / a[2] - pts[:2]).max() > 5, (n, err)  # the camera moved more
    # a blank neighbour has no features: not used, identity returned
    blank = torch.full_like(frames[:1], 128)
    est, ok = neighbour_homographies(frames[t : t + 1], blank[None])
    assert not bool(ok.any()) and torch.equal(est[0, 0], torch.eye(3))
    with pytest.raises(ValueError, match="uint8"):
        neighbour_homographies(frames[t : t + 1].float(), frames[nbs][None])


def _local_foreground_loop(frame, neighbours, homs, ok, radius, sigma):
    """Slow reference: a bilinear inverse warp per pixel and neighbour, then a median and a displacement search
    per pixel (numpy; OpenCV's warpPerspective quantises its interpolation weights to 1/32)."""
    c, h, w = frame.shape
    warped, cover = [], []
    for n in range(neighbours.shape[0]):
        if not ok[n]:
            continue
        src = neighbours[n].permute(1, 2, 0).numpy().astype(np.float64)
        inv = np.linalg.inv(homs[n].numpy().astype(np.float64))
        wp, cv = np.zeros((h, w, c)), np.zeros((h, w), bool)
        for y in range(h):
            for x in range(w):
                q = inv @ np.array([x, y, 1.0])
                sx, sy = q[0] / q[2], q[1] / q[2]
                if 0 <= sx <= w - 1 and 0 <= sy <= h - 1:
                    x0, y0 = min(int(sx), w - 2), min(int(sy), h - 2)
                    ax, ay = sx - x0, sy - y0
                    wp[y, x] = (1 - ay) * ((1 - ax) * src[y0, x0] + ax * src[y0, x0 + 1]) + ay * (
                        (1 - ax) * src[y0 + 1, x0] + ax * src[y0 + 1, x0 + 1]
                    )
                    cv[y, x] = True
        warped.append(wp)
        cover.append(cv)
    f = frame.permute(1, 2, 0).numpy().astype(np.float64)
    med = f.copy()
    known = np.zeros((h, w), bool)
    for y in range(h):
        for x in range(w):
            vals = [wp[y, x] for wp, cv in zip(warped, cover) if cv[y, x]]
            if vals:
                known[y, x] = True
                v = np.sort(np.array(vals), axis=0)
                med[y, x] = v[(len(vals) - 1) // 2]  # the lower middle value, as torch.median
    p = np.ones((h, w))
    for y in range(h):
        for x in range(w):
            if not known[y, x]:
                continue
            best = min(
                ((f[y, x] - med[min(max(y + dy, 0), h - 1), min(max(x + dx, 0), w - 1)]) ** 2).sum()
                for dy in range(-radius, radius + 1)
                for dx in range(-radius, radius + 1)
            )
            p[y, x] = 1 - np.exp(-best / (2 * sigma**2))
    return p, known


@pytest.mark.parametrize("radius", [0, 1])
def test_local_foreground_against_pixel_loop(radius):
    from torchpose.model.foreground import local_foreground

    g = torch.Generator().manual_seed(1)
    h, w = 14, 18
    frame = torch.rand(3, h, w, generator=g, dtype=torch.float64)
    nb = torch.rand(4, 3, h, w, generator=g, dtype=torch.float64)
    homs = torch.tensor(
        [
            [[1, 0, 1.5], [0, 1, -0.5], [0, 0, 1]],
            [[0.98, 0.03, 0.2], [-0.02, 1.01, 0.7], [0.001, 0, 1]],
            [[1, 0, -2.0], [0, 1, 1.0], [0, 0, 1]],
            [[1, 0, 0.0], [0, 1, 0.0], [0, 0, 1]],
        ],
        dtype=torch.float64,
    )
    ok = torch.tensor([True, True, True, False])
    p = local_foreground(frame[None], nb[None], homs[None], ok[None], radius=radius, sigma=0.2)
    ref, known = _local_foreground_loop(frame, nb, homs, ok, radius, 0.2)
    assert p.shape == (1, h, w)
    # the warp's bilinear weights at the coverage border differ between kornia and OpenCV by rounding: compare
    # where the reference's coverage is the same one pixel around
    inner = known & (cv2.erode(known.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0) | ~known
    assert inner.sum() > 0.5 * h * w
    assert np.abs(p[0].numpy()[inner] - ref[inner]).max() < 1e-6


@pytest.mark.slow
def test_local_foreground_finds_the_walker_on_a_panning_camera():
    from torchpose.model.foreground import local_foreground, neighbour_homographies

    frames, homs, boxes = _homography_sequence()
    t, nbs = 3, [0, 1, 5, 6]
    hom, ok = neighbour_homographies(frames[t : t + 1], frames[nbs][None])
    f = frames.float() / 255
    p = local_foreground(f[t : t + 1], f[nbs][None], hom, ok, radius=2, sigma=0.15)[0]
    x0, y0, x1, y1 = boxes[t]
    inside = torch.zeros_like(p, dtype=torch.bool)
    inside[y0:y1, x0:x1] = True
    assert p[inside].mean() > 0.9
    assert p[~inside].mean() < 0.1
    # uint8 neighbours (converted a block at a time) give the same result as floats
    as_u8 = local_foreground(f[t : t + 1], frames[nbs][None], hom, ok, radius=2, sigma=0.15)[0]
    assert torch.allclose(as_u8, p, atol=1e-6)
    # frames are warped in blocks for memory: the result does not depend on the block size
    many = local_foreground(
        f[[t, t, t]],
        f[nbs][None].expand(3, -1, -1, -1, -1),
        hom.expand(3, -1, -1, -1),
        ok.expand(3, -1),
        radius=2,
        sigma=0.15,
        block=2,
    )
    assert torch.equal(many, p[None].expand(3, -1, -1))
    # without registration the pan itself reads as foreground
    plain = local_foreground(f[t : t + 1], f[nbs][None], torch.eye(3).repeat(1, 4, 1, 1), ok, radius=2, sigma=0.15)[0]
    assert plain[~inside].mean() > 0.5
    with pytest.raises(ValueError, match="radius"):
        local_foreground(f[t : t + 1], f[nbs][None], hom, ok, radius=-1)
    with pytest.raises(ValueError, match="neighbours"):
        local_foreground(f[t : t + 1], f[nbs], hom, ok)
