"""The body model: 10 rectangular parts, their sizes, hinge points and the thesis's two trees.

Part sizes follow from one ``person_height`` through proportions (:data:`DEFAULT_PROPORTIONS`, the defaults of
the ``body`` config); any part type's length and width can be overridden in pixels. Parts are always indexed in the
order of :data:`PARTS`, the order of poses.json.

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
    P. F. Felzenszwalb, D. P. Huttenlocher. Pictorial Structures for Object Recognition. IJCV 61(1), 2005.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import torch
from torch import Tensor

from torchpose.core.errors import ConfigError
from torchpose.core.types import Rects

PARTS: tuple[str, ...] = (
    "torso",
    "head",
    "upper_arm_1",
    "lower_arm_1",
    "upper_arm_2",
    "lower_arm_2",
    "upper_leg_1",
    "lower_leg_1",
    "upper_leg_2",
    "lower_leg_2",
)
PART_TYPES: tuple[str, ...] = ("torso", "head", "upper_arm", "lower_arm", "upper_leg", "lower_leg")
#: Side names of ground-truth files (``_left`` = ``_1``, ``_right`` = ``_2``).
TRUTH_PARTS: tuple[str, ...] = tuple(p.replace("_1", "_left").replace("_2", "_right") for p in PARTS)
#: Index of the left/right partner of each part (itself for torso and head).
PARTNER: tuple[int, ...] = (0, 1, 4, 5, 2, 3, 8, 9, 6, 7)
#: The part class used for chamfer thresholds in model building.
PART_CLASS = {
    "torso": "torso",
    "head": "head",
    "upper_arm": "arm",
    "lower_arm": "arm",
    "upper_leg": "leg",
    "lower_leg": "leg",
}
#: Per part, which end is at the parent joint (the joint name of ends[0] and ends[1]).
JOINTS: dict[str, tuple[str, str]] = {
    "torso": ("neck", "pelvis"),
    "head": ("neck", "head_top"),
    "upper_arm": ("shoulder", "elbow"),
    "lower_arm": ("elbow", "wrist"),
    "upper_leg": ("hip", "knee"),
    "lower_leg": ("knee", "ankle"),
}
#: (length as a fraction of person height, width as a fraction of length) per part type. Lengths follow
#: the median 2-D stick lengths of the MediaPipe references of ../shared/data relative to the torso
#: (head 0.6, upper arm 0.55, lower arm 0.48, upper and lower leg 0.73 torso lengths, over 8 clips), with
#: the torso at 0.30 of the height; widths follow the appearance study.
DEFAULT_PROPORTIONS: dict[str, tuple[float, float]] = {
    "torso": (0.30, 0.50),
    "head": (0.18, 0.65),
    "upper_arm": (0.165, 0.32),
    "lower_arm": (0.145, 0.30),
    "upper_leg": (0.22, 0.38),
    "lower_leg": (0.22, 0.32),
}
#: Where each part type's proximal end attaches along its parent's long axis (0 = the parent's proximal end).
DEFAULT_HINGES: dict[str, float] = {
    "head": 0.0,
    "upper_arm": 0.05,
    "lower_arm": 1.0,
    "upper_leg": 1.0,
    "lower_leg": 1.0,
}
#: The thesis's two trees as ``(child, parent)`` edges: ``stylised`` = the lateral walking pose of 4.2 (one arm,
#: both legs, head); ``single`` = the single-arm single-leg structure of 5.2.
DEFAULT_TREES: dict[str, tuple[tuple[str, str], ...]] = {
    "stylised": (
        ("head", "torso"),
        ("upper_arm_1", "torso"),
        ("lower_arm_1", "upper_arm_1"),
        ("upper_leg_1", "torso"),
        ("lower_leg_1", "upper_leg_1"),
        ("upper_leg_2", "torso"),
        ("lower_leg_2", "upper_leg_2"),
    ),
    "single": (
        ("head", "torso"),
        ("upper_arm_1", "torso"),
        ("lower_arm_1", "upper_arm_1"),
        ("upper_leg_1", "torso"),
        ("lower_leg_1", "upper_leg_1"),
    ),
}


def part_type(name: str) -> str:
    """``"upper_arm_1"`` -> ``"upper_arm"``; also accepts ``_left``/``_right`` names."""
    for suffix in ("_1", "_2", "_left", "_right"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return name


@dataclass(frozen=True)
class Tree:
    """A tree over a subset of :data:`PARTS`.

    Attributes:
        nodes: part indices in topological order (root first, every parent before its children).
        parent: ``parent[i]`` = index (into PARTS) of the parent of ``nodes[i]``; -1 for the root.
    """

    nodes: tuple[int, ...]
    parent: tuple[int, ...]

    @property
    def root(self) -> int:
        return self.nodes[0]

    def children(self, part: int) -> tuple[int, ...]:
        return tuple(n for n, p in zip(self.nodes, self.parent) if p == part)

    @staticmethod
    def from_edges(edges) -> "Tree":
        """Build from ``(child, parent)`` name pairs; the root is the one parent that is nobody's child."""
        edges = [(str(c), str(p)) for c, p in edges]
        for c, p in edges:
            for n in (c, p):
                if n not in PARTS:
                    raise ConfigError(f"body tree names unknown part {n!r}; parts are {', '.join(PARTS)}")
        children = {c for c, _ in edges}
        if len(children) != len(edges):
            raise ConfigError("body tree gives a part two parents")
        roots = {p for _, p in edges} - children
        if len(roots) != 1:
            raise ConfigError(f"body tree must have exactly one root, found {sorted(roots)}")
        order, parent = [next(iter(roots))], [-1]
        while len(order) < len(edges) + 1:
            added = False
            for c, p in edges:
                if p in order and c not in order:
                    order.append(c)
                    parent.append(PARTS.index(p))
                    added = True
            if not added:
                raise ConfigError("body tree is not connected")
        return Tree(tuple(PARTS.index(n) for n in order), tuple(parent))


@dataclass(frozen=True)
class Body:
    """Part sizes (pixels at the processing scale), hinge points and trees.

    Attributes:
        person_height: pixels.
        length: ``(10,)`` long-axis length of each part of :data:`PARTS`.
        width: ``(10,)`` width of each part.
        hinge: ``(10,)`` where each part's proximal end sits on its parent's axis (0 proximal .. 1 distal).
        trees: ``{"stylised": Tree, "single": Tree}``.
    """

    person_height: float
    length: Tensor
    width: Tensor
    hinge: Tensor
    trees: Mapping[str, Tree] = field(default_factory=dict)

    @staticmethod
    def from_height(
        person_height: float,
        proportions: Mapping | None = None,
        sizes: Mapping | None = None,
        hinges: Mapping | None = None,
        trees: Mapping | None = None,
    ) -> "Body":
        """Sizes from ``person_height`` and ``proportions`` (``{type: {length, width}}``, see the config),
        with ``sizes`` (``{type: {length?, width?}}`` in pixels) taking precedence."""
        if not person_height or not math.isfinite(float(person_height)) or person_height <= 0:
            raise ConfigError(f"body.person_height must be > 0, got {person_height}")
        props = {t: {"length": l, "width": w} for t, (l, w) in DEFAULT_PROPORTIONS.items()}
        for t, v in (proportions or {}).items():
            if t not in props:
                raise ConfigError(f"body.proportions names unknown part type {t!r}")
            props[t].update(dict(v))
        sizes = dict(sizes or {})
        for t in sizes:
            if t not in props:
                raise ConfigError(f"body.sizes names unknown part type {t!r}; types are {', '.join(PART_TYPES)}")
        hinge_map = dict(DEFAULT_HINGES, **dict(hinges or {}))
        L, W, Hg = [], [], []
        for name in PARTS:
            t = part_type(name)
            length = float(props[t]["length"]) * person_height
            width = float(props[t]["width"]) * length
            over = dict(sizes.get(t) or {})
            length = float(over.get("length", length))
            width = float(over.get("width", width))
            if length <= 0 or width <= 0:
                raise ConfigError(f"body size of {t} must be > 0, got length {length}, width {width}")
            L.append(length)
            W.append(width)
            Hg.append(float(hinge_map.get(t, 0.0)) if t != "torso" else 0.0)
        tree_cfg = trees or DEFAULT_TREES
        return Body(
            person_height=float(person_height),
            length=torch.tensor(L),
            width=torch.tensor(W),
            hinge=torch.tensor(Hg),
            trees={k: Tree.from_edges(v) for k, v in tree_cfg.items()},
        )

    @staticmethod
    def from_config(cfg, person_height: float | None = None) -> "Body":
        """From the ``body`` config (:class:`torchpose.core.config.BodyConfig`); ``person_height`` overrides the
        config's (the automatic scale search)."""
        props = {
            t: {"length": float(getattr(cfg.proportions, t).length), "width": float(getattr(cfg.proportions, t).width)}
            for t in PART_TYPES
        }
        hinges = {t: float(getattr(cfg.hinges, t)) for t in DEFAULT_HINGES}
        return Body.from_height(
            person_height if person_height is not None else float(cfg.person_height),
            props,
            dict(cfg.sizes or {}),
            hinges,
            dict(cfg.trees or {}),
        )

    def size(self, part: str | int) -> tuple[float, float]:
        """(length, width) of one part in pixels."""
        i = PARTS.index(part) if isinstance(part, str) else part
        return float(self.length[i]), float(self.width[i])

    def joint(self, parent: Rects, child: int) -> Tensor:
        """Where ``child`` (a PARTS index) attaches on ``parent`` rects ``(...)``: points ``(..., 2)``."""
        e = parent.ends()
        h = self.hinge[child].to(e)
        return e[..., 0, :] + h * (e[..., 1, :] - e[..., 0, :])


# -- joints of the puppet's sticks (keypoint formats) --------------------------------------------------------

#: Joints derived from sticks by :func:`joints_from_sticks`.
JOINT_NAMES: tuple[str, ...] = (
    "neck",
    "pelvis",
    "head_top",
    "shoulder_1",
    "elbow_1",
    "wrist_1",
    "shoulder_2",
    "elbow_2",
    "wrist_2",
    "hip_1",
    "knee_1",
    "ankle_1",
    "hip_2",
    "knee_2",
    "ankle_2",
)
#: For each joint, the (part, end) stick ends that give it (averaged over those present).
JOINT_SOURCES: dict[str, tuple[tuple[str, int], ...]] = {
    "neck": (("torso", 0), ("head", 0)),
    "pelvis": (("torso", 1),),
    "head_top": (("head", 1),),
    **{f"shoulder_{s}": ((f"upper_arm_{s}", 0),) for s in (1, 2)},
    **{f"elbow_{s}": ((f"upper_arm_{s}", 1), (f"lower_arm_{s}", 0)) for s in (1, 2)},
    **{f"wrist_{s}": ((f"lower_arm_{s}", 1),) for s in (1, 2)},
    **{f"hip_{s}": ((f"upper_leg_{s}", 0),) for s in (1, 2)},
    **{f"knee_{s}": ((f"upper_leg_{s}", 1), (f"lower_leg_{s}", 0)) for s in (1, 2)},
    **{f"ankle_{s}": ((f"lower_leg_{s}", 1),) for s in (1, 2)},
}


def check_sticks(name: str, ends: Tensor, flags: Tensor, flag_name: str) -> None:
    if not isinstance(ends, Tensor) or ends.ndim != 4 or tuple(ends.shape[1:]) != (len(PARTS), 2, 2):
        shape = tuple(ends.shape) if isinstance(ends, Tensor) else type(ends).__name__
        raise ValueError(f"{name} must have shape (T, {len(PARTS)}, 2, 2), got {shape}")
    if not isinstance(flags, Tensor) or tuple(flags.shape) != tuple(ends.shape[:2]):
        shape = tuple(flags.shape) if isinstance(flags, Tensor) else type(flags).__name__
        raise ValueError(f"{flag_name} must have shape {tuple(ends.shape[:2])}, got {shape}")


def joints_from_sticks(ends: Tensor, visible: Tensor) -> tuple[Tensor, Tensor]:
    """Named joints (:data:`JOINT_NAMES`) from sticks, so that PCK can score puppets of rectangles.

    Each joint is the mean of the stick ends that give it (:data:`JOINT_SOURCES`, e.g. the elbow is the
    distal end of the upper arm and the proximal end of the lower arm) among the sticks that are visible;
    it is not visible when none is. Sticks must have their proximal end first (as tracks and the loaders
    of :mod:`torchpose.eval.datasets` give them).

    Args:
        ends: ``(T, 10, 2, 2)`` sticks.
        visible: ``(T, 10)`` bool.

    Returns:
        ``joints`` ``(T, 15, 2)`` (zeros where not visible) and ``joint_visible`` ``(T, 15)`` bool.
    """
    check_sticks("ends", ends, visible, "visible")
    if not ends.is_floating_point():
        ends = ends.float()
    weight = torch.zeros(len(JOINT_NAMES), len(PARTS), 2, dtype=ends.dtype, device=ends.device)
    for j, name in enumerate(JOINT_NAMES):
        for part, end in JOINT_SOURCES[name]:
            weight[j, PARTS.index(part), end] = 1.0
    vis = visible.bool()
    safe = torch.where(vis[..., None, None], ends, torch.zeros((), dtype=ends.dtype, device=ends.device))
    w = weight[None] * vis[:, None, :, None].to(ends.dtype)  # (T, J, P, 2)
    total = w.sum((2, 3))
    joints = torch.einsum("tjpe,tpec->tjc", w, safe) / total.clamp_min(1.0)[..., None]
    return joints, total > 0
