"""Motion models ``P(P_t^i | P_{t-1}^i)`` of one part between consecutive frames (thesis 3.2.4-3.2.9).

Two models of the thesis, plus ``none``:

* ``bounded_velocity`` (Ramanan et al. 2007, thesis eq. 3.2.5): the potential is 1 when the part centre
  moved by at most ``v_max`` pixels, and -- instead of the formula's 0 -- a small ``epsilon`` outside (thesis
  5.4 "Motion model implementation" and 6.2.2 note: "we assign a very small number ... for the motion model
  prior", so that a too small ``v_max`` never discards every candidate). It is **not normalised**: the thesis
  uses the potential itself as the probability ("normalized values between 0 and 1, the relationship
  between the probability and the potential in equation (3.2.4) becomes the identity function").
  ``log P = 0`` inside, ``log(epsilon)`` outside; inside means ``||c_t - c_{t-1}|| <= v_max``.
* ``gaussian_von_mises`` (Brubaker et al. 2010, thesis eqs. 3.2.6-3.2.9): independent Gaussian process noise
  on the centre and von Mises noise on the orientation,
  ``log P = log N(dx; 0, sigma_x^2) + log N(dy; 0, sigma_y^2) + kappa cos(dtheta) - log(2 pi I0(kappa))``,
  a **normalised** density in ``(x, y, theta)`` per unit pixel^2 radian. ``sigma_x``, ``sigma_y`` are standard
  deviations in pixels (the thesis calls them "covariances" but writes ``N(x; mu, sigma)``; the values it
  tried, 7 to 14, are plausible as pixel standard deviations at its person scale). ``dtheta`` is the plain
  difference of the part angles: a part has a direction (proximal -> distal, see :mod:`torchpose.core.types`), so
  a flipped limb is a large rotation, as it is for the mean-shift features of :mod:`torchpose.model.modes`.
  ``log I0(kappa)`` is evaluated as ``log(i0e(kappa)) + kappa`` (no overflow for large ``kappa``).
* ``none``: ``log P = 0`` (the single-frame algorithm).

Both normalising conventions are harmless for the temporal variants of :mod:`torchpose.temporal.priors`: the prior
of a node enters the tree as a per-candidate factor, so any constant factor of a frame's node cancels.

**Parameters per part** (thesis future work item 3): one shared set by default, as in the thesis ("we use the
same ``v_max`` for all body parts"), with optional overrides ``per_part: {part_type: {key: value}}``, keyed by
part type (``upper_arm``, ...) or by part class (``arm``, ``leg``; :data:`torchpose.core.body.PART_CLASS`), the type
taking precedence.

The float parameters may be tensors (0-dim, or broadcastable to ``(B, 1, 1)``), so an experiment can learn
``sigma_x``, ``sigma_y``, ``kappa`` and ``epsilon``: :func:`motion_log_potential` is differentiable w.r.t. them
(``v_max`` is a hard threshold, its gradient is zero).

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    M. A. Brubaker, D. J. Fleet, A. Hertzmann. Physics-based person tracking using the anthropomorphic
    walker. IJCV 87(1), 2010.
    E. J. Gumbel, J. A. Greenwood, D. Durand. The circular normal distribution. JASA 48, 1953.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from torchpose.core.body import PART_CLASS, PART_TYPES
from torchpose.core.body import part_type as _part_type
from torchpose.core.config import (
    MOTION_MODELS,
    MOTION_OVERRIDABLE,
    MOTION_PREDICTIONS,
    MotionConfig,
    bad_number,
    check_motion,
    check_per_part,
    typed,
)
from torchpose.core.errors import ConfigError
from torchpose.core.types import Rects

__all__ = ["MOTION_MODELS", "MotionParams", "motion_params", "motion_log_potential"]

#: The defaults of every parameter (the ``motion`` config).
_D = MotionConfig()
_LOG_2PI = math.log(2.0 * math.pi)

Number = float | Tensor


@dataclass(frozen=True)
class MotionParams:
    """Parameters of the motion model (see the module notes); the defaults are those of the ``motion`` config
    (:class:`torchpose.core.config.MotionConfig`).

    Attributes:
        model: one of :data:`MOTION_MODELS`.
        v_max: bounded velocity: largest centre displacement in pixels per frame (processing scale) that
            gets potential 1 (thesis 6.2.2: 8 at its scale).
        epsilon: bounded velocity: the potential outside ``v_max`` (thesis: a small number instead of 0).
        sigma_x, sigma_y: Gaussian: standard deviation of the centre displacement in pixels.
        kappa: von Mises concentration of the angle change (0 = uniform angle).
        per_part: ``{part type or class: {key: value}}`` overrides of the keys above (incl. ``model``).
        predict: where the previous placements are compared (temporal variants): ``none`` (at the previous
            frame's placement, the thesis) or ``torso_velocity`` (shifted by the torso's last displacement, a
            constant-velocity prediction of the whole body, so a fast walker is not penalised for moving).
        limb_scale: the arms' and legs' ``v_max``, ``sigma_x`` and ``sigma_y`` are these times the shared
            ones (before ``per_part`` overrides, which are absolute): a limb's centre moves faster than the
            torso (the swinging foot and hand travel at up to twice the body's speed), so one shared bound
            either lets the torso jump or rejects the swinging limbs. 1 = the thesis's one shared set.

    Every float may be a tensor (learnable); the values are checked on construction (:class:`ConfigError`).
    """

    model: str = _D.model
    v_max: Number = _D.v_max
    epsilon: Number = _D.epsilon
    sigma_x: Number = _D.sigma_x
    sigma_y: Number = _D.sigma_y
    kappa: Number = _D.kappa
    per_part: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    predict: str = _D.predict
    limb_scale: Number = _D.limb_scale

    def __post_init__(self):
        check_motion(self.model, self.v_max, self.epsilon, self.sigma_x, self.sigma_y, self.kappa, "motion.")
        if bad_number(self.limb_scale, lambda t: (t > 0) & torch.isfinite(t)):
            raise ConfigError(f"motion.limb_scale must be a finite number > 0, got {self.limb_scale!r}")
        if self.predict not in MOTION_PREDICTIONS:
            raise ConfigError(f"motion.predict must be one of {', '.join(MOTION_PREDICTIONS)}, got {self.predict!r}")
        clean = check_per_part(self.per_part, self)
        object.__setattr__(self, "per_part", clean)
        # for_part's results, one per part type, when every value is a plain number; tensors (learnable, maybe
        # updated in place) are derived on every call (None). Not a field: equality and replace ignore it.
        values = [getattr(self, k) for k in MOTION_OVERRIDABLE[1:]] + [self.limb_scale]
        values += [v for over in clean.values() for v in over.values()]
        plain = not any(isinstance(v, Tensor) for v in values)
        object.__setattr__(self, "_for_part", {} if plain else None)

    def for_part(self, part: str) -> "MotionParams":
        """The parameters of one part (a type ``"upper_arm"`` or a name ``"upper_arm_1"``), overrides
        applied: ``limb_scale`` for arms and legs first, then the class entry (``"arm"``), then the type
        entry; ``per_part`` of the result is empty and its ``limb_scale`` 1."""
        t = _part_type(part)
        cache = self._for_part
        if cache is not None and t in cache:  # plain numbers: derived (and checked) once per part type
            return cache[t]
        if t not in PART_TYPES:
            raise ValueError(f"unknown part type {part!r}; types are {', '.join(PART_TYPES)}")
        scaled = {}
        if PART_CLASS[t] in ("arm", "leg") and not (isinstance(self.limb_scale, (int, float)) and self.limb_scale == 1):
            s = self.limb_scale
            scaled = {
                "v_max": self.v_max * s,
                "sigma_x": self.sigma_x * s,
                "sigma_y": self.sigma_y * s,
                "limb_scale": 1.0,
            }
        changes = {**scaled, **self.per_part.get(PART_CLASS[t], {}), **self.per_part.get(t, {})}
        out = self if not changes and not self.per_part else dataclasses.replace(self, per_part={}, **changes)
        if cache is not None:
            cache[t] = out
        return out


def motion_params(cfg: Mapping | MotionConfig | MotionParams | None) -> MotionParams:
    """:class:`MotionParams` from the ``motion`` config (:class:`~torchpose.core.config.MotionConfig`, or a
    mapping / DictConfig of its keys, the missing ones at their defaults); ``None`` = no motion model
    (``model=none``). Unknown keys and out-of-range values raise :class:`ConfigError` (one line).

    Example:
        >>> p = motion_params({"model": "bounded_velocity", "v_max": 8.0, "per_part": {"arm": {"v_max": 12.0}}})
        >>> p.for_part("upper_arm").v_max, p.for_part("torso").v_max
        (12.0, 8.0)
    """
    if cfg is None:
        return MotionParams(model="none")
    if isinstance(cfg, MotionParams):
        return cfg
    c = typed(cfg, MotionConfig, "motion.")
    return MotionParams(**{f.name: getattr(c, f.name) for f in dataclasses.fields(MotionConfig)})


def _as(v: Number, like: Tensor) -> Tensor:
    """A parameter as a tensor of ``like``'s dtype and device (differentiable for tensors)."""
    if isinstance(v, Tensor):
        return v.to(dtype=like.dtype, device=like.device)
    return torch.tensor(float(v), dtype=like.dtype, device=like.device)


def motion_log_potential(prev: Rects, cur: Rects, params: MotionParams, part_type: str) -> Tensor:
    """``log P(x_t | x_{t-1})`` for every pair of a current and a previous placement of one part.

    Args:
        prev: :class:`Rects` ``(B, Kp)`` placements in the previous frame (modes or samples), pixels.
        cur: :class:`Rects` ``(B, Kc)`` candidates of the current frame, same scale.
        params: the motion parameters (``params.for_part(part_type)`` is applied here).
        part_type: ``"torso"``, ``"upper_arm"``, ... (a part name such as ``"upper_arm_1"`` also works).

    Returns:
        ``(B, Kc, Kp)`` log potentials, indexed ``[frame, current candidate, previous placement]``:
        ``bounded_velocity`` 0 or ``log(epsilon)`` (unnormalised, eq. 3.2.5 with epsilon for 0),
        ``gaussian_von_mises`` the normalised log density of eqs. 3.2.8-3.2.9, ``none`` zeros.
        Finite wherever the rectangles are finite.

    Example:
        >>> z = torch.zeros(1, 1)
        >>> prev = Rects(torch.zeros(1, 1, 2), z, z + 10, z + 4)
        >>> centre = torch.tensor([[[3.0, 4.0], [9.0, 0.0]]])
        >>> cur = Rects(centre, torch.zeros(1, 2), torch.full((1, 2), 10.0), torch.full((1, 2), 4.0))
        >>> motion_log_potential(prev, cur, MotionParams("bounded_velocity", v_max=5.0, epsilon=0.5), "torso").exp()
        tensor([[[1.0000],
                 [0.5000]]])
    """
    if len(prev.shape) != 2 or len(cur.shape) != 2 or prev.shape[0] != cur.shape[0]:
        raise ValueError(
            "prev and cur must be Rects (B, Kp) and (B, Kc) with the same B, "
            f"got {tuple(prev.shape)} and {tuple(cur.shape)}"
        )
    p = params.for_part(part_type)
    c0 = prev.center.to(cur.center)[:, None, :, :]  # (B, 1, Kp, 2)
    c1 = cur.center[:, :, None, :]  # (B, Kc, 1, 2)
    like = cur.center
    B, Kc, Kp = cur.shape[0], cur.shape[1], prev.shape[1]
    if p.model == "none":
        return torch.zeros(B, Kc, Kp, dtype=like.dtype, device=like.device)
    d = c1 - c0  # (B, Kc, Kp, 2)
    if p.model == "bounded_velocity":
        v = _as(p.v_max, like)
        inside = (d * d).sum(-1) <= v * v
        log_eps = torch.log(_as(p.epsilon, like))
        return torch.where(inside, torch.zeros_like(log_eps), log_eps).expand(B, Kc, Kp)
    # gaussian_von_mises
    sx, sy, k = _as(p.sigma_x, like), _as(p.sigma_y, like), _as(p.kappa, like)
    dth = cur.angle[:, :, None] - prev.angle.to(like)[:, None, :]
    gauss = -0.5 * ((d[..., 0] / sx) ** 2 + (d[..., 1] / sy) ** 2) - torch.log(sx) - torch.log(sy) - _LOG_2PI
    log_i0 = torch.log(torch.special.i0e(k)) + k
    return gauss + k * torch.cos(dth) - _LOG_2PI - log_i0
