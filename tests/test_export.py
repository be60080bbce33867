"""Exports of poses.json: COCO keypoint results and DeepLabCut CSV, checked against a slow reference built
from the sticks' ends, read back by pycocotools / pandas (/ movement when installed), and via the CLI."""

import json
import math
import os
import subprocess
import sys

import pytest
import torch

from torchpose.core.body import PARTS
from torchpose.core.errors import ConfigError, InputError
from torchpose.core.types import Rects, Track
from torchpose.io.export import COCO_KEYPOINTS, PUPPET_KEYPOINTS, to_coco, to_dlc_csv, write_export
from torchpose.io.poses import PosesFile, read_poses, write_poses

ENV = dict(os.environ, HYDRA_FULL_ERROR="0")

#: the reference mapping, written out by hand: keypoint -> (part, end) sources (0 = proximal, 1 = distal)
REF_SOURCES = {
    "left_shoulder": [("upper_arm_1", 0)],
    "right_shoulder": [("upper_arm_2", 0)],
    "left_elbow": [("upper_arm_1", 1), ("lower_arm_1", 0)],
    "right_elbow": [("upper_arm_2", 1), ("lower_arm_2", 0)],
    "left_wrist": [("lower_arm_1", 1)],
    "right_wrist": [("lower_arm_2", 1)],
    "left_hip": [("upper_leg_1", 0)],
    "right_hip": [("upper_leg_2", 0)],
    "left_knee": [("upper_leg_1", 1), ("lower_leg_1", 0)],
    "right_knee": [("upper_leg_2", 1), ("lower_leg_2", 0)],
    "left_ankle": [("lower_leg_1", 1)],
    "right_ankle": [("lower_leg_2", 1)],
}


def known_track() -> Track:
    """4 frames (indices 5, 6, 7, 9), every stick with its own ends (joints do not meet, so averaging shows):
    frame 6 lacks the head, lower_arm_2 and upper_leg_1; frame 7 has nothing; frame 9 only the torso."""
    T, P = 4, len(PARTS)
    g = torch.Generator().manual_seed(3)
    ends = 20.0 + 200.0 * torch.rand(T, P, 2, 2, generator=g, dtype=torch.float64)
    present = torch.ones(T, P, dtype=torch.bool)
    for name in ("head", "lower_arm_2", "upper_leg_1"):
        present[1, PARTS.index(name)] = False
    present[2] = False
    present[3] = False
    present[3, 0] = True
    score = torch.rand(T, P, generator=g, dtype=torch.float64) * present
    rects = Rects.from_ends(ends, torch.full((T, P), 8.0, dtype=torch.float64))
    return Track(rects, score, present, torch.tensor([5, 6, 7, 9]))


def reference_keypoints(track: Track, f: int) -> dict:
    """``{keypoint: (x, y) or None}`` for frame ``f``: a slow loop over the sources of each keypoint."""
    ends = track.rects.ends().double()
    pres = track.present
    out = {k: None for k in COCO_KEYPOINTS}
    h = PARTS.index("head")
    if pres[f, h]:
        neck, top = ends[f, h, 0], ends[f, h, 1]
        out["nose"] = tuple((neck + (top - neck) / 1.6).tolist())  # the ear midpoint of the stick convention
    for k, srcs in REF_SOURCES.items():
        pts = [ends[f, PARTS.index(p), e] for p, e in srcs if pres[f, PARTS.index(p)]]
        if pts:
            out[k] = tuple((sum(pts) / len(pts)).tolist())
    return out


def _poses(track=None, truth=False):
    return PosesFile(track if track is not None else known_track(), "x.mp4", 320, 240, 25.0, truth)


def test_coco_keypoints_are_the_sticks_ends():
    t = known_track()
    res = to_coco(_poses(t), image_id_offset=100, category_id=7)
    # frame 7 (nothing) and frame 9 (torso only: no COCO keypoint) are omitted
    assert [r["image_id"] for r in res] == [105, 106]
    for r, f in zip(res, (0, 1)):
        assert r["category_id"] == 7 and len(r["keypoints"]) == 51
        ref = reference_keypoints(t, f)
        for k, name in enumerate(COCO_KEYPOINTS):
            x, y, v = r["keypoints"][3 * k : 3 * k + 3]
            if ref[name] is None:
                assert (x, y, v) == (0, 0, 0), name
            else:
                assert (
                    v == 2 and x == pytest.approx(ref[name][0], abs=2e-3) and y == pytest.approx(ref[name][1], abs=2e-3)
                ), name
        s = t.score[f][t.present[f]]
        assert r["score"] == pytest.approx(float(s.mean()), abs=1e-5)
    kp1 = res[1]["keypoints"]
    for name in ("nose", "right_wrist", "left_hip", "left_eye", "right_ear"):  # absent parts / never placed
        assert kp1[3 * COCO_KEYPOINTS.index(name) + 2] == 0
    # right elbow of frame 6: lower_arm_2 is absent, so it is upper_arm_2's distal end alone
    e = t.rects.ends()[1, PARTS.index("upper_arm_2"), 1]
    assert kp1[3 * COCO_KEYPOINTS.index("right_elbow") : 3 * COCO_KEYPOINTS.index("right_elbow") + 2] == pytest.approx(
        e.tolist(), abs=2e-3
    )


def test_log_scores_give_confidence_one_and_truth_sides():
    t = known_track()
    t = Track(t.rects, torch.where(t.present, -t.score - 0.5, torch.zeros_like(t.score)), t.present, t.index)
    res = to_coco(_poses(t))
    assert [r["score"] for r in res] == [1.0, 1.0]
    # a truth file (_left/_right names) exports the same: _1 is left
    assert to_coco(_poses(t, truth=True)) == res


def _coco_gt(track: Track, image_ids) -> dict:
    """A minimal COCO keypoints ground truth with the given track as its people."""
    from torchpose.io.export import coco_keypoints

    xy, vis, _ = coco_keypoints(_poses(track))
    images, anns = [], []
    for f, iid in enumerate(image_ids):
        images.append({"id": iid, "width": 320, "height": 240, "file_name": f"{iid:05d}.png"})
        if not bool(vis[f].any()):
            continue
        kp = []
        for k in range(17):
            kp += [float(xy[f, k, 0]), float(xy[f, k, 1]), 2] if vis[f, k] else [0.0, 0.0, 0]
        pts = xy[f][vis[f]]
        x0, y0 = pts.min(0).values.tolist()
        x1, y1 = pts.max(0).values.tolist()
        anns.append(
            {
                "id": len(anns) + 1,
                "image_id": iid,
                "category_id": 1,
                "iscrowd": 0,
                "keypoints": kp,
                "num_keypoints": int(vis[f].sum()),
                "bbox": [x0, y0, x1 - x0, y1 - y0],
                "area": max((x1 - x0) * (y1 - y0), 1.0),
            }
        )
    return {
        "images": images,
        "annotations": anns,
        "categories": [
            {"id": 1, "name": "person", "supercategory": "person", "keypoints": list(COCO_KEYPOINTS), "skeleton": []}
        ],
    }


def _evaluate_coco(gt: dict, res_path) -> float:
    import contextlib
    import io

    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO()
        coco.dataset = gt
        coco.createIndex()
        dt = coco.loadRes(str(res_path))
        ev = COCOeval(coco, dt, "keypoints")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return dt, float(ev.stats[0])


def test_coco_round_trip_pycocotools(tmp_path):
    pytest.importorskip("pycocotools", reason="pycocotools not installed (pip install pycocotools)")
    from torchpose.eval.synth import SynthConfig, render_clip

    truth = render_clip(SynthConfig(num_frames=5, clutter=0)).truth
    pred = tmp_path / "poses.json"
    write_poses(pred, PosesFile(truth, "synthetic", 320, 240, 25.0))
    out = write_export(pred, "coco")
    assert out == tmp_path / "poses.coco.json"
    ids = truth.index.tolist()
    gt = _coco_gt(read_poses(pred).track, ids)
    dt, ap = _evaluate_coco(gt, out)
    assert len(dt.getAnnIds()) == len(gt["annotations"]) == 5
    a = dt.loadAnns(dt.getAnnIds(imgIds=[ids[2]]))[0]
    assert a["keypoints"] == json.loads(out.read_text())[2]["keypoints"]
    assert ap == pytest.approx(1.0)
    # the same poses moved by a torso length score nothing
    far = Track(
        Rects(truth.rects.center + 40.0, truth.rects.angle, truth.rects.length, truth.rects.width),
        truth.score,
        truth.present,
        truth.index,
    )
    write_poses(tmp_path / "far.json", PosesFile(far, "synthetic", 320, 240, 25.0))
    _, ap_far = _evaluate_coco(gt, write_export(tmp_path / "far.json", "coco"))
    assert ap_far == pytest.approx(0.0)


def test_dlc_csv_round_trip_pandas(tmp_path):
    pd = pytest.importorskip("pandas", reason="pandas not installed (pip install pandas)")
    t = known_track()
    path = to_dlc_csv(_poses(t), tmp_path / "sub" / "p.csv", scorer="me")
    df = pd.read_csv(path, header=[0, 1, 2], index_col=0)
    assert list(df.columns.names) == ["scorer", "bodyparts", "coords"]
    assert set(df.columns.get_level_values(0)) == {"me"}
    assert list(dict.fromkeys(df.columns.get_level_values(1))) == list(PUPPET_KEYPOINTS)
    assert list(df.columns.get_level_values(2)) == ["x", "y", "likelihood"] * len(PUPPET_KEYPOINTS)
    assert df.index.tolist() == [5, 6, 7, 9] and df.shape == (4, 3 * 13)
    conf = torch.where(t.present, t.score, torch.zeros_like(t.score))
    for f in range(4):
        ref = reference_keypoints(t, f)
        for name in PUPPET_KEYPOINTS:
            x, y, lk = (float(df.iloc[f][("me", name, c)]) for c in ("x", "y", "likelihood"))
            if ref[name] is None:
                assert math.isnan(x) and math.isnan(y) and lk == 0.0, (f, name)
            else:
                assert (x, y) == pytest.approx(ref[name], abs=2e-3), (f, name)
                srcs = REF_SOURCES.get(name, [("head", 0)])
                c = [float(conf[f, PARTS.index(p)]) for p, _ in srcs if t.present[f, PARTS.index(p)]]
                assert lk == pytest.approx(sum(c) / len(c), abs=1e-5), (f, name)
    assert df.iloc[2].isna().sum() == 2 * 13  # frame 7: nothing, every x and y NaN


def test_dlc_csv_movement_loader(tmp_path):
    load_poses = pytest.importorskip("movement.io.load_poses", reason="movement not installed (pip install movement)")
    t = known_track()
    path = to_dlc_csv(_poses(t), tmp_path / "p.csv")
    ds = load_poses.from_dlc_file(path, fps=25)
    assert list(ds.keypoints.values) == list(PUPPET_KEYPOINTS)
    pos = ds.position.sel(individuals=ds.individuals.values[0])
    ref = reference_keypoints(t, 0)["left_elbow"]
    assert [float(pos.sel(time=0.0, keypoints="left_elbow", space=s)) for s in ("x", "y")] == pytest.approx(
        ref, abs=2e-3
    )


def test_write_export_errors(tmp_path):
    write_poses(tmp_path / "poses.json", _poses())
    with pytest.raises(ConfigError, match="format"):
        write_export(tmp_path / "poses.json", "xml")
    with pytest.raises(InputError, match="not found"):
        write_export(tmp_path / "missing.json", "coco")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["poses.json"]


def run(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "torchpose.cli", *args], capture_output=True, text=True, cwd=cwd, env=ENV, timeout=300
    )


def _one_error_line(p, *words):
    lines = [l for l in p.stderr.splitlines() if l.strip()]
    assert p.returncode == 2 and len(lines) == 1 and lines[0].startswith("torchpose: error:"), p.stderr
    assert "Traceback" not in p.stdout + p.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.mark.slow
def test_cli_export(tmp_path):
    pd = pytest.importorskip("pandas", reason="pandas not installed (pip install pandas)")
    pred = tmp_path / "res" / "poses.json"
    write_poses(pred, _poses())
    p = run("export", f"prediction={pred}", "format=coco", "image_id_offset=1000", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    res = json.loads((tmp_path / "res" / "poses.coco.json").read_text())
    assert res == json.loads(json.dumps(to_coco(read_poses(pred), image_id_offset=1000)))
    assert [r["image_id"] for r in res] == [1005, 1006]
    out = tmp_path / "elsewhere" / "t.csv"
    p = run("export", f"prediction={pred}", "format=dlc_csv", f"output={out}", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert pd.read_csv(out, header=[0, 1, 2], index_col=0).shape == (4, 39)
    assert not (tmp_path / "res" / "poses.dlc.csv").exists()
    # user errors: one line, exit 2, nothing written
    _one_error_line(run("export", f"prediction={pred}", "format=xml", cwd=tmp_path), "format", "xml")
    _one_error_line(run("export", f"prediction={tmp_path / 'nope.json'}", "format=coco", cwd=tmp_path), "not found")
    _one_error_line(run("export", f"prediction={pred}", cwd=tmp_path), "format")
    assert sorted(p.name for p in (tmp_path / "res").iterdir()) == ["poses.coco.json", "poses.json"]
