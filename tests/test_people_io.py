"""Several tracked people in the output files: poses.json's ``people``, the overlay's colour families, COCO
``track_id`` and DeepLabCut's multi-animal CSV, evaluation matching predicted to true people, and the synthetic
clips' truth of every person."""

import colorsys
import csv
import json

import cv2
import numpy as np
import pytest
import torch

from torchpose.core.body import PARTS
from torchpose.core.errors import InputError
from torchpose.core.types import Rects, Track
from torchpose.eval.datasets import load_reference, load_references
from torchpose.eval.metrics import evaluate, evaluation_table
from torchpose.eval.synth import DISTRACTOR_COLOURS, SynthConfig, render_clip, write_clip
from torchpose.io.export import DLC_INDIVIDUAL, PUPPET_KEYPOINTS, dlc_csv_text, person_view, to_coco
from torchpose.io.poses import PosesFile, from_dict, read_poses, to_dict, write_poses
from torchpose.io.video import VideoSource, draw_person, person_colours, person_hue, write_overlay

CLEAN = dict(noise_std=0.0, clutter=0, motion_blur=False)


def _track(seed: int, T: int = 4, shift: float = 0.0) -> Track:
    g = torch.Generator().manual_seed(seed)
    ends = 40.0 + 150.0 * torch.rand(T, 10, 2, 2, generator=g, dtype=torch.float64) + shift
    present = torch.rand(T, 10, generator=g) > 0.2
    present[:, 0] = True
    rects = Rects.from_ends(ends, torch.full((T, 10), 9.0, dtype=torch.float64))
    score = torch.rand(T, 10, generator=g, dtype=torch.float64) * present
    return Track(rects.to(dtype=torch.float32), score.float(), present, torch.tensor([3, 4, 5, 7])[:T])


def _two(truth=False) -> PosesFile:
    a, b = _track(1), _track(2, shift=20.0)
    b.present[2] = False  # person 5 is absent from the third frame
    return PosesFile(a, "in.mp4", 320, 240, 25.0, truth, people=((0, a), (5, b)))


# -- poses.json ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("truth", [False, True])
def test_poses_round_trip_with_two_people(tmp_path, truth):
    pf = _two(truth)
    write_poses(tmp_path / "p.json", pf)
    d = json.loads((tmp_path / "p.json").read_text())
    assert d["people"] == [0, 5] and d["primary"] == 0
    fr = d["frames"][2]
    assert [e["id"] for e in fr["people"]] == [0, 5]
    assert fr["people"][0]["parts"] == fr["parts"]  # the primary's entry repeats parts
    assert all(v is None for v in fr["people"][1]["parts"].values())
    back = read_poses(tmp_path / "p.json")
    assert back.truth == truth and [k for k, _ in back.people] == [0, 5] and back.primary_id == 0
    assert back.person(0) is back.track
    for k, t in pf.people:
        got = back.person(k)
        assert got.present.equal(t.present) and got.index.equal(t.index)
        m = t.present
        torch.testing.assert_close(got.rects.ends()[m], t.rects.ends()[m], atol=2e-3, rtol=0)
    with pytest.raises(KeyError):
        back.person(1)


def test_the_primary_need_not_come_first(tmp_path):
    a, b = _track(1), _track(2)
    pf = PosesFile(b, people=((0, a), (1, b)))
    assert pf.primary_id == 1
    back = from_dict(json.loads(json.dumps(to_dict(pf))))
    assert back.primary_id == 1 and back.track.present.equal(b.present)


def test_one_person_files_are_unchanged(tmp_path):
    t = _track(1)
    one = to_dict(PosesFile(t, "in.mp4", 320, 240, 25.0))
    assert "people" not in one and "primary" not in one and all("people" not in f for f in one["frames"])
    assert to_dict(PosesFile(t, "in.mp4", 320, 240, 25.0, people=((0, t),))) == one  # one person: no people
    back = from_dict(one)
    assert back.people == () and back.all_people() == [(0, back.track)] and back.primary_id == 0
    # the primary's parts of a file of several people are what a reader of one person gets
    d2 = to_dict(_two())
    assert [f["parts"] for f in d2["frames"]] == [f["parts"] for f in one["frames"]]


def test_people_must_share_the_frames_and_hold_the_primary():
    a = _track(1)
    with pytest.raises(ValueError, match="frames"):
        PosesFile(a, people=((0, a), (1, _track(2, T=3))))
    with pytest.raises(ValueError, match="repeated"):
        PosesFile(a, people=((0, a), (0, _track(2))))
    with pytest.raises(ValueError, match="primary"):
        PosesFile(a, people=((1, _track(2)), (2, _track(3))))


def _malformed(case: str) -> dict:
    d = to_dict(_two())
    if case == "ids not a list":
        d["people"] = 0
    elif case == "one id":
        d["people"] = [0]
    elif case == "repeated ids":
        d["people"] = [0, 0]
    elif case == "primary unknown":
        d["primary"] = 3
    elif case == "frame without people":
        del d["frames"][1]["people"]
    elif case == "ids out of order":
        d["frames"][1]["people"].reverse()
    elif case == "person without parts":
        del d["frames"][0]["people"][1]["parts"]
    elif case == "bad part":
        d["frames"][0]["people"][1]["parts"]["torso"] = {"ends": [1, 2]}
    return d


@pytest.mark.parametrize(
    "case",
    [
        "ids not a list",
        "one id",
        "repeated ids",
        "primary unknown",
        "frame without people",
        "ids out of order",
        "person without parts",
        "bad part",
    ],
)
def test_malformed_people_are_one_input_error(tmp_path, case):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(_malformed(case)))
    with pytest.raises(InputError) as e:
        read_poses(p)
    assert "bad.json" in str(e.value) and "\n" not in str(e.value)


# -- overlay ---------------------------------------------------------------------------------------------------


def _standing(x: float, T: int = 3) -> Track:
    """A puppet-sized figure of thick vertical bars around ``x`` (every part present)."""
    center = torch.zeros(T, 10, 2)
    center[..., 0] = x + torch.linspace(-30, 30, 10)
    center[..., 1] = 120.0
    rects = Rects(center, torch.full((T, 10), 1.5708), torch.full((T, 10), 120.0), torch.full((T, 10), 16.0))
    present = torch.ones(T, 10, dtype=torch.bool)
    return Track(rects, present.float(), present, torch.arange(T))


def _hue_pixels(img: np.ndarray, hue: float, tol: float = 0.07) -> int:
    """Saturated, bright pixels of ``img`` (RGB) within ``tol`` of ``hue`` (0..1, circular)."""
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV_FULL).astype(np.float64) / 255.0
    d = np.abs((hsv[..., 0] - hue + 0.5) % 1.0 - 0.5)
    return int(((d < tol) & (hsv[..., 1] > 0.5) & (hsv[..., 2] > 0.4)).sum())


def test_person_colour_families_are_apart():
    for k in range(4):
        for t, rgb in person_colours(k).items():
            h = colorsys.rgb_to_hsv(*(c / 255.0 for c in rgb))[0]
            assert abs((h - person_hue(k) + 0.5) % 1.0 - 0.5) <= 0.051, (k, t)
    assert abs((person_hue(0) - person_hue(1) + 0.5) % 1.0 - 0.5) > 0.3
    img = np.zeros((240, 320, 3), np.uint8)
    draw_person(img, _standing(100.0), 0, 1, thickness=3)
    assert _hue_pixels(img, person_hue(1)) > 500 and _hue_pixels(img, person_hue(0)) == 0


def test_overlay_of_two_people_draws_both_colour_families(tmp_path):
    path = tmp_path / "in.mp4"
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (320, 240))
    for _ in range(3):
        wr.write(np.full((240, 320, 3), 30, np.uint8))
    wr.release()
    src = VideoSource(path)
    a, b = _standing(80.0), _standing(240.0)
    out = write_overlay(src, a, tmp_path / "two.mp4", people=[(0, a), (1, b)])
    single = write_overlay(src, a, tmp_path / "one.mp4")
    assert write_overlay(src, a, tmp_path / "one_listed.mp4", people=[(0, a)]).read_bytes() == single.read_bytes()
    frame = dict(VideoSource(out).frames())[1]
    one = dict(VideoSource(single).frames())[1]
    left, right = frame[:, :160], frame[:, 160:]
    # person 0 (red family) on the left, person 1 (blue family) on the right, not the other way round
    assert _hue_pixels(left, person_hue(0)) > 300 and _hue_pixels(right, person_hue(1)) > 300
    assert _hue_pixels(left, person_hue(1)) < 30 and _hue_pixels(right, person_hue(0)) < 30
    assert _hue_pixels(one[:, 160:], person_hue(1)) < 30  # the single-person overlay draws nobody there
    assert not np.array_equal(frame, one)


# -- exports ---------------------------------------------------------------------------------------------------


def test_coco_has_one_result_per_person_per_frame_with_its_track_id():
    pf = _two()
    res = to_coco(pf, image_id_offset=10)
    assert [(r["image_id"], r["track_id"]) for r in res] == [
        (13, 0),
        (13, 5),
        (14, 0),
        (14, 5),
        (15, 0),
        (17, 0),
        (17, 5),
    ]
    for k, t in pf.people:  # each person's results are what its own file exports, with its id
        mine = [r for r in res if r["track_id"] == k]
        alone = to_coco(person_view(pf, t), image_id_offset=10)
        assert mine == [dict(r, track_id=k) for r in alone]
    assert {r["track_id"] for r in to_coco(PosesFile(_track(1)))} == {0}


def test_dlc_csv_multi_animal_header(tmp_path):
    pf = _two()
    rows = list(csv.reader(dlc_csv_text(pf, scorer="me").splitlines()))
    assert [r[0] for r in rows[:4]] == ["scorer", "individuals", "bodyparts", "coords"]
    n = 3 * len(PUPPET_KEYPOINTS)
    assert rows[0][1:] == ["me"] * 2 * n
    assert (
        rows[1][1:]
        == [DLC_INDIVIDUAL.format(0)] * n + [DLC_INDIVIDUAL.format(5)] * n
        == ["person0"] * n + ["person5"] * n
    )
    assert rows[2][1:] == [k for k in PUPPET_KEYPOINTS for _ in range(3)] * 2
    assert rows[3][1:] == ["x", "y", "likelihood"] * 2 * len(PUPPET_KEYPOINTS)
    assert [r[0] for r in rows[4:]] == ["3", "4", "5", "7"]
    for j, (_, t) in enumerate(pf.people):  # each individual's columns are its single-animal CSV
        alone = list(csv.reader(dlc_csv_text(person_view(pf, t), scorer="me").splitlines()))
        assert [r[0] for r in alone[:3]] == ["scorer", "bodyparts", "coords"]
        assert [r[1 + j * n : 1 + (j + 1) * n] for r in rows[4:]] == [r[1:] for r in alone[3:]]
    pd = pytest.importorskip("pandas", reason="pandas not installed (pip install pandas)")
    path = tmp_path / "p.csv"
    path.write_text(dlc_csv_text(pf))
    df = pd.read_csv(path, header=[0, 1, 2, 3], index_col=0)
    assert list(dict.fromkeys(df.columns.get_level_values(1))) == ["person0", "person5"]
    assert df.shape == (4, 2 * n)


# -- evaluation ------------------------------------------------------------------------------------------------


def _garbage(t: Track) -> Track:
    r = t.rects
    return Track(Rects(r.center + 500.0, r.angle, r.length, r.width), t.score, t.present, t.index)


def test_evaluate_matches_the_predicted_person_that_is_the_truth():
    truth = _track(1)
    pred = PosesFile(_garbage(truth), people=((0, _garbage(truth)), (1, truth)))
    pred = PosesFile(pred.people[0][1], people=pred.people)
    m = evaluate(pred, PosesFile(truth, truth=True))
    assert m["matched_person"] == 1 and m["strict"]["overall"] == 1.0 and m["loose"]["overall"] == 1.0
    assert [(p["id"], p["overall"]) for p in m["people"]] == [(0, 0.0), (1, 1.0)]
    assert "matched predicted person #1 of 2" in evaluation_table(m)
    # the primary alone scores nothing: the match is what makes the score
    assert evaluate(PosesFile(pred.track), PosesFile(truth, truth=True))["strict"]["overall"] == 0.0


def test_evaluate_one_on_each_side_keeps_its_output():
    truth, pred = _track(1), _track(2)
    m = evaluate(PosesFile(pred), PosesFile(truth, truth=True))
    assert set(m) == {"frames", "frames_matched", "thresh", "side_agnostic", "strict", "loose", "counts", "correct"} | {
        "matched_person",
        "people",
    }
    assert m["matched_person"] == 0 and m["people"][0]["overall"] == m["strict"]["overall"]
    assert "matched" not in evaluation_table(m)


def test_evaluate_assigns_swapped_ids_to_their_truth_people():
    t0, t1 = _track(1), _track(2, shift=60.0)
    truth = PosesFile(t0, truth=True, people=((0, t0), (1, t1)))
    p_a, p_b = Track(t1.rects, t1.score, t1.present, t1.index), Track(t0.rects, t0.score, t0.present, t0.index)
    pred = PosesFile(p_a, people=((7, p_a), (8, p_b)))  # 7 is truth 1, 8 is truth 0
    m = evaluate(pred, truth)
    assert m["aggregate"] == "mean" and m["strict"]["overall"] == 1.0
    assert [(t["id"], t["matched_person"]) for t in m["truth_people"]] == [(0, 8), (1, 7)]
    assert {p["id"]: p["matched_truth"] for p in m["people"]} == {7: 1, 8: 0}
    assert "mean over 2 truth people" in evaluation_table(m)
    # one prediction against two truths: the other truth person scores nothing, the mean is a half
    one = evaluate(PosesFile(p_b), truth)
    assert [t["matched_person"] for t in one["truth_people"]] == [0, None]
    assert one["strict"]["overall"] == pytest.approx(0.5)


# -- synthetic clips -------------------------------------------------------------------------------------------


def test_puppet_clip_has_the_truth_of_both_walkers(tmp_path):
    clip = render_clip(SynthConfig(distractor="puppet", num_frames=20, **CLEAN))
    assert len(clip.people) == 2 and clip.people[0] is clip.truth
    main, other = clip.people
    dx_main = main.rects.center[-1, 0, 0] - main.rects.center[0, 0, 0]
    dx_other = other.rects.center[-1, 0, 0] - other.rects.center[0, 0, 0]
    assert dx_main > 10 and dx_other < -10  # two walkers crossing
    # the second truth is where the yellow shirt is drawn: its torso in frame 0, where the two are apart
    assert abs(float(main.rects.center[0, 0, 0] - other.rects.center[0, 0, 0])) > 80
    r = other.rects[0, 0]
    H, W = clip.frames.shape[1:3]
    ys, xs = np.mgrid[0:H, 0:W]
    u = (float(torch.cos(r.angle)), float(torch.sin(r.angle)))
    along = (xs - float(r.center[0])) * u[0] + (ys - float(r.center[1])) * u[1]
    across = -(xs - float(r.center[0])) * u[1] + (ys - float(r.center[1])) * u[0]
    inside = (np.abs(along) < 0.35 * float(r.length)) & (np.abs(across) < 0.3 * float(r.width))
    mean = clip.frames[0][inside].astype(np.float64).mean(0)
    assert np.abs(mean - DISTRACTOR_COLOURS["torso"]).max() < 0.12 * 255
    # a clip of one person has only its own truth
    assert len(render_clip(SynthConfig(num_frames=2, **CLEAN)).people) == 1
    # truth.json carries both, loaded back as two truth people; the single-person loader reads the main one
    write_clip(clip, tmp_path / "clip.mp4")
    pf = read_poses(tmp_path / "truth.json")
    assert pf.truth and [k for k, _ in pf.people] == [0, 1] and pf.primary_id == 0
    torch.testing.assert_close(pf.person(1).rects.ends(), other.rects.ends(), atol=2e-3, rtol=0)
    refs = load_references(tmp_path / "truth.json")
    assert [k for k, _ in refs] == [0, 1]
    torch.testing.assert_close(refs[1][1].ends, other.rects.ends(), atol=2e-3, rtol=0)
    torch.testing.assert_close(load_reference(tmp_path / "truth.json").ends, main.rects.ends(), atol=2e-3, rtol=0)
    # the truth scores itself perfectly, each walker matched to itself
    m = evaluate(pf, refs)
    assert m["strict"]["overall"] == 1.0 and [t["matched_person"] for t in m["truth_people"]] == [0, 1]


def test_the_walker_in_front_hides_the_one_behind():
    base = dict(distractor="puppet", num_frames=48, **CLEAN)
    seen = render_clip(SynthConfig(min_visible=0.5, **base))
    every = render_clip(SynthConfig(**base))
    assert np.array_equal(seen.frames, every.frames)
    main, other = seen.people
    gap = (main.rects.center[:, 0, 0] - other.rects.center[:, 0, 0]).abs()
    t = int(gap.argmin())
    assert float(gap[t]) < 0.3 * float(main.rects.width[t, 0])  # the torsos cross
    assert every.people[1].present[t, 0] and not other.present[t, 0]  # hidden behind the main torso
    far = int(gap.argmax())
    assert other.present[far, 0]
    assert torch.equal(
        seen.truth.present, render_clip(SynthConfig(min_visible=0.5, **dict(base, distractor="none"))).truth.present
    )


def test_lookalike_is_a_second_truth_person():
    clip = render_clip(SynthConfig(distractor="lookalike", num_frames=12, **CLEAN))
    assert len(clip.people) == 2
    hip_x = clip.people[1].rects.ends()[:, PARTS.index("upper_leg_1"), 0, 0]
    assert float(hip_x.max() - hip_x.min()) < 0.01 and abs(float(hip_x[0]) - 0.75 * clip.frames.shape[2]) < 0.01
    assert len(render_clip(SynthConfig(distractor="torso_arms", num_frames=2, **CLEAN)).people) == 1


def test_clip_input_of_the_crossing_walkers(tmp_path):
    from experiments.common import clip_input

    path, ref, ph = clip_input("synthetic:walk:puppet", tmp_path, num_frames=6)
    assert path.exists() and len(ref) == 6 and ph == SynthConfig.person_height
    refs = load_references(tmp_path / "synthetic_walk_puppet_truth.json")
    assert len(refs) == 2 and torch.equal(refs[0][1].ends, ref.ends)


@pytest.mark.slow
def test_cli_evaluate_matches_people(tmp_path):
    """``torchpose evaluate`` against a truth of two people: the assignment and the mean in metrics.json and in
    the printed table (a subprocess running this checkout's package)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    env = dict(os.environ, HYDRA_FULL_ERROR="0", PYTHONPATH=str(repo))
    t0, t1 = _track(1), _track(2, shift=60.0)
    write_poses(tmp_path / "truth.json", PosesFile(t0, truth=True, people=((0, t0), (1, t1))))
    pred = PosesFile(t1, people=((3, t1), (4, _garbage(t0)), (5, t0)))
    write_poses(tmp_path / "pred.json", pred)
    p = subprocess.run(
        [sys.executable, "-m", "torchpose.cli", "evaluate", f"prediction={tmp_path / 'pred.json'}"]
        + [f"truth={tmp_path / 'truth.json'}", f"output_dir={tmp_path / 'ev'}"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert [(t["id"], t["matched_person"]) for t in m["truth_people"]] == [(0, 5), (1, 3)]
    assert m["strict"]["overall"] == 1.0 and m["aggregate"] == "mean"
    assert "truth #0 <- predicted #5" in p.stdout and "mean over 2 truth people" in p.stdout
