"""experiments/oracle_build.py: stage 1's pose replaced by the reference's (an oracle model building)."""

import torch

from experiments.common import clip_input, scores, track_config
from experiments.oracle_build import oracle_build, oracle_frame, spread_rows
from torchpose.eval.datasets import Reference
from torchpose.io.video import VideoSource
from torchpose.tracker import Tracker


def _reference(torso_seen):
    n = len(torso_seen)
    visible = torch.zeros(n, 10, dtype=torch.bool)
    visible[:, 0] = torch.tensor(torso_seen)
    visible[:, 6:] = True  # legs seen everywhere: only the torso decides
    return Reference(torch.zeros(n, 10, 2, 2), visible, torch.arange(10, 10 + n))


def test_oracle_frame_is_the_nearest_frame_whose_reference_sees_the_torso():
    ref = _reference([True, False, False, False, True, True])  # frames 10..15
    assert oracle_frame(ref, 14) == 4  # seen there: itself
    assert oracle_frame(ref, 12) == 0  # 10 and 14 are both 2 away: the earlier one
    assert oracle_frame(ref, 13) == 4
    assert oracle_frame(ref, 99) == 5


def test_spread_rows_cover_the_frames_that_see_the_torso_evenly():
    ref = _reference([False, True, True, False, True, True, True, False])
    assert spread_rows(ref, 3) == [1, 4, 6]
    assert spread_rows(ref, 0) == []
    assert spread_rows(ref, 10) == [1, 2, 4, 5, 6]


def test_oracle_build_learns_from_the_reference_pose_and_tracks_the_synthetic_walker(tmp_path):
    path, ref, ph = clip_input("synthetic:walk", tmp_path, num_frames=12)
    cfg = track_config(["build.scale_factors=[1.0]", "build.max_frames=6"])
    cfg.processing.input_person_height = ph
    tracker = Tracker(cfg)
    source, build = tracker.build(path)
    row = 7
    ob, parts = oracle_build(build, VideoSource(path), ref, row, cfg)
    vis = ref.visible[row]
    assert ob.best_frame == int(ref.index[row]) and ob.pose.index == int(ref.index[row])
    assert torch.equal(ob.pose.present, vis)
    # the pose is the reference's sticks at the processing scale, and the body's height is the one whose torso
    # has the reference torso's length
    assert torch.allclose(ob.pose.rects.ends()[vis], ref.ends[row][vis] * build.scale, atol=1e-3)
    torso = float(torch.linalg.vector_norm(ref.ends[row, 0, 1] - ref.ends[row, 0, 0])) * build.scale
    assert abs(ob.person_height * float(cfg.body.proportions.torso.length) - torso) < 1e-3
    assert abs(float(ob.body.length[0]) - torso) < 1e-3
    assert bool(ob.appearance.fitted.all()) and "torso" in parts
    assert not torch.equal(ob.appearance.weights, build.appearance.weights)
    # everything else of stage 1 is kept
    assert ob.scale == build.scale and ob.frame_scores is build.frame_scores
    res = tracker.track(path, build=ob)
    assert scores(res, ref)["torso"] >= 0.9
