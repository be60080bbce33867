"""The stylised detections of a clip grouped into people (beyond the thesis, which keeps the best one): each
person's appearance is learned from the detections of its group (``build.people``, ``build.pool``).

Stage 1 finds at most one stylised pose per searched frame and person height. Those detections are *sightings*;
:func:`group_people` groups them, greedily, best frame score first:

1. The first person's seed is the detection model building chose (:func:`~torchpose.stage1.frames.choose_frame`);
   each later seed is the best-scoring sighting no group holds.
2. The seed's colour models are fitted; the other free sightings at the seed's height that are *consistent* with
   every member so far (:func:`consistent`: near enough in the image for the frames between them) and that the
   seed's models recognise (:func:`~torchpose.stage1.pool.part_agreement`: a mean own-type probability of at
   least ``build.pool.agree``; only the parts that pass on their own teach their type) join it as members, up to
   ``build.pool.frames``; the members are fitted together, each weighted by its frame score.
3. The group then *claims* every free sighting, at any height, that its members' model recognises and that is
   consistent with its members, and every free sighting in the frame of one it holds and at its place (within
   ``build.people.slack`` person heights; another height's detection of the same person, whose misplaced parts
   the colours may not recognise): another detection of the same person, which must not seed a second one. Two
   detections in one frame at different places are never consistent, so a look-alike (the same clothes) seen
   beside the person seeds a group of its own.

A group's *support* is its members and claims. ``people=auto`` tracks the first group and every other with a
sighting in at least ``build.people.support`` of the searched frames (or of a single sighting whose frame score is
at most ``build.people.alone``);
``people=N`` the first group and the ``N - 1`` best-supported others. The first person's appearance is
``build.pool``'s (the pooled appearance of the chosen detection). With ``build.chamfer.stride > 1`` the sightings
are those of the frames searched again at every pixel.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor

from torchpose.core.body import PARTS, Body
from torchpose.core.config import PeopleConfig
from torchpose.core.types import Pose
from torchpose.model.appearance import AppearanceModel

__all__ = [
    "Group",
    "Person",
    "Sighting",
    "consistent",
    "could_be_tracked",
    "group_people",
    "select_people",
    "to_people",
]

_TORSO = PARTS.index("torso")


@dataclass
class Sighting:
    """One stylised detection: a frame's pose at one person height.

    Attributes:
        index: the input frame index.
        person_height: the height searched, processing pixels.
        pose: :class:`~torchpose.core.types.Pose` ``(10,)`` in processing pixels.
        fraction: its frame score, the misclassified fraction (thesis 4.3.3; lower is better).
        rank: what the sightings are ordered by (lower first; ``build.score_normalised``'s key).
        position: where its frame is among the searched frames.
    """

    index: int
    person_height: float
    pose: Pose
    fraction: float
    rank: float
    position: int = 0

    @property
    def torso(self) -> tuple[float, float]:
        """The torso centre ``(x, y)`` as numbers (read once from the pose)."""
        if "_torso" not in self.__dict__:
            self.__dict__["_torso"] = tuple(float(v) for v in self.pose.rects.center[_TORSO].tolist())
        return self.__dict__["_torso"]

    @property
    def weight(self) -> float:
        """The weight of its pixels in a pooled fit: ``1 -`` the misclassified fraction, at least 0."""
        return max(1.0 - float(self.fraction), 0.0)


@dataclass
class Person:
    """A person found by model building.

    Attributes:
        id: 0 for the person of the chosen detection, then in order of support.
        person_height: processing pixels.
        body: the :class:`~torchpose.core.body.Body` at that height.
        pose: the seed's pose (processing pixels).
        appearance: the colour models learned from the members.
        members: input frame indices of the sightings the appearance is learned from (the seed first).
        poses: the members' poses (processing pixels), with the parts that taught their type present.
        claimed: input frame indices of the other sightings grouped with the person.
        support: the number of sightings in the group (members and claims).
        fraction: the seed's frame score.
    """

    id: int
    person_height: float
    body: Body | None
    pose: Pose
    appearance: AppearanceModel | None
    members: list[int]
    poses: list[Pose]
    claimed: list[int]
    support: int
    fraction: float


def consistent(a: Sighting, b: Sighting, cfg: PeopleConfig) -> bool:
    """Whether one person can be ``a`` and ``b``: their torso centres are at most ``(build.people.slack +
    build.people.max_speed x frames between them)`` person heights apart (the larger of the two heights).

    >>> from torchpose.core.types import Rects
    >>> r = lambda x: Rects(torch.tensor([[x, 50.0]] * 10), torch.zeros(10), torch.ones(10), torch.ones(10))
    >>> s = lambda t, x: Sighting(t, 100.0, Pose(r(x), torch.zeros(10), torch.ones(10, dtype=torch.bool), t), 0.1, 0.1)
    >>> consistent(s(0, 10.0), s(0, 60.0), PeopleConfig()), consistent(s(0, 10.0), s(10, 60.0), PeopleConfig())
    (False, True)
    """
    h = max(float(a.person_height), float(b.person_height))
    reach = (float(cfg.slack) + float(cfg.max_speed) * abs(int(a.index) - int(b.index))) * h
    (ax, ay), (bx, by) = a.torso, b.torso
    return math.hypot(ax - bx, ay - by) <= reach


@dataclass
class Group:
    """A group of sightings (:func:`group_people`): ``members`` ``[(sighting, the parts that teach (10,))]`` (the
    seed first), their ``model`` and the ``claimed`` sightings."""

    members: list[tuple[Sighting, Tensor]]
    model: AppearanceModel
    claimed: list[Sighting] = field(default_factory=list)

    @property
    def support(self) -> int:
        """The number of sightings in the group."""
        return len(self.members) + len(self.claimed)

    @property
    def frames(self) -> int:
        """The number of frames with a sighting in the group."""
        return len({s.index for s, _ in self.members} | {s.index for s in self.claimed})


def _agrees(per_part: Tensor, agree: float) -> bool:
    known = ~torch.isnan(per_part)
    return bool(known.any()) and float(per_part[known].mean()) >= agree


def group_people(
    sightings: Sequence[Sighting],
    first: Sighting,
    fit: Callable[[list[tuple[Sighting, Tensor]]], AppearanceModel],
    agreement: Callable[[Sighting, AppearanceModel], Tensor],
    cfg: PeopleConfig,
    pool_frames: int,
    agree: float,
    max_groups: int | None = None,
    needed: Callable[[Sequence[Sighting]], bool] | None = None,
) -> list[Group]:
    """Group ``sightings`` into people (see the module notes), ``first`` seeding the first group.

    Args:
        sightings: every stylised detection (``first`` among them).
        first: the chosen detection.
        fit: the colour models of members ``[(sighting, present (10,) bool)]`` (one member or several, pooled).
        agreement: ``(10,)`` each part's mean own-type probability of a sighting's pixels under a model, NaN for
            the parts without pixels (:func:`~torchpose.stage1.pool.part_agreement`).
        cfg: ``build.people``.
        pool_frames: at most this many members per group (``build.pool.frames``).
        agree: ``build.pool.agree``.
        max_groups: at most this many groups (``None``: ``build.people.max_groups``).
        needed: whether the free sightings can still form a group that is tracked (:func:`could_be_tracked`);
            grouping stops when not (``None``: go on to ``max_groups``).

    Returns:
        The groups, the first's first: each with its members ``(sighting, the parts that teach (10,))``, its
        model and its claims.
    """
    limit = int(cfg.max_groups if max_groups is None else max_groups)
    free = sorted((s for s in sightings if s is not first), key=lambda s: (s.rank, s.index, s.person_height))
    groups: list[Group] = []
    seed: Sighting | None = first
    while seed is not None and len(groups) < limit:
        free = [s for s in free if s is not seed]
        members = [(seed, seed.pose.present.clone())]
        model = fit(members)
        if int(pool_frames) > 1:
            for s in free:
                if len(members) >= int(pool_frames):
                    break
                if s.person_height != seed.person_height or not all(consistent(s, m, cfg) for m, _ in members):
                    continue
                per_part = agreement(s, model)
                if _agrees(per_part, agree):
                    known = ~torch.isnan(per_part)
                    keep = s.pose.present.to(per_part.device) & known & (per_part >= agree)
                    members.append((s, keep))
            if len(members) > 1:
                model = fit(members)
        taken = {id(m) for m, _ in members}
        free = [s for s in free if id(s) not in taken]
        group = Group(members, model)
        held = [m for m, _ in members]

        def fits(s: Sighting) -> bool:  # consistent with the members, and at the group's place in its own frame
            return all(consistent(s, m, cfg) for m, _ in members) and all(
                consistent(s, h, cfg) for h in held if h.index == s.index
            )

        for s in free:  # rank order: a better sighting of a frame is claimed first
            if fits(s) and _agrees(agreement(s, model), agree):
                group.claimed.append(s)
                held.append(s)
        claimed = {id(s) for s in group.claimed}
        free = [s for s in free if id(s) not in claimed]
        while True:  # the group's own place in a frame: another height's detection there is the same person
            near = []
            for s in free:
                if any(h.index == s.index for h in held) and fits(s):
                    near.append(s)
                    held.append(s)
            if not near:
                break
            group.claimed += near
            ids = {id(s) for s in near}
            free = [s for s in free if id(s) not in ids]
        groups.append(group)
        seed = free[0] if free and (needed is None or needed(free)) else None
    return groups


def could_be_tracked(free: Sequence[Sighting], cfg: PeopleConfig, searched: int) -> bool:
    """Whether a group of the ``free`` sightings could pass ``people=auto``'s test (:func:`select_people`): they
    span at least ``build.people.support`` of the ``searched`` frames, or one is strong on its own. When not, no
    later group is tracked, so grouping may stop without changing who is."""
    frames = len({s.index for s in free})
    return frames >= float(cfg.support) * int(searched) or any(float(s.fraction) <= float(cfg.alone) for s in free)


def select_people(groups: list[Group], count: int | None, cfg: PeopleConfig, searched: int) -> list[Group]:
    """The groups tracked: the first, then the others by support (most first; ties to the earlier group).
    ``count`` people (``people=N``; fewer when fewer groups were formed) or, with ``count=None``
    (``people=auto``), every group with a sighting in at least ``build.people.support`` of the ``searched``
    frames, or of one sighting strong on its own (``build.people.alone``)."""
    if not groups:
        return []
    rest = sorted(range(1, len(groups)), key=lambda i: (-groups[i].support, i))
    if count is None:
        rest = [
            i
            for i in rest
            if groups[i].frames >= float(cfg.support) * int(searched)
            or (groups[i].support == 1 and float(groups[i].members[0][0].fraction) <= float(cfg.alone))
        ]
    else:
        rest = rest[: max(0, int(count) - 1)]
    return [groups[0]] + [groups[i] for i in rest]


def to_people(groups: list[Group], bodies: Callable[[float], Body | None]) -> list[Person]:
    """:class:`Person` records of ``groups`` (ids in order), ``bodies(height)`` their bodies."""
    out = []
    for k, g in enumerate(groups):
        seed = g.members[0][0]
        poses = [Pose(s.pose.rects, s.pose.score, keep, s.index) for s, keep in g.members]
        out.append(
            Person(
                k,
                float(seed.person_height),
                bodies(float(seed.person_height)),
                Pose(seed.pose.rects, seed.pose.score, seed.pose.present, seed.index),
                g.model,
                [s.index for s, _ in g.members],
                poses,
                [s.index for s in g.claimed],
                g.support,
                float(seed.fraction),
            )
        )
    return out
