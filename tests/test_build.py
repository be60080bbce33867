"""Stage 1 (model building) end to end on synthetic clips, and its pieces' contracts."""

import math

import pytest
import torch
from omegaconf import OmegaConf

from torchpose.core.body import Body
from torchpose.core.config import BuildConfig, PipelineConfig, typed
from torchpose.core.errors import ConfigError, NotFoundError
from torchpose.core.types import Track
from torchpose.eval.metrics import pcp_one_arm, sticks_from_track
from torchpose.eval.synth import SynthConfig, render_clip, write_clip
from torchpose.io.video import VideoSource, to_float
from torchpose.stage1.build import build_model
from torchpose.stage1.frames import search_indices
from torchpose.stage1.stylised import StylisedDetector


def _cfg(**build):
    cfg = OmegaConf.create(OmegaConf.to_container(OmegaConf.structured(PipelineConfig(chunk_size=8))))
    for k, v in build.items():
        OmegaConf.update(cfg, f"build.{k}", v)
    return cfg


@pytest.fixture(scope="module")
def walk_clip(tmp_path_factory):
    clip = render_clip(SynthConfig(num_frames=24))
    path = write_clip(clip, tmp_path_factory.mktemp("walk") / "walk.mp4")
    return clip, path


@pytest.mark.slow
@pytest.mark.parametrize("stride", [1, 2])
def test_detector_finds_walking_pose(walk_clip, stride):
    clip, _ = walk_clip
    cfg = _cfg(**{"chamfer.stride": stride})
    frames = to_float(torch.from_numpy(clip.frames[:6]).permute(0, 3, 1, 2), "cpu")
    detector = StylisedDetector([Body.from_config(cfg.body)], frames.shape[-2:], cfg.build)
    tree_parts = set(Body.from_config(cfg.body).trees["stylised"].nodes)
    te, tv = sticks_from_track(clip.truth[:6])
    # Whether one frame yields a pose depends on the candidates drawn (with replacement, from the score
    # distribution) and on the samples, so a single seed's count moves with the last bits of the templates
    # (kornia's rotation, for one): the floors hold over four seeds pooled.
    found, est, pres, true, vis = 0, [], [], [], []
    for seed in range(4):
        det = detector(frames, None, torch.Generator().manual_seed(seed))[0]
        assert det.track.rects.shape == (6, 10) and det.found.shape == (6,)
        # found poses have exactly the stylised tree's 8 parts, finite scores
        for t in range(6):
            if det.found[t]:
                assert set(det.track.present[t].nonzero().flatten().tolist()) == tree_parts
                assert torch.isfinite(det.loglik[t])
            else:
                assert not det.track.present[t].any()
        pe, pp = sticks_from_track(det.track)
        found += int(det.found.sum())
        est.append(pe[det.found]), pres.append(pp[det.found]), true.append(te[det.found]), vis.append(tv[det.found])
        c = det.candidates["torso"]
        assert bool((torch.remainder(c.rects.center[c.valid], stride) == 0).all())  # on the stride's grid
    assert found >= 16  # of 24: the mid-stride frames
    r = pcp_one_arm(torch.cat(est), torch.cat(pres), torch.cat(true), torch.cat(vis))
    assert r.overall >= 0.85


@pytest.mark.slow
def test_build_model_on_synthetic_walk(walk_clip):
    clip, path = walk_clip
    cfg = _cfg(max_frames=12, scale_factors=[0.87, 1.0, 1.15])
    res = build_model(VideoSource(path), cfg, 1.0)
    assert res.person_height == pytest.approx(120.0)  # the true height wins the scale search
    t = res.best_frame
    pose = Track.from_poses([res.pose])
    pe, pp = sticks_from_track(pose)
    te, tv = sticks_from_track(clip.truth[t : t + 1])
    assert pcp_one_arm(pe, pp, te, tv).overall >= 0.9  # the chosen frame's pose, strict PCP
    scores = [r for r in res.frame_scores if r["found"]]
    assert scores and all(0.0 <= r["fraction"] <= 1.0 for r in scores)
    assert min(r["fraction"] for r in scores if r["person_height"] == res.person_height) == pytest.approx(
        next(r["fraction"] for r in scores if r["index"] == t and r["person_height"] == res.person_height)
    )
    # the appearance model separates the person from the background on another frame
    from torchpose.model.appearance import classification_accuracy
    from torchpose.ops.raster import rect_masks

    f = (t + 7) % len(clip.frames)
    frame = torch.from_numpy(clip.frames[f]).permute(2, 0, 1).float() / 255
    mask = rect_masks(clip.truth.rects[f], 240, 320).any(0)
    assert classification_accuracy(res.appearance, frame, mask)["auc"] > 0.9


def test_no_pose_is_a_clear_error(tmp_path):
    # a clip of background only: no walking pose anywhere
    clip = render_clip(SynthConfig(num_frames=4))
    import numpy as np

    frames = np.repeat(clip.frames[:1] * 0 + 128, 4, axis=0).astype("uint8")
    empty = type(clip)(frames, clip.truth, clip.fps, clip.config)
    path = write_clip(empty, tmp_path / "empty.mp4")
    with pytest.raises(NotFoundError, match="relax build.chamfer.thresholds"):
        build_model(VideoSource(path), _cfg(scale_factors=[1.0]), 1.0)


@pytest.mark.parametrize(
    "key,value",
    [
        ("k", 0),
        ("num_samples", 0),
        ("chamfer.max_candidates", 0),
        ("chamfer.thresholds.torso", -1),
        ("scale_factors", [0.0]),
        ("max_frames", 0),
        ("scale_by", "best"),
        ("score_normalised", "sometimes"),
        ("chamfer.stride", 0),
        ("chamfer.refine_frames", -1),
        ("chamfer.refine_frames", 1.5),
    ],
)
def test_bad_config(key, value):
    with pytest.raises(ConfigError, match=key.split(".")[0]):
        typed(_cfg(**{key: value}).build, BuildConfig, "build.")


def test_search_indices():
    cfg = _cfg(max_frames=10).build
    assert search_indices(100, cfg) == list(range(0, 100, 10))
    assert search_indices(5, cfg) == list(range(5))
    cfg.frame_stride = 3
    assert search_indices(10, cfg) == [0, 3, 6, 9]


def test_rank_sum_against_brute_force():
    """build.scale_by=rank_sum keeps the found row with the smallest rank by frame score plus rank by likelihood,
    checked against a brute-force count on random rows (ranks by counting, ties to the better score)."""
    import random

    from omegaconf import OmegaConf

    from torchpose.stage1.frames import choose_frame

    rng = random.Random(0)
    b = OmegaConf.create({"scale_by": "rank_sum", "score_normalised": True})
    for trial in range(200):
        n = rng.randint(1, 12)
        rows = [
            {
                "index": i,
                "person_height": rng.choice([90.0, 120.0, 156.0]),
                "found": rng.random() < 0.8,
                "fraction": rng.choice([0.1, 0.2, 0.3, rng.random()]),
                "misclassified": 0,
                "part_mean": 0.0,
                "loglik": rng.choice([-30.0, -40.0, -rng.random() * 50]),
            }
            for i in range(n)
        ]
        found = [r for r in rows if r["found"]]
        got = choose_frame(rows, {}, b)
        if not found:
            assert got is None
            continue

        def rank(r):  # rows strictly better, ties broken by position, in each ordering
            k = found.index(r)
            by_score = sum((q["fraction"], j) < (r["fraction"], k) for j, q in enumerate(found))
            by_lik = sum((-q["loglik"], j) < (-r["loglik"], k) for j, q in enumerate(found))
            return by_score + by_lik

        want = min(found, key=lambda r: (rank(r), r["fraction"], found.index(r)))
        assert got == (want["person_height"], want), trial
    # ranks (score, likelihood): (0, 3), (1, 1), (3, 0), (2, 2): second on both beats first on one
    rows = [
        {"index": 0, "person_height": 90.0, "found": True, "fraction": 0.05, "loglik": -60.0},
        {"index": 1, "person_height": 120.0, "found": True, "fraction": 0.06, "loglik": -31.0},
        {"index": 2, "person_height": 156.0, "found": True, "fraction": 0.20, "loglik": -30.0},
        {"index": 3, "person_height": 104.4, "found": True, "fraction": 0.10, "loglik": -50.0},
    ]
    assert choose_frame(rows, {}, b)[0] == 120.0
    b.scale_by = "frame_score"
    assert choose_frame(rows, {}, b)[0] == 90.0


def test_shortlist_frames_best_first_and_distinct():
    """The shortlist holds the frames of the best-scoring found rows, each frame once, best first."""
    from torchpose.stage1.frames import shortlist_frames

    b = OmegaConf.create({"score_normalised": True, "chamfer": {"refine_frames": 3}})
    rows = [
        {"index": 5, "person_height": 90.0, "found": True, "fraction": 0.30},
        {"index": 5, "person_height": 120.0, "found": True, "fraction": 0.10},
        {"index": 7, "person_height": 90.0, "found": False},
        {"index": 9, "person_height": 90.0, "found": True, "fraction": 0.20},
        {"index": 9, "person_height": 120.0, "found": True, "fraction": 0.15},
        {"index": 2, "person_height": 90.0, "found": True, "fraction": 0.40},
        {"index": 4, "person_height": 120.0, "found": True, "fraction": 0.35},
    ]
    assert shortlist_frames(rows, b) == [5, 9, 4]
    b.chamfer.refine_frames = 10
    assert shortlist_frames(rows, b) == [5, 9, 4, 2]  # only frames with a found pose
    b.chamfer.refine_frames = 0
    assert shortlist_frames(rows, b) == []
    b.chamfer.refine_frames, b.score_normalised = 1, False  # the raw count ranks instead
    rows[3]["misclassified"], rows[1]["misclassified"] = 3, 8
    for r in rows:
        r.setdefault("misclassified", 50)
    assert shortlist_frames(rows, b) == [9]


@pytest.mark.parametrize("refine", [0, 2])
def test_strided_search_then_refined_shortlist(walk_clip, refine):
    """chamfer.stride=2 searches every frame on the stride's grid; the refine_frames best frames are searched
    again at every pixel and the frame is chosen among those (0: chosen from the strided search)."""
    clip, path = walk_clip
    cfg = _cfg(max_frames=8, scale_factors=[0.87, 1.0], **{"chamfer.stride": 2, "chamfer.refine_frames": refine})
    res = build_model(VideoSource(path), cfg, 1.0)
    rows = res.frame_scores
    assert len(rows) == 2 * 8 and len({(r["index"], r["person_height"]) for r in rows}) == 16
    fine = sorted({r["index"] for r in rows if r["stride"] == 1})
    assert len(fine) == refine
    # the refined frames are the strided search's best, and the choice is the best of the rows it is made from
    pool = [r for r in rows if r["found"] and r["stride"] == (1 if refine else 2)]
    best = min(pool, key=lambda r: r["fraction"])
    assert (res.best_frame, res.person_height) == (best["index"], best["person_height"])
    for index, det in res.detections.values():
        assert sorted(index.tolist()) == (fine if refine else sorted({r["index"] for r in rows}))
        assert det.found.shape == (len(index),)
    pe, pp = sticks_from_track(Track.from_poses([res.pose]))
    te, tv = sticks_from_track(clip.truth[res.best_frame : res.best_frame + 1])
    assert pcp_one_arm(pe, pp, te, tv).overall >= 0.9
    # the poses the choice is made from: on the 2-pixel grid from the strided search, off it from the refined one
    centres = torch.cat([det.track.rects.center[det.track.present] for _, det in res.detections.values()])
    on_grid = bool((torch.remainder(centres, 2) == 0).all())
    assert centres.numel() and on_grid == (refine == 0)


@pytest.mark.parametrize("fails", [2, 1])
def test_strided_search_falls_back_when_a_pass_finds_nothing(walk_clip, monkeypatch, fails):
    """No pose on the 2-pixel grid: every frame is searched again at stride 1. No pose in the re-scored frames
    at stride 1: the choice is made from the strided search. Either way a pose is kept, not an error."""
    import dataclasses

    import torchpose.stage1.build as build

    _, path = walk_clip
    call = build.StylisedDetector.__call__

    def patched(self, *a, **k):
        out = call(self, *a, **k)
        if self.stride != fails:
            return out
        return [dataclasses.replace(d, found=torch.zeros_like(d.found)) for d in out]

    monkeypatch.setattr(build.StylisedDetector, "__call__", patched)
    cfg = _cfg(max_frames=6, scale_factors=[1.0], **{"chamfer.stride": 2, "chamfer.refine_frames": 2})
    res = build_model(VideoSource(path), cfg, 1.0)
    kept = [r for r in res.frame_scores if r["index"] == res.best_frame and r["person_height"] == res.person_height]
    assert len(kept) == 1 and kept[0]["found"] and kept[0]["stride"] == (1 if fails == 2 else 2)
    strides = {r["stride"] for r in res.frame_scores}
    if fails == 2:  # every searched frame at stride 1
        assert strides == {1} and len(res.frame_scores) == 6
    else:
        assert strides == {2} and len(res.frame_scores) == 6


@pytest.mark.parametrize("scale_by", ["consensus", "chamfer", "rank_sum", "frame_score"])
def test_scale_choice_options_run(walk_clip, scale_by):
    _, path = walk_clip
    res = build_model(VideoSource(path), _cfg(max_frames=6, scale_factors=[0.87, 1.0], scale_by=scale_by), 1.0)
    assert res.person_height in (0.87 * 120.0, 120.0)
    assert any(
        r["found"] and r["index"] == res.best_frame and r["person_height"] == res.person_height
        for r in res.frame_scores
    )


def test_stylised_orientations_follow_the_hard_constraints():
    """A (type, orientation) pair is kept iff a candidate there can pass the type's absolute hard constraint."""
    from torchpose.model.potentials import StylisedParams, angle_window
    from torchpose.ops.templates import orientations
    from torchpose.stage1.stylised import stylised_orientations

    p = StylisedParams()
    a = orientations(12, half_turn=True)
    act = stylised_orientations(p, a)
    assert act.sum(1).tolist() == [3, 7, 12, 12, 9, 11]  # torso, head, arms, upper / lower legs (15 deg steps)
    both = torch.stack([a, a + math.pi])  # the two directions of each undirected template
    torso = angle_window(both, math.pi / 2, p.torso_tol).any(0)
    assert torch.equal(act[0], torso)
    side = lambda x: torch.remainder(x - math.pi / 2 + math.pi, 2 * math.pi) - math.pi
    assert torch.equal(act[4], (side(both).abs() <= p.upper_leg_max + 1e-9).any(0))
    assert torch.equal(act[5], (side(both).abs() <= p.lower_leg_max + 1e-9).any(0))
    head = (side(both + math.pi).abs() <= p.torso_tol + p.head_tol + 1e-9).any(0)  # axis up, near vertical
    assert torch.equal(act[1], head)
    assert stylised_orientations(StylisedParams(head_oriented=False), a)[1].all()


def _orientation_index(angle, num_orient: int = 12) -> int:
    """The template orientation (0 .. num_orient - 1, a half turn) of a directed candidate angle."""
    return round(float(angle) % math.pi / (math.pi / num_orient)) % num_orient


@pytest.mark.slow
def test_pruned_orientations_keep_every_possible_candidate(walk_clip):
    """With no candidate cap binding, skipping the ruled-out orientations keeps exactly the candidates at the
    other orientations (so every pose the strict tree allows is still there)."""
    from torchpose.ops.templates import orientations
    from torchpose.stage1.stylised import stylised_orientations

    clip, _ = walk_clip
    fr = to_float(torch.from_numpy(clip.frames[:3]).permute(0, 3, 1, 2), "cpu")
    sets = []
    for prune in (True, False):
        cfg = _cfg(**{"chamfer.prune_orientations": prune, "chamfer.max_candidates": 100000, "num_samples": 10})
        det = StylisedDetector([Body.from_config(cfg.body)], fr.shape[-2:], cfg.build)
        assert (det.matcher.active is not None) == prune
        out = det(fr, None, torch.Generator().manual_seed(0))[0]
        sets.append(
            {
                t: {
                    (f, *c.rects.center[f, j].tolist(), _orientation_index(c.rects.angle[f, j]))
                    for f in range(3)
                    for j in range(c.shape[1])
                    if c.valid[f, j]
                }
                for t, c in out.candidates.items()
            }
        )
    pruned, full = sets
    act = stylised_orientations(det.params, orientations(12, half_turn=True))
    for n, t in enumerate(full):
        kept = {c for c in full[t] if act[n, c[-1]]}
        assert pruned[t] == kept, t
        assert len(full[t]) > 0
    assert len(pruned["torso"]) < len(full["torso"])  # something was pruned


def test_neighbour_indices_mirror_at_the_ends():
    from torchpose.stage1.background import neighbour_indices

    assert neighbour_indices([0, 5, 9], [-4, 4], 10) == [[4, 4], [1, 9], [5, 5]]
    assert neighbour_indices([1], [-8, 8], 4) == [[3, 0]]  # mirrored past the other end too, then clamped


def _panning_clip(tmp_path, pan=2.0):
    """The synthetic walk seen by a camera that pans ``pan`` px per frame (a moving 320 px window of a wider
    render): every background pixel moves, so the still-camera background model switches itself off."""
    import dataclasses

    import cv2
    import numpy as np

    cfg = SynthConfig(width=320 + int(pan * 48) + 2, num_frames=48, clutter=20)
    wide = render_clip(cfg)
    folder = tmp_path / "pan"
    folder.mkdir()
    for t, f in enumerate(wide.frames):
        x0 = pan * t
        m = np.float32([[1, 0, -x0], [0, 1, 0]])
        crop = cv2.warpAffine(np.ascontiguousarray(f), m, (320, 240), flags=cv2.INTER_LINEAR)
        cv2.imwrite(str(folder / f"{t:05d}.png"), cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))
    r = wide.truth.rects
    shift = torch.tensor([[pan, 0.0]]) * torch.arange(48, dtype=torch.float32)[:, None]
    rects = dataclasses.replace(r, center=r.center - shift[:, None, :])
    return folder, Track(rects, wide.truth.score, wide.truth.present, wide.truth.index)


@pytest.mark.slow
def test_moving_camera_gets_a_local_foreground(tmp_path):
    """A panning camera: stage 1 weights its edges by the neighbour-registered foreground, finds the walking
    pose, and hands the foreground config on to stage 2; ``moving_camera=off`` keeps the thesis's unweighted
    edges."""
    from torchpose.stage1.background import local_weight, read_lookup

    folder, truth = _panning_clip(tmp_path)
    cfg = _cfg(max_frames=12, scale_factors=[1.0])
    src = VideoSource(folder)
    res = build_model(src, cfg, 1.0)
    assert res.background is not None and res.background.camera_moving
    assert res.local_foreground is not None and list(res.local_foreground.local_offsets) == [-24, -16, -8, 8, 16, 24]
    t = res.best_frame
    pe, pp = sticks_from_track(Track.from_poses([res.pose]))
    te, tv = sticks_from_track(truth[t : t + 1])
    assert pcp_one_arm(pe, pp, te, tv).overall >= 0.9
    # the weight itself: high on the walker, low on the (moving) background
    from torchpose.ops.raster import rect_masks

    fr = src.read([20], 1.0)
    w = local_weight(fr.frames, [20], read_lookup(src, 1.0), src.num_frames, cfg.build.foreground)
    mask = rect_masks(truth.rects[20], 240, 320).any(0)
    assert w.shape == (1, 240, 320) and float(w[0][mask].mean()) > 0.5 and float(w[0][~mask].mean()) < 0.15
    off = build_model(src, _cfg(max_frames=12, scale_factors=[1.0], **{"foreground.moving_camera": "off"}), 1.0)
    assert off.local_foreground is None
