"""Synthetic puppet clips with exact ground truth: the built-in input of ``torchpose demo`` and of the tests.

A person is a puppet of the 10 rectangles of :data:`torchpose.core.body.PARTS`, sized by
:meth:`torchpose.core.body.Body.from_height`, seen from the side (the *lateral* view in which the stylised
walking pose of Ramanan, Forsyth & Zisserman is detected). Each part is drawn as a slightly rounded,
anti-aliased, soft-edged rectangle in its clothing colour (left and right limbs alike), shaded across its
width as if lit from the upper left, over a textured and cluttered static background, with optional
motion blur and Gaussian pixel noise. The ground truth is the exact rectangle of every part (float
coordinates, the puppet convention of :mod:`torchpose.core.types`): the joints chain exactly, so the proximal
end of every child lies on its parent at :attr:`torchpose.core.body.Body.hinge`.

Conventions:

* Limb ``_1`` is the person's **left**, ``_2`` the right (as in ground-truth files). Walking to the right
  (``direction=+1``) the left side faces the camera; walking to the left the right side does. The far
  arm is drawn first, then the far leg, the near leg, the torso, the head and the near arm last, so the
  near arm occludes the torso. Occluded parts stay ``present``; only a part entirely outside the image
  is ``present=False``.
* Joint angles are in degrees from straight down, positive towards the facing direction ("forward").
  The knee flexes backwards and the elbow forwards.
* The same :class:`SynthConfig` gives byte-identical frames. The seed draws the background, the clutter
  and the noise; the motion and the clothes do not depend on it (so tests can predict poses).

Example:
    >>> clip = render_clip(SynthConfig(num_frames=4, height=120, width=160, person_height=60.0))
    >>> clip.frames.shape, clip.frames.dtype, len(clip.truth)
    ((4, 120, 160, 3), dtype('uint8'), 4)

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Strike a Pose: Tracking People by Finding Stylized Poses.
    CVPR 2005 (the lateral walking pose).
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    D. A. Winter. The Biomechanics and Motor Control of Human Gait. University of Waterloo Press, 1991
    (typical sagittal joint angles: hip about +-25 deg, knee up to about 60 deg in swing).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor

from torchpose.core.body import PARTS, Body, part_type
from torchpose.core.config import SYNTH_DISTRACTORS, SYNTH_MOTIONS, SynthConfig, SynthConfigError
from torchpose.core.errors import InputError
from torchpose.core.types import Rects, Track
from torchpose.io.atomic import atomic_path
from torchpose.io.poses import PosesFile, write_poses

__all__ = [
    "MOTIONS",
    "DISTRACTORS",
    "DEFAULT_COLOURS",
    "SynthConfig",
    "SynthClip",
    "SynthConfigError",
    "render_clip",
    "walking_pose",
    "write_clip",
]

#: ``synth.motion`` and ``synth.distractor`` values (:class:`~torchpose.core.config.SynthConfig`).
MOTIONS, DISTRACTORS = SYNTH_MOTIONS, SYNTH_DISTRACTORS

#: Clothing colours (RGB, 0..255) per part type, plus ``"hair"`` (the top and back of the head).
DEFAULT_COLOURS: dict[str, tuple[int, int, int]] = {
    "torso": (40, 90, 190),  # blue shirt
    "head": (222, 172, 135),  # skin
    "hair": (70, 45, 30),
    "upper_arm": (205, 65, 50),  # red sleeves
    "lower_arm": (222, 172, 135),  # skin
    "upper_leg": (60, 62, 78),  # dark trousers
    "lower_leg": (50, 140, 85),  # green leggings
}
#: The second person's clothes (``distractor="puppet"``).
DISTRACTOR_COLOURS: dict[str, tuple[int, int, int]] = {
    "torso": (235, 200, 60),
    "head": (150, 105, 75),
    "hair": (20, 20, 20),
    "upper_arm": (235, 200, 60),
    "lower_arm": (150, 105, 75),
    "upper_leg": (120, 85, 60),
    "lower_leg": (120, 85, 60),
}

_KEYS = ("lean", "head", "arm1", "arm2", "elbow1", "elbow2", "hip1", "hip2", "knee1", "knee2")
_CYCLE_S = 1.0  # one gait cycle lasts about a second
_CYCLE_DIST = 0.8  # distance per gait cycle (two strides), fraction of the person height
_SHUTTER = 0.5  # exposure as a fraction of the frame interval (motion blur length)
_EDGE = 1.4  # width of the soft edge ramp of a part, pixels
_LIGHT = np.array([-0.6, -0.8])  # direction towards the light (upper left), image coordinates


@dataclass(frozen=True)
class SynthClip:
    """A rendered clip.

    Attributes:
        frames: ``(T, H, W, 3)`` uint8 RGB.
        truth: :class:`~torchpose.core.types.Track` ``(T, 10)`` float32, PARTS order, ``_1`` = left and ``_2`` =
            right limbs, score 1 where present; a part entirely outside the image is not present.
        fps: frame rate.
        config: the :class:`SynthConfig` it was rendered from.
        people: the truth of every person in the clip, the main person (``truth``) first, then the second
            person of ``distractor="puppet"`` (the walker crossing behind) or ``"lookalike"`` (the jumping
            team-mate), each with the same convention and ``min_visible`` rule as ``truth``; its parts hidden by
            the main person, who is drawn in front, count as hidden. ``(truth,)`` for a clip of one person.
    """

    frames: np.ndarray
    truth: Track
    fps: float
    config: SynthConfig
    people: tuple[Track, ...] = ()

    def __post_init__(self):
        if not self.people:
            object.__setattr__(self, "people", (self.truth,))

    def __len__(self) -> int:
        return int(self.frames.shape[0])


# ----------------------------------------------------------------------------------------------------------
# Kinematics
# ----------------------------------------------------------------------------------------------------------


def _palette(overrides: Mapping | None, base: Mapping = DEFAULT_COLOURS) -> dict[str, np.ndarray]:
    """``{type: (3,) float64 RGB}`` from ``base`` and ``overrides`` (checked by :class:`SynthConfig`)."""
    pal = {k: np.asarray(v, dtype=np.float64) for k, v in base.items()}
    for k, v in dict(overrides or {}).items():
        pal[k] = np.asarray(list(v), dtype=np.float64)
    return pal


def _bump(x: np.ndarray) -> np.ndarray:
    """``sin^2(pi x)`` on ``[0, 1]``, zero outside."""
    return np.where((x > 0) & (x < 1), np.sin(np.pi * np.clip(x, 0, 1)) ** 2, 0.0)


def _walk_angles(phase: np.ndarray, amp: np.ndarray | float = 1.0) -> dict[str, np.ndarray]:
    """Joint angles (degrees) of the lateral walk at gait ``phase`` ``(T,)``, scaled by ``amp`` (0 = standing).

    Leg 1 is furthest forward (heel strike) at phase 0, leg 2 half a cycle later; each arm swings opposite
    to its leg. A leg is in swing from phase 0.4 to 1.0 with the knee most flexed (about 60 deg) at 0.7.
    """
    phase = np.asarray(phase, dtype=np.float64)
    amp = np.broadcast_to(np.asarray(amp, dtype=np.float64), phase.shape)
    out = {}
    for k, ph in ((1, phase % 1.0), (2, (phase + 0.5) % 1.0)):
        w = 2 * np.pi * ph
        out[f"hip{k}"] = amp * 27.0 * np.cos(w)
        out[f"knee{k}"] = amp * (3.0 + 10.0 * _bump(ph / 0.4) + 55.0 * _bump((ph - 0.4) / 0.6))
        arm = -22.0 * np.cos(w) + 3.0
        out[f"arm{k}"] = amp * arm
        out[f"elbow{k}"] = 8.0 + amp * 12.0 * np.clip((arm + 19.0) / 44.0, 0, 1)
    w = 2 * np.pi * phase
    out["lean"] = amp * (3.0 + 1.0 * np.cos(2 * w))
    out["head"] = 2.0 + amp * 2.0 * np.cos(2 * w + 0.5)
    return out


def _arm_swing_angles(phase: np.ndarray) -> dict[str, np.ndarray]:
    """Standing, the arms alternately sweep forward and up to 120 deg and back to -40 deg (rest at phase 0)."""
    g = np.sin(2 * np.pi * np.asarray(phase, dtype=np.float64))
    z = np.zeros_like(g)
    up, back = np.maximum(g, 0), np.maximum(-g, 0)
    return {
        "lean": z + 1.0,
        "head": z + 2.0,
        "arm1": 120.0 * up - 40.0 * back,
        "arm2": 120.0 * back - 40.0 * up,
        "elbow1": 8.0 + 15.0 * up,
        "elbow2": 8.0 + 15.0 * back,
        "hip1": z + 5.0,
        "hip2": z - 5.0,
        "knee1": z + 4.0,
        "knee2": z + 4.0,
    }


def _jump_angles(phase: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """One vertical jump per cycle: crouch (0-0.25), push off (0.25-0.35), flight with the legs tucked
    (0.35-0.75), landing crouch (0.75-1). The legs are straight at take-off and landing.

    Returns the angles and the lift of the hips above their standing height, as a fraction of the person
    height (parabolic flight, 0.35 at the top; > 0 exactly while airborne).
    """
    ph = np.asarray(phase, dtype=np.float64) % 1.0
    x = (ph - 0.35) / 0.4
    fly = (x > 0) & (x < 1)
    tuck = np.where(fly, np.sin(np.pi * np.clip(x, 0, 1)), 0.0)
    y = np.clip((ph - 0.75) / 0.25, 0, 1)
    down = np.sin(0.5 * np.pi * np.clip(ph / 0.25, 0, 1)) ** 2
    push = np.sin(0.5 * np.pi * np.clip((ph - 0.25) / 0.1, 0, 1)) ** 2
    land = np.where(ph >= 0.75, np.sin(np.pi * y) ** 2, 0.0)
    crouch = np.where(ph < 0.25, down, np.where(ph < 0.35, 1.0 - push, land))
    arm = np.select(
        [ph < 0.25, ph < 0.35, ph < 0.75],
        [-45.0 * down, -45.0 + 195.0 * push, 150.0 - 60.0 * np.clip(x, 0, 1)],
        90.0 * np.cos(0.5 * np.pi * y) ** 2 - 20.0 * land,
    )
    hip = 40.0 * crouch + 75.0 * tuck  # crouch: thigh forward by t, shin back by t (knee 2t): feet under hips
    knee = 80.0 * crouch + 115.0 * tuck
    lift = np.where(fly, 4.0 * x * (1.0 - x), 0.0) * 0.35
    ang = {
        "lean": 18.0 * crouch + 10.0 * tuck,
        "head": 2.0 - 10.0 * crouch,
        "arm1": arm + 4.0,
        "arm2": arm - 4.0,
        "elbow1": 10.0 + 15.0 * tuck,
        "elbow2": 10.0 + 15.0 * tuck,
        "hip1": hip + 6.0,
        "hip2": hip - 6.0,
        "knee1": knee + 4.0,
        "knee2": knee,
    }
    return ang, lift


def _body_arrays(body: Body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (
        body.length.detach().cpu().double().numpy(),
        body.width.detach().cpu().double().numpy(),
        body.hinge.detach().cpu().double().numpy(),
    )


def _puppet(body: Body, hip: np.ndarray, direction: np.ndarray, ang: Mapping[str, np.ndarray]) -> np.ndarray:
    """Rectangles of the puppet: ``(T, 10, 5)`` float64 rows ``(cx, cy, angle, length, width)``.

    Args:
        hip: ``(T, 2)`` hip joint (where the upper legs attach to the torso).
        direction: ``(T,)`` facing direction, +1 right, -1 left.
        ang: joint angles ``(T,)`` in degrees (keys of ``_KEYS``).
    """
    L, Wd, Hg = _body_arrays(body)
    hip = np.asarray(hip, dtype=np.float64).reshape(-1, 2)
    T = hip.shape[0]
    d = np.broadcast_to(np.asarray(direction, dtype=np.float64), (T,))[:, None]
    a = {k: np.broadcast_to(np.radians(np.asarray(ang[k], dtype=np.float64)), (T,))[:, None] for k in _KEYS}

    def down(theta):  # unit vector swung forward by theta from straight down
        return np.concatenate([d * np.sin(theta), np.cos(theta)], axis=1)

    i = {n: PARTS.index(n) for n in PARTS}
    u_t = np.concatenate([-d * np.sin(a["lean"]), np.cos(a["lean"])], axis=1)  # neck -> pelvis
    neck = hip - Hg[i["upper_leg_1"]] * L[0] * u_t
    pelvis = neck + L[0] * u_t
    ends = np.zeros((T, 10, 2, 2))
    ends[:, 0, 0], ends[:, 0, 1] = neck, pelvis

    def on_torso(child):
        return neck + Hg[child] * (pelvis - neck)

    u_h = np.concatenate([d * np.sin(a["head"]), -np.cos(a["head"])], axis=1)
    ends[:, 1, 0] = on_torso(1)
    ends[:, 1, 1] = ends[:, 1, 0] + L[1] * u_h
    for k in (1, 2):
        ua, la, ul, ll = i[f"upper_arm_{k}"], i[f"lower_arm_{k}"], i[f"upper_leg_{k}"], i[f"lower_leg_{k}"]
        th_a, th_h = a[f"arm{k}"], a[f"hip{k}"]
        for up, lo, th_up, th_lo in ((ua, la, th_a, th_a + a[f"elbow{k}"]), (ul, ll, th_h, th_h - a[f"knee{k}"])):
            ends[:, up, 0] = on_torso(up)
            ends[:, up, 1] = ends[:, up, 0] + L[up] * down(th_up)
            ends[:, lo, 0] = ends[:, up, 0] + Hg[lo] * (ends[:, up, 1] - ends[:, up, 0])
            ends[:, lo, 1] = ends[:, lo, 0] + L[lo] * down(th_lo)
    delta = ends[:, :, 1] - ends[:, :, 0]
    out = np.empty((T, 10, 5))
    out[..., :2] = 0.5 * (ends[:, :, 0] + ends[:, :, 1])
    out[..., 2] = np.arctan2(delta[..., 1], delta[..., 0])
    out[..., 3] = L
    out[..., 4] = Wd
    return out


def _corners(rows: np.ndarray) -> np.ndarray:
    """``(..., 4, 2)`` corners of rectangle rows ``(..., 5)``."""
    c, ang, hl, hw = rows[..., :2], rows[..., 2], rows[..., 3] / 2, rows[..., 4] / 2
    u = np.stack([np.cos(ang), np.sin(ang)], -1)
    n = np.stack([-u[..., 1], u[..., 0]], -1)
    sl = np.array([-1.0, 1.0, 1.0, -1.0])[:, None]
    sw = np.array([-1.0, -1.0, 1.0, 1.0])[:, None]
    return c[..., None, :] + sl * hl[..., None, None] * u[..., None, :] + sw * hw[..., None, None] * n[..., None, :]


def _grounded(
    body: Body,
    hip_x: np.ndarray,
    ground_y: float,
    direction: np.ndarray,
    ang: Mapping[str, np.ndarray],
    lift: np.ndarray | float = 0.0,
) -> np.ndarray:
    """The puppet placed on the ground: ``(T, 10, 5)``.

    Where ``lift`` (pixels, ``(T,)``) is 0 the lowest leg corner touches ``ground_y``; where it is > 0 (in
    the air) the hips are ``lift`` above their height when standing straight (feet never below ground).
    """
    hip_x = np.asarray(hip_x, dtype=np.float64)
    lift = np.broadcast_to(np.asarray(lift, dtype=np.float64), hip_x.shape)
    zero = np.zeros((len(hip_x), 2))

    def lowest(a):
        return _corners(_puppet(body, zero, direction, a)[:, 6:])[..., 1].reshape(len(hip_x), -1).max(1)

    hip_y = ground_y - lowest(ang)
    if (lift > 0).any():
        straight = dict(_walk_angles(np.zeros(len(hip_x)), 0.0), lean=ang["lean"])
        hip_y = np.where(lift > 0, np.minimum(ground_y - lowest(straight) - lift, hip_y), hip_y)
    return _puppet(body, np.stack([hip_x, hip_y], 1), direction, ang)


def walking_pose(
    phase: float,
    body: Body,
    hip_xy,
    direction: int = SynthConfig.direction,
    *,
    amplitude: float = 1.0,
    dtype: torch.dtype = torch.float32,
) -> Rects:
    """The puppet's lateral walking pose at gait ``phase`` in ``[0, 1)``: :class:`Rects` ``(10,)``.

    At phase 0 leg 1 (left) is furthest forward and leg 2 furthest back (mid-stride: the scissor of the
    stylised pose); the arms swing opposite to the legs, elbows slightly bent, torso near-vertical.

    Args:
        phase: gait phase (cycles; taken modulo 1).
        body: part sizes and hinges.
        hip_xy: ``(2,)`` the hip joint (where the upper legs attach to the torso), pixels.
        direction: +1 facing right, -1 facing left.
        amplitude: scale of the gait angles (0 = standing upright, 1 = normal walk).
        dtype: of the returned tensors.

    Example:
        >>> r = walking_pose(0.0, Body.from_height(120.0), (160.0, 150.0))
        >>> r.shape, round(math.degrees(r.angle[0].item()))
        (torch.Size([10]), 94)
    """
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1 or -1, got {direction}")
    hip = np.asarray(hip_xy, dtype=np.float64).reshape(-1)
    if hip.shape != (2,):
        raise ValueError(f"hip_xy must be a point (x, y), got shape {hip.shape}")
    rows = _puppet(body, hip[None], np.array([direction]), _walk_angles(np.array([float(phase)]), amplitude))[0]
    return _rows_to_rects(torch.from_numpy(rows).to(dtype))


def _rows_to_rects(rows: torch.Tensor) -> Rects:
    return Rects(
        center=rows[..., :2].contiguous(),
        angle=rows[..., 2].contiguous(),
        length=rows[..., 3].contiguous(),
        width=rows[..., 4].contiguous(),
    )


# ----------------------------------------------------------------------------------------------------------
# Motion programs: per-frame direction, gait angles, horizontal position
# ----------------------------------------------------------------------------------------------------------


def _ramp(n: int, nr: int, start: bool, end: bool) -> np.ndarray:
    """Amplitude ``(n,)`` in [0, 1] rising over ``nr`` frames at the start and/or falling at the end."""
    i = np.arange(n, dtype=np.float64)
    a = np.ones(n)
    if nr > 0 and start:
        a = np.minimum(a, (i + 1) / (nr + 1))
    if nr > 0 and end:
        a = np.minimum(a, (n - i) / (nr + 1))
    return a


def _split(T: int, fractions: list[float]) -> list[int]:
    cuts = np.round(np.cumsum([0.0] + fractions) / sum(fractions) * T).astype(int)
    return [int(b - a) for a, b in zip(cuts[:-1], cuts[1:])]


def _program(cfg: SynthConfig, body: Body, motion: str, direction: int, speed: float, phase0: float = 0.0):
    """Per-frame ``(angles, lift_fraction, step, direction)``.

    ``step[t]`` is the horizontal displacement from frame ``t-1`` to ``t`` in the facing direction
    (pixels, >= 0) and ``direction[t]`` the facing direction before bouncing off the image borders.
    """
    T, H = int(cfg.num_frames), float(body.person_height)
    cycle = float(cfg.fps) * _CYCLE_S  # frames per gait cycle at speed 1
    dist = _CYCLE_DIST * H  # pixels per gait cycle (no foot sliding)
    fast_step = 1.25 * float(body.width[0]) * max(speed, 1.0)  # > one torso width per frame
    nr = max(2, int(round(0.2 * cycle)))  # frames to start or stop walking

    segs: list[tuple[str, int, dict]] = []
    if motion == "walk":
        segs = [("walk", T, {})]
    elif motion == "fast":
        segs = [("walk", T, {"step": fast_step})]
    elif motion == "arm_swing":
        segs = [("arm_swing", T, {})]
    elif motion == "jump":
        segs = [("jump", T, {})]
    elif motion == "turn":
        n1, n2, n3 = _split(T, [0.4, 0.2, 0.4])
        segs = [("walk", n1, {"end": True}), ("stand", n2, {"turn": True}), ("walk", n3, {"start": True})]
    elif motion == "mixed":
        n = _split(T, [0.25, 0.2, 0.2, 0.1, 0.25])
        segs = [
            ("walk", n[0], {"end": True}),
            ("arm_swing", n[1], {}),
            ("jump", n[2], {}),
            ("stand", n[3], {"turn": True}),
            ("walk", n[4], {"start": True, "step": fast_step}),
        ]
    else:  # validated before
        raise SynthConfigError(f"unknown motion {motion!r}")

    ang = {k: [] for k in _KEYS}
    lift, step, dirs = [], [], []
    d, phase = direction, phase0
    for kind, n, opt in segs:
        if n <= 0:
            if opt.get("turn"):
                d = -d
            continue
        dd = np.full(n, float(d))
        if kind == "walk":
            amp = _ramp(n, nr, opt.get("start", False), opt.get("end", False))
            px = opt.get("step", speed * dist / cycle)  # pixels per frame at full amplitude
            st = amp * px
            ph = phase + np.cumsum(st) / dist - st[0] / dist
            phase = float(ph[-1] + st[-1] / dist)
            a, lf = _walk_angles(ph, amp), np.zeros(n)
        elif kind == "stand":
            a, lf, st = _walk_angles(np.zeros(n), 0.0), np.zeros(n), np.zeros(n)
            if opt.get("turn"):
                dd[n // 2 :] = -d
                d = -d
        elif kind == "arm_swing":
            a, lf, st = _arm_swing_angles(np.arange(n) / (1.6 * cycle)), np.zeros(n), np.zeros(n)
        else:  # jump
            a, lf = _jump_angles(np.arange(n) / (1.2 * cycle))
            st = np.zeros(n)
        for k in _KEYS:
            ang[k].append(np.broadcast_to(a[k], (n,)).astype(np.float64))
        lift.append(lf)
        step.append(st)
        dirs.append(dd)
    ang = {k: np.concatenate(v) for k, v in ang.items()}
    step = np.concatenate(step)
    step[0] = 0.0
    return ang, np.concatenate(lift), step, np.concatenate(dirs)


def _positions(step: np.ndarray, dirs: np.ndarray, lo: float, hi: float, start: float | None = None):
    """Hip x ``(T,)`` and facing direction ``(T,)``, turning round at the borders ``[lo, hi]``.

    If the whole path fits, it is centred between ``lo`` and ``hi`` (or begins at ``start``); otherwise it
    begins at the border behind the person.
    """
    net = np.cumsum(dirs * step)
    if hi <= lo:
        return np.full(len(step), 0.5 * (lo + hi)), dirs.copy()
    if start is None:
        start = (
            (0.5 * (lo + hi) - 0.5 * (net.max() + net.min()))
            if net.max() - net.min() <= hi - lo
            else (lo - net.min() if dirs[0] > 0 else hi - net.max())
        )
    x = np.empty(len(step))
    out_d = dirs.copy()
    pos, flip = float(np.clip(start, lo, hi)), 1.0
    for t in range(len(step)):
        pos += flip * dirs[t] * step[t]
        for _ in range(4):  # reflect into [lo, hi]
            if pos > hi:
                pos, flip = 2 * hi - pos, -flip
            elif pos < lo:
                pos, flip = 2 * lo - pos, -flip
            else:
                break
        x[t] = pos
        out_d[t] = flip * dirs[t]
    return x, out_d


# ----------------------------------------------------------------------------------------------------------
# Drawing
# ----------------------------------------------------------------------------------------------------------


def _smooth_noise(rng: np.random.Generator, H: int, W: int, cell: float, channels: int = 3) -> np.ndarray:
    """Zero-mean, unit-ish smooth noise ``(H, W, C)`` float32 (cubic upsampling of a coarse grid)."""
    gh, gw = max(2, int(math.ceil(H / cell)) + 2), max(2, int(math.ceil(W / cell)) + 2)
    g = rng.standard_normal((gh, gw, channels)).astype(np.float32)
    big = cv2.resize(g, (int(round(gw * cell)), int(round(gh * cell))), interpolation=cv2.INTER_CUBIC)
    big = big.reshape(big.shape[0], big.shape[1], channels)
    oy, ox = int(cell), int(cell)
    return big[oy : oy + H, ox : ox + W]


def _background(cfg: SynthConfig, ground_y: float, rng: np.random.Generator) -> np.ndarray:
    """Static textured background ``(H, W, 3)`` float32: wall and floor, smooth noise and clutter shapes."""
    H, W = int(cfg.height), int(cfg.width)
    wall = rng.uniform(80, 185, 3)
    floor = rng.uniform(55, 150, 3)
    y = np.arange(H, dtype=np.float32)[:, None]
    horizon = ground_y - 0.12 * float(cfg.person_height)
    t = np.clip((y - horizon) / 2.0 + 0.5, 0, 1)[..., None]
    img = (wall * (1 - t) + floor * t).astype(np.float32) * np.ones((H, W, 1), np.float32)
    img *= (1.05 - 0.12 * (y / H))[..., None]  # light falls off towards the bottom
    # mostly brightness texture, a little colour variation
    img += 14.0 * _smooth_noise(rng, H, W, max(8.0, H / 6), 1) + 5.0 * _smooth_noise(rng, H, W, max(8.0, H / 6))
    img += 6.0 * _smooth_noise(rng, H, W, 5.0, 1) + 2.0 * _smooth_noise(rng, H, W, 5.0)
    ph = float(cfg.person_height)
    S = 8  # supersampling of the clutter masks (cv2 shift bits: 3)
    for _ in range(int(cfg.clutter)):
        kind = rng.integers(4)
        colour = rng.uniform(0, 255, 3)
        cx, cy = rng.uniform(-0.05 * W, 1.05 * W), rng.uniform(-0.05 * H, 1.05 * H)
        mask = np.zeros((H, W), np.uint8)
        if kind in (0, 1):  # rotated rectangle (0) or thin bar (1): limb-like edges
            if kind == 0:
                lw = rng.uniform(0.08, 0.45, 2) * ph
            else:
                lw = np.array([rng.uniform(0.2, 0.7) * ph, rng.uniform(3.0, 0.12 * ph)])
            ang = rng.uniform(0, np.pi)
            row = np.array([cx, cy, ang, lw[0], lw[1]])
            pts = np.round(_corners(row) * S).astype(np.int32)
            cv2.fillConvexPoly(mask, pts, 255, lineType=cv2.LINE_AA, shift=3)
        elif kind == 2:  # ellipse
            axes = (int(rng.uniform(0.04, 0.25) * ph * S), int(rng.uniform(0.04, 0.25) * ph * S))
            cv2.ellipse(
                mask, (int(cx * S), int(cy * S)), axes, float(rng.uniform(0, 180)), 0, 360, 255, -1, cv2.LINE_AA, 3
            )
        else:  # blob: star-shaped polygon with smooth random radii
            n = 24
            th = np.linspace(0, 2 * np.pi, n, endpoint=False)
            r0 = rng.uniform(0.05, 0.2) * ph
            harm = rng.normal(0, 0.25, (3, 2))
            r = r0 * (1 + sum(harm[k, 0] * np.cos((k + 2) * th) + harm[k, 1] * np.sin((k + 2) * th) for k in range(3)))
            pts = np.stack([cx + r * np.cos(th), cy + r * np.sin(th)], 1)
            cv2.fillPoly(mask, [np.round(pts * S).astype(np.int32)], 255, lineType=cv2.LINE_AA, shift=3)
        m = mask.astype(np.float32)[..., None] / 255.0
        if not m.any():
            continue
        shade = (1.0 + 0.15 * _smooth_noise(rng, H, W, 12.0, 1)).astype(np.float32)
        img = img * (1 - m) + (colour.astype(np.float32) * shade) * m
    img = cv2.GaussianBlur(img, (0, 0), 0.6)
    return np.clip(img, 0, 255).astype(np.float32)


def visible_fraction(rects: Rects, directions: Tensor, height: int, width: int, front: Tensor | None = None) -> Tensor:
    """``(T, 10)`` fraction of each part's in-image pixels not covered by the parts drawn in front of it
    (:func:`_draw_order`; rectangles rasterised by :func:`torchpose.ops.raster.rect_masks`), nor by ``front``
    ``(T, H, W)`` bool (what is drawn over the whole person: another person in front). 0 for a part with no
    pixel in the image."""
    from torchpose.ops.raster import rect_masks

    masks = rect_masks(rects, height, width)  # (T, 10, H, W)
    out = torch.zeros(masks.shape[:2])
    for t in range(masks.shape[0]):
        cover = torch.zeros(height, width, dtype=torch.bool) if front is None else front[t].clone()
        for group in reversed(_draw_order(float(directions[t]))):  # front to back
            for p in group:
                m = masks[t, p]
                n = int(m.sum())
                out[t, p] = float((m & ~cover).sum()) / n if n else 0.0
            for p in group:
                cover |= masks[t, p]
    return out


def _draw_order(direction: float) -> list[tuple[int, ...]]:
    """Groups of PARTS indices back to front: far arm, far leg, near leg, torso, head, near arm."""
    near, far = (1, 2) if direction > 0 else (2, 1)
    arm = {1: (2, 3), 2: (4, 5)}
    leg = {1: (6, 7), 2: (8, 9)}
    return [arm[far], leg[far], leg[near], (0,), (1,), arm[near]]


def _paint_person(
    col: np.ndarray,
    alpha: np.ndarray,
    ox: int,
    oy: int,
    rows: np.ndarray,
    direction: float,
    pal: Mapping[str, np.ndarray],
) -> None:
    """Composite the parts ``rows`` ``(10, 5)`` into a premultiplied layer crop (``col`` ``(h, w, 3)``,
    ``alpha`` ``(h, w)``, top-left pixel at image ``(ox, oy)``), back to front, in place."""
    h, w = alpha.shape
    for group in _draw_order(direction):
        for p in group:
            cx, cy, ang, L, Wd = rows[p]
            ux, uy = math.cos(ang), math.sin(ang)
            hl, hw = 0.5 * L, 0.5 * Wd
            ex = abs(hl * ux) + abs(hw * uy) + _EDGE + 1
            ey = abs(hl * uy) + abs(hw * ux) + _EDGE + 1
            x0, x1 = max(int(math.floor(cx - ex)) - ox, 0), min(int(math.ceil(cx + ex)) - ox + 1, w)
            y0, y1 = max(int(math.floor(cy - ey)) - oy, 0), min(int(math.ceil(cy + ey)) - oy + 1, h)
            if x1 <= x0 or y1 <= y0:
                continue
            X = (np.arange(x0, x1, dtype=np.float32) + (ox - cx))[None, :]
            Y = (np.arange(y0, y1, dtype=np.float32) + (oy - cy))[:, None]
            along = X * ux + Y * uy
            across = X * -uy + Y * ux
            r = (0.35 if p == 1 else 0.15) * min(L, Wd)
            qx = np.abs(along) - (hl - r)
            qy = np.abs(across) - (hw - r)
            sdf = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0) - r
            a = np.clip(0.5 - sdf / _EDGE, 0.0, 1.0)
            s = np.clip(across / hw, -1, 1)
            lit = -uy * _LIGHT[0] + ux * _LIGHT[1]  # normal . light
            shade = (1.0 - 0.16 * s * s + 0.10 * lit * s)[..., None]
            name = part_type(PARTS[p])
            base = pal[name].astype(np.float32)
            if p == 1:  # hair on the top and the back of the head
                t = along / hl
                back = -direction * X / hw
                m = np.maximum(np.clip((t - 0.35) / 0.15, 0, 1), np.clip((back - 0.3) / 0.2, 0, 1) * (t > -0.2))
                cmap = (base * (1 - m[..., None]) + pal["hair"].astype(np.float32) * m[..., None]) * shade
            else:
                cmap = base * shade
            sub_a, sub_c = alpha[y0:y1, x0:x1], col[y0:y1, x0:x1]
            a3 = a[..., None]
            sub_c *= 1 - a3
            sub_c += cmap * a3
            sub_a *= 1 - a
            sub_a += a


def _blur_kernel(v: np.ndarray) -> np.ndarray | None:
    """Normalised line kernel along velocity ``v`` (pixels per exposure), or None when under a pixel."""
    n = float(np.hypot(*v))
    if n < 0.75:
        return None
    half = int(math.ceil(n / 2)) + 1
    k = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
    for s in np.linspace(-0.5, 0.5, int(math.ceil(n * 4)) + 1):
        x, y = half + s * v[0], half + s * v[1]
        x0, y0 = int(math.floor(x)), int(math.floor(y))
        fx, fy = x - x0, y - y0
        k[y0, x0] += (1 - fx) * (1 - fy)
        k[y0, x0 + 1] += fx * (1 - fy)
        k[y0 + 1, x0] += (1 - fx) * fy
        k[y0 + 1, x0 + 1] += fx * fy
    return k / k.sum()


def _composite(
    img: np.ndarray, rows: np.ndarray, direction: float, pal: Mapping[str, np.ndarray], blur: np.ndarray | None
) -> None:
    """Draw one person (``rows`` ``(10, 5)``) over ``img`` ``(H, W, 3)`` float32 in place."""
    H, W = img.shape[:2]
    corners = _corners(rows).reshape(-1, 2)
    margin = _EDGE + 3 + (0 if blur is None else blur.shape[0] // 2 + 1)
    x0, y0 = int(math.floor(corners[:, 0].min() - margin)), int(math.floor(corners[:, 1].min() - margin))
    x1, y1 = int(math.ceil(corners[:, 0].max() + margin)) + 1, int(math.ceil(corners[:, 1].max() + margin)) + 1
    # the layer may extend past the image (so blur near the border is right); clip only when pasting
    if x1 <= 0 or y1 <= 0 or x0 >= W or y0 >= H:
        return
    col = np.zeros((y1 - y0, x1 - x0, 3), np.float32)
    alpha = np.zeros((y1 - y0, x1 - x0), np.float32)
    _paint_person(col, alpha, x0, y0, rows, direction, pal)
    if blur is not None:
        col = cv2.filter2D(col, -1, blur, borderType=cv2.BORDER_CONSTANT)
        alpha = cv2.filter2D(alpha, -1, blur, borderType=cv2.BORDER_CONSTANT)
    cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    c = col[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0]
    a = alpha[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0, None]
    dst = img[cy0:cy1, cx0:cx1]
    dst *= 1 - a
    dst += c


def _inside(rows: np.ndarray, H: int, W: int) -> np.ndarray:
    """Whether each rectangle ``(..., 5)`` overlaps the image ``[-0.5, W-0.5] x [-0.5, H-0.5]`` (separating axes)."""
    c = _corners(rows)  # (..., 4, 2)
    lo, hi = c.min(-2), c.max(-2)  # (..., 2) bounding boxes
    ok = (hi[..., 0] >= -0.5) & (lo[..., 0] <= W - 0.5) & (hi[..., 1] >= -0.5) & (lo[..., 1] <= H - 0.5)
    img = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [W - 0.5, H - 0.5], [-0.5, H - 0.5]])
    ang = rows[..., 2]
    for axis, half in (
        (np.stack([np.cos(ang), np.sin(ang)], -1), rows[..., 3] / 2),
        (np.stack([-np.sin(ang), np.cos(ang)], -1), rows[..., 4] / 2),
    ):
        centre = (rows[..., :2] * axis).sum(-1)
        proj = np.einsum("kc,...c->...k", img, axis)  # image corners on the rectangle's axis: (..., 4)
        ok &= (proj.max(-1) >= centre - half) & (proj.min(-1) <= centre + half)
    return ok


def _velocity(rows: np.ndarray, shutter: float) -> np.ndarray:
    """``(T, 2)`` torso-centre displacement per exposure (central differences)."""
    c = rows[:, 0, :2]
    if len(c) < 2:
        return np.zeros((len(c), 2))
    v = np.gradient(c, axis=0)
    return v * shutter


# ----------------------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------------------


def render_clip(cfg: SynthConfig | None = None) -> SynthClip:
    """Render the clip described by ``cfg``: frames ``(T, H, W, 3)`` uint8 RGB and their exact truth.

    Raises:
        SynthConfigError: (a ValueError) for an unknown motion or distractor or an out-of-range value.

    Example:
        >>> clip = render_clip(SynthConfig(num_frames=2, height=96, width=128, person_height=48.0, clutter=2))
        >>> clip.truth.present.all().item(), clip.truth.rects.shape
        (True, torch.Size([2, 10]))
    """
    cfg = SynthConfig() if cfg is None else cfg
    cfg.validate()
    H, W, T = int(cfg.height), int(cfg.width), int(cfg.num_frames)
    ph = float(cfg.person_height)
    body = Body.from_height(ph)
    pal = _palette(cfg.colours)
    if cfg.distractor == "torso_arms":
        pal["upper_arm"] = pal["torso"].copy()
        pal["lower_arm"] = pal["torso"].copy()
    ground_y = min(0.5 * (H + ph) + 0.08 * ph, H - 3.0)

    ang, lift, step, dirs = _program(cfg, body, cfg.motion, int(cfg.direction), float(cfg.speed))
    margin = 0.3 * ph + 2.0
    hip_x, dirs = _positions(step, dirs, margin, W - margin)
    rows = _grounded(body, hip_x, ground_y, dirs, ang, lift * ph)  # (T, 10, 5)

    others = []
    if cfg.distractor == "puppet":
        body2 = Body.from_height(0.92 * ph)
        ang2, lift2, step2, dirs2 = _program(cfg, body2, "walk", -int(cfg.direction), 0.85 * float(cfg.speed), 0.3)
        m2 = 0.3 * 0.92 * ph + 2.0
        start2 = (W - m2) if cfg.direction > 0 else m2
        hip2, dirs2 = _positions(step2, dirs2, m2, W - m2, start=start2)
        rows2 = _grounded(body2, hip2, ground_y - 0.06 * ph, dirs2, ang2, lift2 * body2.person_height)
        others.append((rows2, dirs2, _palette(None, DISTRACTOR_COLOURS)))
    if cfg.distractor == "lookalike":  # same clothes, jumping on the spot
        body2 = Body.from_height(0.92 * ph)
        ang2, lift2, step2, dirs2 = _program(cfg, body2, "jump", -int(cfg.direction), 1.0, 0.3)
        x2 = (0.75 * W) if cfg.direction > 0 else (0.25 * W)
        hip2 = np.full(len(step2), x2)
        rows2 = _grounded(body2, hip2, ground_y - 0.06 * ph, dirs2, ang2, lift2 * body2.person_height)
        others.append((rows2, dirs2, {k: v.copy() for k, v in pal.items()}))

    bg = _background(cfg, ground_y, np.random.default_rng([int(cfg.seed), 1]))
    noise_rng = np.random.default_rng([int(cfg.seed), 2])
    vel = _velocity(rows, _SHUTTER)
    vel_o = [_velocity(o[0], _SHUTTER) for o in others]
    frames = np.empty((T, H, W, 3), np.uint8)
    for t in range(T):
        img = bg.copy()
        for (r2, d2, p2), v2 in zip(others, vel_o):
            _composite(img, r2[t], d2[t], p2, _blur_kernel(v2[t]) if cfg.motion_blur else None)
        _composite(img, rows[t], dirs[t], pal, _blur_kernel(vel[t]) if cfg.motion_blur else None)
        if cfg.noise_std > 0:
            img += noise_rng.standard_normal((H, W, 3), dtype=np.float32) * np.float32(cfg.noise_std)
        np.clip(img + 0.5, 0, 255, out=img)
        frames[t] = img.astype(np.uint8)

    truth = _truth(rows, dirs, H, W, float(cfg.min_visible))
    front = None
    if others and float(cfg.min_visible) > 0:  # the main person, drawn over the others, hides their parts
        from torchpose.ops.raster import rect_masks

        front = rect_masks(truth.rects, H, W).any(1)  # (T, H, W)
    people = (truth, *(_truth(r2, d2, H, W, float(cfg.min_visible), front) for r2, d2, _ in others))
    return SynthClip(frames=frames, truth=truth, fps=float(cfg.fps), config=cfg, people=people)


def _truth(rows: np.ndarray, dirs, H: int, W: int, min_visible: float, front: Tensor | None = None) -> Track:
    """The truth Track of one person's rectangle rows ``(T, 10, 5)``: present where inside the image and, with
    ``min_visible > 0``, at least that fraction visible (:func:`visible_fraction`, ``front`` over it)."""
    present = torch.from_numpy(_inside(rows, H, W))
    rects = _rows_to_rects(torch.from_numpy(rows).float())
    if min_visible > 0:
        present = present & (visible_fraction(rects, torch.from_numpy(np.asarray(dirs)), H, W, front) >= min_visible)
    return Track(rects, present.float(), present, torch.arange(rows.shape[0], dtype=torch.int64))


_VIDEO_FOURCC = {".mp4": "mp4v", ".avi": "MJPG"}
_FRAME_NAME = re.compile(r"^\d{5}\.png$")


def write_clip(clip: SynthClip, path: str | os.PathLike, truth_path: str | os.PathLike | None = None) -> Path:
    """Write ``clip`` as a video (``.mp4``: mp4v, ``.avi``: MJPG) or as a folder of ``00000.png`` ... frames,
    and its ground truth as poses.json (``_left``/``_right`` names; a clip of several people writes them all as
    its ``people``, ids 0, 1, ... in the order of :attr:`SynthClip.people`, the main person 0 and primary).

    Every file is written atomically (temporary name in the same folder, then renamed). In a frames folder,
    older ``NNNNN.png`` frames beyond this clip's length are removed so the folder holds exactly this clip.

    Args:
        clip: the rendered clip.
        path: ``*.mp4`` / ``*.avi`` video file, or a folder for PNG frames.
        truth_path: where to write the truth; default ``truth.json`` beside the video or inside the folder.

    Returns:
        ``Path(path)``.

    Raises:
        InputError: when the video writer cannot be opened or a frame cannot be written.
    """
    path = Path(path)
    frames = np.asarray(clip.frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"clip.frames must be (T, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    T, H, W = frames.shape[:3]
    ext = path.suffix.lower()
    if ext in _VIDEO_FOURCC:
        with atomic_path(path) as tmp:
            fourcc = cv2.VideoWriter_fourcc(*_VIDEO_FOURCC[ext])
            writer = cv2.VideoWriter(str(tmp), fourcc, float(clip.fps), (W, H), True)
            if not writer.isOpened():
                raise InputError(f"cannot open a {_VIDEO_FOURCC[ext]} video writer for {path}")
            try:
                for f in frames:
                    writer.write(np.ascontiguousarray(f[..., ::-1]))
            finally:
                writer.release()
            if tmp.stat().st_size == 0:
                raise InputError(f"the video writer produced an empty file for {path}")
        default_truth = path.parent / "truth.json"
    else:
        if path.exists() and not path.is_dir():
            raise InputError(f"{path} is a file, not a frames folder (videos must end in .mp4 or .avi)")
        path.mkdir(parents=True, exist_ok=True)
        for t, f in enumerate(frames):
            with atomic_path(path / f"{t:05d}.png") as tmp:
                if not cv2.imwrite(str(tmp), np.ascontiguousarray(f[..., ::-1])):
                    raise InputError(f"cannot write frame {t} to {path}")
        for old in path.iterdir():
            if _FRAME_NAME.match(old.name) and int(old.stem) >= T:
                old.unlink()
        default_truth = path / "truth.json"
    write_poses(
        truth_path if truth_path is not None else default_truth,
        PosesFile(
            clip.truth,
            source=str(path),
            width=W,
            height=H,
            fps=float(clip.fps),
            truth=True,
            people=tuple(enumerate(clip.people)) if len(clip.people) > 1 else (),
        ),
    )
    return path
