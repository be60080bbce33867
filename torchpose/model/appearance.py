"""Colour appearance of the body parts: quadratic logistic regression fitted by IRLS, probability maps, and
the thesis's frame score.

The appearance of a part type is a logistic regression on a quadratic expansion of a pixel's colour (thesis
4.3.2, "Input data"; eq. 5.1.1)::

    x = (c1, c2, c3, c1^2, c2^2, c3^2, c1 c3, c2 c3, c1 c2, 1),    P(part | x) = sigmoid(x . beta)

with ``(c1, c2, c3) = (R, G, B)`` in ``[0, 1]`` as in the thesis. Two other colour spaces are offered for
the thesis's future-work item 1 (illumination invariance); see :func:`colour_features`.

Fitting (:func:`fit_logistic`, :func:`fit_logistic_batched`) is Newton-Raphson / iteratively reweighted least
squares with step halving (thesis eq. 4.3.13: a step is taken when it improves the objective, otherwise it is
halved), on a weighted, ridge-penalised log-loss. The ridge keeps separable data (a part of one flat colour)
from driving the weights to infinity. Classes are balanced by default (each class carries half of the total
sample weight) because a part is a few hundred pixels against a frame of hundreds of thousands.

Precision: the quadratic features make the Hessian ill-conditioned, so an all-float32 IRLS reaches the float64
loss but not the float64 weights (about 1e-3 relative off the optimum). Here the cheap ``N x F`` products that fix
the optimum (``X w``, the gradient, the loss) run in float64, and only the ``N x F^2`` Hessian ``X^T W X`` (which
sets the step, not the fixed point) in the dtype of ``X``; the ``F x F`` solves are float64. Float32 input then
matches the float64 weights (tests/test_appearance.py checks 1e-5 relative), for less than all-float64 costs.

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    D. Ramanan, D. A. Forsyth, A. Zisserman. Strike a Pose: Tracking People by Finding Stylized Poses. CVPR 2005.
    T. Hastie, R. Tibshirani, J. Friedman. The Elements of Statistical Learning, 4.4 (logistic regression). 2001.
    S. Boyd, L. Vandenberghe. Convex Optimization, 9.5 (Newton decrement as the stopping criterion). 2004.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from torchpose.core.body import PART_TYPES, PARTS, part_type
from torchpose.core.config import COLOUR_SPACES, AppearanceConfig
from torchpose.core.errors import InputError
from torchpose.core.types import Rects
from torchpose.io.atomic import atomic_path
from torchpose.ops.raster import flank_rects, rect_masks

__all__ = [
    "COLOUR_SPACES",
    "NUM_FEATURES",
    "colour_coordinates",
    "colour_features",
    "logistic_loss",
    "fit_logistic",
    "fit_logistic_batched",
    "AppearanceModel",
    "fit_appearance",
    "part_probability_maps",
    "frame_score",
    "classification_accuracy",
]

#: Length of the quadratic feature vector (9 colour terms and the constant 1).
NUM_FEATURES = 10
#: Type index (into PART_TYPES) of each of the 10 PARTS.
PART_TYPE_INDEX: tuple[int, ...] = tuple(PART_TYPES.index(part_type(p)) for p in PARTS)
#: PARTS indices of the arms (removed from the torso's positives: the occluding arm, thesis Figure 4.18).
ARM_PARTS: tuple[int, ...] = tuple(i for i, p in enumerate(PARTS) if "arm" in p)
_CHROMA_EPS = 0.03  # regularises r, g chromaticity of near-black pixels towards grey (1/3, 1/3)


# ----------------------------------------------------------------------------------------------------- features
def colour_features(rgb: Tensor, space: str = AppearanceConfig.space) -> Tensor:
    """Quadratic colour features of pixels.

    Args:
        rgb: ``(..., 3)`` sRGB colours in ``[0, 1]``, channel LAST (use ``frame.permute(1, 2, 0)`` for a
            ``(3, H, W)`` frame).
        space: which three colour coordinates ``(c1, c2, c3)`` are expanded:

            * ``"rgb"``: ``(R, G, B)``, the thesis's features (eq. 5.1.1).
            * ``"lab"``: CIE Lab (D65, :func:`kornia.color.rgb_to_lab`) scaled to about ``[0, 1]``:
              ``(L / 100, (a + 128) / 255, (b + 128) / 255)``. Separates lightness from colour.
            * ``"chroma"``: normalised rg chromaticity and intensity,
              ``r = (R + e/3) / (S + e)``, ``g = (G + e/3) / (S + e)``, ``I = S / 3`` with ``S = R + G + B`` and
              ``e = 0.03`` (so that near-black pixels, whose chromaticity is noise, tend to grey). ``r`` and ``g``
              do not change when the illumination is scaled (up to ``e``); only ``I`` does.

    Returns:
        ``(..., 10)``: ``(c1, c2, c3, c1^2, c2^2, c3^2, c1 c3, c2 c3, c1 c2, 1)`` in ``rgb``'s dtype (for
        ``"rgb"`` exactly ``(R, G, B, R^2, G^2, B^2, RB, GB, RG, 1)``).

    Example:
        >>> colour_features(torch.tensor([0.5, 0.25, 1.0])).tolist()
        [0.5, 0.25, 1.0, 0.25, 0.0625, 1.0, 0.5, 0.25, 0.125, 1.0]
    """
    if not isinstance(rgb, Tensor) or rgb.shape[-1:] != (3,):
        raise ValueError(f"rgb must be a tensor of shape (..., 3), got {getattr(rgb, 'shape', type(rgb))}")
    if space not in COLOUR_SPACES:
        raise ValueError(f"space must be one of {COLOUR_SPACES}, got {space!r}")
    if not rgb.is_floating_point():
        raise ValueError(f"rgb must be floating point in [0, 1], got {rgb.dtype}")
    c1, c2, c3 = colour_coordinates(rgb, space, dim=-1).unbind(-1)
    return torch.stack(_quadratic_terms(c1, c2, c3) + [torch.ones_like(c1)], -1)


def _quadratic_terms(c1: Tensor, c2: Tensor, c3: Tensor) -> list[Tensor]:
    """The 9 non-constant features of :func:`colour_features`, in its order."""
    return [c1, c2, c3, c1 * c1, c2 * c2, c3 * c3, c1 * c3, c2 * c3, c1 * c2]


def colour_coordinates(rgb: Tensor, space: str = AppearanceConfig.space, dim: int = -1) -> Tensor:
    """The three colour coordinates ``(c1, c2, c3)`` of :func:`colour_features` in ``space``, along ``dim`` of
    ``rgb`` (``-1``: ``(..., 3)`` pixels; ``1``: ``(T, 3, H, W)`` frames), same shape as ``rgb``."""
    if space == "rgb":
        return rgb
    if space == "lab":
        import kornia

        scale = torch.tensor([1 / 100, 1 / 255, 1 / 255], dtype=rgb.dtype, device=rgb.device)
        shift = torch.tensor([0.0, 128 / 255, 128 / 255], dtype=rgb.dtype, device=rgb.device)
        x = rgb.movedim(dim, -1)
        flat = x.reshape(-1, 3)
        lab = kornia.color.rgb_to_lab(flat.T.reshape(1, 3, -1, 1).clamp(0, 1))[0, :, :, 0].T
        return (lab * scale + shift).reshape(x.shape).movedim(-1, dim)
    s = rgb.sum(dim, keepdim=True)
    rg = (rgb.narrow(dim, 0, 2) + _CHROMA_EPS / 3) / (s + _CHROMA_EPS)
    return torch.cat([rg, s / 3], dim=dim)


# ---------------------------------------------------------------------------------------------------- logistic
def _sample_weights(y: Tensor, mask: Tensor, sample_weight: Tensor | None, balanced: bool) -> Tensor:
    """Normalised per-sample weights ``(B, N)`` (float64): zero where masked, summing to 1 per row (or 0)."""
    s = mask.to(torch.float64)
    if sample_weight is not None:
        s = s * sample_weight.to(torch.float64)
    if balanced:
        yp = y.to(torch.float64)
        s1 = (s * yp).sum(-1, keepdim=True)
        s0 = (s * (1 - yp)).sum(-1, keepdim=True)
        both = (s1 > 0) & (s0 > 0)
        bal = torch.where(yp > 0.5, 0.5 / s1.clamp_min(1e-300), 0.5 / s0.clamp_min(1e-300))
        s = torch.where(both, s * bal, s)
    tot = s.sum(-1, keepdim=True)
    return torch.where(tot > 0, s / tot.clamp_min(1e-300), s)


def logistic_loss(X: Tensor, y: Tensor, w: Tensor, s: Tensor, ridge: float) -> Tensor:
    """The objective that :func:`fit_logistic` minimises, for batched data.

    ``L(w) = sum_i s_i * (softplus(x_i . w) - y_i * x_i . w) + 0.5 * ridge * |w|^2``, the weighted negative
    log-likelihood of thesis eq. 4.3.10 plus a ridge (``s`` already normalised to sum to 1).

    Args:
        X: ``(B, N, F)``; y: ``(B, N)``; w: ``(B, F)``; s: ``(B, N)``.

    Returns:
        ``(B,)`` float64.
    """
    return _loss_and_z(X, y, w, s, ridge)[0]


def _loss_and_z(X: Tensor, y: Tensor, w: Tensor, s: Tensor, ridge: float) -> tuple[Tensor, Tensor]:
    """:func:`logistic_loss` and the linear predictor ``z = X w`` ``(B, N)`` it was computed from."""
    z = torch.bmm(X, w.to(X.dtype)[..., None])[..., 0]
    ell = F.softplus(z) - y * z
    return (s * ell.to(torch.float64)).sum(-1) + 0.5 * ridge * (w.to(torch.float64) ** 2).sum(-1), z


def _irls(X: Tensor, y: Tensor, s: Tensor, ridge: float, max_iter: int, tol: float, max_halvings: int = 30):
    """Batched damped Newton on :func:`logistic_loss`. Returns (w (B, F) float64, info dict)."""
    B, N, Fd = X.shape
    f64 = torch.float64
    X64, y64 = X.to(f64), y.to(f64)  # z, p, gradient and loss in float64 (cheap, N x F): they fix the optimum
    sx = s.to(X.dtype)
    w = torch.zeros(B, Fd, dtype=f64, device=X.device)
    eye = ridge * torch.eye(Fd, dtype=f64, device=X.device)
    # z = X w of the current w, carried over from the accepted step's loss (the same bmm on the same w: the
    # next iteration's probabilities need no product of their own)
    loss, z = _loss_and_z(X64, y64, w, s, ridge)
    history = [loss.clone()]
    active = torch.ones(B, dtype=torch.bool, device=X.device)
    converged = torch.zeros(B, dtype=torch.bool, device=X.device)
    halvings = torch.zeros(B, dtype=torch.long, device=X.device)
    iterations = 0
    for _ in range(max_iter):
        iterations += 1
        p = torch.sigmoid(z)
        grad = torch.bmm(X64.transpose(1, 2), (s * (p - y64))[..., None])[..., 0] + ridge * w
        # the N x F^2 Hessian in X's dtype: it only sets the step, not the fixed point
        hess = torch.bmm(X.transpose(1, 2), X * (sx * (p * (1 - p)).to(X.dtype))[..., None]).to(f64) + eye
        step = torch.linalg.solve(hess, grad)  # (B, F)
        decrement = 0.5 * (grad * step).sum(-1)  # predicted decrease of the loss
        final = active & (decrement <= tol)
        t = torch.ones(B, dtype=f64, device=X.device)
        accepted = torch.zeros(B, dtype=torch.bool, device=X.device)
        for h in range(max_halvings + 1):
            cand = w - t[:, None] * step
            cand_loss, cand_z = _loss_and_z(X64, y64, cand, s, ridge)
            ok = active & ~accepted & (cand_loss <= loss)
            w = torch.where(ok[:, None], cand, w)
            z = torch.where(ok[:, None], cand_z, z)
            loss = torch.where(ok, cand_loss, loss)
            accepted |= ok
            todo = active & ~accepted & ~final  # a converged element takes its last full step or none
            if not bool(todo.any()) or h == max_halvings:
                break
            t = torch.where(todo, 0.5 * t, t)
            halvings += todo.long()
        history.append(loss.clone())
        converged |= final | (active & ~accepted)  # no decrease even at tiny steps: at float precision
        active &= ~converged
        if not bool(active.any()):
            break
    info = {
        "loss": torch.stack(history, 0),  # (iterations + 1, B)
        "iterations": iterations,
        "converged": converged,
        "halvings": halvings,
    }
    return w, info


def _check_xy(X: Tensor, y: Tensor, batched: bool) -> None:
    nd = 3 if batched else 2
    if not isinstance(X, Tensor) or X.dim() != nd or not X.is_floating_point():
        raise ValueError(
            f"X must be a float tensor of shape {'(B, N, F)' if batched else '(N, F)'}, got "
            f"{getattr(X, 'shape', type(X))}"
        )
    if not isinstance(y, Tensor) or y.shape != X.shape[:-1]:
        raise ValueError(f"y must have shape {tuple(X.shape[:-1])}, got {getattr(y, 'shape', type(y))}")
    if y.numel() and not bool(((y == 0) | (y == 1)).all()):
        raise ValueError("y must hold 0/1 labels")


def fit_logistic_batched(
    X: Tensor,
    y: Tensor,
    mask: Tensor | None = None,
    sample_weight: Tensor | None = None,
    ridge: float = 1e-5,
    max_iter: int = 25,
    tol: float = 1e-6,
    balanced: bool = True,
    return_info: bool = False,
):
    """Fit ``B`` independent logistic regressions at once (one batched ``F x F`` solve per Newton step).

    Args:
        X: ``(B, N, F)`` features (include a constant column for an intercept, as :func:`colour_features` does).
        y: ``(B, N)`` labels in ``{0, 1}`` (bool, int or float).
        mask: ``(B, N)`` bool, False for padding (rows with fewer than ``N`` samples). Default all True.
        sample_weight: ``(B, N)`` non-negative weights, or None.
        ridge: weight of ``0.5 * |w|^2`` (applied to every coefficient, the intercept included).
        max_iter: Newton iterations at most.
        tol: stop when the Newton decrement ``0.5 * g^T H^{-1} g`` (the predicted decrease of the loss, whose
            scale is a mean log-loss, ~0.1-0.7) is below ``tol``; the last step is still taken.
        balanced: re-weight so that each class carries half of the total weight of its row.
        return_info: also return ``{"loss": (iters + 1, B) float64, "iterations", "converged" (B,), "halvings" (B,)}``.

    Returns:
        ``w`` ``(B, F)`` in ``X``'s dtype (and ``info`` if asked). A row without samples gets ``w = 0``; a row with one
        class only gets a finite ``w`` (bounded by the ridge) that predicts that class.

    The objective is :func:`logistic_loss` with the weights ``s`` = mask x sample_weight x class balance,
    normalised to sum to 1 per row. Step halving: a Newton step is accepted if it does not increase the
    objective; otherwise it is halved (at most 30 times), so the objective never increases.
    """
    _check_xy(X, y, batched=True)
    if mask is None:
        mask = torch.ones(X.shape[:2], dtype=torch.bool, device=X.device)
    if mask.shape != X.shape[:2]:
        raise ValueError(f"mask must have shape {tuple(X.shape[:2])}, got {tuple(mask.shape)}")
    if sample_weight is not None:
        if sample_weight.shape != X.shape[:2]:
            raise ValueError(f"sample_weight must have shape {tuple(X.shape[:2])}, got {tuple(sample_weight.shape)}")
        if bool((sample_weight < 0).any()):
            raise ValueError("sample_weight must be non-negative")
    if ridge < 0 or max_iter < 1:
        raise ValueError(f"need ridge >= 0 and max_iter >= 1, got {ridge}, {max_iter}")
    mask = mask.bool()
    yf = y.to(X.dtype) * mask
    Xm = X * mask[..., None].to(X.dtype)  # padding rows must not be NaN/Inf
    s = _sample_weights(yf, mask, sample_weight, balanced)
    w, info = _irls(Xm, yf, s, float(ridge), int(max_iter), float(tol))
    w = w.to(X.dtype)
    return (w, info) if return_info else w


def fit_logistic(
    X: Tensor,
    y: Tensor,
    sample_weight: Tensor | None = None,
    ridge: float = 1e-5,
    max_iter: int = 25,
    tol: float = 1e-6,
    balanced: bool = True,
    return_info: bool = False,
):
    """Fit one logistic regression by Newton-Raphson / IRLS with step halving (thesis 4.3.2).

    Args:
        X: ``(N, F)`` features (with a constant column for the intercept).
        y: ``(N,)`` labels in ``{0, 1}``.
        sample_weight: ``(N,)`` non-negative, or None.
        ridge, max_iter, tol, balanced, return_info: see :func:`fit_logistic_batched`.

    Returns:
        ``w`` ``(F,)`` in ``X``'s dtype (and the info dict with its batch dimension dropped, if asked).

    Example:
        >>> X = colour_features(torch.tensor([[0.9, 0.1, 0.1], [0.8, 0.2, 0.1], [0.1, 0.1, 0.9], [0.2, 0.1, 0.8]]))
        >>> w = fit_logistic(X, torch.tensor([1, 1, 0, 0]))
        >>> (torch.sigmoid(X @ w) > 0.5).tolist()
        [True, True, False, False]
    """
    _check_xy(X, y, batched=False)
    sw = None if sample_weight is None else sample_weight[None]
    if sw is not None and tuple(sw.shape) != (1, X.shape[0]):
        raise ValueError(f"sample_weight must have shape ({X.shape[0]},), got {tuple(sample_weight.shape)}")
    out = fit_logistic_batched(X[None], y[None], None, sw, ridge, max_iter, tol, balanced, return_info)
    if return_info:
        w, info = out
        return w[0], {
            "loss": info["loss"][:, 0],
            "iterations": info["iterations"],
            "converged": bool(info["converged"][0]),
            "halvings": int(info["halvings"][0]),
        }
    return out[0]


# -------------------------------------------------------------------------------------------- appearance model
@dataclass(frozen=True)
class AppearanceModel:
    """Logistic colour models of the six part types.

    Attributes:
        weights: ``(6, F)`` coefficients of the part types in :data:`torchpose.core.body.PART_TYPES` order
            (torso, head, upper_arm, lower_arm, upper_leg, lower_leg), for :func:`colour_features` in ``space``.
        space: colour space of the features (``"rgb"``, ``"lab"``, ``"chroma"``).
        fitted: ``(6,)`` bool, False for a type that had no pixels to learn from (its weights are 0, so its map
            is 0.5 everywhere: "unknown"). None means all True.
    """

    weights: Tensor
    space: str = AppearanceConfig.space
    fitted: Tensor | None = None

    def __post_init__(self):
        if not isinstance(self.weights, Tensor) or self.weights.dim() != 2 or self.weights.shape[0] != len(PART_TYPES):
            raise ValueError(
                f"weights must have shape ({len(PART_TYPES)}, F), got {getattr(self.weights, 'shape', None)}"
            )
        if self.space not in COLOUR_SPACES:
            raise ValueError(f"space must be one of {COLOUR_SPACES}, got {self.space!r}")
        if self.fitted is None:
            object.__setattr__(
                self, "fitted", torch.ones(len(PART_TYPES), dtype=torch.bool, device=self.weights.device)
            )
        elif tuple(self.fitted.shape) != (len(PART_TYPES),):
            raise ValueError(f"fitted must have shape ({len(PART_TYPES)},), got {tuple(self.fitted.shape)}")

    def to(self, device=None, dtype=None) -> "AppearanceModel":
        return dataclasses.replace(
            self, weights=self.weights.to(device=device, dtype=dtype), fitted=self.fitted.to(device=device)
        )

    def save(self, path: str | os.PathLike) -> None:
        """Write a plain dict (``weights``, ``fitted``, ``space``, ``part_types``, ``version``) with ``torch.save``,
        atomically."""
        payload = {
            "version": 1,
            "space": self.space,
            "part_types": list(PART_TYPES),
            "weights": self.weights.detach().cpu().clone(),
            "fitted": self.fitted.detach().cpu().clone(),
        }
        with atomic_path(path) as tmp:
            torch.save(payload, tmp)

    @staticmethod
    def load(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> "AppearanceModel":
        """Read a file written by :meth:`save`; raises :class:`~torchpose.core.errors.InputError` when it is missing,
        not a torch file, or not an appearance model."""
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise InputError(f"appearance model file not found: {path}")
        try:
            d = torch.load(path, map_location=map_location, weights_only=True)
        except Exception as e:  # noqa: BLE001 - any unpickling failure means a corrupt file
            raise InputError(f"cannot read appearance model {path}: {type(e).__name__}: {e}") from None
        if not isinstance(d, dict) or not {"weights", "space"} <= set(d):
            raise InputError(f"{path} is not an appearance model file (expected a dict with 'weights' and 'space')")
        if list(d.get("part_types", PART_TYPES)) != list(PART_TYPES):
            raise InputError(f"{path} has part types {d.get('part_types')}, expected {list(PART_TYPES)}")
        try:
            return AppearanceModel(d["weights"], str(d["space"]), d.get("fitted"))
        except (ValueError, TypeError) as e:
            raise InputError(f"{path} holds an invalid appearance model: {e}") from None


def _check_frame(frame: Tensor, name: str = "frame") -> None:
    if not isinstance(frame, Tensor) or frame.dim() != 3 or frame.shape[0] != 3 or not frame.is_floating_point():
        raise ValueError(
            f"{name} must be a float tensor (3, H, W) in [0, 1], got {getattr(frame, 'shape', type(frame))}"
        )


def _check_pose(pose: Rects, present: Tensor) -> None:
    if not isinstance(pose, Rects) or tuple(pose.shape) != (len(PARTS),):
        raise ValueError(f"pose must be Rects of shape ({len(PARTS)},), got {getattr(pose, 'shape', type(pose))}")
    if not isinstance(present, Tensor) or tuple(present.shape) != (len(PARTS),):
        raise ValueError(
            f"present must be a bool tensor of shape ({len(PARTS)},), got {getattr(present, 'shape', None)}"
        )


def _pack(sel: Tensor, feats: Tensor, label: Tensor, weight: Tensor | None = None):
    """Gather the selected pixels of each row into padded batches.

    Args:
        sel: ``(B, M)`` bool; feats: ``(M, F)``; label: ``(B, M)``; weight: ``(B, M)`` or None.

    Returns:
        X ``(B, N, F)``, y ``(B, N)``, mask ``(B, N)``, sample_weight ``(B, N)`` or None, with ``N`` the largest
        row count.
    """
    B = sel.shape[0]
    b, m = sel.nonzero(as_tuple=True)  # sorted by row
    counts = sel.sum(1)
    n = max(int(counts.max()) if B else 0, 1)
    start = torch.cumsum(counts, 0) - counts
    pos = torch.arange(b.numel(), device=sel.device) - start[b]
    X = feats.new_zeros(B, n, feats.shape[1])
    X[b, pos] = feats[m]
    y = feats.new_zeros(B, n)
    y[b, pos] = label[b, m].to(feats.dtype)
    mask = torch.zeros(B, n, dtype=torch.bool, device=sel.device)
    mask[b, pos] = True
    sw = None
    if weight is not None:
        sw = feats.new_zeros(B, n)
        sw[b, pos] = weight[b, m].to(feats.dtype)
    return X, y, mask, sw


def fit_appearance(
    frame: Tensor,
    pose: Rects,
    present: Tensor,
    space: str = AppearanceConfig.space,
    negatives: str = AppearanceConfig.negatives,
    max_negatives: int = AppearanceConfig.max_negatives,
    generator: torch.Generator | None = None,
    parts_weight: float | None = 0.5,
    ridge: float = 1e-5,
    max_iter: int = 25,
) -> AppearanceModel:
    """Learn the six part-type colour models from one frame and a pose (thesis 4.3.2, "Input data").

    Per part type:

    * positives: the pixels of that type's present rectangles (left and right pooled when both are present, as
      in the original method; the thesis kept only the left leg, for speed); for the torso, without the pixels
      of the arms (the occluding arm, thesis Figure 4.18);
    * negatives (``"background"``): the pixels outside every present rectangle of the person, subsampled
      uniformly to at most ``max_negatives`` and weighted by ``n_background / n_sampled`` so that they stand for
      the whole background (the thesis's "all other pixels in the image");
    * negatives (``"background+parts"``): in addition, every pixel of the other part types, so that
      the model also has to separate this part from the rest of the body (its weak point: the colour models tell
      the person from the background far better than one part from another). The partner of a leg or arm is the
      same type, so never a negative (the thesis ignores "the pairwise body parts"). The other parts are few pixels
      beside the background, so by default they carry a fixed share ``parts_weight`` of the negative class's weight
      (the background the
      rest); ``parts_weight=None`` weighs every pixel alike (then they hardly move the fit).

    The six fits run together (:func:`fit_logistic_batched`, class-balanced: positives and negatives carry equal
    total weight).

    Args:
        frame: ``(3, H, W)`` float RGB in ``[0, 1]``.
        pose: :class:`Rects` ``(10,)`` in :data:`torchpose.core.body.PARTS` order, pixel coordinates of ``frame``.
        present: ``(10,)`` bool; absent parts give no positives and are not excluded from the background.
        space: colour space of :func:`colour_features`.
        negatives: ``"background"`` or ``"background+parts"``.
        max_negatives: background pixels kept at most.
        generator: for the background subsample (a CPU ``torch.Generator``); None uses the global RNG.
        parts_weight: with ``"background+parts"``, the share in ``[0, 1]`` of the negative weight given to the
            other parts' pixels (None: per-pixel weights, the background subsample standing for the whole
            background). Ignored with ``"background"``.
        ridge, max_iter: of :func:`fit_logistic_batched`.

    Returns:
        :class:`AppearanceModel`; types without positives have ``fitted`` False and zero weights.
    """
    sel, feats, pos, weight = _training_pixels(
        frame, pose, present, space, negatives, max_negatives, generator, parts_weight
    )
    return _fit(sel, feats, pos, weight, space, ridge, max_iter)


def fit_appearance_pooled(
    frames: Tensor,
    poses: Rects,
    present: Tensor,
    frame_weights: Tensor | None = None,
    space: str = AppearanceConfig.space,
    negatives: str = AppearanceConfig.negatives,
    max_negatives: int = AppearanceConfig.max_negatives,
    generator: torch.Generator | None = None,
    parts_weight: float | None = 0.5,
    ridge: float = 1e-5,
    max_iter: int = 25,
) -> AppearanceModel:
    """The six part-type colour models learned from several frames of one person at once: every frame's
    positives and negatives as :func:`fit_appearance` selects them, frame ``n``'s pixels weighted by
    ``frame_weights[n]`` (each frame's negatives keep their within-frame weights), in one class-balanced fit.
    With one frame of weight 1 this is :func:`fit_appearance`.

    Args:
        frames: ``(N, 3, H, W)`` float RGB in ``[0, 1]``.
        poses: :class:`Rects` ``(N, 10)``; present: ``(N, 10)`` bool.
        frame_weights: ``(N,)`` non-negative (default all 1).
        the others: as :func:`fit_appearance` (``max_negatives`` per frame).

    Returns:
        :class:`AppearanceModel`.
    """
    if frames.dim() != 4 or frames.shape[1] != 3:
        raise ValueError(f"frames must be (N, 3, H, W), got {tuple(frames.shape)}")
    N = frames.shape[0]
    if len(poses.shape) != 2 or tuple(poses.shape) != (N, len(PARTS)) or tuple(present.shape) != (N, len(PARTS)):
        raise ValueError(
            f"poses and present must be ({N}, {len(PARTS)}), got {tuple(poses.shape)}, {tuple(present.shape)}"
        )
    w = torch.ones(N, dtype=frames.dtype, device=frames.device) if frame_weights is None else frame_weights
    if tuple(w.shape) != (N,) or not bool((w >= 0).all()) or not bool(torch.isfinite(w).all()):
        raise ValueError(f"frame_weights must be ({N},) finite and >= 0")
    parts = [
        _training_pixels(frames[n], poses[n], present[n], space, negatives, max_negatives, generator, parts_weight)
        for n in range(N)
    ]
    sel = torch.cat([s for s, _, _, _ in parts], 1)
    feats = torch.cat([f for _, f, _, _ in parts], 0)
    pos = torch.cat([q for _, _, q, _ in parts], 1)
    weight = torch.cat([wt * w[n].to(wt) for n, (_, _, _, wt) in enumerate(parts)], 1)
    return _fit(sel, feats, pos, weight, space, ridge, max_iter)


def _fit(sel: Tensor, feats: Tensor, pos: Tensor, weight: Tensor, space: str, ridge: float, max_iter: int):
    """The class-balanced logistic fits of the six types on the selected pixels."""
    X, y, mask, sw = _pack(sel, feats, pos, weight)
    w = fit_logistic_batched(X, y, mask, sw, ridge=ridge, max_iter=max_iter)
    fitted = pos.any(1) & (sel & ~pos).any(1)
    w = torch.where(fitted[:, None], w, torch.zeros_like(w))
    return AppearanceModel(w, space, fitted)


def _training_pixels(
    frame: Tensor,
    pose: Rects,
    present: Tensor,
    space: str,
    negatives: str,
    max_negatives: int,
    generator: torch.Generator | None,
    parts_weight: float | None,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """One frame's training pixels of the six fits (see :func:`fit_appearance`): ``(sel (6, HW), feats (HW, F),
    pos (6, HW), weight (6, HW))``."""
    _check_frame(frame)
    _check_pose(pose, present)
    if negatives not in ("background", "background+parts"):
        raise ValueError(f"negatives must be 'background' or 'background+parts', got {negatives!r}")
    if max_negatives < 1:
        raise ValueError(f"max_negatives must be >= 1, got {max_negatives}")
    _, H, W = frame.shape
    device = frame.device
    present = present.to(device=device, dtype=torch.bool)
    masks = rect_masks(pose.to(device=device, dtype=frame.dtype), H, W) & present[:, None, None]  # (10, H, W)
    feats = colour_features(frame.permute(1, 2, 0).reshape(-1, 3), space)  # (HW, F)
    nt = len(PART_TYPES)
    type_index = torch.tensor(PART_TYPE_INDEX, device=device)
    onehot = torch.nn.functional.one_hot(type_index, nt).T.to(torch.float32)  # (6, 10)
    type_masks = (onehot @ masks.reshape(len(PARTS), -1).to(torch.float32)) > 0  # (6, HW)
    person = masks.reshape(len(PARTS), -1).any(0)  # (HW,)
    arms = masks[list(ARM_PARTS)].reshape(len(ARM_PARTS), -1).any(0)
    pos = type_masks.clone()
    pos[0] &= ~arms  # torso without the occluding arm(s)

    bg_idx = (~person).nonzero(as_tuple=True)[0]
    n_bg = bg_idx.numel()
    if n_bg > max_negatives:
        perm = torch.randperm(n_bg, generator=generator)[:max_negatives].to(device)
        bg_idx = bg_idx[perm]
    bg = torch.zeros_like(person)
    bg[bg_idx] = True
    bg = bg[None].expand(nt, -1) & ~pos  # (6, HW)
    one = torch.ones((), dtype=frame.dtype, device=device)
    weight = torch.where(bg, one * (n_bg / max(bg_idx.numel(), 1)), one).expand(nt, -1).clone()  # (6, HW)
    neg = bg.clone()
    if negatives == "background+parts":
        part_neg = person[None] & ~pos & ~type_masks  # other types' pixels
        part_neg[0] |= type_masks[0] & ~pos[0]  # and, for the torso, the arm pixels over it
        neg |= part_neg
        if parts_weight is not None:
            if not 0.0 <= parts_weight <= 1.0:
                raise ValueError(f"parts_weight must be in [0, 1] or None, got {parts_weight}")
            n_part = part_neg.sum(1, keepdim=True).clamp_min(1).to(frame.dtype)
            n_bgs = bg.sum(1, keepdim=True).clamp_min(1).to(frame.dtype)
            weight = torch.where(part_neg, parts_weight / n_part, weight)
            weight = torch.where(bg, (1.0 - parts_weight) / n_bgs, weight)
    sel = pos | neg
    return sel, feats, pos, weight


def part_probability_maps(frames: Tensor, model: AppearanceModel, chunk_pixels: int = 1 << 20) -> Tensor:
    """Per-pixel probability of each part type: ``sigmoid(features @ w)`` (thesis eq. 5.1.1).

    Args:
        frames: ``(T, 3, H, W)`` float RGB in ``[0, 1]``.
        model: :class:`AppearanceModel` (moved to ``frames``' device and dtype).
        chunk_pixels: pixels per matmul (bounds the ``(frames, F, H, W)`` feature temporary; whole frames).

    Returns:
        ``(T, 6, H, W)`` in ``[0, 1]``, part types in :data:`~torchpose.core.body.PART_TYPES` order.
    """
    if not isinstance(frames, Tensor) or frames.dim() != 4 or frames.shape[1] != 3 or not frames.is_floating_point():
        raise ValueError(f"frames must be a float tensor (T, 3, H, W), got {getattr(frames, 'shape', type(frames))}")
    T, _, H, W = frames.shape
    w = model.weights.to(device=frames.device, dtype=frames.dtype)  # (6, F), the constant feature last
    lin, bias = w[:, :-1], w[:, -1:]
    out = frames.new_empty(T, w.shape[0], H, W)
    # a few frames at a time, channel first: each feature is a contiguous plane, and one matmul gives the six
    # parts' planes (T, 6, H, W) directly (4x faster than stacking the features pixel by pixel)
    step = max(1, int(chunk_pixels) // max(H * W, 1))
    for t0 in range(0, T, step):
        feats = torch.stack(
            _quadratic_terms(*colour_coordinates(frames[t0 : t0 + step], model.space, dim=1).unbind(1)), 1
        )
        o = out[t0 : t0 + step].view(-1, w.shape[0], H * W)
        torch.baddbmm(
            bias.expand(o.shape[0], -1, H * W),
            lin.expand(o.shape[0], -1, -1),
            feats.view(o.shape[0], feats.shape[1], H * W),
            out=o,
        )
        o.sigmoid_()
    return out


def frame_score(
    frame: Tensor,
    pose: Rects,
    present: Tensor,
    normalised: bool = False,
    space: str = AppearanceConfig.space,
    balanced: bool = False,
    ridge: float = 1e-5,
    max_iter: int = 25,
    return_tested: bool = False,
):
    """How well a pose's parts stand out from their surroundings (thesis 4.3.3); lower is better.

    For each present part, a logistic regression (:func:`colour_features` in ``space``) is fitted with the part's
    pixels as positives and the pixels of its two flanking rectangles (:func:`~torchpose.ops.raster.flank_rects`,
    minus the part's own pixels) as negatives, then tested on the same pixels: a pixel is misclassified when
    ``sigmoid(x . w) > 0.5`` disagrees with its label. The thesis scores a detection by the count of misclassified
    pixels, not normalised; ``normalised=True`` divides by the number of pixels tested (part plus flanks within
    the image), which removes the bias towards parts cut off by the image border. All parts are fitted in one
    :func:`fit_logistic_batched` call.

    Args:
        frame: ``(3, H, W)`` float RGB in ``[0, 1]``.
        pose: :class:`Rects` ``(10,)``; present: ``(10,)`` bool (absent parts score 0).
        normalised: see above.
        space: colour space.
        balanced: class-balanced fit. Default False: the thesis fits a plain logistic regression here (flanks
            have twice the part's pixels).
        ridge, max_iter: of the fits.

    Returns:
        ``(score, per_part)``: ``score`` an ``int`` (total misclassified pixels) or, when ``normalised``, a ``float``
        (misclassified fraction over all tested pixels); ``per_part`` ``(10,)`` int64 counts or float fractions.
        With ``return_tested``, a third item: the number of pixels tested (so both scores come from one fit).
    """
    _check_frame(frame)
    _check_pose(pose, present)
    _, H, W = frame.shape
    device = frame.device
    present = present.to(device=device, dtype=torch.bool)
    P = len(PARTS)
    pose = pose.to(device=device, dtype=frame.dtype)
    idx = present.nonzero(as_tuple=True)[0]
    per_part = torch.zeros(P, dtype=frame.dtype if normalised else torch.long, device=device)
    if idx.numel() == 0:
        return ((0.0 if normalised else 0), per_part, 0) if return_tested else ((0.0 if normalised else 0), per_part)
    parts = pose[idx]
    flanks = flank_rects(parts)  # (B, 2)
    all_rects = Rects.cat(
        [Rects(parts.center[:, None], parts.angle[:, None], parts.length[:, None], parts.width[:, None]), flanks], 1
    )
    m = rect_masks(all_rects, H, W).reshape(idx.numel(), 3, H * W)  # (B, 3, HW)
    pos = m[:, 0]
    neg = (m[:, 1] | m[:, 2]) & ~pos
    sel = pos | neg
    cols = sel.any(0).nonzero().squeeze(1)  # the pixels some part tests, in raster order: features there only
    feats = colour_features(frame.permute(1, 2, 0).reshape(-1, 3)[cols], space)
    X, y, mask, _ = _pack(sel[:, cols], feats, pos[:, cols])
    w = fit_logistic_batched(X, y, mask, ridge=ridge, max_iter=max_iter, balanced=balanced)
    pred = torch.bmm(X, w[..., None])[..., 0] > 0
    wrong = ((pred != (y > 0.5)) & mask).sum(1)
    tested = int(mask.sum())
    if normalised:
        per_part[idx] = wrong.to(frame.dtype) / mask.sum(1).clamp_min(1).to(frame.dtype)
        out = (float(wrong.sum()) / max(tested, 1), per_part)
    else:
        per_part[idx] = wrong
        out = (int(wrong.sum()), per_part)
    return out + (tested,) if return_tested else out


def _auc(score: Tensor, label: Tensor) -> float:
    """Area under the ROC curve by the rank-sum (Mann-Whitney) statistic, ties given average ranks."""
    n1 = int(label.sum())
    n0 = label.numel() - n1
    if n1 == 0 or n0 == 0:
        return float("nan")
    order = torch.argsort(score)
    s = score[order]
    _, inverse, counts = torch.unique_consecutive(s, return_inverse=True, return_counts=True)
    ends = torch.cumsum(counts, 0).to(torch.float64)
    avg_rank = ends - (counts.to(torch.float64) - 1) / 2  # 1-based average rank of each tie group
    ranks = avg_rank[inverse]
    r1 = ranks[label[order]].sum()
    return float((r1 - n1 * (n1 + 1) / 2) / (n1 * n0))


def classification_accuracy(model: AppearanceModel, frame: Tensor, person_mask: Tensor) -> dict:
    """How well "any part type's probability > 0.5" finds the person.

    Args:
        model: :class:`AppearanceModel` (unfitted types are ignored).
        frame: ``(3, H, W)`` float RGB in ``[0, 1]``.
        person_mask: ``(H, W)`` bool, True on the person (e.g. a silhouette, or the union of a pose's rectangles).

    Returns:
        ``{"accuracy", "balanced_accuracy", "precision", "recall", "iou", "auc"}`` floats; ``auc`` ranks pixels by
        the largest probability over the fitted part types (NaN if the mask is empty or full).
    """
    _check_frame(frame)
    if not isinstance(person_mask, Tensor) or tuple(person_mask.shape) != tuple(frame.shape[1:]):
        raise ValueError(
            f"person_mask must have shape {tuple(frame.shape[1:])}, got {getattr(person_mask, 'shape', None)}"
        )
    maps = part_probability_maps(frame[None], model)[0]  # (6, H, W)
    fitted = model.fitted.to(maps.device)
    if not bool(fitted.any()):
        raise ValueError("the appearance model has no fitted part type")
    prob = maps[fitted].amax(0).reshape(-1)
    truth = person_mask.to(device=maps.device, dtype=torch.bool).reshape(-1)
    pred = prob > 0.5
    tp = int((pred & truth).sum())
    fp = int((pred & ~truth).sum())
    fn = int((~pred & truth).sum())
    tn = int((~pred & ~truth).sum())
    nan = float("nan")
    recall = tp / (tp + fn) if tp + fn else nan
    specificity = tn / (tn + fp) if tn + fp else nan
    return {
        "accuracy": (tp + tn) / truth.numel(),
        "balanced_accuracy": 0.5 * (recall + specificity),
        "precision": tp / (tp + fp) if tp + fp else nan,
        "recall": recall,
        "iou": tp / (tp + fp + fn) if tp + fp + fn else nan,
        "auc": _auc(prob, truth),
    }
