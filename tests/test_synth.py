"""Tests of torchpose.eval.synth: the synthetic puppet clips and their exact ground truth."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from torchpose.core.body import PARTS, Body, part_type
from torchpose.core.errors import ConfigError, InputError
from torchpose.core.types import Rects
from torchpose.eval import synth
from torchpose.eval.synth import (
    DEFAULT_COLOURS,
    SynthClip,
    SynthConfig,
    render_clip,
    walking_pose,
    write_clip,
)
from torchpose.io.poses import read_poses

# (child, parent) pairs of the puppet: every child's proximal end is at its hinge on the parent
CHAIN = [(1, 0), (2, 0), (3, 2), (4, 0), (5, 4), (6, 0), (7, 6), (8, 0), (9, 8)]
SMALL = dict(height=96, width=128, person_height=48.0, num_frames=6, clutter=3)
CLEAN = dict(noise_std=0.0, clutter=0, motion_blur=False)


def part(r: Rects, p: int) -> Rects:
    """Part ``p`` of rects ``(..., 10)`` (Rects indexing with ``...`` would also index the centre's xy)."""
    return Rects(r.center[..., p, :], r.angle[..., p], r.length[..., p], r.width[..., p])


def chain_error(rects: Rects, body: Body) -> float:
    r = rects.to(dtype=torch.float64)
    e = r.ends()
    return max(float((e[..., c, 0, :] - body.joint(part(r, p), c).double()).abs().max()) for c, p in CHAIN)


def pixel_grid(H: int, W: int) -> torch.Tensor:
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    return torch.stack([xs, ys], -1).reshape(-1, 2)


def shrink(r: Rects, along: float, across: float) -> Rects:
    return Rects(r.center, r.angle, r.length * along, r.width * across)


def grow(r: Rects, px: float) -> Rects:
    return Rects(r.center, r.angle, r.length + 2 * px, r.width + 2 * px)


# --- smoke, shapes, determinism -----------------------------------------------------------------------------


def test_shapes_and_dtypes():
    clip = render_clip(SynthConfig(**SMALL))
    assert isinstance(clip, SynthClip) and len(clip) == 6
    assert clip.frames.shape == (6, 96, 128, 3) and clip.frames.dtype == np.uint8
    t = clip.truth
    assert t.rects.shape == (6, 10) and t.rects.center.dtype == torch.float32
    assert t.present.dtype == torch.bool and bool(t.present.all())
    assert torch.equal(t.score, torch.ones(6, 10))
    assert torch.equal(t.index, torch.arange(6))
    assert clip.fps == 25.0 and clip.config == SynthConfig(**SMALL)
    assert clip.frames.std() > 10  # not blank


def test_default_clip_renders_fast_enough_and_person_inside():
    import time

    t0 = time.perf_counter()
    clip = render_clip()
    dt = time.perf_counter() - t0
    assert clip.frames.shape == (48, 240, 320, 3)
    assert dt < 10.0, f"default clip took {dt:.2f} s"  # a generous bound for a loaded CI machine
    c = clip.truth.rects.corners()
    assert bool(clip.truth.present.all())
    assert float(c[..., 0].min()) >= 0 and float(c[..., 0].max()) <= 319
    assert float(c[..., 1].min()) >= 0 and float(c[..., 1].max()) <= 239


def test_deterministic_and_seeded():
    cfg = SynthConfig(**SMALL)
    a, b = render_clip(cfg), render_clip(cfg)
    assert np.array_equal(a.frames, b.frames)
    c = render_clip(SynthConfig(**dict(SMALL, seed=1)))
    assert not np.array_equal(a.frames, c.frames)
    # the seed draws background and noise only: the motion is the same
    assert torch.equal(a.truth.rects.center, c.truth.rects.center)


@pytest.mark.parametrize("motion", synth.MOTIONS)
def test_every_motion_renders_inside_the_frame(motion):
    clip = render_clip(SynthConfig(motion=motion, height=120, width=160, person_height=60.0, num_frames=40, clutter=2))
    assert bool(clip.truth.present.all())
    c = clip.truth.rects.corners()
    assert float(c[..., 0].min()) >= -1 and float(c[..., 0].max()) <= 160
    assert float(c[..., 1].min()) >= -1 and float(c[..., 1].max()) <= 120


# --- truth geometry -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("motion", synth.MOTIONS)
def test_truth_joints_chain_and_sizes(motion):
    cfg = SynthConfig(motion=motion, num_frames=30, clutter=0)
    clip = render_clip(cfg)
    body = Body.from_height(cfg.person_height)
    assert chain_error(clip.truth.rects, body) < 1e-4
    assert torch.allclose(clip.truth.rects.length, body.length.expand(30, 10), atol=1e-4)
    assert torch.allclose(clip.truth.rects.width, body.width.expand(30, 10), atol=1e-4)


def test_chain_error_detects_a_broken_joint():
    body = Body.from_height(120.0)
    r = walking_pose(0.0, body, (160.0, 150.0), dtype=torch.float64)
    assert chain_error(r, body) < 1e-9
    moved = Rects(r.center.clone(), r.angle, r.length, r.width)
    moved.center[7, 0] += 0.01  # lower_leg_1 detached by 0.01 px
    assert chain_error(moved, body) > 5e-3


def test_walking_pose_known_geometry():
    body = Body.from_height(120.0)
    hip = (160.0, 150.0)
    r = walking_pose(0.0, body, hip, dtype=torch.float64)
    e = r.ends()
    # the hip joint is where asked; the torso is upright (neck above pelvis) within a few degrees
    assert torch.allclose(e[6, 0], torch.tensor(hip, dtype=torch.float64), atol=1e-9)
    assert abs(math.degrees(float(r.angle[0])) - 90) < 8
    assert float(e[1, 1, 1]) < float(e[1, 0, 1]) < float(e[0, 1, 1])  # head top above neck above pelvis
    # mid-stride: left leg forward (walking right), right leg back, ankles well apart, below the hip
    assert float(e[7, 1, 0]) > hip[0] + 15 and float(e[9, 1, 0]) < hip[0] - 15
    assert float(e[7, 1, 1]) > hip[1] + 40 and float(e[9, 1, 1]) > hip[1] + 40
    # elbows nearly straight (the stylised pose): bend under 30 degrees
    for ua, la in ((2, 3), (4, 5)):
        bend = abs(math.degrees(float(r.angle[la] - r.angle[ua])))
        assert bend < 30
    # periodic, and mirrored for the other direction
    r1 = walking_pose(1.0, body, hip, dtype=torch.float64)
    assert torch.allclose(r.center, r1.center, atol=1e-9)
    m = walking_pose(0.0, body, hip, direction=-1, dtype=torch.float64)
    assert torch.allclose(m.center[:, 0], 2 * hip[0] - r.center[:, 0], atol=1e-9)
    assert torch.allclose(m.center[:, 1], r.center[:, 1], atol=1e-9)
    # standing: the two legs coincide
    s = walking_pose(0.3, body, hip, amplitude=0.0, dtype=torch.float64)
    assert torch.allclose(s.center[7], s.center[9], atol=1e-9)
    with pytest.raises(ValueError):
        walking_pose(0.0, body, hip, direction=0)


def test_walk_scissor_at_mid_stride():
    cfg = SynthConfig(num_frames=30, **CLEAN)
    clip = render_clip(cfg)
    e = clip.truth.rects.ends()
    sep = (e[:, 7, 1, 0] - e[:, 9, 1, 0]).abs()  # horizontal distance between the two ankles
    assert float(sep[0]) > 0.3 * cfg.person_height  # frame 0 is mid-stride
    assert float(sep.max()) > 0.3 * cfg.person_height and float(sep.min()) < 0.1 * cfg.person_height  # legs cross
    # one gait cycle ~ fps frames: the scissor is open again about a cycle later
    assert float(sep[25]) > 0.25 * cfg.person_height
    # and the legs really are drawn there: the ankle end of each lower leg has the lower-leg colour
    img = clip.frames[0].astype(np.float64)
    for p in (7, 9):
        a, b = e[0, p, 0].numpy(), e[0, p, 1].numpy()
        x, y = np.round(a + 0.85 * (b - a)).astype(int)
        assert np.abs(img[y, x] - DEFAULT_COLOURS["lower_leg"]).max() < 30


@pytest.mark.parametrize("direction", [1, -1])
def test_person_moves_in_walk_direction(direction):
    T = 20
    cfg = SynthConfig(direction=direction, num_frames=T, **CLEAN)
    clip = render_clip(cfg)
    x = clip.truth.rects.center[:, 0, 0]
    dx = torch.diff(x)
    assert bool((dx * direction > 0).all())
    expected = 0.8 * cfg.person_height / cfg.fps * (T - 1)  # 2 strides per 1-s gait cycle
    assert abs(float(x[-1] - x[0]) * direction - expected) < 0.05 * expected

    # in the pixels: the centroid of torso-coloured pixels moves the same way
    def centroid(f):
        m = np.abs(f.astype(np.float64) - DEFAULT_COLOURS["torso"]).max(-1) < 25
        return np.nonzero(m)[1].mean()

    assert (centroid(clip.frames[-1]) - centroid(clip.frames[0])) * direction > 0.8 * expected
    # twice the speed, twice the distance (no border reached in 20 frames)
    fast = render_clip(SynthConfig(direction=direction, num_frames=T, speed=2.0, **CLEAN))
    x2 = fast.truth.rects.center[:, 0, 0]
    assert abs(float(x2[-1] - x2[0]) * direction - 2 * expected) < 0.05 * 2 * expected


def test_fast_motion_moves_more_than_a_torso_width_per_frame():
    cfg = SynthConfig(motion="fast", num_frames=24, clutter=0)
    clip = render_clip(cfg)
    step = torch.diff(clip.truth.rects.center[:, 0, 0]).abs()
    torso_w = Body.from_height(cfg.person_height).size("torso")[1]
    assert float((step >= torso_w).float().mean()) >= 0.75  # turning at a border shortens a few steps
    assert bool(clip.truth.present.all())


def test_turn_reverses_direction():
    clip = render_clip(SynthConfig(motion="turn", num_frames=40, clutter=0))
    x = clip.truth.rects.center[:, 0, 0]
    assert float(x[12] - x[0]) > 20 and float(x[-1] - x[-13]) < -20
    # the person faces the way it walks: the head tilts forward, so the head top's offset from the neck flips
    e = clip.truth.rects.ends()
    assert float(e[0, 1, 1, 0] - e[0, 1, 0, 0]) > 0 and float(e[-1, 1, 1, 0] - e[-1, 1, 0, 0]) < 0


def test_arm_swing_and_jump():
    body = Body.from_height(120.0)
    arm = render_clip(SynthConfig(motion="arm_swing", num_frames=40, clutter=0))
    e = arm.truth.rects.ends()
    v = e[:, 2, 1] - e[:, 2, 0]  # upper_arm_1, walking right: forward = +x
    from_down = torch.rad2deg(torch.atan2(v[:, 0], v[:, 1]))
    assert float(from_down.max()) > 100  # sweeps up past horizontal
    assert float(arm.truth.rects.center[:, 0, 0].std()) < 1e-3  # stands still
    jump = render_clip(SynthConfig(motion="jump", num_frames=30, clutter=0))
    y = jump.truth.rects.center[:, 0, 1]
    assert float(y[0] - y.min()) > 0.25 * 120  # the body rises by more than a quarter of its height
    top = int(torch.argmin(y))
    knee = torch.rad2deg(jump.truth.rects.angle[top, 6] - jump.truth.rects.angle[top, 7]).abs()
    assert float(knee) > 60  # tucked legs in flight
    assert chain_error(jump.truth.rects, body) < 1e-4


# --- pixels agree with the truth ------------------------------------------------------------------------------


def test_truth_rectangles_cover_the_part_colours():
    cfg = SynthConfig(num_frames=3, **CLEAN)
    clip = render_clip(cfg)
    pts = pixel_grid(cfg.height, cfg.width)
    r = clip.truth.rects[0]
    # back to front when walking right (left side near): far arm, far leg, near leg, torso, head, near arm
    order = [4, 5, 8, 9, 6, 7, 0, 1, 2, 3]
    img = clip.frames[0].reshape(-1, 3).astype(np.float64)
    grown = grow(r, 2.0).contains(pts.expand(10, -1, -1))  # (10, H*W)
    core = shrink(r, 0.8, 0.6).contains(pts.expand(10, -1, -1))
    checked = 0
    for k, p in enumerate(order):
        if p == 1:
            continue  # head: skin and hair
        inside = core[p].clone()
        for q in order[k + 1 :]:
            inside &= ~grown[q]
        if int(inside.sum()) < 8:
            continue  # hidden behind later parts
        mean = img[inside.numpy()].mean(0)
        ref = np.asarray(DEFAULT_COLOURS[part_type(PARTS[p])], dtype=np.float64)
        assert np.abs(mean - ref).max() < 0.12 * 255, (PARTS[p], mean, ref)
        checked += 1
    assert checked >= 8
    # outside the person the image is background, not the shirt colour
    person = grow(r, 3.0).contains(pts.expand(10, -1, -1)).any(0)
    bg = img[(~person).numpy()]
    shirt = np.abs(bg - DEFAULT_COLOURS["torso"]).max(-1) < 20
    assert shirt.mean() < 0.01


@pytest.mark.parametrize("direction", [1, -1])
def test_near_arm_is_drawn_over_the_torso(direction):
    # walking right the left side (_1) faces the camera, walking left the right side (_2) does
    clip = render_clip(SynthConfig(direction=direction, num_frames=1, **CLEAN))
    pts = pixel_grid(240, 320)[None]
    r = clip.truth.rects[0]
    img = clip.frames[0].reshape(-1, 3).astype(np.float64)
    near, far = (2, 4) if direction > 0 else (4, 2)
    torso = shrink(r[0], 0.9, 0.9).contains(pts)[0]
    on_near = torso & shrink(r[near], 0.8, 0.5).contains(pts)[0]
    on_far = torso & shrink(r[far], 0.8, 0.5).contains(pts)[0] & ~grow(r[near], 2).contains(pts)[0]
    assert int(on_near.sum()) > 10 and int(on_far.sum()) > 10
    sleeve, shirt = DEFAULT_COLOURS["upper_arm"], DEFAULT_COLOURS["torso"]
    assert np.abs(img[on_near.numpy()].mean(0) - sleeve).max() < 30  # near sleeve in front of the shirt
    assert np.abs(img[on_far.numpy()].mean(0) - shirt).max() < 30  # far sleeve hidden behind it


def test_colour_override_and_torso_arms():
    assert hash(SynthConfig(colours={"torso": (1, 2, 3)})) == hash(SynthConfig())  # still hashable
    base = dict(num_frames=2, **CLEAN)
    red = render_clip(SynthConfig(colours={"torso": (255, 0, 0)}, **base))
    pts = pixel_grid(240, 320)
    r = red.truth.rects[0]
    inside = shrink(r[0], 0.8, 0.6).contains(pts[None])[0]
    inside &= ~grow(r[2], 2).contains(pts[None])[0] & ~grow(r[3], 2).contains(pts[None])[0]
    mean = red.frames[0].reshape(-1, 3)[inside.numpy()].mean(0)
    assert mean[0] > 200 and mean[1] < 30 and mean[2] < 30
    ta = render_clip(SynthConfig(distractor="torso_arms", **base))
    ua = shrink(ta.truth.rects[0][2], 0.7, 0.5).contains(pts[None])[0]  # near upper arm (drawn on top)
    mean = ta.frames[0].reshape(-1, 3)[ua.numpy()].mean(0)
    assert np.abs(mean - DEFAULT_COLOURS["torso"]).max() < 0.12 * 255
    assert np.abs(mean - DEFAULT_COLOURS["upper_arm"]).max() > 60


def test_distractors_change_the_image_not_the_truth():
    base = dict(num_frames=12, clutter=4)
    none = render_clip(SynthConfig(**base))
    for d in ("puppet", "torso_arms", "lookalike"):
        other = render_clip(SynthConfig(distractor=d, **base))
        assert not np.array_equal(none.frames, other.frames), d
        assert torch.equal(none.truth.rects.center, other.truth.rects.center)
    # the second person adds its yellow shirt somewhere in the picture
    pup = render_clip(SynthConfig(distractor="puppet", **dict(base, **CLEAN)))
    yellow = np.abs(pup.frames.astype(np.float64) - synth.DISTRACTOR_COLOURS["torso"]).max(-1) < 25
    assert yellow.reshape(12, -1).sum(1).min() > 50


def test_lookalike_is_a_second_figure_in_the_same_shirt_jumping_on_the_spot():
    base = dict(num_frames=30, motion="fast", **CLEAN)
    W = SynthConfig().width
    none, look = render_clip(SynthConfig(**base)), render_clip(SynthConfig(distractor="lookalike", **base))
    blue = lambda f: np.abs(f.astype(np.float64) - DEFAULT_COLOURS["torso"]).max(-1) < 25  # noqa: E731
    extra = blue(look.frames) & ~blue(none.frames)  # (T, H, W): the team-mate's shirt where the walker is not
    ys, xs = [], []
    for t in range(30):
        yy, xx = np.nonzero(extra[t])
        if len(xx) > 100:  # not hidden behind the walker
            ys.append(yy.mean())
            xs.append(xx.mean())
    assert len(xs) > 20
    assert abs(np.median(xs) - 0.75 * W) < 0.05 * W  # on the spot at 3/4 of the width
    assert np.ptp(xs) < 0.05 * W and np.ptp(ys) > 10  # it does not walk; it jumps
    left = render_clip(SynthConfig(distractor="lookalike", direction=-1, **base))
    xx = np.nonzero(blue(left.frames[0]) & ~blue(render_clip(SynthConfig(direction=-1, **base)).frames[0]))[1]
    assert abs(xx.mean() - 0.25 * W) < 0.05 * W


def test_parts_outside_the_image_are_not_present():
    # a person far taller than the frame: torso and head are above the top edge, the lower legs inside
    clip = render_clip(SynthConfig(height=60, width=200, person_height=240.0, num_frames=3, clutter=0))
    pr = clip.truth.present
    assert not bool(pr[:, 0].any()) and not bool(pr[:, 1].any())
    assert bool(pr[:, 7].all()) and bool(pr[:, 9].all())
    assert torch.equal(clip.truth.score, pr.float())


def test_inside_matches_a_polygon_intersection_reference():
    rng = np.random.default_rng(3)
    H, W, N = 50, 70, 400
    rows = np.stack(
        [
            rng.uniform(-40, 110, N),
            rng.uniform(-40, 90, N),
            rng.uniform(-np.pi, np.pi, N),
            rng.uniform(2, 40, N),
            rng.uniform(2, 15, N),
        ],
        1,
    )
    got = synth._inside(rows, H, W)
    image = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [W - 0.5, H - 0.5], [-0.5, H - 0.5]], np.float32)
    corners = synth._corners(rows).astype(np.float32)
    ref = []
    for c in corners:
        area, _ = cv2.intersectConvexConvex(c, image)
        ref.append(area > 1e-6)
    ref = np.array(ref)
    assert ref.any() and not ref.all()
    assert np.array_equal(got, ref)


# --- bad input ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad",
    [
        {"motion": "moonwalk"},
        {"distractor": "ghost"},
        {"direction": 0},
        {"num_frames": 0},
        {"person_height": -5.0},
        {"fps": 0.0},
        {"speed": 0.0},
        {"noise_std": -1.0},
        {"clutter": -1},
        {"height": 8},
        {"colours": {"hat": (1, 2, 3)}},
        {"colours": {"torso": (300, 0, 0)}},
    ],
)
def test_bad_config_raises_value_error(bad):
    with pytest.raises(ValueError) as info:
        render_clip(SynthConfig(**dict(SMALL, **bad)))
    assert isinstance(info.value, ConfigError)  # reported as one line by the command line


# --- writing --------------------------------------------------------------------------------------------------


def assert_truth_file(path, clip):
    pf = read_poses(path)
    assert pf.truth and pf.width == clip.frames.shape[2] and pf.height == clip.frames.shape[1]
    assert pf.fps == pytest.approx(clip.fps)
    a, b = pf.track, clip.truth
    assert torch.equal(a.present, b.present) and torch.equal(a.index, b.index)
    assert torch.allclose(a.rects.center, b.rects.center, atol=1e-3)
    # poses.json stores ends to 3 decimals: centres within 5e-4, lengths (from two rounded ends) within 1.5e-3
    assert torch.allclose(a.rects.length, b.rects.length, atol=1.5e-3)
    assert torch.allclose(a.rects.width, b.rects.width, atol=1e-3)
    d = torch.remainder(a.rects.angle - b.rects.angle + math.pi, 2 * math.pi) - math.pi
    assert float(d.abs().max()) < 1e-3  # radians; parts are > 2 px long here


def test_write_frames_folder_round_trip(tmp_path):
    clip = render_clip(SynthConfig(**SMALL))
    out = tmp_path / "clip"
    out.mkdir()
    cv2.imwrite(str(out / "00042.png"), np.zeros((4, 4, 3), np.uint8))  # a stale frame of an older, longer clip
    assert write_clip(clip, out) == out
    names = sorted(p.name for p in out.iterdir())
    assert names == [f"{i:05d}.png" for i in range(6)] + ["truth.json"]
    for i in range(6):
        back = cv2.imread(str(out / f"{i:05d}.png"))[..., ::-1]
        assert np.array_equal(back, clip.frames[i])  # PNG is lossless, and RGB order is kept
    assert_truth_file(out / "truth.json", clip)


@pytest.mark.parametrize("ext", [".mp4", ".avi"])
def test_write_video_round_trip(tmp_path, ext):
    clip = render_clip(SynthConfig(**dict(SMALL, num_frames=8)))
    path = tmp_path / "videos" / f"walk{ext}"
    custom = tmp_path / "gt" / "walk.json"
    assert write_clip(clip, path, truth_path=custom) == path
    cap = cv2.VideoCapture(str(path))
    try:
        frames = []
        while True:
            ok, f = cap.read()
            if not ok:
                break
            frames.append(f[..., ::-1])
    finally:
        cap.release()
    assert len(frames) == 8
    assert frames[0].shape == (96, 128, 3)
    err = np.abs(frames[3].astype(np.float64) - clip.frames[3]).mean()
    assert err < 12, err  # lossy, but the same picture in the same (RGB) channel order
    swapped = np.abs(frames[3].astype(np.float64) - clip.frames[3][..., ::-1]).mean()
    assert swapped > err
    assert_truth_file(custom, clip)
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]  # no temporary files left
    # default truth location: beside the video
    write_clip(clip, path)
    assert_truth_file(path.parent / "truth.json", clip)


def test_write_video_that_cannot_open_raises(tmp_path, monkeypatch):
    class Closed:
        def __init__(self, *a, **k):
            pass

        def isOpened(self):
            return False

        def release(self):
            pass

    monkeypatch.setattr(synth.cv2, "VideoWriter", Closed)
    clip = render_clip(SynthConfig(**SMALL))
    with pytest.raises(InputError):
        write_clip(clip, tmp_path / "x.mp4")
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_write_frames_onto_a_file_raises(tmp_path):
    f = tmp_path / "not_a_folder"
    f.write_text("x")
    with pytest.raises(InputError):
        write_clip(render_clip(SynthConfig(**SMALL)), f)
