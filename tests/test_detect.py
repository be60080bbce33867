"""Stage 2 (detection): the Detector on synthetic frames with an appearance model fitted on the true pose,
its units, configs, empty scenes, the temporal variants' wiring, and the tracker end to end."""

import math

import pytest
import torch
from omegaconf import OmegaConf

from torchpose.core.body import PARTS, Body
from torchpose.core.config import DetectConfig, load, typed
from torchpose.core.errors import ConfigError
from torchpose.core.types import Candidates, Rects
from torchpose.eval.metrics import pcp, sticks_from_track
from torchpose.eval.synth import SynthConfig, render_clip
from torchpose.io.video import to_float
from torchpose.model.appearance import fit_appearance
from torchpose.stage2.detect import Detector, detect_unary
from torchpose.stage2.filters import PartFilters
from torchpose.temporal.sequential import SequentialDetector, TemporalState, make_detector, predicted

#: The hand-set values of preset=hand_set: the detect section and motion models of these tests.
HAND = load("track", ["video=x", "preset=hand_set"])


def _detect_cfg(**over):
    cfg = OmegaConf.create(OmegaConf.to_container(OmegaConf.structured(HAND.detect)))
    for k, v in over.items():
        OmegaConf.update(cfg, k, v)
    return cfg


def _motion(name: str):
    """The ``motion`` config of ``motion=name`` with preset=hand_set."""
    return load("track", ["video=x", "preset=hand_set", f"motion={name}"]).motion


def _typed(cfg):
    """The stage-2 config as Detector takes it (typed and checked)."""
    return typed(cfg, DetectConfig, "detect.")


@pytest.fixture(scope="module")
def clip():
    return render_clip(SynthConfig(num_frames=6, height=160, width=200, person_height=80.0, seed=3, min_visible=0.5))


@pytest.fixture(scope="module")
def oracle(clip):
    """Frames, body and an appearance model fitted on frame 0's true pose."""
    frames = to_float(torch.from_numpy(clip.frames).permute(0, 3, 1, 2), "cpu")
    body = Body.from_height(80.0)
    pose = clip.truth[0]
    model = fit_appearance(
        frames[0], pose.rects, pose.present, negatives="background+parts", generator=torch.Generator().manual_seed(0)
    )
    return frames, body, model


def _pcp(track, truth):
    pe, pp = sticks_from_track(track)
    te, tp = sticks_from_track(truth)
    return pcp(pe, pp, te, tp)


def test_detector_tracks_synthetic_walk(clip, oracle):
    frames, body, model = oracle
    det = Detector(body, model, frames.shape[-2:], _detect_cfg())
    out = det(frames, None, torch.Generator().manual_seed(0))
    T = frames.shape[0]
    assert out.track.rects.shape == (T, 10)
    assert out.samples.shape == (T, 1000, 6) and out.samples.dtype == torch.int64
    assert out.track.present[:, PARTS.index("torso")].all()
    r = _pcp(out.track, clip.truth)
    assert r.rates["torso"] == 1.0
    assert r.overall >= 0.7, r.rates
    # every present part is finite, absent parts carry no NaN either
    assert torch.isfinite(out.track.rects.center).all() and torch.isfinite(out.track.score).all()


def test_strided_detector_tracks_synthetic_walk(clip, oracle):
    """``detect.stride=2``: potentials at every other pixel; the candidates sit on that grid, in image pixels,
    and the walk is still tracked."""
    frames, body, model = oracle
    det = Detector(body, model, frames.shape[-2:], _detect_cfg(stride=2))
    assert det.filters[det.base].stride == 2
    pot = det.potentials(det.probability_maps(frames[:1]))
    assert pot.shape[-2:] == (80, 100)
    out = det(frames, None, torch.Generator().manual_seed(0))
    c = out.candidates["torso"]
    centres = c.rects.center[c.valid]
    assert centres.numel() and bool((torch.remainder(centres, 2) == 0).all())
    assert float(centres[:, 0].max()) > 100  # image pixels, not grid cells
    r = _pcp(out.track, clip.truth)
    assert r.rates["torso"] == 1.0
    assert r.overall >= 0.7, r.rates


def test_empty_scene_reports_no_torso(clip, oracle):
    _, body, model = oracle
    # a flat grey scene: no person pixels anywhere
    grey = torch.full((2, 3, 160, 200), 0.55)
    det = Detector(body, model, (160, 200), _detect_cfg())
    out = det(grey, None, torch.Generator().manual_seed(0))
    assert not out.track.present.any()
    assert (out.samples == -1).all()
    assert torch.isfinite(out.track.score).all()


def test_relative_units_are_potentials_over_interior_weight(oracle):
    frames, body, model = oracle
    cfg = _detect_cfg(k=0.25)
    det = Detector(body, model, frames.shape[-2:], cfg)
    prob = det.probability_maps(frames[:1])
    rel = det.potentials(prob)
    pf = PartFilters(body, frames.shape[-2:], flank_weight="balanced", stride=int(cfg.stride))
    ref = pf(prob)
    c = pf.constant
    for t in range(6):
        for o in (0, 5) if t != 1 else (0,):
            torch.testing.assert_close(rel[0, t, o], ref[0, t, o] / (c[t, o] * 0.25), rtol=1e-4, atol=1e-4)
    # an empty part (I = 0 everywhere) scores -1 / k in relative units
    zero = det.potentials(torch.zeros_like(prob))
    torch.testing.assert_close(
        zero[0, 0, 0, 80 // cfg.stride, 100 // cfg.stride], torch.tensor(-1.0 / 0.25), rtol=1e-3, atol=1e-3
    )


def test_thesis_units_and_threshold_signs(oracle):
    frames, body, model = oracle
    cfg = _detect_cfg(
        units="thesis",
        k=100.0,
        binarize=0.5,
        flank_weight="thesis",
        **{
            "thresholds.torso": -3.0,
            "thresholds.head": -1.5,
            "thresholds.upper_arm": -2.0,
            "thresholds.lower_arm": -1.7,
            "thresholds.upper_leg": -2.5,
            "thresholds.lower_leg": -2.0,
        },
    )
    det = Detector(body, model, frames.shape[-2:], cfg)
    prob = det.probability_maps(frames[:1])
    pot = det.potentials(prob)
    ref = PartFilters(body, frames.shape[-2:], flank_weight="thesis", k=100.0, binarize=0.5, stride=int(cfg.stride))(
        prob
    )
    torch.testing.assert_close(pot, ref)
    with pytest.raises(ConfigError, match="thresholds.torso"):
        _typed(_detect_cfg(units="thesis"))  # relative (positive) thresholds in thesis units


def test_detect_unary_is_normalised_softmax():
    r = Rects(torch.zeros(1, 3, 2), torch.zeros(1, 3), torch.ones(1, 3), torch.ones(1, 3))
    c = Candidates(r, torch.tensor([[-0.2, -0.4, -math.inf]]), torch.tensor([[True, True, False]]))
    u = detect_unary(c, 0.1, "relative")
    assert torch.isneginf(u[0, 2])
    torch.testing.assert_close(u[0, :2].exp(), torch.softmax(torch.tensor([-2.0, -4.0]), 0))


@pytest.mark.parametrize(
    "key,value,match",
    [
        ("units", "metric", "units"),
        ("k", 0.0, "k must"),
        ("num_samples", 0, "num_samples"),
        ("flank_weight", "heavy", "flank_weight"),
        ("thresholds.torso", -0.5, "thresholds.torso"),
        ("second_mode.arm", 1.5, "second_mode.arm"),
        ("bandwidth_unit", "pixel", "bandwidth_unit"),
        ("scale_factors", [0.0], "scale_factors"),
        ("fuse_foreground", "add", "fuse_foreground"),
        ("scale_prior", -0.1, "scale_prior"),
        ("scale_search_below", "low", "scale_search_below"),
        ("stride", 0, "stride"),
        ("stride", 1.5, "stride"),
    ],
)
def test_bad_detect_config(key, value, match):
    with pytest.raises(ConfigError, match=match):
        _typed(_detect_cfg(**{key: value}))


def test_scale_search_picks_the_true_size(clip, oracle):
    frames, _, model = oracle
    small = Body.from_height(60.0)  # the learned height is 25 % too small; factor 80/60 recovers it
    cfg = _detect_cfg(scale_factors=[1.0, 4.0 / 3.0], scale_search_below=None)  # every frame at both factors
    out = Detector(small, model, frames.shape[-2:], cfg)(frames, None, torch.Generator().manual_seed(0))
    assert out.scale.shape == (frames.shape[0],)
    assert (out.scale == 4.0 / 3.0).float().mean() >= 0.5
    r = _pcp(out.track, clip.truth)
    assert r.rates["torso"] >= 0.8


def test_scale_prior_favours_the_learned_scale(clip, oracle):
    """detect.scale_prior: a frame keeps the factor with the best evidence less prior * |ln factor|; with
    prior 0 the evidence alone, with a large one factor 1 wherever it finds a pose."""
    frames, _, model = oracle
    small = Body.from_height(60.0)
    outs = {}
    for prior in (0.0, 0.05, 100.0):
        cfg = _detect_cfg(scale_factors=[1.0, 4.0 / 3.0], scale_prior=prior, scale_search_below=None)
        outs[prior] = Detector(small, model, frames.shape[-2:], cfg)(frames[:6], None, torch.Generator().manual_seed(0))
    singles = {
        f: Detector(small, model, frames.shape[-2:], _detect_cfg(scale_factors=[f]))(
            frames[:6], None, torch.Generator().manual_seed(0)
        )
        for f in (1.0, 4.0 / 3.0)
    }
    e1, e2 = singles[1.0].evidence, singles[4.0 / 3.0].evidence
    assert torch.isfinite(e1).any() and (outs[100.0].scale[torch.isfinite(e1)] == 1.0).all()  # where 1 finds one
    for prior, out in outs.items():
        want = torch.where(e2 - prior * math.log(4.0 / 3.0) > e1, 4.0 / 3.0, 1.0)
        assert torch.equal(out.scale, want.to(out.scale.dtype)), prior
        assert torch.equal(out.evidence, torch.maximum(e1, e2))  # the raw evidence is reported
    assert (outs[0.0].scale != 1.0).any()  # the test is not vacuous: the evidence alone prefers 4/3 somewhere


def test_gated_scale_search_needs_factor_one():
    with pytest.raises(ConfigError, match="to contain 1.0 when detect.scale_search_below is set"):
        _typed(_detect_cfg(scale_factors=[0.8, 1.25], scale_search_below=-1.0))
    _typed(_detect_cfg(scale_factors=[0.8, 1.0, 1.25], scale_search_below=-1.0))


class _CountingDetector(Detector):
    """Records, per call of prepare, the scale factor index and the number of frames prepared."""

    def prepare(self, prob, i, generator=None, keep_potentials=False):
        self.calls.append((i, prob.shape[0]))
        return super().prepare(prob, i, generator, keep_potentials)


def _gated(body, model, size, below, variant="single_frame", **over):
    det = _CountingDetector(
        body,
        model,
        size,
        _detect_cfg(scale_factors=[1.0, 4.0 / 3.0], scale_search_below=below, max_candidates=100000, **over),
    )
    det.calls = []
    if variant == "single_frame":
        return det
    seq = SequentialDetector(det, _motion("bounded_velocity"), variant)
    seq.calls, seq.filters = det.calls, det.filters
    return seq


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["single_frame", "mode_parent"])
def test_gated_scale_search_tries_other_factors_only_where_evidence_is_low(clip, oracle, variant):
    """detect.scale_search_below: factor 1.0 on every frame; the others only on frames whose evidence at 1.0 is
    below the gate (prepared for those frames alone). A gate above every evidence gives the full search's
    track; one below every evidence gives factor 1.0's."""
    frames, _, model = oracle
    small = Body.from_height(60.0)  # too small: factor 4/3 is the true size
    size, T = frames.shape[-2:], frames.shape[0]
    run = lambda det: det(frames, None, torch.Generator().manual_seed(0))
    motion = _motion("bounded_velocity")
    full = run(
        make_detector(
            small,
            model,
            size,
            _detect_cfg(scale_factors=[1.0, 4.0 / 3.0], max_candidates=100000, scale_search_below=None),
            "cpu",
            motion,
            variant,
        )
    )
    one = run(
        make_detector(
            small, model, size, _detect_cfg(scale_factors=[1.0], max_candidates=100000), "cpu", motion, variant
        )
    )  # factor 1.0 alone: the gate's reference
    never = _gated(small, model, size, -1e9, variant)  # below every finite evidence
    out = run(never)
    nothing = torch.isneginf(one.evidence)  # frames where factor 1.0 finds no pose are always searched
    assert never.calls[0] == (0, T)
    if variant == "single_frame":
        assert sum(n for i, n in never.calls if i == 1) == int(nothing.sum())
    assert (out.scale[~nothing] == 1.0).all()
    # the other factor's filter bank (kernels, spectra) is built only when a frame is searched
    assert never.filters.built() == ([0, 1] if any(i == 1 for i, _ in never.calls) else [0])
    assert _gated(small, model, size, -1e9, variant).filters.built() == [0]
    base = one
    every = _gated(small, model, size, 1e9, variant)
    out = run(every)
    assert torch.equal(out.scale, full.scale) and torch.equal(out.track.rects.center, full.track.rects.center)
    assert (out.scale != 1.0).any()  # not vacuous: the full search changes the size somewhere
    # a gate between: the frames whose evidence at 1.0 is below it are searched at 4/3, the others keep 1.0's pose
    gate = float(base.evidence[~nothing].median())
    mid = _gated(small, model, size, gate, variant)
    got = run(mid)
    searched = [n for i, n in mid.calls if i == 1]
    if variant == "single_frame":
        low = int((base.evidence < gate).sum())
        assert sum(searched) == low and 0 < low < T
        keep = base.evidence >= gate
        assert (got.scale[keep] == 1.0).all()
        assert torch.equal(got.track.rects.center[keep], base.track.rects.center[keep])
    else:  # frame by frame, after the motion prior: one single-frame prepare per searched frame
        assert all(n == 1 for n in searched) and 0 < len(searched) < T


def test_gated_search_without_motion_model_is_the_same_in_every_variant(clip, oracle):
    """With the search on every frame (gate above all evidence) and no motion model, the frame-by-frame
    variant (one-frame potentials for the searched factors) gives the batched single-frame track and sizes."""
    frames, _, model = oracle
    small = Body.from_height(60.0)
    none = _motion("none")
    out = {}
    for v in ("single_frame", "mode_parent"):
        det = make_detector(
            small,
            model,
            frames.shape[-2:],
            _detect_cfg(scale_factors=[1.0, 4.0 / 3.0], scale_search_below=1e9, max_candidates=100000, num_samples=200),
            "cpu",
            none,
            v,
        )
        out[v] = det(frames, None, torch.Generator().manual_seed(3))
    a, b = out["single_frame"], out["mode_parent"]
    assert (a.scale != 1.0).any()  # the search changed the size somewhere
    assert torch.equal(a.scale, b.scale) and torch.equal(a.track.present, b.track.present)
    # batched against one-frame potentials and modes: equal up to float rounding (1e-5 px seen)
    torch.testing.assert_close(a.track.rects.center, b.track.rects.center, rtol=0, atol=1e-3)
    torch.testing.assert_close(a.evidence, b.evidence, rtol=0, atol=1e-5)


@pytest.mark.parametrize(
    "variant,motion", [("mode_parent", "bounded_velocity"), ("sample_marginal", "gaussian_von_mises")]
)
def test_temporal_variants_run_in_order_and_carry_state(clip, oracle, variant, motion):
    frames, body, model = oracle
    det = make_detector(body, model, frames.shape[-2:], _detect_cfg(num_samples=300), "cpu", _motion(motion), variant)
    gen = torch.Generator().manual_seed(0)
    a = det(frames[:3], None, gen)
    assert a.state is not None and a.state.modes.rects.shape == (1, 10)
    b = det(frames[3:], None, gen, state=a.state)
    for out in (a, b):
        assert out.track.present[:, 0].all()
    r = _pcp(type(a.track).cat([a.track, b.track]), clip.truth)
    assert r.rates["torso"] == 1.0


@pytest.mark.parametrize("variant", ["mode_parent", "sample_marginal"])
def test_temporal_variant_without_motion_model_equals_single_frame_exactly(oracle, variant):
    """Each frame's samples come from a generator of its own, so a variant that runs frame by frame draws the
    same numbers as the batched single-frame structure: without a motion model (potential 1, thesis 6.2.1 rule
    1) the samples and the track are identical, and a difference in a comparison is the motion prior's."""
    frames, body, model = oracle
    none = _motion("none")
    out = {}
    for v in ("single_frame", variant):
        det = make_detector(body, model, frames.shape[-2:], _detect_cfg(num_samples=200), "cpu", none, v)
        out[v] = det(frames[:4], None, torch.Generator().manual_seed(3))
    a, b = out["single_frame"], out[variant]
    assert torch.equal(a.samples, b.samples)
    assert torch.equal(a.track.present, b.track.present)
    torch.testing.assert_close(a.track.rects.center, b.track.rects.center, rtol=0, atol=0)
    # and a motion model does change them (the comparison is not vacuous)
    bv = OmegaConf.create({"model": "bounded_velocity", "v_max": 0.5, "epsilon": 1e-6, "per_part": {}})
    det = make_detector(body, model, frames.shape[-2:], _detect_cfg(num_samples=200), "cpu", bv, variant)
    c = det(frames[:4], None, torch.Generator().manual_seed(3))
    assert torch.equal(a.samples[0], c.samples[0])  # the first frame has no previous frame
    assert not torch.equal(a.samples[1:], c.samples[1:])


def test_mode_parent_prior_changes_the_posterior(oracle):
    """With a tight motion model and a previous torso far from the true one, the root posterior must move
    towards the candidates near the previous torso (the prior is really applied)."""
    frames, body, model = oracle
    from torchpose.core.types import Track

    mcfg = OmegaConf.create({"model": "bounded_velocity", "v_max": 0.5, "epsilon": 1e-6, "per_part": {}})
    # every pixel (stride 1): this clip's torso map then has distinct placements farther apart than v_max
    det = make_detector(
        body, model, frames.shape[-2:], _detect_cfg(num_samples=200, stride=1), "cpu", mcfg, "mode_parent"
    )
    gen = torch.Generator().manual_seed(0)
    free = det(frames[:1], None, gen)
    prep = det.detector.prepare(det.detector.probability_maps(frames[:1]), det.detector.base)
    torso = prep.rects[0]
    valid = prep.candidates["torso"].valid[0]
    best = int(free.root.logp[0].argmax())
    # the torso candidate with a possible pose (finite posterior) farthest from the best one is the previous mode
    ok = valid & torch.isfinite(free.root.logp[0])
    d = (torso.center[0] - torso.center[0, best]).norm(dim=-1).masked_fill(~ok, -1)
    assert float(d.max()) > 0.5, "the test needs two torso placements farther apart than v_max"
    far = int(d.argmax())
    prev = Track.empty(1)
    prev.present[0, 0] = True
    prev.rects.center[0, 0] = torso.center[0, far]
    state = TemporalState(prev, {}, {}, {})
    moved = det(frames[:1], None, gen, state=state)
    p_far_free = free.root.logp[0, far].exp()
    p_far_prior = moved.root.logp[0, far].exp()
    assert p_far_prior > p_far_free + 0.1


@pytest.mark.slow
def test_tracker_end_to_end_on_synthetic_walk(tmp_path):
    """Model building + detection with the default config on a 16-frame synthetic walk: the person is tracked
    (the demo's clip, shortened), the samples are returned, and poses.json is written in input pixels."""
    from torchpose.core.config import compose
    from torchpose.eval.synth import write_clip
    from torchpose.io.poses import read_poses
    from torchpose.tracker import Tracker

    clip = render_clip(SynthConfig(num_frames=16, min_visible=0.5))
    path = write_clip(clip, tmp_path / "walk.mp4")
    cfg = compose(
        "track", [f"video={path}", f"output_dir={tmp_path}", "chunk_size=8", "processing.input_person_height=120"]
    )
    res = Tracker(cfg).track(path, keep_samples=True)
    assert len(res.track) == 16
    dets = res.stages["detect"]
    assert len(dets) == 2 and dets[0].samples.shape[:2] == (8, 1000)
    r = _pcp(res.track, clip.truth)
    assert r.rates["torso"] >= 0.95 and r.overall >= 0.65, r.rates
    # build and track run under torch.inference_mode; what they hand back is made of ordinary tensors
    assert _inference_tensors(res) == []
    res.track.rects.center.add_(0.0)  # in place, outside inference mode: refused on inference tensors
    Tracker(cfg).write(res, tmp_path / "out", overlay=False)
    back = read_poses(tmp_path / "out" / "poses.json")
    torch.testing.assert_close(
        back.track.rects.center[back.track.present], res.track.rects.center[res.track.present], atol=0.01, rtol=0
    )


def test_torso_velocity_prediction_shifts_the_previous_frame(clip, oracle):
    """motion.predict=torso_velocity: the state carries the torso's displacement between the last two frames,
    and the prior compares candidates with the previous modes and samples moved by it."""
    from torchpose.core.types import Track

    frames, body, model = oracle
    mcfg = _motion("bounded_velocity")
    mcfg.predict = "torso_velocity"
    det = make_detector(body, model, frames.shape[-2:], _detect_cfg(num_samples=200), "cpu", mcfg, "mode_parent")
    out = det(frames[:3], None, torch.Generator().manual_seed(0))
    c = out.track.rects.center[:, 0]
    assert out.state.velocity is not None
    torch.testing.assert_close(out.state.velocity[0], c[2] - c[1])
    moved = predicted(out.state)
    torch.testing.assert_close(moved.modes.rects.center, out.state.modes.rects.center + out.state.velocity[:, None])
    for n, r in moved.sample_rects.items():
        torch.testing.assert_close(r.center, out.state.sample_rects[n].center + out.state.velocity[:, None])
        torch.testing.assert_close(r.angle, out.state.sample_rects[n].angle)
    # unknown velocity (the frame before had no torso): unchanged
    still = TemporalState(Track.empty(1), {}, {}, {})
    assert predicted(still) is still


def _inference_tensors(obj, path="res", seen=None) -> list[str]:
    """Paths of the inference tensors anywhere in ``obj`` (dataclasses, containers and plain objects)."""
    import dataclasses

    seen = set() if seen is None else seen
    if id(obj) in seen:
        return []
    seen.add(id(obj))
    if isinstance(obj, torch.Tensor):
        return [path] if obj.is_inference() else []
    if isinstance(obj, dict):
        items = [(f"{path}[{k!r}]", v) for k, v in obj.items()]
    elif isinstance(obj, (list, tuple)):
        items = [(f"{path}[{i}]", v) for i, v in enumerate(obj)]
    elif dataclasses.is_dataclass(obj) or hasattr(obj, "__dict__"):
        items = [(f"{path}.{k}", v) for k, v in vars(obj).items()]
    else:
        return []
    return [p for sub, v in items for p in _inference_tensors(v, sub, seen)]


def test_plain_tensors_copies_inference_tensors_out():
    """plain_tensors: every inference tensor of a nested result (dataclasses, named tuples, dicts, lists)
    becomes an ordinary tensor with the same values; shared tensors stay shared; ordinary tensors and
    objects without inference tensors are returned as they are."""
    from torchpose.core.types import Track
    from torchpose.model.inference import RootPosterior
    from torchpose.tracker import plain_tensors

    keep = torch.arange(3.0)
    with torch.inference_mode():
        t = Track.empty(2)
        shared = torch.ones(4)
        obj = {"track": t, "pair": (shared, shared), "root": RootPosterior(torch.zeros(2, 3)), "list": [keep, 5]}
    assert _inference_tensors(obj)
    out = plain_tensors(obj)
    assert _inference_tensors(out) == []
    assert torch.equal(out["track"].rects.center, t.rects.center) and isinstance(out["root"], RootPosterior)
    assert out["pair"][0] is out["pair"][1] and out["list"][0] is keep and out["list"][1] == 5
    out["pair"][0].add_(1.0)  # ordinary now
    plain = {"a": keep}
    assert plain_tensors(plain) is plain
