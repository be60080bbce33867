"""Appearance pooled over several stylised detections (build.pool): the pooled fit, the agreement test and model
building with it."""

import pytest
import torch

from torchpose.core.config import PoolConfig, load
from torchpose.core.errors import ConfigError
from torchpose.core.types import Pose, Rects
from torchpose.eval.synth import SynthConfig, render_clip, write_clip
from torchpose.io.video import VideoSource, to_float
from torchpose.model.appearance import PART_TYPE_INDEX, fit_appearance, fit_appearance_pooled, part_probability_maps
from torchpose.ops.raster import rect_masks
from torchpose.stage1.build import build_model
from torchpose.stage1.pool import agreement, part_agreement, part_pixels


@pytest.fixture(scope="module")
def clip():
    return render_clip(SynthConfig(num_frames=6, height=160, width=200, person_height=80.0, seed=3, min_visible=0.5))


def _frames(clip):
    return to_float(torch.from_numpy(clip.frames).permute(0, 3, 1, 2), "cpu")


def test_pooled_fit_of_one_frame_is_the_one_frame_fit(clip):
    f = _frames(clip)
    t = clip.truth
    a = fit_appearance(f[0], t.rects[0], t.present[0], generator=torch.Generator().manual_seed(0))
    b = fit_appearance_pooled(f[:1], t.rects[:1], t.present[:1], generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(a.weights, b.weights)
    assert torch.equal(a.fitted, b.fitted)


def test_pooled_fit_weights_frames(clip):
    """A frame of weight 0 adds nothing; two frames give a model between the two one-frame ones."""
    f = _frames(clip)
    t = clip.truth
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    one = fit_appearance(f[0], t.rects[0], t.present[0], generator=g())
    zero = fit_appearance_pooled(f[:2], t.rects[:2], t.present[:2], torch.tensor([1.0, 0.0]), generator=g())
    torch.testing.assert_close(one.weights, zero.weights, rtol=1e-4, atol=1e-4)
    both = fit_appearance_pooled(f[:2], t.rects[:2], t.present[:2], generator=g())
    assert not torch.allclose(both.weights, one.weights, atol=1e-3)
    with pytest.raises(ValueError, match="frame_weights"):
        fit_appearance_pooled(f[:2], t.rects[:2], t.present[:2], torch.tensor([1.0, -1.0]))
    with pytest.raises(ValueError, match="poses and present"):
        fit_appearance_pooled(f[:2], t.rects[:1], t.present[:1])


def test_agreement_tells_the_person_from_a_wrong_pose(clip):
    f = _frames(clip)
    t = clip.truth
    model = fit_appearance(f[0], t.rects[0], t.present[0], generator=torch.Generator().manual_seed(0))
    right = Pose(t.rects[3], t.score[3], t.present[3], 3)
    assert agreement(f[3], right, model) > 0.6
    # the same pose moved off the person, onto the background
    r = t.rects[3]
    off = Rects(r.center + torch.tensor([80.0, 0.0]), r.angle, r.length, r.width)
    wrong = Pose(off, t.score[3], t.present[3], 3)
    assert agreement(f[3], wrong, model) < 0.4
    nothing = Pose(r, t.score[3], torch.zeros_like(t.present[3]), 3)
    assert agreement(f[3], nothing, model) == 0.0


def test_part_agreement_from_gathered_pixels_equals_the_probability_maps(clip):
    """The gathered pixels give each part the mean of its own type's probability map over its mask."""
    f, t = _frames(clip), clip.truth
    model = fit_appearance(f[0], t.rects[0], t.present[0], generator=torch.Generator().manual_seed(0))
    pose = Pose(t.rects[5], t.score[5], t.present[5], 5)
    got = part_agreement(part_pixels(f[5], pose, model.space), None, model)
    prob = part_probability_maps(f[5][None], model)[0]
    masks = rect_masks(pose.rects, f.shape[-2], f.shape[-1])
    want = torch.stack([prob[PART_TYPE_INDEX[p]][masks[p]].mean() for p in range(10)])
    want = torch.where(pose.present, want, torch.full_like(want, float("nan")))
    assert not bool(pose.present.all())  # a part outside the mask: NaN
    assert torch.allclose(got, want, atol=1e-5, equal_nan=True)
    assert torch.allclose(got, part_agreement(f[5], pose, model), equal_nan=True)


def test_pool_config():
    assert load("track", ["video=x"]).build.pool.frames == PoolConfig.frames
    with pytest.raises(ConfigError, match="build.pool.frames"):
        load("track", ["video=x", "build.pool.frames=0"])
    with pytest.raises(ConfigError, match="build.pool.agree"):
        load("track", ["video=x", "build.pool.agree=1.5"])


@pytest.mark.slow
def test_build_pools_agreeing_detections(tmp_path):
    clip = render_clip(SynthConfig(num_frames=24))
    path = write_clip(clip, tmp_path / "walk.mp4")
    cfg = load("build", [f"video={path}", "build.max_frames=12", "build.scale_factors=[1.0]", "build.pool.frames=3"])
    res = build_model(VideoSource(path), cfg, 1.0)
    assert res.pooled[0] == res.best_frame and len(res.pooled) == 3 and len(set(res.pooled)) == 3
    found = {r["index"] for r in res.frame_scores if r["found"]}
    assert set(res.pooled) <= found
    alone = build_model(
        VideoSource(path),
        load("build", [f"video={path}", "build.max_frames=12", "build.scale_factors=[1.0]", "build.pool.frames=1"]),
        1.0,
    )
    assert alone.pooled == [alone.best_frame] and alone.best_frame == res.best_frame
    assert not torch.allclose(alone.appearance.weights, res.appearance.weights)
    # nobody agrees at agree=1: the chosen detection alone
    strict = build_model(
        VideoSource(path),
        load(
            "build",
            [
                f"video={path}",
                "build.max_frames=12",
                "build.scale_factors=[1.0]",
                "build.pool.frames=3",
                "build.pool.agree=1.0",
            ],
        ),
        1.0,
    )
    assert strict.pooled == [strict.best_frame]
    torch.testing.assert_close(strict.appearance.weights, alone.appearance.weights)
