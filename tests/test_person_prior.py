"""experiments/person_prior.py: stage 1 with a person detector's boxes as the edge weight (a prototype)."""

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
from cache import clip_input, compose  # noqa: E402
from person_prior import box_weight, chosen_parts, hog_detector, person_prior  # noqa: E402

import torchpose.stage1.build as B  # noqa: E402
from torchpose.stage1.build import build_model  # noqa: E402
from torchpose.core.errors import NotFoundError  # noqa: E402
from torchpose.io.video import VideoSource  # noqa: E402
from torchpose.tracker import processing_scale  # noqa: E402


def test_box_weight_is_one_inside_the_scaled_boxes_of_each_frame_and_zero_elsewhere():
    boxes = {3: [(10.0, 4.0, 6.0, 8.0, 1.2), (-4.0, 30.0, 8.0, 100.0, 0.3)], 5: []}
    m = box_weight(boxes, [3, 5, 7], (20, 24), 0.5)
    assert m.shape == (3, 20, 24)
    want = torch.zeros(20, 24)
    want[2:6, 5:8] = 1.0  # (10, 4, 6, 8) at half scale: x 5..8, y 2..6
    want[15:20, 0:2] = 1.0  # off the left and bottom edges: clipped
    assert torch.equal(m[0], want)
    assert not m[1].any() and not m[2].any()  # an empty list and a frame without an entry


def test_hog_detector_exits_with_one_line_when_opencv_has_no_hog(monkeypatch):
    import cv2

    monkeypatch.delattr(cv2, "HOGDescriptor", raising=False)
    with pytest.raises(SystemExit, match="has no HOGDescriptor: install opencv-contrib-python-headless"):
        hog_detector()


def test_person_prior_rejects_an_unknown_mode_and_restores_stage_one():
    on, weight = B.local_foreground_on, B.local_weight
    with pytest.raises(ValueError, match="mode must be one of"):
        with person_prior({}, 1.0, "both"):
            pass
    with person_prior({}, 1.0, "box"):
        assert B.local_weight is not weight and B.local_foreground_on is not on
    assert B.local_weight is weight and B.local_foreground_on is on


def _walker(tmp_path):
    path, ref, ph = clip_input("synthetic:walk", tmp_path, num_frames=12)
    cfg = compose(["build.scale_factors=[1.0]", "build.max_frames=6"])
    cfg.processing.input_person_height = ph
    source = VideoSource(path)
    return source, ref, cfg, processing_scale(source, cfg)


def test_a_box_on_the_walker_finds_its_pose_and_a_box_elsewhere_finds_none(tmp_path):
    source, ref, cfg, scale = _walker(tmp_path)
    index = ref.index.tolist()
    lo, hi = ref.ends.flatten(1, 2).amin(1), ref.ends.flatten(1, 2).amax(1)  # (T, 2) input pixels
    on_walker = {t: [(float(a[0]) - 15, float(a[1]) - 15, float(b[0] - a[0]) + 30, float(b[1] - a[1]) + 30, 1.0)]
                 for t, a, b in zip(index, lo, hi)}
    with person_prior(on_walker, scale, "box"):
        build = build_model(source, cfg, scale)
    parts = chosen_parts(build, ref)
    assert parts["torso"] == 1.0 and parts["upper_leg"] == 1.0 and parts["lower_leg"] == 1.0
    # the same clip with the boxes in the corner away from the walker: no edges where it is, so no pose
    corner = {t: [(0.0, 0.0, 20.0, 20.0, 1.0)] for t in index}
    with person_prior(corner, scale, "box"), pytest.raises(NotFoundError):
        build_model(source, cfg, scale)
