"""The chain in time with an absent state (torchpose.temporal.chain) against brute-force enumeration."""

import itertools
import math

import pytest
import torch

from torchpose.temporal.chain import chain_best, chain_marginals, chain_samples, path_score


def _problem(T=4, K=3, seed=0, pad=True):
    g = torch.Generator().manual_seed(seed)
    unary = torch.randn(T, K, generator=g, dtype=torch.float64)
    if pad:
        unary[1, -1] = -math.inf  # a padded candidate
    tr = torch.randn(T - 1, K, K, generator=g, dtype=torch.float64)
    absent = torch.randn(T, generator=g, dtype=torch.float64)
    return unary, tr, absent, 0.7, 1.3


def _brute(unary, tr, absent, enter, leave):
    """Every path's score by direct summation of the chain's definition (independent of path_score)."""
    T, K = unary.shape
    scores = {}
    for path in itertools.product(range(-1, K), repeat=T):
        s = 0.0
        prev = None  # the clip's start is free
        for t, x in enumerate(path):
            s += float(absent[t]) if x < 0 else float(unary[t, x])
            if prev is None:
                pass
            elif prev < 0 and x >= 0:
                s -= enter
            elif prev >= 0 and x < 0:
                s -= leave
            elif prev >= 0 and x >= 0:
                s += float(tr[t - 1, prev, x])
            prev = x
        scores[path] = s
    return scores


def test_marginals_and_partition_match_enumeration():
    unary, tr, absent, enter, leave = _problem()
    scores = _brute(unary, tr, absent, enter, leave)
    vals = torch.tensor(list(scores.values()), dtype=torch.float64)
    log_z = torch.logsumexp(vals, 0)
    res = chain_marginals(unary, tr, absent, enter, leave)
    assert float(res.log_partition) == pytest.approx(float(log_z), abs=1e-9)
    T, K = unary.shape
    expect = torch.full((T, K + 1), -math.inf, dtype=torch.float64)
    for path, s in scores.items():
        for t, x in enumerate(path):
            col = K if x < 0 else x
            expect[t, col] = torch.logaddexp(expect[t, col], torch.tensor(s - float(log_z), dtype=torch.float64))
    assert torch.allclose(res.marginals.exp(), expect.exp(), atol=1e-9)
    assert torch.allclose(torch.logsumexp(res.marginals, 1), torch.zeros(T, dtype=torch.float64), atol=1e-9)
    assert res.marginals[1, K - 1] == -math.inf  # the padded candidate


def test_best_path_matches_enumeration():
    for seed in range(5):
        unary, tr, absent, enter, leave = _problem(seed=seed)
        scores = _brute(unary, tr, absent, enter, leave)
        best = max(scores, key=scores.get)
        path, score = chain_best(unary, tr, absent, enter, leave)
        assert tuple(path.tolist()) == best
        assert float(score) == pytest.approx(scores[best], abs=1e-9)
        assert float(path_score(path, unary, tr, absent, enter, leave)) == pytest.approx(scores[best], abs=1e-9)


def test_callable_transition_is_the_tensor():
    unary, tr, absent, enter, leave = _problem(T=5)
    a = chain_marginals(unary, tr, absent, enter, leave)
    b = chain_marginals(unary, lambda t: tr[t - 1], absent, enter, leave)
    assert torch.allclose(a.marginals, b.marginals) and torch.allclose(a.log_partition, b.log_partition)
    assert torch.equal(
        chain_best(unary, tr, absent, enter, leave)[0], chain_best(unary, lambda t: tr[t - 1], absent, enter, leave)[0]
    )


def test_samples_follow_the_posterior():
    unary, tr, absent, enter, leave = _problem(T=3, K=2, pad=False)
    scores = _brute(unary, tr, absent, enter, leave)
    vals = torch.tensor(list(scores.values()), dtype=torch.float64)
    p = torch.softmax(vals, 0)
    g = torch.Generator().manual_seed(1)
    S = 40000
    paths = chain_samples(unary, tr, absent, enter, leave, S, g)
    assert paths.shape == (S, 3)
    counts = {k: 0 for k in scores}
    for row in paths.tolist():
        counts[tuple(row)] += 1
    freq = torch.tensor([counts[k] / S for k in scores], dtype=torch.float64)
    assert (freq - p).abs().max() < 0.01


def test_absent_state_starts_and_ends_a_track():
    # a person in frames 2-4 only (no candidate elsewhere): the track is absent outside
    T, K = 7, 2
    unary = torch.full((T, K), -math.inf)
    unary[2:5, 0] = 0.0
    tr = torch.zeros(T - 1, K, K)
    path, _ = chain_best(unary, tr, absent=-2.0, enter=2.0, leave=2.0)
    assert path.tolist() == [-1, -1, 0, 0, 0, -1, -1]
    # a one-frame gap in the evidence is bridged when leaving and re-entering costs more than the gap
    unary[3, 0] = -math.inf
    unary[3, 1] = -1.5
    path, _ = chain_best(unary, tr, absent=-2.0, enter=2.0, leave=2.0)
    assert path.tolist() == [-1, -1, 0, 1, 0, -1, -1]


def test_motion_potential_keeps_the_track_on_one_person():
    # two people, the distractor scores a little higher in one frame: a switch costs more than it gains
    unary = torch.tensor([[0.0, -0.5], [0.0, -0.5], [-0.3, 0.0], [0.0, -0.5]])
    stay, jump = 0.0, math.log(0.01)
    tr = torch.tensor([[stay, jump], [jump, stay]]).expand(3, 2, 2)
    path, _ = chain_best(unary, tr, absent=-5.0, enter=1.0, leave=1.0)
    assert path.tolist() == [0, 0, 0, 0]
    no_motion = torch.zeros(3, 2, 2)
    assert chain_best(unary, no_motion, absent=-5.0, enter=1.0, leave=1.0)[0].tolist() == [0, 0, 1, 0]


def test_no_candidates_at_all_is_absent_everywhere():
    unary = torch.empty(3, 0)
    path, score = chain_best(unary, torch.empty(2, 0, 0), absent=-1.0, enter=1.0, leave=1.0)
    assert path.tolist() == [-1, -1, -1] and float(score) == pytest.approx(-3.0)
    m = chain_marginals(unary, torch.empty(2, 0, 0), absent=-1.0, enter=1.0, leave=1.0)
    assert torch.allclose(m.marginals, torch.zeros(3, 1))


def test_gradcheck_through_the_partition():
    unary, tr, absent, enter, leave = _problem(T=3, K=2, pad=False)
    unary.requires_grad_(True)
    tr.requires_grad_(True)
    absent.requires_grad_(True)
    e = torch.tensor(enter, dtype=torch.float64, requires_grad=True)
    lv = torch.tensor(leave, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda u, w, a, x, y: chain_marginals(u, w, a, x, y).log_partition, (unary, tr, absent, e, lv)
    )


def test_bad_shapes_are_errors():
    with pytest.raises(ValueError, match="transition"):
        chain_best(torch.zeros(3, 2), torch.zeros(3, 2, 2), 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="absent"):
        chain_best(torch.zeros(3, 2), torch.zeros(2, 2, 2), torch.zeros(2), 0.0, 0.0)
    with pytest.raises(ValueError, match="unary"):
        chain_best(torch.zeros(3), torch.zeros(2, 2, 2), 0.0, 0.0, 0.0)


def test_the_ends_of_the_clip_are_free():
    """A track present from the first frame to the last pays neither entry nor exit; one that starts inside pays
    the entry cost."""
    unary = torch.zeros(3, 1)
    tr = torch.zeros(2, 1, 1)
    path, score = chain_best(unary, tr, absent=-10.0, enter=4.0, leave=4.0)
    assert path.tolist() == [0, 0, 0] and float(score) == pytest.approx(0.0)
    late = torch.tensor([[-math.inf], [0.0], [0.0]])
    path, score = chain_best(late, tr, absent=-3.0, enter=4.0, leave=4.0)
    assert path.tolist() == [-1, 0, 0] and float(score) == pytest.approx(-7.0)


def test_samples_refuse_a_chain_without_a_finite_path():
    unary = torch.full((2, 1), -math.inf)
    with pytest.raises(ValueError, match="no path"):
        chain_samples(unary, torch.zeros(1, 1, 1), -math.inf, 0.0, 0.0, 4)
