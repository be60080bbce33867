"""Video-level inference (variant=video, torchpose.temporal.video): the torso chain over the clip, the limbs
given it, the absent state, chunking, and the tracker end to end."""

import math

import pytest
import torch
from omegaconf import OmegaConf

from torchpose.core.body import PARTS, Body
from torchpose.core.config import VariantConfig, load
from torchpose.core.errors import ConfigError
from torchpose.core.types import Rects, Track
from torchpose.eval.metrics import pcp, sticks_from_track
from torchpose.eval.synth import SynthConfig, render_clip
from torchpose.io.video import to_float
from torchpose.model.appearance import fit_appearance
from torchpose.model.motion import MotionParams, motion_log_potential
from torchpose.stage2.detect import Detector
from torchpose.temporal.chain import chain_best
from torchpose.temporal.sequential import make_detector
from torchpose.temporal.video import VideoDetector, torso_transition

HAND = load("track", ["video=x", "preset=hand_set"])
TORSO = PARTS.index("torso")


def _detect_cfg(**over):
    cfg = OmegaConf.create(OmegaConf.to_container(OmegaConf.structured(HAND.detect)))
    for k, v in over.items():
        OmegaConf.update(cfg, k, v)
    return cfg


def _motion(name="bounded_velocity"):
    return load("track", ["video=x", "preset=hand_set", f"motion={name}"]).motion


@pytest.fixture(scope="module")
def clip():
    return render_clip(SynthConfig(num_frames=8, height=160, width=200, person_height=80.0, seed=3, min_visible=0.5))


@pytest.fixture(scope="module")
def oracle(clip):
    frames = to_float(torch.from_numpy(clip.frames).permute(0, 3, 1, 2), "cpu")
    pose = clip.truth[0]
    model = fit_appearance(
        frames[0], pose.rects, pose.present, negatives="background+parts", generator=torch.Generator().manual_seed(0)
    )
    return frames, Body.from_height(80.0), model


def _pcp(track, truth):
    pe, pp = sticks_from_track(track)
    te, tp = sticks_from_track(truth)
    return pcp(pe, pp, te, tp)


def _video(body, model, size, **variant):
    det = Detector(body, model, size, _detect_cfg(num_samples=300))
    return VideoDetector(det, _motion(), VariantConfig("video", **variant))


def test_torso_transition_is_the_motion_potential_transposed():
    g = torch.Generator().manual_seed(0)
    a = Rects(torch.rand(3, 2, generator=g) * 50, torch.zeros(3), torch.full((3,), 30.0), torch.full((3,), 12.0))
    b = Rects(torch.rand(4, 2, generator=g) * 50, torch.zeros(4), torch.full((4,), 30.0), torch.full((4,), 12.0))
    p = MotionParams("bounded_velocity", v_max=20.0, epsilon=0.01)
    tr = torso_transition(a, b, p)
    assert tr.shape == (3, 4)
    ref = motion_log_potential(a[None], b[None], p, "torso")[0]  # (Kc, Kp)
    assert torch.equal(tr, ref.T)
    d = (a.center[:, None] - b.center[None]).norm(dim=-1)
    assert torch.equal(tr == 0, d <= 20.0)


def test_video_tracks_the_synthetic_walk_with_the_chain_best_torso(clip, oracle):
    """Two chunks, one video: each frame's torso is the chain's candidate, and the walk is tracked."""
    frames, body, model = oracle
    vd = _video(body, model, frames.shape[-2:])
    g = torch.Generator().manual_seed(0)
    chunks = [vd.evidence(frames[:3], None, g), vd.evidence(frames[3:], None, g)]
    torso, score = vd.torso_track(chunks)
    assert torso.shape == (len(frames),) and float(score) > -math.inf
    dets = vd.decode(chunks, torch.Generator().manual_seed(1))
    assert [len(d.track) for d in dets] == [3, 5]
    out = Track.cat([d.track for d in dets])
    for t in range(len(frames)):
        c, r = (chunks[0], t) if t < 3 else (chunks[1], t - 3)
        k = int(torso[t])
        assert k >= 0
        assert torch.allclose(out.rects.center[t, TORSO], c.torso.center[r, k])
    assert out.present[:, TORSO].all()
    rates = _pcp(out, clip.truth)
    assert rates.rates["torso"] == 1.0 and rates.overall >= 0.7, rates.rates
    assert chunks[0].bytes_per_frame > 0


def test_frames_without_the_person_are_absent(clip, oracle):
    frames, body, model = oracle
    grey = torch.full((3, 3) + tuple(frames.shape[-2:]), 0.55)
    seq = torch.cat([frames[:5], grey])  # the person leaves after frame 4
    vd = _video(body, model, seq.shape[-2:])
    out = vd(seq, None, torch.Generator().manual_seed(0))
    assert out.track.present[:5, TORSO].all()
    assert not out.track.present[5:].any()


def test_absent_cost_decides_weak_frames(clip, oracle):
    """A frame whose best torso has a low posterior is absent when the absent state is cheap enough."""
    frames, body, model = oracle
    vd = _video(body, model, frames.shape[-2:])
    g = torch.Generator().manual_seed(0)
    c = vd.evidence(frames, None, g)
    torso, _ = vd.torso_track([c])
    assert (torso >= 0).all()
    cheap = _video(body, model, frames.shape[-2:], absent=-100.0, enter=0.0, leave=0.0)  # absent pays +100
    torso2, _ = cheap.torso_track([c])
    assert (torso2 < 0).all()


def test_chain_links_frames_through_the_motion_model(clip, oracle):
    """The torso track is chain_best over the chunk's evidence; a far candidate made the best of one frame is not
    taken (the jump there and back costs more than it gains), and without a motion model it is."""
    frames, body, model = oracle
    vd = _video(body, model, frames.shape[-2:])
    c = vd.evidence(frames, None, torch.Generator().manual_seed(0))
    rects, unary = c.torso, c.torso_logp.clone()
    v = vd.variant
    tr = lambda t: torso_transition(rects[t - 1], rects[t], vd.motion)  # noqa: E731
    path, score = chain_best(unary, tr, -v.absent, v.enter, v.leave)
    torso, s2 = vd.torso_track([c])
    assert torch.equal(path, torso) and float(score) == pytest.approx(float(s2))
    # a candidate of frame 3 moved 60 px away from the track and made the frame's best
    t = 3
    valid = torch.isfinite(unary[t])
    far = int(next(k for k in valid.nonzero().squeeze(1).tolist() if k != int(path[t])))
    centre = rects.center.clone()
    centre[t, far] += torch.tensor([60.0, 0.0])
    rects = Rects(centre, rects.angle, rects.length, rects.width)
    gap = torch.minimum(
        (centre[t, far] - centre[t - 1, path[t - 1]]).norm(), (centre[t, far] - centre[t + 1, path[t + 1]]).norm()
    )
    assert float(gap) > float(vd.motion.v_max)  # a jump there and back for the bounded velocity model
    unary[t] = torch.where(valid, unary[t] - 1.0, unary[t])
    unary[t, far] = 0.0
    moved, _ = chain_best(unary, tr, -v.absent, v.enter, v.leave)
    assert int(moved[t]) != far and int(unary[t].argmax()) == far
    still = lambda t: torch.zeros_like(tr(t))  # noqa: E731
    free, _ = chain_best(unary, still, -v.absent, v.enter, v.leave)
    assert int(free[t]) == far


def test_variant_video_config():
    cfg = load("track", ["video=x", "variant=video"])
    assert cfg.variant.name == "video"
    assert (cfg.variant.absent, cfg.variant.enter, cfg.variant.leave) == (
        VariantConfig.absent,
        VariantConfig.enter,
        VariantConfig.leave,
    )
    assert load("track", ["video=x", "variant=video", "variant.enter=5"]).variant.enter == 5.0
    with pytest.raises(ConfigError, match="variant.enter"):
        load("track", ["video=x", "variant=video", "variant.enter=nan"])


def test_factory_builds_the_video_detector(oracle):
    frames, body, model = oracle
    det = make_detector(body, model, frames.shape[-2:], _detect_cfg(), "cpu", _motion(), VariantConfig("video"))
    assert isinstance(det, VideoDetector) and det.variant.name == "video"
    det = make_detector(body, model, frames.shape[-2:], _detect_cfg(), "cpu", _motion(), "video")
    assert isinstance(det, VideoDetector)


@pytest.mark.slow
def test_tracker_runs_variant_video(tmp_path):
    from torchpose.core.config import compose
    from torchpose.eval.synth import write_clip
    from torchpose.tracker import Tracker

    clip = render_clip(SynthConfig(num_frames=16, min_visible=0.5))
    path = write_clip(clip, tmp_path / "walk.mp4")
    cfg = compose(
        "track",
        [
            f"video={path}",
            f"output_dir={tmp_path}",
            "chunk_size=8",
            "processing.input_person_height=120",
            "variant=video",
        ],
    )
    res = Tracker(cfg).track(path, keep_samples=True)
    assert len(res.track) == 16 and len(res.stages["detect"]) == 2
    r = _pcp(res.track, clip.truth)
    assert r.rates["torso"] >= 0.95 and r.overall >= 0.65, r.rates


def test_frames_without_a_pose_at_the_learned_size_search_the_other_factors(clip, oracle):
    """A body too small for the person: the base factor finds no valid configuration, the frame is prepared at
    the other factor (the true size) and tracked there."""
    frames, _, model = oracle
    small = Body.from_height(50.0)
    det = Detector(small, model, frames.shape[-2:], _detect_cfg(num_samples=300, scale_factors=[1.0, 80.0 / 50.0]))
    vd = VideoDetector(det, _motion(), VariantConfig("video"))
    c = vd.evidence(frames, None, torch.Generator().manual_seed(0))
    searched = [t for t, (k, _) in enumerate(c.frames) if k != 0]
    assert searched and sorted(c.preps) == [0, 1] and c.preps[1][0] == 1
    assert [r for k, r in c.frames if k == 1] == list(range(len(searched)))
    out = vd.decode([c], torch.Generator().manual_seed(1))[0]
    assert out.track.present[searched, TORSO].all()
    assert _pcp(out.track[torch.tensor(searched)], clip.truth[torch.tensor(searched)]).rates["torso"] == 1.0
    # with the learned size alone those frames have no torso
    alone = VideoDetector(
        Detector(small, model, frames.shape[-2:], _detect_cfg(num_samples=300, scale_factors=[1.0])),
        _motion(),
        VariantConfig("video"),
    )
    assert not alone(frames, None, torch.Generator().manual_seed(0)).track.present[searched, TORSO].any()
