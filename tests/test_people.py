"""Several people: grouping stylised detections into people (stage1.people), the suppression of held torsos
(temporal.people), and the tracker end to end on two walkers crossing."""

import json

import pytest
import torch

from torchpose.core.body import PARTS, Body
from torchpose.core.config import PeopleConfig, load, people_count
from torchpose.core.errors import ConfigError
from torchpose.core.types import Pose, Rects, Track
from torchpose.eval.metrics import evaluate
from torchpose.eval.synth import SynthConfig, render_clip, write_clip
from torchpose.io.poses import read_poses
from torchpose.io.video import to_float
from torchpose.model.appearance import fit_appearance
from torchpose.stage1.people import Sighting, consistent, could_be_tracked, group_people, select_people
from torchpose.stage2.detect import Detector
from torchpose.temporal.people import PENALTY, Exclusion, detect_people, exclusion_of, suppress
from torchpose.temporal.sequential import SequentialDetector
from torchpose.tracker import Tracker

TORSO = PARTS.index("torso")
HAND = load("track", ["video=x", "preset=hand_set"])


# -- grouping -------------------------------------------------------------------------------------------------
def _sighting(t, x, colour, height=100.0, rank=None):
    rects = Rects(torch.tensor([[x, 50.0]] * 10), torch.zeros(10), torch.ones(10), torch.ones(10))
    s = Sighting(
        t, height, Pose(rects, torch.zeros(10), torch.ones(10, dtype=torch.bool), t), 0.1, rank or 0.1 + t / 1e3
    )
    s.colour = colour  # what the fake colour models recognise
    return s


def _fake_models():
    fits = []

    def fit(members):
        colours = {s.colour for s, _ in members}
        fits.append([s.index for s, _ in members])
        return colours  # the "model": the colours it learned

    def agreement(s, model):
        return torch.full((10,), 0.9 if s.colour in model else 0.1)

    return fit, agreement, fits


def test_grouping_known_people():
    """Two people in different clothes walking the other way, a look-alike of the first standing still, and another
    height's detection of the first: three groups, every sighting where it belongs."""
    walker = [_sighting(t, 20.0 + 5 * t, "blue") for t in range(0, 20, 2)]
    other = [_sighting(t, 200.0 - 5 * t, "yellow") for t in range(1, 20, 4)]
    twin = [_sighting(t, 150.0, "blue", rank=0.5) for t in (4, 6)]  # same clothes, elsewhere in the walker's frames
    small = _sighting(8, 61.0, "grey", height=80.0, rank=0.9)  # another height at the walker's place in frame 8
    fit, agreement, _ = _fake_models()
    sightings = walker + other + twin + [small]
    groups = group_people(sightings, walker[3], fit, agreement, PeopleConfig(), 5, 0.5)
    assert len(groups) == 3
    g0, g1, g2 = groups
    assert g0.members[0][0] is walker[3]
    held0 = {id(s) for s, _ in g0.members} | {id(s) for s in g0.claimed}
    assert held0 == {id(s) for s in walker} | {id(small)}
    assert {s.colour for s, _ in g1.members} == {"yellow"} and g1.support == len(other)
    assert {id(s) for s, _ in g2.members} | {id(s) for s in g2.claimed} == {id(s) for s in twin}
    assert len(g0.members) == 5  # build.pool.frames
    # auto: every group seen in a fifth of the 20 frames searched; N: the first and the best-supported others
    assert [g.frames for g in groups] == [10, 5, 2]
    assert select_people(groups, None, PeopleConfig(), 20) == [g0, g1]
    assert len(select_people(groups, None, PeopleConfig(support=0.1), 20)) == 3
    assert select_people(groups, 2, PeopleConfig(), 20)[1] is g1
    assert select_people(groups, 1, PeopleConfig(), 20) == [g0]


def test_a_group_holds_one_place_per_frame():
    """A look-alike beside the person in frames the person is only claimed in (not a member): the person's group
    takes the better sighting of each such frame, the look-alike's sightings seed a group of their own."""
    walker = [_sighting(t, 20.0 + 5 * t, "blue") for t in range(0, 10, 2)]
    later = [_sighting(t, 20.0 + 5 * t, "blue", rank=0.3) for t in (14, 16, 18)]
    twin = [_sighting(t, 20.0 + 5 * t + 60.0, "blue", rank=0.4) for t in (14, 16, 18)]
    fit, agreement, _ = _fake_models()
    groups = group_people(walker + later + twin, walker[0], fit, agreement, PeopleConfig(), 5, 0.5)
    held = [{id(s) for s, _ in g.members} | {id(s) for s in g.claimed} for g in groups]
    assert held[0] == {id(s) for s in walker + later}
    assert len(groups) == 2 and held[1] == {id(s) for s in twin}


def test_grouping_one_group_when_asked_and_singletons_by_strength():
    walker = [_sighting(t, 20.0 + 5 * t, "blue") for t in range(0, 10, 2)]
    clutter = _sighting(3, 300.0, "red", rank=0.05)
    fit, agreement, fits = _fake_models()
    groups = group_people(walker + [clutter], walker[0], fit, agreement, PeopleConfig(), 5, 0.5, max_groups=1)
    assert len(groups) == 1 and len(fits) == 2  # the seed's fit, then the pooled fit
    groups = group_people(walker + [clutter], walker[0], fit, agreement, PeopleConfig(), 5, 0.5)
    assert len(groups) == 2 and groups[1].support == 1
    assert len(select_people(groups, None, PeopleConfig(alone=0.0), 10)) == 1
    clutter.fraction = 0.01
    assert len(select_people(groups, None, PeopleConfig(alone=0.05), 10)) == 2


def test_grouping_stops_when_no_later_group_could_be_tracked():
    """people=auto: once the free sightings span too few frames (and none is strong alone), no further group is
    formed (no fit), and who is tracked does not change."""
    walker = [_sighting(t, 20.0 + 5 * t, "blue") for t in range(0, 20, 2)]
    clutter = [_sighting(t, 300.0, c, rank=0.5) for t, c in ((3, "red"), (9, "green"))]
    fit, agreement, fits = _fake_models()
    cfg = PeopleConfig()
    need = lambda free: could_be_tracked(free, cfg, 20)  # noqa: E731
    all_groups = group_people(walker + clutter, walker[0], fit, agreement, cfg, 5, 0.5)
    n_all = len(fits)
    pruned = group_people(walker + clutter, walker[0], fit, agreement, cfg, 5, 0.5, needed=need)
    assert len(all_groups) == 3 and len(pruned) == 1 and len(fits) - n_all == 2  # the seed's and the pooled fit
    assert select_people(all_groups, None, cfg, 20) == all_groups[:1]
    assert len(select_people(pruned, None, cfg, 20)) == 1
    assert could_be_tracked(clutter, PeopleConfig(support=0.1), 20)
    clutter[0].fraction = 0.01
    assert could_be_tracked(clutter, cfg, 20)


def test_consistency_grows_with_the_frames_between():
    cfg = PeopleConfig(max_speed=0.1, slack=0.25)
    a = _sighting(0, 0.0, "x")
    assert consistent(a, _sighting(0, 25.0, "x"), cfg) and not consistent(a, _sighting(0, 26.0, "x"), cfg)
    assert consistent(a, _sighting(10, 125.0, "x"), cfg) and not consistent(a, _sighting(10, 126.0, "x"), cfg)


def test_people_config():
    assert people_count("auto") is None and people_count(2) == 2 and people_count("3") == 3
    for bad in (0, "two", -1, True, 1.5):
        with pytest.raises(ConfigError, match="people must be auto"):
            people_count(bad)
    assert load("track", ["video=x", "people=2"]).people == 2
    with pytest.raises(ConfigError, match="build.people.support"):
        PeopleConfig(support=1.5)


# -- suppression ----------------------------------------------------------------------------------------------
def _track(centres, present=None):
    T = centres.shape[0]
    c = centres[:, None, :].expand(T, 10, 2).clone()
    rects = Rects(c, torch.zeros(T, 10), torch.full((T, 10), 20.0), torch.full((T, 10), 8.0))
    pres = torch.ones(T, 10, dtype=torch.bool) if present is None else present[:, None].expand(T, 10).clone()
    return Track(rects, torch.ones(T, 10), pres, torch.arange(T))


def test_exclusion_and_suppress():
    held = _track(torch.tensor([[10.0, 10.0], [50.0, 50.0], [90.0, 90.0]]), torch.tensor([True, True, False]))
    ex = exclusion_of([held], radius=5.0)
    cand = Rects(
        torch.tensor([[[12.0, 10.0], [30.0, 30.0]], [[50.0, 56.0], [50.0, 54.0]], [[90.0, 90.0], [0.0, 0.0]]]),
        torch.zeros(3, 2),
        torch.ones(3, 2),
        torch.ones(3, 2),
    )
    assert ex.near(slice(None), cand.center).tolist() == [[True, False], [False, True], [False, False]]
    assert ex.penalty(slice(None), cand).tolist() == [[PENALTY, 0.0], [0.0, PENALTY], [0.0, 0.0]]
    later = _track(torch.tensor([[11.0, 10.0], [70.0, 50.0], [90.0, 90.0]]))
    out = suppress(later, ex)
    assert out.present.any(1).tolist() == [False, True, True]  # frame 3: the earlier person is absent there
    assert suppress(later, None) is later
    assert exclusion_of([], 5.0) is None


@pytest.fixture(scope="module")
def walkers():
    return render_clip(
        SynthConfig(
            num_frames=10, height=160, width=240, person_height=80.0, seed=2, distractor="puppet", min_visible=0.5
        )
    )


def _model(frames, truth, t=0):
    return fit_appearance(frames[t], truth.rects[t], truth.present[t], generator=torch.Generator().manual_seed(0))


def test_detect_people_follow_each_walker_and_never_share_a_torso(walkers):
    """The walker's and the other walker's appearance: each detector stays on its person, the first person's track
    is the one it has alone, and a second detector with the first one's appearance finds no torso of its own (every
    frame absent) instead of a copy."""
    frames = to_float(torch.from_numpy(walkers.frames).permute(0, 3, 1, 2), "cpu")
    body = Body.from_height(80.0)
    cfg = HAND.detect

    def make(model, height=80.0):
        det = Detector(Body.from_height(height), model, tuple(frames.shape[-2:]), cfg)
        return SequentialDetector(det, HAND.motion, "mode_parent")

    walker, other = (_model(frames, t) for t in walkers.people)
    chunks = [(frames[:5], None), (frames[5:], None)]
    both = list(detect_people([make(walker), make(other, 0.92 * 80)], chunks, torch.Generator().manual_seed(1)))
    alone = list(detect_people([make(walker)], chunks, torch.Generator().manual_seed(1)))
    assert len(both) == 2 and all(len(d) == 2 for d in both)
    first, second = (Track.cat([d[k].track for d in both]) for k in (0, 1))
    assert torch.equal(first.rects.center, Track.cat([d[0].track for d in alone]).rects.center)
    for track, truth in ((first, walkers.people[0]), (second, walkers.people[1])):
        d = (track.rects.center[:, TORSO] - truth.rects.center[:, TORSO]).norm(dim=-1)
        seen = track.present[:, TORSO] & truth.present[:, TORSO]
        assert int(seen.sum()) >= 6 and bool((d[seen] < 0.5 * float(body.length[TORSO])).all()), d
    twice = list(detect_people([make(walker), make(walker)], chunks, torch.Generator().manual_seed(1)))
    copy = Track.cat([d[1].track for d in twice])
    assert not bool(copy.present.any())


def test_video_variant_people_first_as_alone_and_no_copy(walkers):
    """variant=video: the first person's track is its track alone, a second detector with the same appearance
    takes no torso the first holds (the chain's absent state instead)."""
    from torchpose.core.config import VariantConfig
    from torchpose.temporal.video import VideoDetector

    frames = to_float(torch.from_numpy(walkers.frames).permute(0, 3, 1, 2), "cpu")
    body = Body.from_height(80.0)
    model = _model(frames, walkers.people[0])

    def make():
        return VideoDetector(
            Detector(body, model, tuple(frames.shape[-2:]), HAND.detect), HAND.motion, VariantConfig("video")
        )

    chunks = [(frames[:5], None), (frames[5:], None)]
    both = list(detect_people([make(), make()], chunks, torch.Generator().manual_seed(-2)))
    alone = list(detect_people([make()], chunks, torch.Generator().manual_seed(-2)))
    first, second = (Track.cat([d[k].track for d in both]) for k in (0, 1))
    assert torch.equal(first.rects.center, Track.cat([d[0].track for d in alone]).rects.center)
    assert bool(first.present[:, TORSO].all())
    radius = float(HAND.detect.exclusion) * float(body.length[TORSO])
    on = second.present[:, TORSO]
    d = (first.rects.center[:, TORSO] - second.rects.center[:, TORSO]).norm(dim=-1)
    assert bool((d[on] > radius).all())


def test_penalty_in_the_tree_moves_the_torso(walkers):
    """A team-mate in the same clothes: penalising the torso someone else holds moves the detector onto the other
    person."""
    clip = render_clip(
        SynthConfig(num_frames=3, height=160, width=240, person_height=80.0, seed=2, distractor="lookalike")
    )
    frames = to_float(torch.from_numpy(clip.frames).permute(0, 3, 1, 2), "cpu")
    model = _model(frames, clip.people[0])
    body = Body.from_height(80.0)
    det = SequentialDetector(Detector(body, model, tuple(frames.shape[-2:]), HAND.detect), HAND.motion, "mode_parent")
    free = det(frames, None, torch.Generator().manual_seed(0))
    radius = float(HAND.detect.exclusion) * float(body.length[TORSO])
    margin = float(HAND.detect.bandwidth) * float(body.length[TORSO])
    ex = Exclusion(
        free.track.rects.center[:, TORSO : TORSO + 1], free.track.present[:, TORSO : TORSO + 1], radius, margin
    )
    moved = det(frames, None, torch.Generator().manual_seed(0), exclude=ex)
    d = (moved.track.rects.center[:, TORSO] - free.track.rects.center[:, TORSO]).norm(dim=-1)
    assert bool((d > radius).all())
    mate = (moved.track.rects.center[:, TORSO] - clip.people[1].rects.center[:, TORSO]).norm(dim=-1)
    assert bool((mate < radius).all()), mate


# -- end to end -----------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_tracker_follows_two_walkers_crossing(tmp_path):
    """The built-in two-walker clip: both people grouped and tracked, poses.json lists both, model_building.json
    lists their groups, and each truth person is matched to a track of its own with a good PCP."""
    clip = render_clip(SynthConfig(num_frames=40, distractor="puppet", min_visible=0.5))
    video = write_clip(clip, tmp_path / "walkers.mp4")
    tracker = Tracker(overrides=["people=2", "device=cpu"])
    res = tracker.track(video)
    assert [k for k, _ in res.people] == [0, 1]
    files = tracker.write(res, tmp_path / "out", overlay=False)
    pf = read_poses(files["poses"])
    assert [k for k, _ in pf.all_people()] == [0, 1]
    doc = json.loads(files["model_building"].read_text())
    assert [p["id"] for p in doc["people"]] == [0, 1] and all(p["member_frames"] for p in doc["people"])
    truth = read_poses(tmp_path / "truth.json")
    m = evaluate(pf, truth)
    matched = {t["id"]: t for t in m["truth_people"]}
    assert {matched[0]["matched_person"], matched[1]["matched_person"]} == {0, 1}
    for t in matched.values():
        assert t["strict"]["overall"] >= 0.6, m["truth_people"]
