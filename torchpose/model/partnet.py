"""Learned part maps: a small fully-convolutional network from an RGB frame at the processing scale to one
probability map per part type, the learned counterpart of :func:`torchpose.model.appearance.part_probability_maps`.

**The network** (:class:`PartNet`). Frames are normalised per image (each colour channel to zero mean and unit
variance over the frame, so a clip's lighting and white balance matter less), then a stem of two 3x3
convolutions (stride 2 each) brings them to 1/4 of the processing scale, a stack of residual 3x3 blocks with
dilations 1, 2, 4, 8, 1 there sees about 130 processing pixels (a whole person at ``processing.person_height``
120); their output is upsampled to 1/2 scale and joined with the first stem convolution's (the detail of thin
limbs), one 3x3 convolution and a 1x1 give 6 logits, upsampled bilinearly to the input size. Every 3x3
convolution is followed by a group normalisation and a ReLU.

**Targets** (:func:`part_targets`). A part type's map is 1 inside the rectangles of that type of the reference
pose (its sticks, widths from the body) and 0 elsewhere; the rectangles of a part the reference does not see are
left out of that type's loss (weight 0 there), so an occluded arm is not taught as background.

**Fusion** (:func:`fuse_maps`): ``detect.part_maps=fused`` combines the learned maps with the video's own colour
maps as a product of experts, ``logit p = w logit p_learned + (1 - w) logit p_colour``.

**Weights files** (:func:`save_partnet`, :func:`load_partnet`): ``torch.save`` of a dict with ``format``
(``"torchpose.partnet"``), ``version``, ``config`` (the constructor's arguments), ``state`` (the state dict) and
``meta`` (how it was trained: data, steps, seconds). :func:`load_partnet` reads only tensors and plain data
(``weights_only=True``) and turns a missing or corrupt file into one :class:`~torchpose.core.errors.InputError`.

Shapes: ``B`` frames, ``H x W`` pixels at the processing scale, 6 part types in
:data:`torchpose.core.body.PART_TYPES` order.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from torchpose.core.body import PART_TYPES, PARTS, Body, part_type
from torchpose.core.config import LearnedMapsConfig
from torchpose.core.errors import InputError
from torchpose.core.types import Rects
from torchpose.ops.raster import rect_masks

#: The weights file shipped in the package (trained only on redistributable data, see docs/learned.md).
SHIPPED = Path(__file__).resolve().parents[1] / "weights" / "partnet.pt"
FORMAT = "torchpose.partnet"
VERSION = 1
_EPS = 1e-6


def _block(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
        nn.GroupNorm(4, cout),
        nn.ReLU(inplace=True),
    )


class _Residual(nn.Module):
    def __init__(self, c: int, dilation: int):
        super().__init__()
        self.body = _block(c, c, dilation=dilation)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.body(x)


class PartNet(nn.Module):
    """RGB frames -> part-type logits.

    Args:
        width: channels at 1/4 scale (the stem has ``width // 2``).
        dilations: one residual block per entry.

    ``forward(frames)``: ``frames`` ``(B, 3, H, W)`` float in [0, 1] (any float dtype, any device) -> logits
    ``(B, 6, H, W)`` (``sigmoid`` gives the probabilities: :meth:`probabilities`). Differentiable in the
    frames and the weights.

    Example:
        >>> net = PartNet()
        >>> net(torch.rand(2, 3, 64, 80)).shape
        torch.Size([2, 6, 64, 80])
    """

    def __init__(self, width: int = 32, dilations: tuple[int, ...] = (1, 2, 4, 8, 1)):
        super().__init__()
        self.config = {"width": int(width), "dilations": [int(d) for d in dilations]}
        half = max(4, int(width) // 2)
        self.stem1 = _block(3, half, stride=2)  # 1/2 scale
        self.stem2 = _block(half, int(width), stride=2)  # 1/4 scale
        self.blocks = nn.Sequential(*[_Residual(int(width), int(d)) for d in dilations])
        self.fuse = _block(int(width) + half, half)  # back at 1/2 scale, with the stem's detail
        self.head = nn.Conv2d(half, len(PART_TYPES), 1)
        # a prior of "not this part" (parts cover a few per cent of a frame)
        nn.init.constant_(self.head.bias, -3.0)

    def forward(self, frames: Tensor) -> Tensor:
        if frames.dim() != 4 or frames.shape[1] != 3:
            raise ValueError(f"PartNet: frames must be (B, 3, H, W), got {tuple(frames.shape)}")
        H, W = frames.shape[-2:]
        mean = frames.mean(dim=(2, 3), keepdim=True)
        std = frames.std(dim=(2, 3), keepdim=True).clamp_min(0.02)
        s1 = self.stem1((frames - mean) / std)
        x = self.blocks(self.stem2(s1))
        x = F.interpolate(x, size=s1.shape[-2:], mode="bilinear", align_corners=False)
        x = self.fuse(torch.cat([x, s1], 1))
        return F.interpolate(self.head(x), size=(H, W), mode="bilinear", align_corners=False)

    def probabilities(self, frames: Tensor) -> Tensor:
        """``(B, 6, H, W)`` part-type probabilities of ``frames`` ``(B, 3, H, W)`` in [0, 1]."""
        return torch.sigmoid(self(frames))

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def part_probabilities(net: PartNet, frames: Tensor, chunk: int = LearnedMapsConfig.chunk) -> Tensor:
    """``(T, 6, H, W)`` probabilities of ``frames`` ``(T, 3, H, W)`` in [0, 1], ``chunk`` frames at a time, in the
    frames' dtype (the network runs in its own dtype and on its own device, without autograd)."""
    p = next(net.parameters())
    out = []
    with torch.no_grad():
        for t0 in range(0, frames.shape[0], chunk):
            x = frames[t0 : t0 + chunk].to(device=p.device, dtype=p.dtype)
            out.append(net.probabilities(x).to(device=frames.device, dtype=frames.dtype))
    return torch.cat(out) if out else frames.new_zeros((0, len(PART_TYPES), *frames.shape[-2:]))


def fuse_maps(colour: Tensor, learned: Tensor, weight: float) -> Tensor:
    """The product of experts of two probability maps of the same shape: ``sigmoid(w logit(learned) + (1 - w)
    logit(colour))``, ``w = weight`` in [0, 1] (1 = the learned maps, 0 = the colour maps). Differentiable."""
    w = float(weight)
    lc = torch.logit(colour.clamp(_EPS, 1 - _EPS))
    ll = torch.logit(learned.clamp(_EPS, 1 - _EPS))
    return torch.sigmoid(w * ll + (1.0 - w) * lc)


def part_targets(
    ends: Tensor, visible: Tensor, body: Body, height: int, width: int, scale: Tensor | float = 1.0
) -> tuple[Tensor, Tensor]:
    """Per-pixel targets of reference poses.

    Args:
        ends: ``(B, 10, 2, 2)`` reference sticks (PARTS order, processing pixels of the ``H x W`` image).
        visible: ``(B, 10)`` bool, which sticks the reference sees.
        body: the part widths (at the scale of the sticks times ``scale``).
        height, width: ``H``, ``W``.
        scale: ``(B,)`` or a number: each frame's part widths are ``body.width * scale``.

    Returns:
        ``(target, weight)`` float ``(B, 6, H, W)``: ``target`` 1 inside a visible part of the type, ``weight``
        0 inside a part of the type the reference does not see (and not inside a visible one), 1 elsewhere.
    """
    B = ends.shape[0]
    d = ends[..., 1, :] - ends[..., 0, :]
    length = torch.linalg.vector_norm(d, dim=-1).clamp_min(1.0)
    sc = torch.as_tensor(scale, dtype=ends.dtype, device=ends.device).reshape(-1, 1).expand(B, 1)
    w = body.width.to(ends)[None] * sc
    rects = Rects(ends.mean(-2), torch.atan2(d[..., 1], d[..., 0]), length, w.expand(B, -1).contiguous())
    masks = rect_masks(rects, height, width)  # (B, 10, H, W)
    finite = torch.isfinite(ends).flatten(2).all(-1)
    vis = visible & finite
    hidden = ~visible & finite
    target = ends.new_zeros((B, len(PART_TYPES), height, width))
    unknown = torch.zeros((B, len(PART_TYPES), height, width), dtype=torch.bool, device=ends.device)
    for i, name in enumerate(PARTS):
        t = PART_TYPES.index(part_type(name))
        m = masks[:, i]
        target[:, t] = torch.maximum(target[:, t], (m & vis[:, i, None, None]).to(ends))
        unknown[:, t] |= m & hidden[:, i, None, None]
    weight = torch.where(unknown & (target < 0.5), torch.zeros_like(target), torch.ones_like(target))
    return target, weight


def save_partnet(net: PartNet, path: str | Path, meta: dict[str, Any] | None = None) -> Path:
    """Write ``net`` (float32, on the CPU) with ``meta`` to ``path`` atomically; returns the path."""
    from torchpose.io.atomic import atomic_path

    state = {k: v.detach().to("cpu", torch.float32) for k, v in net.state_dict().items()}
    obj = {"format": FORMAT, "version": VERSION, "config": net.config, "state": state, "meta": dict(meta or {})}
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)
    return path


def load_partnet(path: str | Path | None = None, device: torch.device | str = "cpu") -> tuple[PartNet, dict]:
    """``(net, meta)`` of a weights file (``None``: the shipped one, :data:`SHIPPED`), in eval mode on ``device``.
    A missing, unreadable or foreign file is one :class:`~torchpose.core.errors.InputError`."""
    p = SHIPPED if path is None or str(path).strip() in ("", "none", "null", "shipped") else Path(str(path))
    if not p.is_file():
        raise InputError(f"part-map weights not found: {p}")
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is the user's input error
        raise InputError(
            f"part-map weights {p} cannot be read ({type(e).__name__}): not a torchpose weights file"
        ) from None
    if not isinstance(obj, dict) or obj.get("format") != FORMAT or not isinstance(obj.get("state"), dict):
        raise InputError(f"part-map weights {p} are not a torchpose part-map file (format {FORMAT!r})")
    cfg = obj.get("config") or {}
    try:
        net = PartNet(**cfg)
        net.load_state_dict(obj["state"])
    except Exception as e:  # noqa: BLE001
        msg = f"part-map weights {p} do not fit the network ({type(e).__name__}: {e})".splitlines()[0]
        raise InputError(msg) from None
    bad = [k for k, v in net.state_dict().items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise InputError(f"part-map weights {p} hold non-finite values (in {bad[0]})")
    return net.to(device).eval(), dict(obj.get("meta") or {})


_CACHE: dict = {}


def cached_partnet(path: str | Path | None = None, device: torch.device | str = "cpu") -> PartNet:
    """:func:`load_partnet`, read once per file (path, size and modification time) and device in a process (the
    detectors of several people and scale factors share one network)."""
    p = SHIPPED if path is None or str(path).strip() in ("", "none", "null", "shipped") else Path(str(path))
    try:
        st = p.stat()
        key = (str(p.resolve()), st.st_size, st.st_mtime_ns, str(torch.device(device)))
    except OSError:
        key = None
    if key is None or key not in _CACHE:
        net, _ = load_partnet(p, device)
        if key is None:
            return net
        _CACHE.clear()  # one network at a time (a fold study loads a file per clip)
        _CACHE[key] = net
    return _CACHE[key]


def pixel_loss(logits: Tensor, target: Tensor, weight: Tensor) -> Tensor:
    """Class-balanced binary cross-entropy: per frame and part type, the positives and the negatives weigh half
    each (so a probability of 0.5 is where the two are equally likely, as the colour models' balanced fits);
    a scalar, mean over frames and types that hold a positive."""
    pos = (target * weight).flatten(2).sum(-1)  # (B, 6)
    neg = ((1 - target) * weight).flatten(2).sum(-1)
    w_pos = 0.5 / pos.clamp_min(1.0)
    w_neg = 0.5 / neg.clamp_min(1.0)
    pw = weight * (target * w_pos[..., None, None] + (1 - target) * w_neg[..., None, None])
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    per = (pw * bce).flatten(2).sum(-1)  # (B, 6)
    has = pos > 0
    return per[has].sum() / has.sum().clamp_min(1) if bool(has.any()) else per.sum() * 0.0


__all__ = [
    "PartNet",
    "SHIPPED",
    "cached_partnet",
    "fuse_maps",
    "load_partnet",
    "part_probabilities",
    "part_targets",
    "pixel_loss",
    "save_partnet",
]
