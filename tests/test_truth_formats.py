"""Truth files of every format ``truth=`` reads (``truth_format=auto|poses|mediapipe|coco|dlc|posetrack|jhmdb``):
COCO and DeepLabCut by a round trip through ``torchpose export``, PoseTrack and JHMDB from files made from a
synthetic clip's exact truth; ``track truth=`` and ``build truth=`` with them, and bad truths as one error line."""

import json

import numpy as np
import pytest
import torch
from cli_run import one_error_line, run  # noqa: E402

from torchpose.core.errors import InputError
from torchpose.eval.datasets import (
    POSETRACK_NAMES,
    load_references,
    read_truth,
    truth_kind,
)
from torchpose.eval.metrics import evaluate
from torchpose.io.export import coco_keypoints
from torchpose.io.poses import read_poses

FAST = ["processing.input_person_height=80", "overlay=false", "device=cpu", "build.scale_factors=[1.0]"]


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    from torchpose.eval.synth import SynthConfig, render_clip, write_clip

    d = tmp_path_factory.mktemp("clip")
    c = render_clip(SynthConfig(num_frames=6, height=160, width=200, person_height=80.0))
    video = write_clip(c, d / "walk.mp4", truth_path=d / "truth.json")
    return video, d / "truth.json"


def _exact(ref, truth_path, limbs_tol=0.01, torso_tol=2.0):
    """``ref`` scores PCP 1 against the truth, its limbs at the truth's ends, torso and head within 2 px."""
    ((_, t),) = load_references(truth_path)
    assert ref.index.tolist() == t.index.tolist() and torch.equal(ref.visible, t.visible)
    err = (ref.ends - t.ends).abs().amax((0, 2, 3))
    assert float(err[2:].max()) < limbs_tol and float(err[:2].max()) < torso_tol, err
    assert evaluate(ref.to_track(), ((0, t),))["strict"]["overall"] == 1.0


@pytest.mark.slow
@pytest.mark.parametrize("fmt,suffix,kind", [("coco", "coco.json", "coco"), ("dlc_csv", "dlc.csv", "dlc")])
def test_export_round_trip_reads_back_as_the_truth(clip, fmt, suffix, kind):
    video, truth = clip
    p = run("export", f"prediction={truth}", f"format={fmt}", cwd=truth.parent)
    assert p.returncode == 0, p.stderr
    out = truth.with_name(f"truth.{suffix}")
    assert truth_kind(out)[0] == kind
    people = load_references(out)
    assert [k for k, _ in people] == [0] and people[0][1].meta["format"] == kind
    _exact(people[0][1], truth)
    assert load_references(out, kind)[0][1].index.tolist() == people[0][1].index.tolist()
    with pytest.raises(InputError, match=f"is not a posetrack truth file .*reads as {kind}"):
        load_references(out, "posetrack")
    assert len(read_truth(out, video, kind)) == 1


def _truth_points(truth):
    pf = read_poses(truth)
    xy, vis, _ = coco_keypoints(pf)
    ends = pf.track.rects.ends().double()
    return pf, xy.numpy(), vis.numpy(), ends.numpy()


def test_posetrack_file(clip, tmp_path):
    """PoseTrack18: COCO-style, 17 names with head_bottom / head_top, every frame of the clip in ``images``
    (frame = rank of the file name), annotations by ``track_id``; head = neck -> head_top."""
    _, truth = clip
    pf, xy, vis, ends = _truth_points(truth)
    T = len(pf.track)
    images = [{"id": 100 + f, "file_name": f"images/val/walk/{f:06d}.jpg", "frame_id": f} for f in range(T)][::-1]
    anns = []
    for f in range(T):
        kp = np.zeros((17, 3))
        kp[:, :2], kp[:, 2] = xy[f], vis[f]
        kp[3:5] = 0  # PoseTrack leaves the ears out
        kp[0] = 0
        kp[2, :2], kp[2, 2] = ends[f, 1, 1], 1  # head_top: the head stick's far end
        anns.append({"image_id": 100 + f, "track_id": 7, "keypoints": kp.ravel().tolist(), "id": f})
    cat = [{"id": 1, "name": "person", "keypoints": list(POSETRACK_NAMES)}]
    path = tmp_path / "walk_posetrack.json"
    path.write_text(json.dumps({"images": images, "annotations": anns, "categories": cat}))
    assert truth_kind(path)[0] == "posetrack"
    ((k, ref),) = load_references(path, "posetrack")
    assert k == 7 and ref.meta["format"] == "posetrack"
    _exact(ref, truth)
    with pytest.raises(InputError, match="is not a coco truth file"):
        load_references(path, "coco")


def test_jhmdb_mat(clip, tmp_path):
    """JHMDB: ``pos_img`` 2 x 15 x T, 1-based, the head joint its centre (head end = head + 0.6 (head - neck))."""
    import scipy.io

    _, truth = clip
    pf, xy, vis, ends = _truth_points(truth)
    c = {
        n: i
        for i, n in enumerate(
            (
                "nose",
                "le",
                "re",
                "lea",
                "rea",
                "lsh",
                "rsh",
                "lel",
                "rel",
                "lwr",
                "rwr",
                "lhi",
                "rhi",
                "lkn",
                "rkn",
                "lan",
                "ran",
            )
        )
    }
    neck = ends[:, 0, 0]
    order = [None, None, None, "rsh", "lsh", "rhi", "lhi", "rel", "lel", "rkn", "lkn", "rwr", "lwr", "ran", "lan"]
    pos = np.zeros((len(neck), 15, 2))
    for j, name in enumerate(order):
        if name is not None:
            pos[:, j] = xy[:, c[name]]
    pos[:, 0] = neck
    pos[:, 2] = neck + (ends[:, 1, 1] - neck) / 1.6
    folder = tmp_path / "jhmdb_walk"
    folder.mkdir()
    scipy.io.savemat(folder / "joint_positions.mat", {"pos_img": (pos + 1.0).transpose(2, 1, 0)})
    for path in (folder, folder / "joint_positions.mat"):
        assert truth_kind(path)[0] == "jhmdb"
        ((_, ref),) = load_references(path, "jhmdb")
        err = (ref.ends - torch.from_numpy(ends).float()).abs().amax((0, 2, 3))
        assert float(err[2:].max()) < 0.01 and float(err[1]) < 0.01  # limbs and head exact (torso: mid-hips)
        assert evaluate(ref.to_track(), load_references(truth))["strict"]["overall"] == 1.0
    with pytest.raises(InputError, match="is not a dlc truth file"):
        load_references(folder, "dlc")


def test_real_posetrack_and_jhmdb_files_load(data_dir):
    pt = data_dir / "frames" / "mmpose" / "posetrack18" / "annotations" / "test_posetrack18_val.json"
    jh = data_dir / "clips" / "jhmdb_goalkeeper"
    if not pt.is_file() or not (jh / "joint_positions.mat").is_file():
        pytest.skip("PoseTrack18 / JHMDB samples missing")
    people = load_references(pt)
    assert people and all(r.meta["format"] == "posetrack" for _, r in people)
    assert sum(int(r.visible.any(1).sum()) for _, r in people) >= 10
    ((_, ref),) = load_references(jh)
    assert len(ref) == 40 and (ref.width, ref.height) == (320, 240)


def test_dlc_labelled_data_layout(tmp_path):
    """DeepLabCut labelled data: three index cells (labeled-data, clip, imgNNN.png), x and y only."""
    rows = [
        ["scorer", "", "", *["me"] * 6],
        ["bodyparts", "", "", "left_hip", "left_hip", "left_knee", "left_knee", "tail", "tail"],
        ["coords", "", "", "x", "y", "x", "y", "x", "y"],
        ["labeled-data", "walk", "img004.png", "10", "20", "12", "40", "1", "1"],
        ["labeled-data", "walk", "img009.png", "11", "21", "", "", "1", "1"],
    ]
    path = tmp_path / "CollectedData_me.csv"
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")
    ((_, ref),) = load_references(path)
    assert ref.index.tolist() == [4, 9]
    leg = 6  # upper_leg_1 = left hip -> left knee
    assert ref.visible[:, leg].tolist() == [True, False]
    assert ref.ends[0, leg].tolist() == [[10.0, 20.0], [12.0, 40.0]]


def test_bad_truth_files_raise_one_line(tmp_path, clip):
    video, _ = clip
    garbage = tmp_path / "x.csv"
    garbage.write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="not a DeepLabCut CSV"):
        load_references(garbage)
    other = tmp_path / "x.json"
    other.write_text(json.dumps({"hello": 1}))
    with pytest.raises(InputError, match="not a truth file torchpose knows"):
        load_references(other)
    with pytest.raises(InputError, match="truth_format must be one of"):
        load_references(other, "yaml")
    sized = tmp_path / "sized.json"
    cat = [{"id": 1, "keypoints": list(POSETRACK_NAMES)}]
    ann = {"image_id": 1, "keypoints": [5.0, 5.0, 1] * 17}
    sized.write_text(
        json.dumps(
            {
                "images": [{"id": 1, "file_name": "0.jpg", "width": 640, "height": 480}],
                "annotations": [ann],
                "categories": cat,
            }
        )
    )
    with pytest.raises(InputError, match="is for 640x480 frames"):
        read_truth(sized, video)


@pytest.mark.slow
def test_track_and_build_score_against_a_coco_truth_and_refuse_bad_ones(clip, tmp_path):
    video, truth = clip
    coco = tmp_path / "walk.coco.json"
    p = run("export", f"prediction={truth}", "format=coco", f"output={coco}", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    # a folder of truths: matched by the video's stem (walk.coco.json)
    p = run("track", f"video={video}", f"output_dir={tmp_path / 't'}", f"truth={tmp_path}", *FAST, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    m = json.loads((tmp_path / "t" / "metrics.json").read_text())
    assert m["truth"] == str(coco) and m["frames"] == 6 and m["strict"]["overall"] is not None
    p = run(
        "build", f"video={video}", f"output_dir={tmp_path / 'b'}", f"truth={coco}", *FAST[:1], FAST[-1], cwd=tmp_path
    )
    assert p.returncode == 0, p.stderr
    b = json.loads((tmp_path / "b" / "metrics.json").read_text())
    doc = json.loads((tmp_path / "b" / "model_building.json").read_text())
    assert b["frame"] == doc["best_frame"] and b["frames"] == 1 and b["counts"]["overall"] == 10
    # the stylised pose (one arm, the legs of a lateral walk) scores at most the parts it has
    placed = sum(v is not None for v in doc["pose"]["parts"].values())
    assert 0 < b["correct"]["strict"]["overall"] <= placed < 10
    # wrong format, a truth with more frames than the video: one line, exit 2, nothing written
    p = run(
        "track",
        f"video={video}",
        f"output_dir={tmp_path / 'x'}",
        f"truth={coco}",
        "truth_format=dlc",
        *FAST,
        cwd=tmp_path,
    )
    one_error_line(p)
    assert "is not a dlc truth file" in p.stderr and not (tmp_path / "x").exists()
    longer = json.loads(coco.read_text())
    longer.append({**longer[-1], "image_id": 6})
    (tmp_path / "long.json").write_text(json.dumps(longer))
    p = run(
        "build",
        f"video={video}",
        f"output_dir={tmp_path / 'y'}",
        f"truth={tmp_path / 'long.json'}",
        FAST[0],
        cwd=tmp_path,
    )
    one_error_line(p)
    assert "has frame 6, the video" in p.stderr and not (tmp_path / "y").exists()
    p = run("track", f"video={video}", f"output_dir={tmp_path / 'z'}", "truth_format=xml", *FAST, cwd=tmp_path)
    one_error_line(p)
    assert "truth_format must be one of auto, poses" in p.stderr
