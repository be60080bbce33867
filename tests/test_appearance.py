import json
import math
import os
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from scipy.optimize import minimize
from scipy.special import expit

from torchpose.core.body import PART_TYPES, PARTS, part_type
from torchpose.core.errors import InputError
from torchpose.core.types import Rects
from torchpose.model.appearance import (
    AppearanceModel,
    _auc,
    classification_accuracy,
    colour_features,
    fit_appearance,
    fit_logistic,
    fit_logistic_batched,
    frame_score,
    part_probability_maps,
)
from torchpose.ops.raster import rect_masks


def data_root() -> Path:
    env = os.environ.get("TORCHPOSE_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"


# ------------------------------------------------------------------------------------------------ features
def test_rgb_features_values():
    rgb = torch.tensor([[0.5, 0.25, 1.0], [0.0, 0.0, 0.0]])
    f = colour_features(rgb)
    R, G, B = 0.5, 0.25, 1.0
    assert f.shape == (2, 10)
    assert torch.allclose(f[0], torch.tensor([R, G, B, R * R, G * G, B * B, R * B, G * B, R * G, 1.0]))
    assert torch.equal(f[1], torch.tensor([0.0] * 9 + [1.0]))


@pytest.mark.parametrize("space", ["rgb", "lab", "chroma"])
def test_feature_shapes(space):
    rgb = torch.rand(4, 5, 3, dtype=torch.float64)
    f = colour_features(rgb, space)
    assert f.shape == (4, 5, 10) and f.dtype == torch.float64
    assert torch.all(f[..., 9] == 1)
    assert torch.allclose(f[..., 3:6], f[..., 0:3] ** 2)
    assert torch.allclose(f[..., 6], f[..., 0] * f[..., 2]) and torch.allclose(f[..., 8], f[..., 0] * f[..., 1])
    assert f[..., :3].min() >= -0.05 and f[..., :3].max() <= 1.05  # about [0, 1]


def test_lab_and_chroma_values():
    lab = colour_features(torch.tensor([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]), "lab")[:, :3]
    assert torch.allclose(lab, torch.tensor([[1.0, 128 / 255, 128 / 255], [0.0, 128 / 255, 128 / 255]]), atol=2e-3)
    # chromaticity does not change when the light is dimmed, intensity does
    c = torch.tensor([[0.6, 0.3, 0.15]])
    a, b = colour_features(c, "chroma"), colour_features(0.5 * c, "chroma")
    assert torch.allclose(a[0, :2], b[0, :2], atol=0.02)
    assert torch.allclose(a[0, 2], 2 * b[0, 2])
    grey = colour_features(torch.tensor([[0.4, 0.4, 0.4]]), "chroma")
    assert torch.allclose(grey[0, :3], torch.tensor([1 / 3, 1 / 3, 0.4]))


def test_features_bad_input():
    with pytest.raises(ValueError):
        colour_features(torch.rand(4, 4))
    with pytest.raises(ValueError):
        colour_features(torch.rand(4, 3), "hsv")
    with pytest.raises(ValueError):
        colour_features(torch.randint(0, 255, (4, 3)))


# ------------------------------------------------------------------------------------------------ logistic
def _two_blobs(n=1500, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    y = (torch.rand(n, generator=g) < 0.3).long()
    centre = torch.where(y[:, None] > 0, torch.tensor([0.7, 0.3, 0.3]), torch.tensor([0.4, 0.45, 0.5]))
    rgb = (centre + 0.12 * torch.randn(n, 3, generator=g)).clamp(0, 1).to(dtype)
    sw = (0.5 + torch.rand(n, generator=g)).to(dtype)
    return colour_features(rgb), y, sw


def _scipy_fit(X, y, sw, ridge, balanced=True):
    X, y, sw = X.double().numpy(), y.double().numpy(), sw.double().numpy()
    s = sw.copy()
    if balanced:
        s = np.where(y > 0, 0.5 * s / s[y > 0].sum(), 0.5 * s / s[y == 0].sum())
    s = s / s.sum()

    def f(w):
        z = X @ w
        return float(np.sum(s * (np.logaddexp(0, z) - y * z)) + 0.5 * ridge * w @ w)

    def g(w):
        p = expit(X @ w)
        return X.T @ (s * (p - y)) + ridge * w

    def h(w):
        p = expit(X @ w)
        return (X * (s * p * (1 - p))[:, None]).T @ X + ridge * np.eye(X.shape[1])

    r = minimize(f, np.zeros(X.shape[1]), jac=g, hess=h, method="trust-exact", options={"gtol": 1e-12, "maxiter": 500})
    return r.x, f


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("balanced", [True, False])
def test_irls_matches_scipy(dtype, balanced):
    X, y, sw = _two_blobs()
    ridge = 1e-4
    w_ref, f = _scipy_fit(X, y, sw, ridge, balanced)
    w = fit_logistic(X.to(dtype), y, sample_weight=sw.to(dtype), ridge=ridge, balanced=balanced, tol=1e-10)
    assert w.dtype == dtype and w.shape == (10,)
    rel = np.linalg.norm(w.double().numpy() - w_ref) / np.linalg.norm(w_ref)
    assert rel < 1e-3, rel
    assert f(w.double().numpy()) <= f(w_ref) + 1e-9
    if dtype == torch.float32:  # the optimum is computed in float64 whatever X's dtype (module docstring)
        w64 = fit_logistic(X, y, sample_weight=sw, ridge=ridge, balanced=balanced, tol=1e-10)
        assert torch.allclose(w.double(), w64, rtol=1e-5, atol=1e-5 * w64.abs().max().item())


def _halving_case():
    g = torch.Generator().manual_seed(8)
    n = 60
    x = torch.randn(n, 1, generator=g, dtype=torch.float64)
    y = (x[:, 0] > 0).long()
    x[:3] = x[:3] * 8  # far, mislabelled outliers: undamped Newton overshoots
    y[:3] = 1 - y[:3]
    return torch.cat([x, x**2, torch.ones(n, 1, dtype=torch.float64)], 1), y


def test_step_halving_never_increases_loss():
    X, y = _halving_case()
    ridge = 1e-6
    w, info = fit_logistic(X, y, ridge=ridge, balanced=False, return_info=True)
    loss = info["loss"]
    assert info["halvings"] > 0 and info["converged"]
    assert torch.all(loss[1:] <= loss[:-1])
    # the plain Newton iteration (no halving) does increase the loss on this data at some step
    Xn, yn = X.numpy(), y.double().numpy()
    s = np.full(len(yn), 1 / len(yn))
    wn, losses = np.zeros(3), []
    for _ in range(15):
        z = Xn @ wn
        losses.append(np.sum(s * (np.logaddexp(0, z) - yn * z)) + 0.5 * ridge * wn @ wn)
        p = expit(z)
        Hn = (Xn * (s * p * (1 - p))[:, None]).T @ Xn + ridge * np.eye(3)
        wn = wn - np.linalg.solve(Hn, Xn.T @ (s * (p - yn)) + ridge * wn)
    assert np.any(np.diff(losses) > 0)
    w_ref, _ = _scipy_fit(X, y, torch.ones(len(y)), ridge, balanced=False)
    assert np.linalg.norm(w.numpy() - w_ref) / np.linalg.norm(w_ref) < 1e-3


def _irls_recomputing_z(X, y, s, ridge, max_iter, tol, max_halvings=30):
    """The damped Newton of appearance._irls written plainly: X w recomputed from w at every iteration."""
    from torchpose.model.appearance import logistic_loss

    B, N, Fd = X.shape
    X64, y64, sx = X.double(), y.double(), s.to(X.dtype)
    w = torch.zeros(B, Fd, dtype=torch.float64)
    eye = ridge * torch.eye(Fd, dtype=torch.float64)
    loss = logistic_loss(X64, y64, w, s, ridge)
    active = torch.ones(B, dtype=torch.bool)
    converged = torch.zeros(B, dtype=torch.bool)
    halvings = torch.zeros(B, dtype=torch.long)
    history = [loss.clone()]
    for _ in range(max_iter):
        p = torch.sigmoid(torch.bmm(X64, w[..., None])[..., 0])
        grad = torch.bmm(X64.transpose(1, 2), (s * (p - y64))[..., None])[..., 0] + ridge * w
        hess = torch.bmm(X.transpose(1, 2), X * (sx * (p * (1 - p)).to(X.dtype))[..., None]).double() + eye
        step = torch.linalg.solve(hess, grad)
        final = active & (0.5 * (grad * step).sum(-1) <= tol)
        t = torch.ones(B, dtype=torch.float64)
        accepted = torch.zeros(B, dtype=torch.bool)
        for h in range(max_halvings + 1):
            cand = w - t[:, None] * step
            cand_loss = logistic_loss(X64, y64, cand, s, ridge)
            ok = active & ~accepted & (cand_loss <= loss)
            w = torch.where(ok[:, None], cand, w)
            loss = torch.where(ok, cand_loss, loss)
            accepted |= ok
            todo = active & ~accepted & ~final
            if not bool(todo.any()) or h == max_halvings:
                break
            t = torch.where(todo, 0.5 * t, t)
            halvings += todo.long()
        history.append(loss.clone())
        converged |= final | (active & ~accepted)
        active &= ~converged
        if not bool(active.any()):
            break
    return w, torch.stack(history), halvings


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_irls_carries_the_accepted_linear_predictor_over(dtype):
    """_irls takes each iteration's X w from the accepted step's loss instead of a product of its own: the
    same fit bit for bit as recomputing it, on rows that halve their steps and rows that do not."""
    from torchpose.model.appearance import _irls, _sample_weights

    Xh, yh = _halving_case()
    Xb, yb, _ = _two_blobs(60, 4)
    X = torch.zeros(2, 60, 10, dtype=torch.float64)
    X[0, :, :3], X[1] = Xh, Xb
    y = torch.stack([yh, yb]).double()
    mask = torch.ones(2, 60, dtype=torch.bool)
    s = _sample_weights(y, mask, None, balanced=False)
    X = X.to(dtype)
    w, info = _irls(X, y.to(dtype), s, 1e-6, 25, 1e-10)
    w_ref, loss_ref, halvings_ref = _irls_recomputing_z(X, y.to(dtype), s, 1e-6, 25, 1e-10)
    assert int(info["halvings"][0]) > 0 and int(info["halvings"][1]) == 0
    assert torch.equal(w, w_ref) and torch.equal(info["loss"], loss_ref) and torch.equal(info["halvings"], halvings_ref)


def test_separable_data_stays_finite():
    X = colour_features(torch.tensor([[0.9, 0.1, 0.1]] * 50 + [[0.1, 0.1, 0.9]] * 50))
    y = torch.tensor([1] * 50 + [0] * 50)
    w = fit_logistic(X, y)
    assert torch.isfinite(w).all() and w.abs().max() < 1e4
    assert torch.equal(torch.sigmoid(X @ w) > 0.5, y.bool())


def test_batched_equals_unbatched():
    rows = [_two_blobs(n, seed) for n, seed in ((300, 1), (520, 2), (150, 3))]
    N = max(r[0].shape[0] for r in rows)
    X = torch.zeros(3, N, 10, dtype=torch.float64)
    y = torch.zeros(3, N, dtype=torch.long)
    mask = torch.zeros(3, N, dtype=torch.bool)
    sw = torch.zeros(3, N, dtype=torch.float64)
    for b, (Xb, yb, swb) in enumerate(rows):
        n = Xb.shape[0]
        X[b, :n], y[b, :n], mask[b, :n], sw[b, :n] = Xb, yb, True, swb
        X[b, n:] = 7.0  # padding must be ignored
        y[b, n:] = 1
    wb = fit_logistic_batched(X, y, mask, sw)
    assert wb.shape == (3, 10)
    for b, (Xb, yb, swb) in enumerate(rows):
        w1 = fit_logistic(Xb, yb, sample_weight=swb)
        assert torch.allclose(wb[b], w1, rtol=1e-6, atol=1e-8), b
    # an empty row gives zeros
    mask[1] = False
    assert torch.equal(fit_logistic_batched(X, y, mask)[1], torch.zeros(10, dtype=torch.float64))


def test_logistic_bad_input():
    X = torch.rand(10, 3)
    with pytest.raises(ValueError):
        fit_logistic(X, torch.full((10,), 2))
    with pytest.raises(ValueError):
        fit_logistic(X, torch.zeros(9))
    with pytest.raises(ValueError):
        fit_logistic(X[None], torch.zeros(10))
    with pytest.raises(ValueError):
        fit_logistic(X, torch.zeros(10), sample_weight=-torch.ones(10))
    with pytest.raises(ValueError):
        fit_logistic_batched(X[None], torch.zeros(1, 10), mask=torch.ones(1, 9, dtype=torch.bool))


# ------------------------------------------------------------------------------------- synthetic person frame
COLOURS = {  # RGB in [0, 1], one per part type, far from the grey background and from each other
    "torso": (0.85, 0.1, 0.1),
    "head": (0.95, 0.75, 0.55),
    "upper_arm": (0.1, 0.75, 0.15),
    "lower_arm": (0.9, 0.9, 0.1),
    "upper_leg": (0.1, 0.2, 0.85),
    "lower_leg": (0.75, 0.1, 0.8),
}


def synthetic_pose(shift=(0.0, 0.0)) -> Rects:
    """A lateral walking pose, PARTS order, in a 160 x 120 image."""
    dx, dy = shift
    j = lambda x, y: (x + dx, y + dy)  # noqa: E731
    neck, pelvis, top = j(60, 28), j(60, 68), j(60, 8)
    sticks = [
        (neck, pelvis),
        (neck, top),
        (j(60, 31), j(48, 50)),
        (j(48, 50), j(50, 68)),  # arm 1, in front of the torso
        (j(60, 31), j(72, 48)),
        (j(72, 48), j(84, 58)),
        (pelvis, j(48, 90)),
        (j(48, 90), j(44, 112)),
        (pelvis, j(74, 89)),
        (j(74, 89), j(78, 112)),
    ]
    widths = [20, 16, 7, 6, 7, 6, 9, 8, 9, 8]
    ends = torch.tensor(sticks, dtype=torch.float32)
    return Rects.from_ends(ends, torch.tensor(widths, dtype=torch.float32))


def synthetic_frame(pose: Rects, H=120, W=160, seed=0):
    """Grey textured background with the parts drawn as filled polygons (arms over the torso)."""
    rng = np.random.default_rng(seed)
    base = cv2.resize(
        rng.uniform(0.25, 0.75, (H // 8, W // 8)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC
    )
    img = np.repeat(base[:, :, None], 3, 2) + rng.normal(0, 0.03, (H, W, 3)).astype(np.float32)
    for _ in range(25):  # low-saturation blobs
        c = tuple(float(v) for v in rng.uniform(0.3, 0.6) + rng.uniform(-0.05, 0.05, 3))
        cv2.circle(img, (int(rng.integers(0, W)), int(rng.integers(0, H))), int(rng.integers(3, 12)), c, -1)
    # parts are painted on the pixels rect_masks gives their rectangles: cv2.fillPoly also fills every pixel the
    # outline touches, a 1-px rim of label noise that this test does not want (the real-frame test has plenty)
    masks = rect_masks(pose, H, W).numpy()
    order = [0, 1, 6, 7, 8, 9, 4, 5, 2, 3]  # torso first, arm 1 last (occluding)
    for k in order:
        img[masks[k]] = COLOURS[part_type(PARTS[k])]
    img = np.clip(img, 0, 1)
    return torch.from_numpy(img).permute(2, 0, 1).contiguous()


@pytest.fixture(scope="module")
def scene():
    pose = synthetic_pose()
    frame = synthetic_frame(pose)
    present = torch.ones(10, dtype=torch.bool)
    return frame, pose, present


def _type_pixels(frame):
    """Pixels drawn in each part type's colour (the truth of the synthetic frame): (6, H, W) bool."""
    img = frame.permute(1, 2, 0)
    return torch.stack([(img - torch.tensor(COLOURS[t])).abs().amax(-1) < 1e-4 for t in PART_TYPES])


@pytest.mark.parametrize("negatives", ["background", "background+parts"])
def test_fit_appearance_separates_parts(scene, negatives):
    frame, pose, present = scene
    model = fit_appearance(
        frame, pose, present, negatives=negatives, max_negatives=5000, generator=torch.Generator().manual_seed(0)
    )
    assert model.weights.shape == (6, 10) and model.fitted.all()
    maps = part_probability_maps(frame[None], model)
    assert maps.shape == (1, 6, 120, 160) and maps.min() >= 0 and maps.max() <= 1
    truth = _type_pixels(frame)
    person = rect_masks(pose, 120, 160).any(0)
    for t in range(6):
        assert truth[t].sum() > 20
        pred = maps[0, t] > 0.5
        # part type vs background
        bg = ~person
        acc = ((pred & truth[t]).sum() + (~pred & bg).sum()).item() / (truth[t].sum() + bg.sum()).item()
        assert acc > 0.9, (PART_TYPES[t], acc)
        if negatives == "background+parts":  # also vs the other parts
            others = truth.any(0) & ~truth[t]
            acc_parts = ((pred & truth[t]).sum() + (~pred & others).sum()).item() / (
                truth[t].sum() + others.sum()
            ).item()
            assert acc_parts > 0.9, (PART_TYPES[t], acc_parts)


def test_fit_appearance_torso_excludes_arm_and_absent_types(scene):
    frame, pose, present = scene
    present = present.clone()
    present[[6, 7, 8, 9]] = False  # no legs
    model = fit_appearance(
        frame, pose, present, negatives="background+parts", generator=torch.Generator().manual_seed(1)
    )
    assert model.fitted.tolist() == [True, True, True, True, False, False]
    assert torch.all(model.weights[4:] == 0)
    maps = part_probability_maps(frame[None], model)[0]
    truth = _type_pixels(frame)
    assert torch.allclose(maps[4], torch.full_like(maps[4], 0.5))
    # the arm drawn over the torso was not learnt as torso
    assert maps[0][truth[2]].mean() < 0.2 and maps[0][truth[0]].mean() > 0.8


def test_fit_appearance_bad_input(scene):
    frame, pose, present = scene
    with pytest.raises(ValueError):
        fit_appearance(frame[0], pose, present)
    with pytest.raises(ValueError):
        fit_appearance(frame, pose[:5], present)
    with pytest.raises(ValueError):
        fit_appearance(frame, pose, present, negatives="everything")
    with pytest.raises(ValueError):
        part_probability_maps(frame, AppearanceModel(torch.zeros(6, 10)))
    with pytest.raises(ValueError):
        AppearanceModel(torch.zeros(5, 10))


def test_probability_maps_match_pixel_loop():
    g = torch.Generator().manual_seed(0)
    frames = torch.rand(2, 3, 4, 5, generator=g)
    for space in ("rgb", "lab", "chroma"):
        model = AppearanceModel(torch.randn(6, 10, generator=g), space)
        maps = part_probability_maps(frames, model, chunk_pixels=7)  # chunks that split frames
        assert maps.shape == (2, 6, 4, 5)
        for t in range(2):
            for i in range(4):
                for j in range(5):
                    x = colour_features(frames[t, :, i, j], space)
                    for k in range(6):
                        ref = 1 / (1 + math.exp(-float(x @ model.weights[k])))
                        assert abs(maps[t, k, i, j].item() - ref) < 1e-5


def test_save_load_round_trip(tmp_path, scene):
    frame, pose, present = scene
    model = fit_appearance(frame, pose, present, space="chroma", generator=torch.Generator().manual_seed(0))
    path = tmp_path / "sub" / "appearance.pt"
    model.save(path)
    assert path.is_file() and not [p for p in path.parent.iterdir() if p.name != "appearance.pt"]  # no temp left
    back = AppearanceModel.load(path)
    assert (
        back.space == "chroma" and torch.equal(back.weights, model.weights) and torch.equal(back.fitted, model.fitted)
    )
    assert torch.equal(part_probability_maps(frame[None], back), part_probability_maps(frame[None], model))


def test_load_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        AppearanceModel.load(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file at all")
    with pytest.raises(InputError):
        AppearanceModel.load(bad)
    other = tmp_path / "other.pt"
    torch.save({"something": torch.zeros(3)}, other)
    with pytest.raises(InputError):
        AppearanceModel.load(other)
    wrong = tmp_path / "wrong.pt"
    torch.save({"weights": torch.zeros(4, 10), "space": "rgb"}, wrong)
    with pytest.raises(InputError):
        AppearanceModel.load(wrong)


# ------------------------------------------------------------------------------------------------ scoring
def test_frame_score_prefers_the_true_pose(scene):
    frame, pose, present = scene
    score, per_part = frame_score(frame, pose, present)
    assert isinstance(score, int) and per_part.shape == (10,) and per_part.dtype == torch.long
    assert score == int(per_part.sum())
    for shift in ((5.0, 0.0), (0.0, 6.0), (-4.0, 3.0)):
        off = synthetic_pose(shift)
        s_off, pp_off = frame_score(frame, off, present)
        assert s_off > score, (shift, s_off, score)
        n_off, _ = frame_score(frame, off, present, normalised=True)
        n_on, pp = frame_score(frame, pose, present, normalised=True)
        assert isinstance(n_on, float) and 0 <= n_on < n_off <= 1
    # absent parts score 0; nothing present scores 0
    present2 = present.clone()
    present2[3] = False
    _, pp2 = frame_score(frame, pose, present2)
    assert pp2[3] == 0
    assert frame_score(frame, pose, torch.zeros(10, dtype=torch.bool))[0] == 0


def test_frame_score_counts_misclassified_pixels():
    # one part on a two-colour image: inside red, flanks half red, half grey -> exactly the red flank pixels
    # are misclassified with an unregularised-enough fit (they have the part's colour)
    H, W = 40, 40
    img = torch.full((3, H, W), 0.5)
    pose = Rects(torch.full((10, 2), -100.0), torch.zeros(10), torch.full((10,), 4.0), torch.full((10,), 4.0))
    part = Rects(torch.tensor([20.0, 20.0]), torch.tensor(0.0), torch.tensor(10.0), torch.tensor(4.0))
    pose = Rects(
        torch.cat([part.center[None], pose.center[1:]]),
        torch.cat([part.angle[None], pose.angle[1:]]),
        torch.cat([part.length[None], pose.length[1:]]),
        torch.cat([part.width[None], pose.width[1:]]),
    )
    present = torch.zeros(10, dtype=torch.bool)
    present[0] = True
    m = rect_masks(part, H, W)
    img[:, m] = torch.tensor([0.9, 0.1, 0.1])[:, None]
    score, pp = frame_score(img, pose, present)
    assert score == 0  # part and flanks perfectly separable
    img[:, 16:18, 15:26] = torch.tensor([0.9, 0.1, 0.1])[:, None, None]  # 2 rows of flank 0 turn red
    score, pp = frame_score(img, pose, present)
    fl = rect_masks(Rects(torch.tensor([20.0, 16.0]), torch.tensor(0.0), torch.tensor(10.0), torch.tensor(4.0)), H, W)
    red_flank = fl & ~m & (img[0] > 0.8)
    assert score == int(red_flank.sum()) == int(pp[0])


# ------------------------------------------------------------------------------------------------ accuracy
def test_auc_against_pairwise():
    g = torch.Generator().manual_seed(0)
    s = torch.randint(0, 6, (200,), generator=g).float()  # many ties
    lab = torch.rand(200, generator=g) < 0.4
    pos, neg = s[lab], s[~lab]
    ref = ((pos[:, None] > neg[None]).double() + 0.5 * (pos[:, None] == neg[None]).double()).mean().item()
    assert abs(_auc(s, lab) - ref) < 1e-12
    assert math.isnan(_auc(s, torch.zeros(200, dtype=torch.bool)))


def test_classification_accuracy(scene):
    frame, pose, present = scene
    model = fit_appearance(frame, pose, present, generator=torch.Generator().manual_seed(0))
    person = _type_pixels(frame).any(0)
    r = classification_accuracy(model, frame, person)
    assert set(r) == {"accuracy", "balanced_accuracy", "precision", "recall", "iou", "auc"}
    assert r["accuracy"] > 0.95 and r["auc"] > 0.97 and r["recall"] > 0.9
    # a wrong mask scores worse
    assert classification_accuracy(model, frame, ~person)["accuracy"] < 0.1
    with pytest.raises(ValueError):
        classification_accuracy(model, frame, person[:10])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu(scene):
    frame, pose, present = scene
    gen = torch.Generator().manual_seed(0)
    m_cpu = fit_appearance(frame, pose, present, generator=gen)
    m_gpu = fit_appearance(frame.cuda(), pose.to("cuda"), present.cuda(), generator=torch.Generator().manual_seed(0))
    assert m_gpu.weights.device.type == "cuda"
    maps_cpu = part_probability_maps(frame[None], m_cpu)
    maps_gpu = part_probability_maps(frame[None].cuda(), m_gpu).cpu()
    assert (maps_cpu - maps_gpu).abs().max() < 1e-3
    assert (
        abs(frame_score(frame, pose, present)[0] - frame_score(frame.cuda(), pose.to("cuda"), present.cuda())[0]) <= 2
    )


# ------------------------------------------------------------------------------------------------ real frame
def _mediapipe_pose(lm):
    """Rough pose from BlazePose landmarks (the sticks of ../shared/data/README.md and the default part widths)."""
    P = torch.tensor([[p[0], p[1]] for p in lm], dtype=torch.float32)
    vis = torch.tensor([p[2] for p in lm])
    mid = lambda a, b: 0.5 * (P[a] + P[b])  # noqa: E731
    neck, pelvis, ear = mid(11, 12), mid(23, 24), mid(7, 8)
    head_top = ear + 0.6 * (ear - neck)
    sticks = [
        (neck, pelvis),
        (neck, head_top),
        (P[11], P[13]),
        (P[13], P[15]),
        (P[12], P[14]),
        (P[14], P[16]),
        (P[23], P[25]),
        (P[25], P[27]),
        (P[24], P[26]),
        (P[26], P[28]),
    ]
    joints = [(11, 23), (7, 8), (11, 13), (13, 15), (12, 14), (14, 16), (23, 25), (25, 27), (24, 26), (26, 28)]
    frac = {"torso": 0.5, "head": 0.9, "upper_arm": 0.3, "lower_arm": 0.25, "upper_leg": 0.35, "lower_leg": 0.3}
    ends = torch.stack([torch.stack(s) for s in sticks])
    length = torch.linalg.vector_norm(ends[:, 1] - ends[:, 0], dim=-1)
    width = torch.tensor([frac[part_type(p)] for p in PARTS]) * length
    present = torch.tensor([bool(vis[a] >= 0.5 and vis[b] >= 0.5) for a, b in joints])
    return Rects.from_ends(ends, width), present


def test_real_frame_smoke():
    root = data_root()
    img_path = root / "clips" / "haggui_walk3" / "output_image-13.jpg"
    ref_path = root / "reference" / "mediapipe" / "haggui_walk3.json"
    if not img_path.is_file() or not ref_path.is_file():
        pytest.skip(f"real data not found under {root} (set TORCHPOSE_DATA)")
    scale = 0.6  # person ~140 px tall, the scale of the upper-bound study
    img = cv2.resize(cv2.imread(str(img_path)), None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    frame = torch.from_numpy(img[:, :, ::-1].copy()).permute(2, 0, 1).float() / 255
    lm = next(f["landmarks"] for f in json.loads(ref_path.read_text())["frames"] if f["frame"] == "output_image-13")
    pose, present = _mediapipe_pose(lm)
    pose = pose.scale(scale)
    assert present[0] and present.sum() >= 6
    t0 = time.perf_counter()
    model = fit_appearance(frame, pose, present, generator=torch.Generator().manual_seed(0))
    t1 = time.perf_counter()
    maps = part_probability_maps(frame[None], model)
    t2 = time.perf_counter()
    print(f"haggui_walk3 {tuple(frame.shape)}: fit_appearance {t1 - t0:.3f} s, maps {t2 - t1:.3f} s")
    assert maps.shape == (1, 6, frame.shape[1], frame.shape[2]) and torch.isfinite(maps).all()
    person = rect_masks(pose, frame.shape[1], frame.shape[2])[present].any(0)
    r = classification_accuracy(model, frame, person)
    assert r["auc"] > 0.75, r  # person vs background is the easy part (upper-bound note: AUC .78-.96 per type)
    score, _ = frame_score(frame, pose, present)
    assert score >= 0
