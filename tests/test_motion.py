"""Motion models against their formulas evaluated by slow loops (scipy as the reference densities)."""

import math
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from scipy import special, stats

from torchpose.core.errors import ConfigError
from torchpose.core.types import Rects
from torchpose.model.motion import MOTION_MODELS, MotionParams, motion_log_potential, motion_params

CONF = Path(__file__).resolve().parents[1] / "conf" / "motion"


def rand_rects(B, K, seed, spread=20.0, dtype=torch.float64, device="cpu"):
    g = torch.Generator().manual_seed(seed)
    c = spread * torch.randn(B, K, 2, generator=g, dtype=dtype) + 50.0
    a = (torch.rand(B, K, generator=g, dtype=dtype) * 2 - 1) * math.pi
    L = 20 + 10 * torch.rand(B, K, generator=g, dtype=dtype)
    return Rects(c, a, L, 0.4 * L).to(device)


def loop_potential(prev, cur, p: MotionParams):
    """The formula of each model, one pair at a time (math/scipy, float64)."""
    B, Kc = cur.shape
    Kp = prev.shape[1]
    out = torch.zeros(B, Kc, Kp, dtype=torch.float64)
    for b in range(B):
        for i in range(Kc):
            for j in range(Kp):
                dx = float(cur.center[b, i, 0] - prev.center[b, j, 0])
                dy = float(cur.center[b, i, 1] - prev.center[b, j, 1])
                if p.model == "bounded_velocity":
                    out[b, i, j] = 0.0 if math.hypot(dx, dy) <= float(p.v_max) else math.log(float(p.epsilon))
                elif p.model == "gaussian_von_mises":
                    out[b, i, j] = (
                        stats.norm.logpdf(dx, 0.0, float(p.sigma_x))
                        + stats.norm.logpdf(dy, 0.0, float(p.sigma_y))
                        + stats.vonmises.logpdf(float(cur.angle[b, i]), float(p.kappa), loc=float(prev.angle[b, j]))
                    )
    return out


@pytest.mark.parametrize(
    "params",
    [
        MotionParams("bounded_velocity", v_max=15.0, epsilon=1e-3),
        MotionParams("bounded_velocity", v_max=30.0, epsilon=0.25),
        MotionParams("gaussian_von_mises", sigma_x=7.0, sigma_y=14.0, kappa=3.0),
        MotionParams("gaussian_von_mises", sigma_x=10.0, sigma_y=10.0, kappa=0.0),
        MotionParams("none"),
    ],
)
def test_potential_matches_formula_loop(params, device):
    prev, cur = rand_rects(3, 4, seed=1), rand_rects(3, 5, seed=2)
    got = motion_log_potential(prev.to(device), cur.to(device), params, "torso")
    assert got.shape == (3, 5, 4) and got.device.type == device.type
    want = loop_potential(prev, cur, params)
    torch.testing.assert_close(got.cpu(), want)
    if params.model == "bounded_velocity":  # both branches occur, so the test sees the threshold
        assert (got == 0).any() and (got < 0).any()


def test_bounded_velocity_inside_outside_boundary():
    prev = Rects(torch.zeros(1, 1, 2), torch.zeros(1, 1), torch.full((1, 1), 10.0), torch.full((1, 1), 4.0))
    # distances 0, 5 (exactly v_max, inside per eq. 3.2.5: <=), 5.01, 100
    c = torch.tensor([[[0.0, 0.0], [3.0, 4.0], [5.01, 0.0], [60.0, 80.0]]])
    cur = Rects(c, torch.tensor([[0.0, 1.0, 2.0, 3.0]]), torch.full((1, 4), 10.0), torch.full((1, 4), 4.0))
    p = MotionParams("bounded_velocity", v_max=5.0, epsilon=0.01)
    got = motion_log_potential(prev, cur, p, "head")[0, :, 0]
    torch.testing.assert_close(got, torch.tensor([0.0, 0.0, math.log(0.01), math.log(0.01)]))
    # the angle plays no role in the bounded velocity model
    assert motion_log_potential(prev, cur, p, "head")[0, 0, 0] == 0


def test_von_mises_large_kappa_is_finite_and_correct():
    prev, cur = rand_rects(2, 3, seed=3), rand_rects(2, 3, seed=4)
    k = 800.0  # i0(800) overflows float64; i0e does not
    p = MotionParams("gaussian_von_mises", sigma_x=5.0, sigma_y=6.0, kappa=k)
    got = motion_log_potential(prev, cur, p, "torso")
    assert torch.isfinite(got).all()
    dth = cur.angle[:, :, None] - prev.angle[:, None, :]
    d = cur.center[:, :, None, :] - prev.center[:, None, :, :]
    log_i0 = math.log(special.i0e(k)) + k
    want = (
        torch.tensor(stats.norm.logpdf(d[..., 0].numpy(), 0, 5.0) + stats.norm.logpdf(d[..., 1].numpy(), 0, 6.0))
        + k * torch.cos(dth)
        - math.log(2 * math.pi)
        - log_i0
    )
    torch.testing.assert_close(got, want)


def test_von_mises_uses_direction_not_axis():
    """A part turned by pi (proximal and distal swapped) is the least likely orientation, not the same."""
    prev = Rects(torch.zeros(1, 1, 2), torch.zeros(1, 1), torch.full((1, 1), 10.0), torch.full((1, 1), 4.0))
    cur = Rects(
        torch.zeros(1, 3, 2),
        torch.tensor([[0.0, math.pi / 2, math.pi]]),
        torch.full((1, 3), 10.0),
        torch.full((1, 3), 4.0),
    )
    got = motion_log_potential(prev, cur, MotionParams("gaussian_von_mises", kappa=2.0), "upper_arm")[0, :, 0]
    assert got[0] > got[1] > got[2]
    torch.testing.assert_close(got[0] - got[2], torch.tensor(4.0))  # kappa (cos 0 - cos pi)


def test_float32_and_batch_shapes():
    prev, cur = rand_rects(2, 7, seed=5, dtype=torch.float32), rand_rects(2, 3, seed=6, dtype=torch.float32)
    got = motion_log_potential(prev, cur, MotionParams("gaussian_von_mises"), "torso")
    assert got.dtype == torch.float32 and got.shape == (2, 3, 7)
    torch.testing.assert_close(
        got.double(),
        loop_potential(prev.to(dtype=torch.float64), cur.to(dtype=torch.float64), MotionParams("gaussian_von_mises")),
        atol=1e-4,
        rtol=1e-5,
    )
    empty = motion_log_potential(prev, cur[:, :0], MotionParams("bounded_velocity"), "torso")
    assert empty.shape == (2, 0, 7)
    with pytest.raises(ValueError):
        motion_log_potential(prev[:1], cur, MotionParams("gaussian_von_mises"), "torso")
    with pytest.raises(ValueError):
        motion_log_potential(prev, cur, MotionParams("gaussian_von_mises"), "tail")


def test_gradient_wrt_tensor_parameters():
    prev, cur = rand_rects(2, 3, seed=7), rand_rects(2, 4, seed=8)

    def f(sx, sy, k):
        return motion_log_potential(
            prev, cur, MotionParams("gaussian_von_mises", sigma_x=sx, sigma_y=sy, kappa=k), "torso"
        )

    args = tuple(torch.tensor(v, dtype=torch.float64, requires_grad=True) for v in (9.0, 12.0, 2.5))
    assert torch.autograd.gradcheck(f, args)
    # analytic d/dkappa of the von Mises term: cos(dtheta) - I1(k)/I0(k)
    f(*args).sum().backward()
    dth = cur.angle[:, :, None] - prev.angle[:, None, :]
    want = float((torch.cos(dth) - special.i1(2.5) / special.i0(2.5)).sum())
    assert args[2].grad.item() == pytest.approx(want, rel=1e-9)
    # epsilon is learnable too
    eps = torch.tensor(0.1, dtype=torch.float64, requires_grad=True)
    out = motion_log_potential(prev, cur, MotionParams("bounded_velocity", v_max=20.0, epsilon=eps), "torso")
    out.sum().backward()
    n_out = int((out < 0).sum())
    assert n_out > 0 and eps.grad.item() == pytest.approx(n_out / 0.1)


# ------------------------------------------------------------------------------------------ per-part overrides
def test_per_part_override_takes_effect():
    prev, cur = rand_rects(2, 4, seed=9), rand_rects(2, 5, seed=10)
    p = MotionParams(
        "bounded_velocity",
        v_max=5.0,
        epsilon=0.01,
        limb_scale=1.0,
        per_part={"arm": {"v_max": 1000.0}, "lower_arm": {"model": "gaussian_von_mises", "sigma_x": 3.0}},
    )
    base = motion_log_potential(prev, cur, p, "torso")
    torch.testing.assert_close(
        base, loop_potential(prev, cur, MotionParams("bounded_velocity", v_max=5.0, epsilon=0.01))
    )
    assert (base < 0).any()
    # class override: every arm pair is inside v_max = 1000
    ua = motion_log_potential(prev, cur, p, "upper_arm_1")
    assert (ua == 0).all()
    # the type entry comes after the class entry: lower arm = Gaussian with sigma_x 3 (v_max 1000 irrelevant)
    la = motion_log_potential(prev, cur, p, "lower_arm")
    want = loop_potential(prev, cur, MotionParams("gaussian_von_mises", sigma_x=3.0, limb_scale=1.0))
    torch.testing.assert_close(la, want)
    # legs untouched
    torch.testing.assert_close(motion_log_potential(prev, cur, p, "upper_leg"), base)
    assert p.for_part("upper_arm").v_max == 1000.0 and p.for_part("torso").v_max == 5.0
    assert p.for_part("lower_arm").model == "gaussian_von_mises" and p.for_part("lower_arm").per_part == {}


def test_limb_scale_widens_the_limbs_only_and_per_part_stays_absolute():
    prev, cur = rand_rects(2, 6, seed=11), rand_rects(2, 7, seed=12)
    for model in ("bounded_velocity", "gaussian_von_mises"):
        p = MotionParams(
            model,
            v_max=9.0,
            sigma_x=6.0,
            sigma_y=4.0,
            limb_scale=2.5,
            per_part={"lower_leg": {"v_max": 3.0, "sigma_x": 2.0}},
        )
        shared = MotionParams(model, v_max=9.0, sigma_x=6.0, sigma_y=4.0)
        wide = MotionParams(model, v_max=22.5, sigma_x=15.0, sigma_y=10.0)
        for part in ("torso", "head"):
            torch.testing.assert_close(motion_log_potential(prev, cur, p, part), loop_potential(prev, cur, shared))
        for part in ("upper_arm", "lower_arm_2", "upper_leg_1"):
            torch.testing.assert_close(motion_log_potential(prev, cur, p, part), loop_potential(prev, cur, wide))
        # an override is absolute; the keys it leaves alone keep the scaled value
        ll = MotionParams(model, v_max=3.0, sigma_x=2.0, sigma_y=10.0)
        torch.testing.assert_close(motion_log_potential(prev, cur, p, "lower_leg"), loop_potential(prev, cur, ll))
    assert (loop_potential(prev, cur, wide) != loop_potential(prev, cur, shared)).any()
    assert MotionParams("bounded_velocity", limb_scale=2.0).for_part("upper_arm").limb_scale == 1.0


# ---------------------------------------------------------------------------------------------- config
def test_motion_params_from_config_files():
    """Each option of the motion group names its model; its parameters are the config's defaults, and with
    preset=hand_set bounded velocity has the thesis's v_max of 8 pixels per frame."""
    from torchpose.core.config import MotionConfig, load

    got = {}
    for path in sorted(CONF.glob("*.yaml")):
        assert set(OmegaConf.load(path)) == {"model"}, path  # only what differs from MotionConfig
        got[path.stem] = motion_params(load("track", ["video=x", f"motion={path.stem}"]).motion)
        assert got[path.stem].model == path.stem
        assert got[path.stem] == motion_params(MotionConfig(model=path.stem))
    assert set(got) == set(MOTION_MODELS)
    assert got["bounded_velocity"].limb_scale == got["gaussian_von_mises"].limb_scale == 2.0
    g = got["gaussian_von_mises"]
    assert 7 <= g.sigma_x <= 14 and 7 <= g.sigma_y <= 14 and 1 <= g.kappa <= 4  # the thesis's ranges (6.2.2)
    hand = motion_params(load("track", ["video=x", "preset=hand_set", "motion=bounded_velocity"]).motion)
    assert hand.v_max == 8.0 and 0 < hand.epsilon < 0.01


def test_motion_params_from_dictconfig_with_overrides():
    cfg = OmegaConf.create({"model": "bounded_velocity", "v_max": 8, "per_part": {"lower_arm": {"v_max": 14}}})
    p = motion_params(cfg)
    assert isinstance(p.per_part, dict) and p.for_part("lower_arm_2").v_max == 14 and p.for_part("head").v_max == 8
    assert motion_params(None).model == "none"
    assert motion_params({"model": "none", "per_part": None}).per_part == {}


@pytest.mark.parametrize(
    "cfg, words",
    [
        ({"model": "constant_velocity"}, "model"),
        ({"model": "bounded_velocity", "v_max": 0.0}, "v_max"),
        ({"model": "bounded_velocity", "v_max": -3}, "v_max"),
        ({"model": "bounded_velocity", "epsilon": 0.0}, "epsilon"),
        ({"model": "bounded_velocity", "epsilon": 1.5}, "epsilon"),
        ({"model": "gaussian_von_mises", "sigma_x": 0.0}, "sigma_x"),
        ({"model": "gaussian_von_mises", "sigma_y": -1.0}, "sigma_y"),
        ({"model": "gaussian_von_mises", "kappa": -0.5}, "kappa"),
        ({"model": "gaussian_von_mises", "kappa": "high"}, "kappa"),
        ({"model": "none", "per_part": {"tail": {"v_max": 3}}}, "tail"),
        ({"model": "none", "per_part": {"upper_arm_1": {"v_max": 3}}}, "upper_arm_1"),
        ({"model": "none", "per_part": {"head": {"vmax": 3}}}, "vmax"),
        ({"model": "none", "per_part": {"head": {"v_max": -3}}}, "per_part.head.v_max"),
        ({"model": "none", "per_part": {"arm": {"model": "brownian"}}}, "per_part.arm.model"),
        ({"model": "none", "per_part": {"arm": 3}}, "arm"),
        ({"model": "none", "speed": 3}, "speed"),
        ({"model": "bounded_velocity", "predict": "kalman"}, "predict"),
        ({"model": "bounded_velocity", "limb_scale": 0}, "limb_scale"),
        ({"model": "gaussian_von_mises", "limb_scale": "fast"}, "limb_scale"),
    ],
)
def test_config_errors_are_one_line(cfg, words):
    with pytest.raises(ConfigError) as e:
        motion_params(cfg)
    msg = str(e.value)
    assert words in msg and "\n" not in msg


def test_tensor_parameters_are_validated():
    with pytest.raises(ConfigError):
        MotionParams("gaussian_von_mises", sigma_x=torch.tensor(-1.0))
    p = MotionParams("gaussian_von_mises", kappa=torch.tensor(0.5, requires_grad=True))
    assert p.kappa.requires_grad


def test_for_part_is_derived_once_for_numbers_and_afresh_for_tensors():
    """for_part caches the derived parameters of plain numbers per part type (the tracker asks for them every
    frame); with tensor parameters (learnable, maybe updated in place) every call derives them again."""
    p = MotionParams("bounded_velocity", v_max=8.0, limb_scale=2.0, per_part={"torso": {"v_max": 5.0}})
    a = p.for_part("upper_arm")
    assert a is p.for_part("upper_arm_2") and a.v_max == 16.0 and p.for_part("torso").v_max == 5.0
    assert p.for_part("lower_leg").v_max == 16.0 and p.for_part("head").v_max == 8.0
    assert p == MotionParams("bounded_velocity", v_max=8.0, limb_scale=2.0, per_part={"torso": {"v_max": 5.0}})
    v = torch.tensor(8.0, requires_grad=True)
    q = MotionParams("bounded_velocity", v_max=v, limb_scale=2.0)
    first = q.for_part("upper_arm").v_max
    with torch.no_grad():
        v.mul_(2.0)
    assert float(first.detach()) == 16.0 and float(q.for_part("upper_arm").v_max.detach()) == 32.0
