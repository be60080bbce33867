"""A per-pixel background model of a static-camera clip, and a soft foreground probability.

Not in the thesis: an optional cue for both stages (stage 1 weights its edges by it; stage 2 can weight the part
probability maps of :mod:`torchpose.model.appearance`, which separate the person from the background far better
than one part from another). The background is the per-pixel median of frames sampled
across the clip, its spread the per-pixel median absolute deviation (MAD). A moving camera breaks the per-pixel
model, so :func:`background_model` tests for camera motion and :func:`foreground_probability` then returns all
ones (the cue switches itself off instead of lying).

Camera-motion criterion ("changed fraction"): on the sampled frames, downsampled (area) so their longer side is
about ``motion_size`` pixels, the fraction of pixels whose RGB distance ``|I - median|_2`` exceeds
``change_threshold``; ``motion_score`` is the median of that fraction over the samples and the camera is
declared moving when it exceeds ``moving_threshold``. With a still camera only the person (and noise) differs
from the median, typically under 10% of the frame; after a pan or a hand-held drift most of the textured
background does. A person filling more than ``moving_threshold`` of the frame at a static camera would also
switch the model off: the safe side.

With ``align=True`` the frames are first registered to the middle sample by a translation (phase correlation,
a shift kept only where it explains the frame better than none); it is off by default in model building
(``build.foreground.align``; docs/studies.md).

For a moving camera, :func:`local_foreground` builds each frame's own background instead: the median of its
neighbour frames registered onto it by homographies (:func:`neighbour_homographies`: ORB + RANSAC), with a
small displacement tolerance for parallax. Model building uses it where the clip's model finds the camera
moving (``build.foreground.moving_camera=local``; its effect on the real moving-camera clips: docs/studies.md,
"Moving cameras").

References:
    A. Elgammal, D. Harwood, L. Davis. Non-parametric Model for Background Subtraction. ECCV 2000.
    R. Hartley, A. Zisserman. Multiple View Geometry in Computer Vision, 2nd ed., 2004 (a camera that
    rotates about its centre maps one image onto the next by a homography).
    P. J. Rousseeuw, C. Croux. Alternatives to the Median Absolute Deviation. JASA 88(424), 1993.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from torchpose.core.config import ForegroundConfig
from torchpose.ops.edges import frames_per_block

__all__ = [
    "Background",
    "background_model",
    "foreground_probability",
    "foreground_weight",
    "frame_shifts",
    "local_foreground",
    "neighbour_homographies",
    "shift_images",
]

_MAD_TO_SIGMA = 1.4826  # MAD of a Gaussian times this is its standard deviation


@dataclass(frozen=True)
class Background:
    """A per-pixel background model.

    Attributes:
        median: ``(3, H, W)`` per-pixel median colour of the sampled frames (per channel; the lower middle value
            for an even number of frames, as :meth:`torch.Tensor.median`).
        mad: ``(3, H, W)`` robust spread per pixel and channel: ``1.4826 * median(|I - median|)`` (a standard
            deviation for Gaussian noise).
        camera_moving: True when the camera-motion test fired (then :func:`foreground_probability` is all ones).
        motion_score: the test's statistic (median changed fraction of the sampled frames, in ``[0, 1]``).
    """

    median: Tensor
    mad: Tensor
    camera_moving: bool
    motion_score: float
    aligned: bool = False
    max_shift: float = 0.0

    def to(self, device=None, dtype=None) -> "Background":
        return Background(
            self.median.to(device=device, dtype=dtype),
            self.mad.to(device=device, dtype=dtype),
            self.camera_moving,
            self.motion_score,
            self.aligned,
            self.max_shift,
        )


def frame_shifts(frames: Tensor, ref: Tensor) -> Tensor:
    """Integer translation of each frame relative to ``ref`` by phase correlation (batched FFT).

    Args:
        frames: ``(T, 3, H, W)`` float; ref: ``(3, H, W)``.

    Returns:
        ``(T, 2)`` float ``(dx, dy)`` such that ``frames[t](x, y) ~ ref(x - dx, y - dy)``.

    References:
        C. D. Kuglin, D. C. Hines. The phase correlation image alignment method. 1975.
    """
    _check_frames(frames)
    T, _, H, W = frames.shape
    win = torch.outer(
        torch.hann_window(H, periodic=False, device=frames.device, dtype=frames.dtype),
        torch.hann_window(W, periodic=False, device=frames.device, dtype=frames.dtype),
    )
    g = lambda x: (x.mean(-3) - x.mean((-3, -2, -1), keepdim=True)[..., 0, :, :]) * win
    fa = torch.fft.rfft2(g(frames))
    fb = torch.fft.rfft2(g(ref[None]))
    cross = fa * fb.conj()
    r = torch.fft.irfft2(cross / cross.abs().clamp_min(1e-12), s=(H, W))  # (T, H, W)
    idx = r.reshape(T, -1).argmax(1)
    dy, dx = idx // W, idx % W
    dy = torch.where(dy > H // 2, dy - H, dy)
    dx = torch.where(dx > W // 2, dx - W, dx)
    return torch.stack([dx, dy], 1).to(frames.dtype)


def shift_images(images: Tensor, shifts: Tensor) -> tuple[Tensor, Tensor]:
    """Translate ``images`` ``(T, C, H, W)`` by ``shifts`` ``(T, 2)`` ``(dx, dy)`` pixels (bilinear, batched).

    Returns:
        ``(shifted (T, C, H, W), valid (T, H, W) bool)``: ``shifted(x, y) = images(x - dx, y - dy)``; ``valid``
        is False where that source lies outside the image.
    """
    T, C, H, W = images.shape
    theta = torch.zeros(T, 2, 3, device=images.device, dtype=images.dtype)
    theta[:, 0, 0] = 1.0
    theta[:, 1, 1] = 1.0
    theta[:, 0, 2] = -2.0 * shifts[:, 0].to(images.dtype) / W
    theta[:, 1, 2] = -2.0 * shifts[:, 1].to(images.dtype) / H
    grid = F.affine_grid(theta, (T, C, H, W), align_corners=False)
    out = F.grid_sample(images, grid, mode="bilinear", padding_mode="border", align_corners=False)
    valid = (grid.abs() <= 1.0).all(-1)
    return out, valid


def _check_frames(frames: Tensor, name: str = "frames") -> None:
    if not isinstance(frames, Tensor) or frames.dim() != 4 or frames.shape[1] != 3 or not frames.is_floating_point():
        raise ValueError(
            f"{name} must be a float tensor (T, 3, H, W) in [0, 1], got {getattr(frames, 'shape', type(frames))}"
        )


def background_model(
    frames: Tensor,
    change_threshold: float = 0.15,
    moving_threshold: float = ForegroundConfig.moving_threshold,
    motion_size: int = 320,
    align: bool = ForegroundConfig.align,
    max_shift: float = ForegroundConfig.max_shift,
) -> Background:
    """Per-pixel median background of frames sampled across a clip, with a camera-motion test.

    Args:
        frames: ``(S, 3, H, W)`` float RGB in ``[0, 1]``, sampled across the clip (e.g. 10-30 frames spread
            evenly, so that a walking person covers each pixel in fewer than half of them). ``S >= 3``.
        change_threshold: RGB distance (``[0, 1]`` units, L2 over the channels) above which a pixel has changed.
        moving_threshold: the camera is moving when the median changed fraction exceeds this.
        motion_size: the motion test runs on frames area-downsampled to about this longer side (speed, and
            independence of the resolution); 0 keeps full resolution.
        align: first register every frame to the middle one by a translation (:func:`frame_shifts`), so a
            hand-held camera that drifts still gets a background; the motion test then
            measures what the translation does not explain. Shifts beyond ``max_shift`` of the frame size
            (a pan) count as a moving camera.
        max_shift: largest translation, as a fraction of the larger frame side, that alignment may absorb.

    Returns:
        :class:`Background`.
    """
    _check_frames(frames)
    S, _, H, W = frames.shape
    if S < 3:
        raise ValueError(f"background_model needs at least 3 frames, got {S}")
    biggest = 0.0
    if align:
        ref = frames[S // 2]
        shifts = frame_shifts(frames, ref)
        # keep a shift only where it explains the frame better than no shift (phase correlation can lock onto
        # repeated structure such as a row of pillars, or onto nothing on a plain wall)
        moved, ok = shift_images(frames, -shifts)
        err_moved = ((moved - ref).abs().mean(1) * ok).sum((1, 2)) / ok.sum((1, 2)).clamp_min(1)
        err_still = (frames - ref).abs().mean((1, 2, 3))
        shifts = torch.where((err_moved < 0.9 * err_still)[:, None], shifts, torch.zeros_like(shifts))
        biggest = float(shifts.abs().max())
        frames, valid = shift_images(frames, -shifts)
        frames = torch.where(valid[:, None], frames, torch.full_like(frames, float("nan")))
        median = frames.nanmedian(0).values
        mad = (frames - median).abs().nanmedian(0).values * _MAD_TO_SIGMA
        median = torch.nan_to_num(median, nan=0.0)
        mad = torch.nan_to_num(mad, nan=1.0)
        frames = torch.nan_to_num(frames, nan=0.0) + torch.where(valid[:, None], 0.0, 1.0) * median
    else:
        median = frames.median(0).values
        mad = (frames - median).abs().median(0).values * _MAD_TO_SIGMA
    small = frames
    if motion_size and max(H, W) > motion_size:
        s = motion_size / max(H, W)
        small = F.interpolate(frames, size=(max(round(H * s), 1), max(round(W * s), 1)), mode="area")
    small_median = small.median(0).values
    changed = (torch.linalg.vector_norm(small - small_median, dim=1) > change_threshold).float().mean((1, 2))  # (S,)
    score = float(changed.median())
    moving = score > moving_threshold or biggest > max_shift * max(H, W)
    return Background(median, mad, moving, score, align, biggest)


def foreground_probability(
    frames: Tensor,
    bg: Background,
    sigma_scale: float = 3.0,
    floor: float = 0.02,
) -> Tensor:
    """Soft probability that each pixel is foreground: a saturating robust z-score of its colour difference.

    ``d^2 = sum_c ((I_c - median_c) / max(mad_c, floor))^2`` and ``p = 1 - exp(-d^2 / (2 sigma_scale^2))``, so
    ``p = 0.5`` at ``d = 1.18 sigma_scale`` robust standard deviations (about 0.04 per channel with the defaults
    on a low-noise pixel), ``p -> 1`` for clear differences, ``p ~ 0.15`` for a background pixel whose three channels
    each deviate by one spread.

    Args:
        frames: ``(T, 3, H, W)`` float RGB in ``[0, 1]``, the size of ``bg``.
        bg: from :func:`background_model`.
        sigma_scale: how many robust standard deviations make a soft "changed".
        floor: smallest per-channel spread (``[0, 1]`` units; ~5 grey levels), for pixels that never changed in
            the samples (MAD 0, e.g. a saturated sky).

    Returns:
        ``(T, H, W)`` in ``[0, 1]``; all ones when ``bg.camera_moving``.
    """
    _check_frames(frames)
    if tuple(frames.shape[1:]) != tuple(bg.median.shape):
        raise ValueError(f"frames are {tuple(frames.shape[1:])} but the background is {tuple(bg.median.shape)}")
    if sigma_scale <= 0 or floor <= 0:
        raise ValueError(f"sigma_scale and floor must be > 0, got {sigma_scale}, {floor}")
    T, _, H, W = frames.shape
    if bg.camera_moving:
        return torch.ones(T, H, W, dtype=frames.dtype, device=frames.device)
    med = bg.median.to(device=frames.device, dtype=frames.dtype)
    sig = bg.mad.to(device=frames.device, dtype=frames.dtype).clamp_min(floor)
    if bg.aligned:  # move the background to each frame's camera position; unknown borders count as foreground
        s = frame_shifts(frames, med)
        both, valid = shift_images(torch.cat([med, sig], 0)[None].expand(T, -1, -1, -1), s)
        med, sig = both[:, :3], both[:, 3:].clamp_min(floor)
        d2 = (((frames - med) / sig) ** 2).sum(1)
        return torch.where(valid, -torch.expm1(-d2 / (2.0 * sigma_scale**2)), torch.ones_like(d2))
    out = frames.new_empty(T, H, W)
    step = frames_per_block(T, H, W, frames.device)
    for t0 in range(0, T, step):  # a few frames at a time: the per-pixel temporaries stay in the cache
        d2 = (((frames[t0 : t0 + step] - med) / sig) ** 2).sum(1)
        torch.expm1(-d2 / (2.0 * sigma_scale**2), out=out[t0 : t0 + step]).neg_()
    return out


def foreground_weight(frames: Tensor, bg: Background | None) -> Tensor | None:
    """The weight the stages multiply edges and part maps by: :func:`foreground_probability` ``(T, H, W)`` where
    the clip has a background model of a still camera, ``None`` (no weighting) without one or when the camera
    moves."""
    if bg is None or bg.camera_moving:
        return None
    return foreground_probability(frames, bg)


def _orb_features(orb, img_u8: Tensor):
    import cv2
    import numpy as np

    grey = cv2.cvtColor(np.ascontiguousarray(img_u8.permute(1, 2, 0).cpu().numpy()), cv2.COLOR_RGB2GRAY)
    kp, desc = orb.detectAndCompute(grey, None)
    return np.float32([k.pt for k in kp]).reshape(-1, 2), desc


def neighbour_homographies(
    frames_u8: Tensor,
    neighbours_u8: Tensor,
    num_features: int = 1500,
    min_inliers: int = ForegroundConfig.local_min_inliers,
    reproj_threshold: float = 3.0,
    keys: list[list[int]] | None = None,
    cache: dict | None = None,
) -> tuple[Tensor, Tensor]:
    """Homographies that map each neighbour frame onto its frame (ORB features, RANSAC; OpenCV).

    A panning or hand-held camera that mostly rotates moves the background by a homography; the moving person
    gives outlier matches that RANSAC rejects.

    Args:
        frames_u8: ``(T, 3, H, W)`` uint8 RGB.
        neighbours_u8: ``(T, N, 3, H, W)`` uint8 RGB, ``N`` neighbours of each frame.
        num_features: ORB keypoints per image.
        min_inliers: a neighbour whose homography has fewer RANSAC inliers is not used.
        reproj_threshold: RANSAC inlier distance in pixels.
        keys, cache: optional feature cache: ``keys[t] = [frame t's id, neighbour ids...]`` (e.g. video frame
            indices) and a dict that keeps each id's keypoints across calls (the caller prunes it).

    Returns:
        ``(H (T, N, 3, 3) float32, ok (T, N) bool)``: ``H[t, n]`` maps pixel coordinates of neighbour ``n`` to
        those of frame ``t`` (identity where ``ok`` is False).

    References:
        E. Rublee, V. Rabaud, K. Konolige, G. Bradski. ORB: an efficient alternative to SIFT or SURF. ICCV 2011.
        M. A. Fischler, R. C. Bolles. Random sample consensus. CACM 24(6), 1981.
    """
    import cv2
    import numpy as np

    if (
        frames_u8.dtype != torch.uint8
        or neighbours_u8.dtype != torch.uint8
        or neighbours_u8.dim() != 5
        or neighbours_u8.shape[0] != frames_u8.shape[0]
    ):
        raise ValueError("neighbour_homographies: frames (T, 3, H, W) and neighbours (T, N, 3, H, W) must be uint8")
    T, N = neighbours_u8.shape[:2]
    orb = cv2.ORB_create(int(num_features))
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
    cache = {} if cache is None else cache

    def feats(img, key):
        if key is None:
            return _orb_features(orb, img)
        if key not in cache:
            cache[key] = _orb_features(orb, img)
        return cache[key]

    out = torch.eye(3).repeat(T, N, 1, 1)
    ok = torch.zeros(T, N, dtype=torch.bool)
    for t in range(T):  # one keypoint set per image: OpenCV's detector, not a per-pixel loop
        pa, da = feats(frames_u8[t], keys[t][0] if keys else None)
        if da is None or len(pa) < min_inliers:
            continue
        for n in range(N):
            pb, db = feats(neighbours_u8[t, n], keys[t][1 + n] if keys else None)
            if db is None or len(pb) < min_inliers:
                continue
            m = matcher.match(db, da)
            if len(m) < min_inliers:
                continue
            src = pb[[x.queryIdx for x in m]]
            dst = pa[[x.trainIdx for x in m]]
            h, inl = cv2.findHomography(src, dst, cv2.RANSAC, float(reproj_threshold))
            if h is None or inl is None or int(inl.sum()) < min_inliers or not np.isfinite(h).all():
                continue
            out[t, n] = torch.from_numpy(h.astype(np.float32))
            ok[t, n] = True
    return out, ok


def local_foreground(
    frames: Tensor,
    neighbours: Tensor,
    homographies: Tensor,
    ok: Tensor,
    radius: int = ForegroundConfig.local_radius,
    sigma: float = ForegroundConfig.local_sigma,
    block: int = 4,
) -> Tensor:
    """Foreground probability of each frame against a background made from its own neighbours, registered onto it.

    Beyond the thesis, for a camera that moves (where :func:`background_model` switches itself off): every
    neighbour frame is warped onto the frame by its homography (kornia, batched), the per-pixel median of the
    warped neighbours is the background, and a pixel's distance ``d`` to it is the smallest RGB (L2) distance to
    the background within ``radius`` pixels, so that a residual misregistration of up to ``radius`` pixels
    (parallax, rolling shutter) does not read as foreground while a colour the background lacks nearby still
    does. ``p = 1 - exp(-d^2 / (2 sigma^2))``; pixels no neighbour covers get 1
    (unknown counts as foreground, as in :func:`foreground_probability`). The neighbours must lie far enough in
    time that the person has moved off their own pixels (a median of 6 neighbours tolerates the person in 2).

    Args:
        frames: ``(T, 3, H, W)`` float RGB in ``[0, 1]``.
        neighbours: ``(T, N, 3, H, W)`` float RGB in ``[0, 1]``, or uint8 (converted a block at a time, so a
            caller need not hold all of them as floats).
        homographies, ok: from :func:`neighbour_homographies` (``(T, N, 3, 3)``, ``(T, N)``).
        radius: misregistration tolerance in pixels (``>= 0``).
        sigma: colour distance (``[0, 1]`` units, L2 over channels) that reads as a soft "changed".
        block: frames warped at a time (memory; the result does not depend on it).

    Returns:
        ``(T, H, W)`` in ``[0, 1]``.
    """
    from kornia.geometry.transform import warp_perspective

    _check_frames(frames)
    T, _, H, W = frames.shape
    if neighbours.dim() != 5 or tuple(neighbours.shape[:1]) + tuple(neighbours.shape[2:]) != (T, 3, H, W):
        raise ValueError(
            f"local_foreground: neighbours must be (T, N, 3, H, W) with T, H, W of frames "
            f"{(T, H, W)}, got {tuple(neighbours.shape)}"
        )
    N = neighbours.shape[1]
    if tuple(homographies.shape) != (T, N, 3, 3) or tuple(ok.shape) != (T, N):
        raise ValueError(
            f"local_foreground: homographies must be {(T, N, 3, 3)} and ok {(T, N)}, got "
            f"{tuple(homographies.shape)} and {tuple(ok.shape)}"
        )
    if radius < 0 or sigma <= 0 or block < 1:
        raise ValueError(
            f"local_foreground: radius must be >= 0, sigma > 0 and block >= 1, got {radius}, {sigma}, {block}"
        )
    if T > block:  # bounds the (t, N, 4, H, W) warped stack (computed: 194 MB for 16 frames x 6 neighbours at 474x267)
        return torch.cat(
            [
                local_foreground(
                    frames[t : t + block],
                    neighbours[t : t + block],
                    homographies[t : t + block],
                    ok[t : t + block],
                    radius,
                    sigma,
                    block,
                )
                for t in range(0, T, block)
            ]
        )
    dev, dt = frames.device, frames.dtype
    nb = neighbours.reshape(T * N, 3, H, W).to(device=dev, dtype=dt)
    if neighbours.dtype == torch.uint8:
        nb = nb.div_(255.0)
    src = torch.cat([nb, torch.ones(T * N, 1, H, W, device=dev, dtype=dt)], 1)
    warped = warp_perspective(
        src, homographies.reshape(T * N, 3, 3).to(device=dev, dtype=dt), (H, W), align_corners=True
    ).reshape(T, N, 4, H, W)
    cover = (warped[:, :, 3] > 0.999) & ok.to(dev)[:, :, None, None]  # (T, N, H, W)
    vals = torch.where(cover[:, :, None], warped[:, :, :3], torch.full_like(warped[:, :, :3], float("nan")))
    med = vals.nanmedian(1).values  # (T, 3, H, W), NaN where no neighbour covers the pixel
    known = cover.any(1)  # (T, H, W)
    med = torch.where(known[:, None], med, frames)
    r = int(radius)
    pad = F.pad(med, (r, r, r, r), mode="replicate")
    d2 = None
    for dy in range(2 * r + 1):  # the (2r+1)^2 displacements (filter taps), not pixels
        for dx in range(2 * r + 1):
            e = (frames - pad[..., dy : dy + H, dx : dx + W]).square().sum(1)
            d2 = e if d2 is None else torch.minimum(d2, e)
    p = -torch.expm1(-d2 / (2.0 * float(sigma) ** 2))
    return torch.where(known, p, torch.ones_like(p))
