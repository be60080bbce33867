"""Typed data of the pipeline: frozen dataclasses of tensors with documented shapes.

Conventions (used everywhere in torchpose):

* Pixel coordinates, origin at the top-left pixel centre, ``x`` to the right, ``y`` down.
* A part is a rectangle with a long axis. ``angle`` is in **radians** (degrees only in poses.json) and gives
  the direction from the axis end at the parent joint (``ends[..., 0, :]``, "proximal") to the other end
  (``ends[..., 1, :]``, "distal"): ``(cos angle, sin angle)`` in image coordinates. With ``y`` pointing down,
  a torso standing upright (neck above pelvis) has ``angle = +pi/2``; positive angles turn clockwise on screen.
* Every container carries an arbitrary batch shape ``(...)``, is device- and dtype-agnostic and moves with
  :meth:`to`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor


def _map_tensors(obj: Any, fn) -> Any:
    """Apply ``fn`` to every tensor field of a dataclass, recursing into nested tensor dataclasses."""
    changes = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, Tensor):
            changes[f.name] = fn(v)
        elif isinstance(v, TensorData):
            changes[f.name] = _map_tensors(v, fn)
    return dataclasses.replace(obj, **changes)


class TensorData:
    """Shared helpers of the tensor dataclasses: ``.to`` and indexing over the batch shape."""

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None):
        """Move every tensor to ``device``; cast floating-point tensors to ``dtype`` (bool/int keep theirs)."""

        def move(t: Tensor) -> Tensor:
            return t.to(device=device, dtype=dtype if (dtype is not None and t.is_floating_point()) else None)

        return _map_tensors(self, move)

    def __getitem__(self, idx):
        changes = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, (Tensor, TensorData)):
                changes[f.name] = v[idx]
        return dataclasses.replace(self, **changes)


def _leading_index(idx: tuple, batch_dims: int) -> bool:
    """Whether ``idx`` (ints, slices and tensors only) indexes nothing but the leading ``batch_dims`` dims, with
    its advanced entries (tensors, and the ints among them) adjacent: then ``x[idx]`` of a ``(..., 2)`` tensor
    is ``x.movedim(-1, 0)[(slice(None),) + idx].movedim(0, -1)``, the coordinate axis still last."""
    used, adv, tensors = 0, [], False
    for i, v in enumerate(idx):
        if isinstance(v, Tensor):
            tensors = True
            used += v.dim() if v.dtype == torch.bool else 1
            adv.append(i)
        elif isinstance(v, slice):
            used += 1
        elif isinstance(v, int) and not isinstance(v, bool):
            used += 1
            adv.append(i)
        else:  # Ellipsis, None, lists, numpy values: the general path
            return False
    if used > batch_dims:
        return False
    return not tensors or adv == list(range(adv[0], adv[-1] + 1))


@dataclass(frozen=True)
class Rects(TensorData):
    """Oriented rectangles with batch shape ``(...)``.

    Attributes:
        center: ``(..., 2)`` centre ``(x, y)`` in pixels.
        angle: ``(...)`` direction of the long axis, proximal to distal end, radians.
        length: ``(...)`` length of the long axis in pixels.
        width: ``(...)`` extent across the long axis in pixels.

    Example:
        >>> r = Rects.from_ends(torch.tensor([[10.0, 0.0], [10.0, 40.0]]), torch.tensor(20.0))
        >>> r.center.tolist(), round(math.degrees(r.angle.item())), r.length.item()
        ([10.0, 20.0], 90, 40.0)
    """

    center: Tensor
    angle: Tensor
    length: Tensor
    width: Tensor

    def __post_init__(self):
        if self.center.shape[-1:] != (2,):
            raise ValueError(f"Rects.center must have shape (..., 2), got {tuple(self.center.shape)}")
        batch = self.center.shape[:-1]
        for name in ("angle", "length", "width"):
            t = getattr(self, name)
            if t.shape != batch:
                object.__setattr__(self, name, t.expand(batch).to(self.center.dtype))

    @property
    def shape(self) -> torch.Size:
        return self.center.shape[:-1]

    def __getitem__(self, idx) -> "Rects":
        """Index the batch dimensions (``r[..., p]`` works: the coordinate axis of ``center`` is kept)."""
        idx_t = idx if isinstance(idx, tuple) else (idx,)
        if _leading_index(idx_t, self.center.dim() - 1):  # center[idx] keeps the axis last: no moves
            return Rects(self.center[idx_t], self.angle[idx_t], self.length[idx_t], self.width[idx_t])
        center = self.center.movedim(-1, 0)[(slice(None),) + idx_t].movedim(0, -1)
        return Rects(center, self.angle[idx], self.length[idx], self.width[idx])

    @property
    def direction(self) -> Tensor:
        """``(..., 2)`` unit vector along the long axis, proximal to distal."""
        return torch.stack([torch.cos(self.angle), torch.sin(self.angle)], dim=-1)

    def ends(self) -> Tensor:
        """``(..., 2, 2)`` the two ends of the long axis: ``[..., 0, :]`` proximal, ``[..., 1, :]`` distal."""
        half = 0.5 * self.length[..., None] * self.direction
        return torch.stack([self.center - half, self.center + half], dim=-2)

    @classmethod
    def from_ends(cls, ends: Tensor, width: Tensor | float) -> "Rects":
        """Build from ``ends`` ``(..., 2, 2)`` (proximal first) and ``width`` ``(...)`` or a scalar."""
        if ends.shape[-2:] != (2, 2):
            raise ValueError(f"ends must have shape (..., 2, 2), got {tuple(ends.shape)}")
        p0, p1 = ends[..., 0, :], ends[..., 1, :]
        d = p1 - p0
        width = torch.as_tensor(width, dtype=ends.dtype, device=ends.device)
        return cls(
            center=0.5 * (p0 + p1),
            angle=torch.atan2(d[..., 1], d[..., 0]),
            length=torch.linalg.vector_norm(d, dim=-1),
            width=width.expand(ends.shape[:-2]),
        )

    def corners(self) -> Tensor:
        """``(..., 4, 2)`` corners in drawing order (proximal-left, distal-left, distal-right, proximal-right)."""
        u = self.direction
        n = torch.stack([-u[..., 1], u[..., 0]], dim=-1)
        hl = 0.5 * self.length[..., None, None]
        hw = 0.5 * self.width[..., None, None]
        sl = torch.tensor([-1.0, 1.0, 1.0, -1.0], dtype=u.dtype, device=u.device)[:, None]
        sw = torch.tensor([-1.0, -1.0, 1.0, 1.0], dtype=u.dtype, device=u.device)[:, None]
        return self.center[..., None, :] + sl * hl * u[..., None, :] + sw * hw * n[..., None, :]

    def contains(self, points: Tensor) -> Tensor:
        """Whether ``points`` ``(..., M, 2)`` lie inside the rectangles ``(...)``: bool ``(..., M)``."""
        rel = points - self.center[..., None, :]
        u = self.direction[..., None, :]
        along = (rel * u).sum(-1)
        across = rel[..., 0] * -u[..., 1] + rel[..., 1] * u[..., 0]
        return (along.abs() <= 0.5 * self.length[..., None]) & (across.abs() <= 0.5 * self.width[..., None])

    def scale(self, s: float | Tensor) -> "Rects":
        """The same rectangles in an image resized by factor ``s`` (coordinates of pixel centres)."""
        s = torch.as_tensor(s, dtype=self.center.dtype, device=self.center.device)
        return Rects(
            center=(self.center + 0.5) * s - 0.5, angle=self.angle, length=self.length * s, width=self.width * s
        )

    @staticmethod
    def _join(op, items: list["Rects"], dim: int) -> "Rects":
        d = dim if dim >= 0 else dim - 1  # the batch dim of center, before its coordinate axis
        return Rects(
            center=op([r.center for r in items], dim=d),
            **{k: op([getattr(r, k) for r in items], dim=dim) for k in ("angle", "length", "width")},
        )

    @staticmethod
    def cat(items: list["Rects"], dim: int = 0) -> "Rects":
        """Concatenate along batch dimension ``dim``."""
        return Rects._join(torch.cat, items, dim)

    @staticmethod
    def stack(items: list["Rects"], dim: int = 0) -> "Rects":
        """Stack along a new batch dimension ``dim``."""
        return Rects._join(torch.stack, items, dim)


@dataclass(frozen=True)
class Candidates(TensorData):
    """Candidate placements of ONE part over a chunk of frames.

    Attributes:
        rects: :class:`Rects` of shape ``(T, K)``.
        logscore: ``(T, K)`` log-potential of each candidate (higher is better); ``-inf`` where not valid.
        valid: ``(T, K)`` bool, False for padding (frames with fewer than ``K`` candidates).
    """

    rects: Rects
    logscore: Tensor
    valid: Tensor

    @property
    def shape(self) -> torch.Size:
        return self.logscore.shape


@dataclass(frozen=True)
class Track(TensorData):
    """Poses of ``P`` parts over ``T`` frames (the order of :data:`torchpose.core.body.PARTS`).

    Attributes:
        rects: :class:`Rects` of shape ``(T, P)``.
        score: ``(T, P)`` confidence of each part (method-specific; larger is better).
        present: ``(T, P)`` bool, False where the part was not found (written as ``null``).
        index: ``(T,)`` int64 frame index in the input video.
    """

    rects: Rects
    score: Tensor
    present: Tensor
    index: Tensor

    def __post_init__(self):
        T, P = self.present.shape
        if self.rects.shape != (T, P) or self.score.shape != (T, P) or self.index.shape != (T,):
            raise ValueError(
                f"Track fields disagree: rects {tuple(self.rects.shape)}, score {tuple(self.score.shape)}, "
                f"present {tuple(self.present.shape)}, index {tuple(self.index.shape)}"
            )

    def __getitem__(self, idx):
        """Index over frames (``track[a:b]``); returns a Track (or a Pose for an integer index)."""
        if isinstance(idx, int):
            return Pose(self.rects[idx], self.score[idx], self.present[idx], int(self.index[idx]))
        return TensorData.__getitem__(self, idx)

    def __len__(self) -> int:
        return int(self.present.shape[0])

    @property
    def num_parts(self) -> int:
        return int(self.present.shape[1])

    @staticmethod
    def empty(num_frames: int, num_parts: int = 10, dtype=torch.float32, device=None) -> "Track":
        """A track of ``num_frames`` frames with every part missing."""
        z = torch.zeros(num_frames, num_parts, dtype=dtype, device=device)
        return Track(
            Rects(torch.zeros(num_frames, num_parts, 2, dtype=dtype, device=device), z, z, z),
            z.clone(),
            torch.zeros(num_frames, num_parts, dtype=torch.bool, device=device),
            torch.arange(num_frames, device=device),
        )

    @staticmethod
    def cat(tracks: list["Track"]) -> "Track":
        return Track(
            Rects.cat([t.rects for t in tracks], 0),
            torch.cat([t.score for t in tracks]),
            torch.cat([t.present for t in tracks]),
            torch.cat([t.index for t in tracks]),
        )

    @staticmethod
    def from_poses(poses: list["Pose"]) -> "Track":
        return Track(
            Rects.stack([p.rects for p in poses], 0),
            torch.stack([p.score for p in poses]),
            torch.stack([p.present for p in poses]),
            torch.tensor([p.index for p in poses], dtype=torch.int64),
        )

    def scale(self, s: float) -> "Track":
        """The track in an image resized by factor ``s``."""
        return dataclasses.replace(self, rects=self.rects.scale(s))


@dataclass(frozen=True)
class Pose(TensorData):
    """One frame of a :class:`Track`: ``rects`` ``(P,)``, ``score`` ``(P,)``, ``present`` ``(P,)``, ``index``."""

    rects: Rects
    score: Tensor
    present: Tensor
    index: int = 0


def deg(angle: Tensor) -> Tensor:
    """Radians to degrees."""
    return angle * (180.0 / math.pi)


def rad(angle: Tensor) -> Tensor:
    """Degrees to radians."""
    return angle * (math.pi / 180.0)
