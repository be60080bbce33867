"""The limb chains of variant=video (variant.limbs=chain, torchpose.temporal.video): each part's chain in time
given its parent's track against brute-force enumeration, and the detector end to end on a synthetic walk."""

import itertools
import math

import pytest
import torch

from torchpose.core.body import PARTNER, PARTS, Body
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
from torchpose.temporal.video import VideoDetector, limb_unary, parent_column, part_transition

TORSO = PARTS.index("torso")
HAND = load("track", ["video=x", "preset=hand_set"])


def _conditional(collected, pairwise, parent):
    """Each frame's conditional log posterior of the part given the parent's candidate, by explicit sums."""
    T, K, _ = pairwise.shape
    out = torch.full((T, K), -math.inf, dtype=collected.dtype)
    for t in range(T):
        if parent[t] < 0:
            continue
        a = [float(collected[t, k] + pairwise[t, k, parent[t]]) for k in range(K)]
        z = math.log(sum(math.exp(x) for x in a if x > -math.inf))
        for k in range(K):
            out[t, k] = a[k] - z
    return out


def _brute(evidence, tr, absent, enter, leave):
    """The best path over all (K + 1)^T paths (-1 = absent), by direct summation of the chain's score."""
    T, K = evidence.shape
    best, best_s = None, -math.inf
    for path in itertools.product(range(-1, K), repeat=T):
        s = 0.0
        for t, x in enumerate(path):
            s += float(absent[t]) if x < 0 else float(evidence[t, x])
            if t:
                p = path[t - 1]
                if p >= 0 and x >= 0:
                    s += float(tr[t - 1, p, x])
                elif p >= 0:
                    s -= leave
                elif x >= 0:
                    s -= enter
        if s > best_s:
            best, best_s = path, s
    return list(best), best_s


def _problem(seed, T=3, K=3, Kp=2):
    g = torch.Generator().manual_seed(seed)
    collected = 2 * torch.randn(T, K, generator=g, dtype=torch.float64)
    pairwise = 2 * torch.randn(T, K, Kp, generator=g, dtype=torch.float64)
    pairwise[0, 1, :] = -math.inf  # a candidate incompatible with every parent candidate
    tr = 2 * torch.randn(T - 1, K, K, generator=g, dtype=torch.float64)
    absent = torch.randn(T, generator=g, dtype=torch.float64) - 1.0
    return collected, pairwise, tr, absent


@pytest.mark.parametrize("seed", range(6))
def test_limb_chain_given_the_parents_is_the_best_path(seed):
    """Two levels as the tree runs them: an upper limb given a fixed torso track (absent in one frame), then the
    lower limb given the upper limb's chosen path; each chain's path is the brute-force best one."""
    enter, leave = 0.8, 1.1
    torso = torch.tensor([0, -1, 1]) if seed % 2 else torch.tensor([1, 0, 1])
    c1, w1, tr1, a1 = _problem(seed)
    e1 = limb_unary(c1, parent_column(w1, torso))
    ref1 = _conditional(c1, w1, torso)
    assert torch.allclose(e1, ref1) and torch.equal(torch.isinf(e1), torch.isinf(ref1))
    path1, score1 = chain_best(e1, tr1, a1, enter, leave)
    want1, want_s1 = _brute(ref1, tr1, a1, enter, leave)
    assert path1.tolist() == want1 and float(score1) == pytest.approx(want_s1)
    if (torso < 0).any():
        assert (path1[torso < 0] < 0).all()  # no parent, no part
    c2, w2, tr2, a2 = _problem(100 + seed, Kp=3)
    e2 = limb_unary(c2, parent_column(w2, path1))
    path2, score2 = chain_best(e2, tr2, a2, enter, leave)
    want2, want_s2 = _brute(_conditional(c2, w2, path1), tr2, a2, enter, leave)
    assert path2.tolist() == want2 and float(score2) == pytest.approx(want_s2)


def test_the_motion_model_links_a_limb_across_frames():
    """A limb candidate that is best in one frame alone but far from the limb elsewhere is not taken."""
    c = torch.tensor([[1.0, 0.0], [0.0, 1.5], [1.0, 0.0]])  # frame 1: the far candidate has more evidence
    centre = torch.tensor([[[0.0, 0.0], [80.0, 0.0]]] * 3)
    rects = Rects(centre, torch.zeros(3, 2), torch.full((3, 2), 20.0), torch.full((3, 2), 8.0))
    p = MotionParams("bounded_velocity", v_max=10.0, epsilon=0.01)
    e = limb_unary(c, torch.zeros(3, 2))
    tr = torch.stack([part_transition(rects[t - 1], rects[t], p, "upper_arm") for t in (1, 2)])
    ref = motion_log_potential(rects[0][None], rects[1][None], p, "upper_arm")[0].T
    assert torch.equal(tr[0], ref)
    path, _ = chain_best(e, tr, -3.0, 3.0, 3.0)
    assert path.tolist() == [0, 0, 0]
    still = torch.zeros_like(tr)
    free, _ = chain_best(e, still, -3.0, 3.0, 3.0)
    assert free.tolist() == [0, 1, 0]


def test_variant_limbs_config():
    assert VariantConfig().limbs == "mode_parent"
    cfg = load("track", ["video=x", "variant=video", "variant.limbs=chain"])
    assert cfg.variant.limbs == "chain"
    with pytest.raises(ConfigError, match="variant.limbs must be one of mode_parent, chain"):
        load("track", ["video=x", "variant=video", "variant.limbs=tree"])


@pytest.fixture(scope="module")
def walk():
    clip = render_clip(SynthConfig(num_frames=10, height=120, width=160, person_height=60.0, seed=3, min_visible=0.5))
    frames = to_float(torch.from_numpy(clip.frames).permute(0, 3, 1, 2), "cpu")
    pose = clip.truth[0]
    model = fit_appearance(
        frames[0], pose.rects, pose.present, negatives="background+parts", generator=torch.Generator().manual_seed(0)
    )
    return clip, frames, model


def _detector(model, size, limbs):
    from omegaconf import OmegaConf

    cfg = OmegaConf.create(OmegaConf.to_container(OmegaConf.structured(HAND.detect)))
    OmegaConf.update(cfg, "num_samples", 300)
    det = Detector(Body.from_height(60.0), model, size, cfg)
    motion = load("track", ["video=x", "preset=hand_set", "motion=bounded_velocity"]).motion
    return VideoDetector(det, motion, VariantConfig("video", limbs=limbs))


def test_limb_chains_track_the_synthetic_walk(walk):
    clip, frames, model = walk
    vd = _detector(model, frames.shape[-2:], "chain")
    g = torch.Generator().manual_seed(0)
    chunks = [vd.evidence(frames[:4], None, g), vd.evidence(frames[4:], None, g)]
    torso, _ = vd.torso_track(chunks)
    tracks = vd.limb_tracks(chunks, torso)
    dets = vd.decode(chunks, torch.Generator().manual_seed(1))
    assert [len(d.track) for d in dets] == [4, 6]
    out = Track.cat([d.track for d in dets])
    # every part of the track is its chain's candidate, the score its chain marginal
    for t in range(len(frames)):
        c, r = (chunks[0], t) if t < 4 else (chunks[1], t - 4)
        key, row = c.frames[r]
        prep = c.preps[key][1]
        for (n, side), (idx, _) in tracks.items():
            p = n if side == 1 else PARTNER[n]
            assert bool(out.present[t, p]) == (int(idx[t]) >= 0)
            if int(idx[t]) >= 0:
                assert torch.allclose(out.rects.center[t, p], prep.rects[n].center[row, int(idx[t])])
                assert 0.0 < float(out.score[t, p]) <= 1.0 + 1e-6
    assert dets[0].samples.shape[0] == 4 and dets[0].evidence.shape == (4,)
    pe, pp = sticks_from_track(out)
    te, tp = sticks_from_track(clip.truth)
    rates = pcp(pe, pp, te, tp)
    assert rates.rates["torso"] == 1.0 and rates.overall >= 0.8, rates.rates
