"""Tests of torchpose.eval.datasets: the loaders on the real files of ../shared/data (skipped when it is absent),
and bad input on small files made here."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from torchpose.core.body import PARTS, TRUTH_PARTS
from torchpose.core.errors import InputError
from torchpose.eval.datasets import (
    MEDIAPIPE_SPEC,
    Reference,
    find_reference,
    load_davis_masks,
    load_jhmdb_mat,
    load_mediapipe,
    load_mmpose,
    load_reference,
    load_voc_boxes,
    natural_key,
    sticks_from_keypoints,
)
from torchpose.eval.metrics import evaluate
from torchpose.io.poses import read_poses, write_poses


def _resolved(p):
    """``p`` with symbolic links resolved (``../shared`` may be a link to the data)."""
    return None if p is None else Path(p).resolve()


def _data_root() -> Path:
    env = os.environ.get("TORCHPOSE_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"


DATA = _data_root()
needs_data = pytest.mark.skipif(not (DATA / "README.md").is_file(), reason=f"real test data not found at {DATA}")
MEDIAPIPE_FILES = sorted((DATA / "reference" / "mediapipe").glob("*.json")) if DATA.is_dir() else []
MMPOSE_FILES = sorted((DATA / "frames" / "mmpose").rglob("*.json")) if DATA.is_dir() else []


def _num_frames(clip: Path) -> int:
    if clip.is_file():
        import cv2

        cap = cv2.VideoCapture(str(clip))
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        cap.release()
        return n
    folder = clip / "frames" if (clip / "frames").is_dir() else clip
    return len([p for p in folder.iterdir() if p.suffix.lower() in (".jpg", ".png")])


# -- without data ----------------------------------------------------------------------------------------------


def test_natural_key_orders_numbers_by_value():
    names = ["output_image-10.jpg", "output_image-2.jpg", "output_image-1.jpg"]
    assert sorted(names, key=natural_key) == ["output_image-1.jpg", "output_image-2.jpg", "output_image-10.jpg"]


def test_sticks_from_keypoints_known_values_and_visibility():
    pts = torch.zeros(1, 33, 2, dtype=torch.float64)
    pts[0, 11], pts[0, 12] = torch.tensor([10.0, 20.0]), torch.tensor([30.0, 20.0])  # shoulders: neck (20, 20)
    pts[0, 23], pts[0, 24] = torch.tensor([12.0, 60.0]), torch.tensor([28.0, 60.0])  # hips: pelvis (20, 60)
    pts[0, 7], pts[0, 8] = torch.tensor([15.0, 10.0]), torch.tensor([25.0, 10.0])  # ears: mid (20, 10)
    ok = torch.ones(1, 33, dtype=torch.bool)
    ok[0, 16] = False  # right wrist unknown
    ends, vis = sticks_from_keypoints(pts, ok, MEDIAPIPE_SPEC)
    assert ends.shape == (1, 10, 2, 2) and vis.shape == (1, 10)
    assert ends[0, 0].tolist() == [[20.0, 20.0], [20.0, 60.0]]
    assert torch.allclose(ends[0, 1], torch.tensor([[20.0, 20.0], [20.0, 4.0]]))  # 10 + 0.6 (10 - 20)
    assert ends[0, 2].tolist() == [pts[0, 11].tolist(), pts[0, 13].tolist()]
    assert not vis[0, PARTS.index("lower_arm_2")] and vis[0, PARTS.index("upper_arm_2")]
    ok[0, 7] = False  # one ear: no head
    _, vis = sticks_from_keypoints(pts, ok, MEDIAPIPE_SPEC)
    assert not vis[0, 1] and vis[0, 0]


def _reference(T=3):
    g = torch.Generator().manual_seed(0)
    ends = torch.rand(T, 10, 2, 2, generator=g) * 100
    vis = torch.rand(T, 10, generator=g) > 0.2
    return Reference(ends, vis, torch.arange(T) + 4, 200, 100, "clip.mp4", 25.0)


def test_reference_track_and_poses_file(tmp_path):
    ref = _reference()
    track = ref.to_track(0.3)
    assert torch.allclose(track.rects.ends(), ref.ends, atol=1e-3)
    assert torch.allclose(track.rects.width, 0.3 * track.rects.length)
    assert torch.equal(track.present, ref.visible) and torch.equal(track.index, ref.index)
    pf = ref.to_poses_file()
    assert pf.truth and pf.part_names == TRUTH_PARTS and (pf.width, pf.height) == (200, 100)
    write_poses(tmp_path / "truth.json", pf)
    d = json.loads((tmp_path / "truth.json").read_text())
    assert d["parts"][2] == "upper_arm_left"
    back = load_reference(tmp_path / "truth.json")
    assert torch.allclose(back.ends[back.visible], ref.ends[ref.visible], atol=2e-3)
    assert torch.equal(back.visible, ref.visible) and torch.equal(back.index, ref.index)
    with pytest.raises(ValueError):
        ref.to_track(torch.ones(3))


def test_reference_swap_sides_and_checks():
    ref = _reference()
    sw = ref.swap_sides()
    assert torch.equal(sw.ends[:, 2], ref.ends[:, 4]) and torch.equal(sw.visible[:, 7], ref.visible[:, 9])
    assert torch.equal(sw.swap_sides().ends, ref.ends)
    with pytest.raises(ValueError):
        Reference(ref.ends[:, :9], ref.visible[:, :9], ref.index)
    with pytest.raises(ValueError):
        Reference(ref.ends, ref.visible, ref.index[:2])


def test_bad_files_raise_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_mediapipe(tmp_path / "missing.json")
    bad = tmp_path / "broken.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="broken.json"):
        load_mediapipe(bad)
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"frames": [{"frame": "0", "landmarks": [[1, 2, 3]] * 5}]}))
    with pytest.raises(InputError, match="wrong.json.*33"):
        load_mediapipe(wrong)
    unknown = tmp_path / "kp.json"
    unknown.write_text(json.dumps({"categories": [{"keypoints": ["a", "b"]}], "images": [], "annotations": []}))
    with pytest.raises(InputError, match="unknown keypoint set"):
        load_mmpose(unknown)
    with pytest.raises(InputError):
        load_mmpose(tmp_path / "x.npz")
    (tmp_path / "voc").mkdir()
    (tmp_path / "voc" / "a-1.xml").write_text("<annotation><object>")
    with pytest.raises(InputError, match="a-1.xml"):
        load_voc_boxes(tmp_path / "voc")
    with pytest.raises(InputError):
        load_voc_boxes(tmp_path)  # no xml at all
    (tmp_path / "j.mat").write_bytes(b"not a mat file")
    with pytest.raises(InputError, match="j.mat"):
        load_jhmdb_mat(tmp_path / "j.mat")
    with pytest.raises(InputError):
        load_davis_masks(tmp_path / "voc")
    with pytest.raises(InputError):
        load_reference(bad)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"hello": 1}))
    with pytest.raises(InputError, match="other.json"):
        load_reference(other)


def test_voc_boxes_small_folder(tmp_path):
    xml = (
        "<annotation><object><name>{n}</name><bndbox><xmin>1</xmin><ymin>2</ymin><xmax>30</xmax>"
        "<ymax>40</ymax></bndbox></object></annotation>"
    )
    for k, n in ((1, "jugador"), (2, "other"), (10, "jugador")):
        (tmp_path / f"output_image-{k}.xml").write_text(xml.format(n=n))
    b = load_voc_boxes(tmp_path)
    assert b.boxes.shape == (3, 4) and b.valid.tolist() == [True, False, True]
    assert b.index.tolist() == [0, 1, 2]  # output_image-1, -2, -10 (no images beside them: XML rank)
    assert b.boxes[0].tolist() == [1.0, 2.0, 30.0, 40.0]
    assert load_voc_boxes(tmp_path, name=None).valid.all()
    # with the frames beside them, the index is the image's rank: output_image-3.jpg has no box
    for k in (1, 2, 3, 10):
        (tmp_path / f"output_image-{k}.jpg").write_bytes(b"")
    assert load_voc_boxes(tmp_path).index.tolist() == [0, 1, 3]
    (tmp_path / "output_image-3.jpg").unlink()
    (tmp_path / "output_image-10.jpg").unlink()
    with pytest.raises(InputError, match="output_image-10"):
        load_voc_boxes(tmp_path)


# -- MediaPipe -------------------------------------------------------------------------------------------------


@needs_data
@pytest.mark.parametrize("path", MEDIAPIPE_FILES, ids=lambda p: p.stem)
def test_every_mediapipe_reference_loads(path):
    ref = load_mediapipe(path)
    raw = json.loads(path.read_text())
    T = len(raw["frames"])
    assert ref.ends.shape == (T, 10, 2, 2) and ref.visible.shape == (T, 10)
    assert torch.equal(ref.index, torch.arange(T))
    assert ref.width > 0 and ref.height > 0
    clip = Path(ref.source)
    assert clip.exists() and _num_frames(clip) == T  # one reference frame per clip frame
    assert _resolved(find_reference(clip)) == path.resolve()
    nulls = torch.tensor([f["landmarks"] is None for f in raw["frames"]])
    assert not ref.visible[nulls].any()
    assert ref.visible[:, 0].float().mean() > 0.5  # the torso is seen most of the time
    xy = ref.ends[ref.visible]
    assert (xy[..., 0] > -ref.width).all() and (xy[..., 0] < 2 * ref.width).all()


@needs_data
def test_mediapipe_sticks_follow_the_readme_by_hand():
    path = DATA / "reference" / "mediapipe" / "haggui_walk1.json"
    raw = json.loads(path.read_text())
    ref = load_mediapipe(path)
    f = 10
    lm = np.array(raw["frames"][f]["landmarks"])
    mid = lambda a, b: (lm[a, :2] + lm[b, :2]) / 2  # noqa: E731
    neck, pelvis, ear = mid(11, 12), mid(23, 24), mid(7, 8)
    assert np.allclose(ref.ends[f, 0].numpy(), [neck, pelvis], atol=1e-3)
    assert np.allclose(ref.ends[f, 1].numpy(), [neck, ear + 0.6 * (ear - neck)], atol=1e-3)
    for part, (a, b) in {
        "upper_arm_1": (11, 13),
        "lower_arm_2": (14, 16),
        "upper_leg_2": (24, 26),
        "lower_leg_1": (25, 27),
    }.items():
        assert np.allclose(ref.ends[f, PARTS.index(part)].numpy(), [lm[a, :2], lm[b, :2]], atol=1e-3)
    # visibility: a stick is visible exactly when all its landmarks have visibility >= 0.5
    uses = {
        "torso": (11, 12, 23, 24),
        "head": (11, 12, 7, 8),
        "upper_arm_1": (11, 13),
        "lower_arm_1": (13, 15),
        "upper_arm_2": (12, 14),
        "lower_arm_2": (14, 16),
        "upper_leg_1": (23, 25),
        "lower_leg_1": (25, 27),
        "upper_leg_2": (24, 26),
        "lower_leg_2": (26, 28),
    }
    seen_hidden = 0
    for t, fr in enumerate(raw["frames"]):
        if fr["landmarks"] is None:
            assert not ref.visible[t].any()
            continue
        v = np.array(fr["landmarks"])[:, 2]
        for p, name in enumerate(PARTS):
            expected = bool((v[list(uses[name])] >= 0.5).all())
            assert bool(ref.visible[t, p]) == expected, (t, name)
            seen_hidden += not expected
    assert seen_hidden > 0  # the clip has occluded limbs, so the rule was exercised


@needs_data
def test_mediapipe_null_frames_are_invisible():
    path = DATA / "reference" / "mediapipe" / "sports2d_run.json"
    raw = json.loads(path.read_text())
    ref = load_mediapipe(path)
    nulls = [i for i, f in enumerate(raw["frames"]) if f["landmarks"] is None]
    assert nulls and not ref.visible[nulls].any() and ref.visible.any()
    assert ref.fps > 0 and (ref.width, ref.height) == (480, 352)


@needs_data
def test_find_reference_maps_clip_paths():
    ref_dir = DATA / "reference" / "mediapipe"
    clips = DATA / "clips"
    assert _resolved(find_reference(clips / "haggui_walk1")) == (ref_dir / "haggui_walk1.json").resolve()
    assert (
        _resolved(find_reference(clips / "haggui_walk1" / "output_image-5.jpg"))
        == (ref_dir / "haggui_walk1.json").resolve()
    )
    assert _resolved(find_reference(clips / "sports2d_run.mp4")) == (ref_dir / "sports2d_run.json").resolve()
    assert _resolved(find_reference(clips / "davis_parkour" / "frames")) == (ref_dir / "davis_parkour.json").resolve()
    assert (
        _resolved(find_reference(clips / "jhmdb_goalkeeper" / "frames" / "00001.png"))
        == (ref_dir / "jhmdb_goalkeeper.json").resolve()
    )
    assert find_reference(DATA / "frames" / "mmpose" / "coco") is None
    assert load_reference(clips / "sports2d_run.mp4").frames == load_mediapipe(ref_dir / "sports2d_run.json").frames


@needs_data
@pytest.mark.parametrize("name", ["haggui_walk1", "davis_dance_twirl"])
def test_mediapipe_reference_against_itself(name, tmp_path):
    ref = load_mediapipe(DATA / "reference" / "mediapipe" / f"{name}.json")
    write_poses(tmp_path / "pred.json", ref.to_poses_file())
    pred = read_poses(tmp_path / "pred.json")
    m = evaluate(pred, ref)
    assert m["frames"] == len(ref) and m["frames_matched"] == len(ref)
    assert m["strict"]["overall"] == 1.0 and m["loose"]["overall"] == 1.0
    assert m["counts"]["overall"] == int(ref.visible.sum())
    swapped = evaluate(ref.swap_sides().to_poses_file(), ref)
    assert swapped["strict"]["overall"] == 1.0 and swapped["loose"]["overall"] == 1.0
    plain = evaluate(ref.swap_sides().to_poses_file(), ref, side_agnostic=False)
    assert plain["strict"]["overall"] < 1.0
    # the CLI path: the reference file itself as truth
    assert evaluate(pred, load_reference(DATA / "reference" / "mediapipe" / f"{name}.json"))["strict"]["overall"] == 1.0


# -- boxes, masks, JHMDB ---------------------------------------------------------------------------------------


@needs_data
@pytest.mark.parametrize("clip", ["haggui_walk1", "haggui_walk2", "haggui_walk3"])
def test_voc_boxes_of_haggui_clips(clip):
    folder = DATA / "clips" / clip
    xmls = list(folder.glob("*.xml"))
    b = load_voc_boxes(folder)
    assert b.boxes.shape == (len(xmls), 4) and b.valid.all()
    files = sorted((p.name for p in xmls), key=natural_key)
    numbers = [int(re.search(r"(\d+)\.xml$", f).group(1)) for f in files]
    assert b.index.tolist() == [n - 1 for n in numbers] == list(range(len(xmls)))  # output_image-1 -> 0
    assert (b.boxes[:, 2] > b.boxes[:, 0]).all() and (b.boxes[:, 3] > b.boxes[:, 1]).all()
    ref = load_mediapipe(DATA / "reference" / "mediapipe" / f"{clip}.json")
    assert (b.boxes[:, 2] <= ref.width).all() and (b.boxes[:, 3] <= ref.height).all()
    # the reference person's torso centre lies in the box on nearly every frame (same frame indexing)
    centre = ref.ends[:, 0].mean(1)
    inside = ((centre >= b.boxes[:, :2]) & (centre <= b.boxes[:, 2:])).all(1)
    assert inside[ref.visible[:, 0]].float().mean() > 0.9
    if clip == "haggui_walk1":
        assert b.boxes[0].tolist() == [1022.0, 234.0, 1199.0, 591.0]


@needs_data
def test_davis_masks_match_frames():
    clip = DATA / "clips" / "davis_parkour"
    masks, index = load_davis_masks(clip)
    n = len(list((clip / "frames").glob("*.jpg")))
    import cv2

    h, w = cv2.imread(str(clip / "frames" / "00000.jpg")).shape[:2]
    assert masks.shape == (n, h, w) and masks.dtype == torch.bool
    assert torch.equal(index, torch.arange(n))
    area = masks.flatten(1).float().mean(1)
    assert (area > 0.005).all() and (area < 0.5).all()
    sub, idx = load_davis_masks(DATA / "clips" / "davis_dance_twirl" / "masks", frames=[0, 45, 89])
    assert sub.shape[0] == 3 and idx.tolist() == [0, 45, 89] and sub.any()
    with pytest.raises(InputError):
        load_davis_masks(clip, frames=[1000])


@needs_data
def test_jhmdb_mat_loads_one_based():
    import scipy.io

    path = DATA / "clips" / "jhmdb_goalkeeper" / "joint_positions.mat"
    ref = load_jhmdb_mat(path)
    assert ref.ends.shape == (40, 10, 2, 2) and ref.visible.all() and len(ref.frames) == 40
    assert (ref.width, ref.height) == (320, 240)
    pos = scipy.io.loadmat(str(path))["pos_img"]  # 2 x 15 x T, 1-based
    neck, hips = pos[:, 0, 7] - 1, (pos[:, 5, 7] + pos[:, 6, 7]) / 2 - 1
    assert np.allclose(ref.ends[7, 0].numpy(), [neck, hips], atol=1e-4)
    l_sho, l_elb = pos[:, 4, 7] - 1, pos[:, 8, 7] - 1  # the person's left: _1
    assert np.allclose(ref.ends[7, 2].numpy(), [l_sho, l_elb], atol=1e-4)
    raw = load_jhmdb_mat(path.parent, one_based=False)
    assert torch.allclose(raw.ends - 1.0, ref.ends, atol=1e-4)
    assert load_reference(path.parent).ends.shape == ref.ends.shape


# -- mmpose ----------------------------------------------------------------------------------------------------


@needs_data
@pytest.mark.parametrize("path", MMPOSE_FILES, ids=lambda p: p.parent.name)
def test_every_mmpose_json_loads(path):
    refs = load_mmpose(path)
    raw = json.loads(path.read_text())
    anns = raw if isinstance(raw, list) else [a for a in raw["annotations"] if not a.get("iscrowd")]
    assert len(refs) == len(anns) > 0
    for r in refs:
        assert r.ends.shape == (1, 10, 2, 2) and r.width > 0 and r.height > 0 and Path(r.source).is_file()
    assert sum(int(r.visible.any()) for r in refs) >= len(refs) - 2  # a few COCO people have no keypoints


@needs_data
def test_mmpose_coco_and_mpii_sticks_by_hand():
    refs = load_mmpose(DATA / "frames" / "mmpose" / "coco" / "test_coco.json")
    raw = json.loads((DATA / "frames" / "mmpose" / "coco" / "test_coco.json").read_text())
    kp = np.array(raw["annotations"][0]["keypoints"], dtype=float).reshape(17, 3)
    assert refs[0].meta["format"] == "coco" and refs[0].visible.all()
    neck, pelvis = (kp[5, :2] + kp[6, :2]) / 2, (kp[11, :2] + kp[12, :2]) / 2
    assert np.allclose(refs[0].ends[0, 0].numpy(), [neck, pelvis])
    assert np.allclose(refs[0].ends[0, PARTS.index("lower_leg_2")].numpy(), [kp[14, :2], kp[16, :2]])
    empty = [r for r, a in zip(refs, raw["annotations"]) if a["num_keypoints"] == 0]
    assert empty and not any(r.visible.any() for r in empty)

    mpii = load_mmpose(DATA / "frames" / "mmpose" / "mpii" / "test_mpii.json")
    raw = json.loads((DATA / "frames" / "mmpose" / "mpii" / "test_mpii.json").read_text())
    j = np.array(raw[0]["joints"]) - 1.0  # MATLAB 1-based
    assert mpii[0].meta["format"] == "mpii"
    assert np.allclose(mpii[0].ends[0, 0].numpy(), [(j[12] + j[13]) / 2, (j[2] + j[3]) / 2])
    assert np.allclose(mpii[0].ends[0, 1, 1].numpy(), j[9])  # head top
    # an unlabelled right ankle (joints_vis 0) hides the right lower leg only
    k = next(i for i, a in enumerate(raw) if a["joints_vis"][0] == 0)
    assert not mpii[k].visible[0, PARTS.index("lower_leg_2")] and mpii[k].visible[0, PARTS.index("upper_leg_2")]

    pt = load_mmpose(DATA / "frames" / "mmpose" / "posetrack18" / "annotations" / "test_posetrack18_val.json")
    assert {r.meta["format"] for r in pt} == {"posetrack18"} and any(r.visible[0, 1] for r in pt)
    h36 = load_mmpose(DATA / "frames" / "mmpose" / "h36m" / "h36m_coco.json")
    assert all(r.visible.all() for r in h36)
