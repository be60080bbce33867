"""Export a poses.json to the keypoint formats of other tools: COCO keypoint results and DeepLabCut CSV.

The puppet's 10 sticks define 13 of the 17 COCO keypoints (:data:`COCO_KEYPOINTS`); the eyes and ears are
never written (``v = 0``, NaN). Each keypoint comes from the sticks' ends exactly as
:func:`torchpose.core.body.joints_from_sticks` derives joints (sticks' proximal end first, see
:mod:`torchpose.core.types`):

=================  ==================================================================================
keypoint           source
=================  ==================================================================================
nose               the head stick at 0.625 of the way from the neck (``ends[0]``) to its far end: the ear
                   midpoint of the stick convention of ``../shared/data/README.md`` (head = neck -> ear_mid
                   + 0.6 (ear_mid - neck)), the nearest the puppet has to a face point
left/right shoulder  ``upper_arm_1/2`` proximal end
left/right elbow   mean of ``upper_arm_1/2`` distal and ``lower_arm_1/2`` proximal ends (those present)
left/right wrist   ``lower_arm_1/2`` distal end
left/right hip     ``upper_leg_1/2`` proximal end
left/right knee    mean of ``upper_leg_1/2`` distal and ``lower_leg_1/2`` proximal ends (those present)
left/right ankle   ``lower_leg_1/2`` distal end
=================  ==================================================================================

``_1`` limbs are written as *left* and ``_2`` as *right*. For ground-truth files that is their meaning; a
prediction does not know left from right (``_1`` is the first limb found), so its sides are arbitrary and a
side-agnostic comparison should allow a swap.

Confidence: a part's score is used when every present part score of the file (of every person in it) lies in
``[0, 1]`` (the detector's support fractions, the score 1 of truth files); otherwise (model building's
log-probabilities) every present part counts 1. A keypoint's confidence is the mean of its present source
parts'; a frame's COCO ``score`` is the mean over its present parts.

Several people (:attr:`torchpose.io.poses.PosesFile.people`): COCO results carry each person's id as
``track_id`` (0 for a file of one person), one result per person per frame; the DeepLabCut CSV takes the
multi-animal layout, a row ``individuals`` (``person<id>``) between ``scorer`` and ``bodyparts``. A file of one
person keeps the single-animal layout.

Example:
    >>> write_export("out/poses.json", "coco")        # -> out/poses.coco.json   # doctest: +SKIP
    >>> write_export("out/poses.json", "dlc_csv")     # -> out/poses.dlc.csv     # doctest: +SKIP
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import logging
import math
import os
from pathlib import Path

import torch
from torch import Tensor

from torchpose.core.body import JOINT_NAMES, PARTS, joints_from_sticks
from torchpose.core.config import EXPORT_FORMATS, ExportConfig
from torchpose.core.errors import ConfigError
from torchpose.core.types import Track
from torchpose.io.atomic import write_text
from torchpose.io.poses import PosesFile, read_poses

log = logging.getLogger(__name__)

#: The 17 COCO person keypoints, in COCO order.
COCO_KEYPOINTS: tuple[str, ...] = (
    "nose",
    "left_eye",
    "right_eye",
    "left_ear",
    "right_ear",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
)
#: COCO keypoint -> joint of :data:`torchpose.core.body.JOINT_NAMES` (``_1`` = left); the nose is the head point.
COCO_FROM_JOINT: dict[str, str] = {
    f"{side}_{j}": f"{j}_{s}"
    for s, side in ((1, "left"), (2, "right"))
    for j in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")
}
#: The keypoints the puppet defines (written to DeepLabCut CSV): the 17 less the eyes and ears.
PUPPET_KEYPOINTS: tuple[str, ...] = tuple(k for k in COCO_KEYPOINTS if k == "nose" or k in COCO_FROM_JOINT)
#: Where the nose sits along the head stick, from the neck: the ear midpoint (head = 1.6 x neck->ear_mid).
NOSE_FRACTION = 1.0 / 1.6
#: ``format=`` value -> default output suffix (replacing the prediction's ``.json``).
FORMATS: dict[str, str] = dict(zip(EXPORT_FORMATS, (".coco.json", ".dlc.csv")))


#: The DeepLabCut individual name of person ``id`` in a multi-animal CSV.
DLC_INDIVIDUAL = "person{}"


def _unit_scores(poses: PosesFile) -> bool:
    """Whether every present part score of every person of ``poses`` lies in ``[0, 1]``."""
    for _, t in poses.all_people():
        s = t.score.to(torch.float64)[t.present.bool()]
        if not bool(((s >= 0) & (s <= 1)).all()):
            return False
    return True


def person_view(poses: PosesFile, track: Track) -> PosesFile:
    """``poses`` as a file of the one person ``track`` (one of its people)."""
    return dataclasses.replace(poses, track=track, people=())


def part_confidence(poses: PosesFile, track: Track | None = None) -> Tensor:
    """``(T, 10)`` float64 confidence in ``[0, 1]`` of each part of ``track`` (default ``poses.track``, else one
    of its people), 0 where absent; see the module notes (the rule is decided over all the file's people)."""
    t = poses.track if track is None else track
    present = t.present.bool()
    score = t.score.to(torch.float64)
    if _unit_scores(poses):
        conf = score
    else:
        log.info("part scores are not in [0, 1]: every present part gets confidence 1")
        conf = torch.ones_like(score)
    return torch.where(present, conf, torch.zeros_like(conf))


def coco_keypoints(poses: PosesFile, part_conf: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """The 17 COCO keypoints of every frame (input pixels).

    Args:
        poses: the poses.
        part_conf: ``(T, 10)`` part confidences; default :func:`part_confidence`.

    Returns:
        ``xy`` ``(T, 17, 2)`` float64 (zeros where not visible), ``visible`` ``(T, 17)`` bool and
        ``confidence`` ``(T, 17)`` float64 in ``[0, 1]`` (0 where not visible).
    """
    t = poses.track.to(device="cpu", dtype=torch.float64)
    ends = t.rects.ends()  # (T, 10, 2, 2)
    present = t.present.bool()
    T = len(t)
    joints, jvis = joints_from_sticks(ends, present)  # (T, 15, 2), (T, 15)
    conf_p = part_confidence(poses) if part_conf is None else part_conf.to(torch.float64)
    # the mean of the source parts' confidences: the same averaging, applied to a per-part constant
    jconf, _ = joints_from_sticks(conf_p[:, :, None, None].expand(T, len(PARTS), 2, 2), present)
    jconf = jconf[..., 0]
    xy = torch.zeros(T, len(COCO_KEYPOINTS), 2, dtype=torch.float64)
    vis = torch.zeros(T, len(COCO_KEYPOINTS), dtype=torch.bool)
    conf = torch.zeros(T, len(COCO_KEYPOINTS), dtype=torch.float64)
    src = [COCO_KEYPOINTS.index(k) for k in COCO_FROM_JOINT]
    jsrc = [JOINT_NAMES.index(j) for j in COCO_FROM_JOINT.values()]
    xy[:, src], vis[:, src], conf[:, src] = joints[:, jsrc], jvis[:, jsrc], jconf[:, jsrc]
    head = PARTS.index("head")
    nose = ends[:, head, 0] + NOSE_FRACTION * (ends[:, head, 1] - ends[:, head, 0])
    xy[:, 0] = torch.where(present[:, head, None], nose, torch.zeros_like(nose))
    vis[:, 0], conf[:, 0] = present[:, head], conf_p[:, head]
    return xy, vis, torch.where(vis, conf, torch.zeros_like(conf))


def _r(x: float, nd: int = 3) -> float:
    x = round(float(x), nd)
    if not math.isfinite(x):
        raise ValueError(f"non-finite value {x} in a pose")
    return x


def to_coco(
    poses: PosesFile, image_id_offset: int = ExportConfig.image_id_offset, category_id: int = ExportConfig.category_id
) -> list[dict]:
    """COCO keypoint *results* (the list ``COCO.loadRes`` and ``COCOeval`` read), one per person per frame.

    Each entry: ``{"image_id": frame index + image_id_offset, "category_id", "keypoints": [x, y, v] x 17,
    "score", "track_id"}`` with ``v = 2`` for a keypoint the puppet places and ``x = y = v = 0`` otherwise;
    ``score`` is the mean confidence of the person's present parts in the frame; ``track_id`` is the person's id
    (0 for a file of one person). Entries come frame by frame, the people of a frame in the order of
    :meth:`~torchpose.io.poses.PosesFile.all_people`. A person's frames where no keypoint can be placed (no part
    found, or only the torso) are omitted: an all-zero result would only count as a false positive.
    """
    per_person = []
    for k, t in poses.all_people():
        conf_p = part_confidence(poses, t)
        xy, vis, _ = coco_keypoints(person_view(poses, t), conf_p)
        n = t.present.bool().sum(1)
        per_person.append((k, xy, vis, (conf_p.sum(1) / n.clamp_min(1)).tolist()))
    index = poses.track.index.tolist()
    out = []
    for f in range(len(index)):
        for k, xy, vis, score in per_person:
            if not bool(vis[f].any()):
                continue
            kp = []
            for j in range(len(COCO_KEYPOINTS)):
                if bool(vis[f, j]):
                    kp += [_r(xy[f, j, 0]), _r(xy[f, j, 1]), 2]
                else:
                    kp += [0.0, 0.0, 0]
            out.append(
                {
                    "image_id": int(index[f]) + int(image_id_offset),
                    "category_id": int(category_id),
                    "keypoints": kp,
                    "score": _r(score[f], 5),
                    "track_id": int(k),
                }
            )
    return out


def dlc_csv_text(poses: PosesFile, scorer: str = ExportConfig.scorer) -> str:
    """The DeepLabCut CSV text of ``poses`` (see :func:`to_dlc_csv`)."""
    people = poses.all_people()
    many = len(people) > 1
    cols = [COCO_KEYPOINTS.index(k) for k in PUPPET_KEYPOINTS]
    kps = [coco_keypoints(person_view(poses, t), part_confidence(poses, t)) for _, t in people]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    n = 3 * len(cols) * len(people)
    w.writerow(["scorer"] + [scorer] * n)
    if many:
        w.writerow(["individuals"] + [DLC_INDIVIDUAL.format(k) for k, _ in people for _ in range(3 * len(cols))])
    w.writerow(["bodyparts"] + [k for _ in people for k in PUPPET_KEYPOINTS for _ in range(3)])
    w.writerow(["coords"] + ["x", "y", "likelihood"] * (len(cols) * len(people)))
    for f, i in enumerate(poses.track.index.tolist()):
        row: list = [int(i)]
        for xy, vis, conf in kps:
            for k in cols:
                if bool(vis[f, k]):
                    row += [_r(xy[f, k, 0]), _r(xy[f, k, 1]), _r(conf[f, k], 5)]
                else:
                    row += ["NaN", "NaN", 0.0]
        w.writerow(row)
    return buf.getvalue()


def to_dlc_csv(poses: PosesFile, path: str | os.PathLike, scorer: str = ExportConfig.scorer) -> Path:
    """Write ``poses`` as a DeepLabCut CSV, atomically: single-animal for one person, multi-animal for several.

    Layout: three header rows ``scorer`` / ``bodyparts`` / ``coords`` (``x, y, likelihood`` per body part),
    then one row per frame whose first cell is the frame index. With several people (multi-animal), a fourth
    header row ``individuals`` comes second (``scorer`` / ``individuals`` / ``bodyparts`` / ``coords``), naming
    each person ``person<id>`` (:data:`DLC_INDIVIDUAL`), the people in the order of
    :meth:`~torchpose.io.poses.PosesFile.all_people`, each with every body part; it reads back with
    ``header=[0, 1, 2, 3]``. Body parts are :data:`PUPPET_KEYPOINTS`
    (the COCO names the puppet defines, placed as by :func:`to_coco`); an absent one is ``NaN, NaN`` with
    likelihood 0. Reads back with ``pandas.read_csv(path, header=[0, 1, 2], index_col=0)`` and with
    ``movement.io.load_poses.from_dlc_file`` (which times rows by their order, not by the index: a tracker
    output has every frame, so the two agree).
    """
    write_text(path, dlc_csv_text(poses, scorer))
    return Path(path)


def default_output(prediction_path: str | os.PathLike, format: str) -> Path:
    """``out/poses.json`` -> ``out/poses.coco.json`` / ``out/poses.dlc.csv``."""
    check_format(format)
    p = Path(prediction_path)
    stem = p.name[: -len(".json")] if p.name.endswith(".json") else p.name
    return p.with_name(stem + FORMATS[format])


def check_format(format: str) -> str:
    if format not in FORMATS:
        raise ConfigError(f"format must be one of {', '.join(FORMATS)}, got {format!r}")
    return format


def write_export(
    prediction_path: str | os.PathLike,
    format: str,
    output: str | os.PathLike | None = None,
    *,
    image_id_offset: int = ExportConfig.image_id_offset,
    category_id: int = ExportConfig.category_id,
    scorer: str = ExportConfig.scorer,
) -> Path:
    """Read the poses.json at ``prediction_path`` and write it in ``format`` (``coco`` or ``dlc_csv``) to
    ``output`` (default: beside the prediction, :func:`default_output`), atomically.

    Raises:
        ConfigError: an unknown format.
        InputError: the prediction is missing or not a poses.json.
    """
    check_format(format)
    poses = read_poses(prediction_path)
    out = Path(output) if output else default_output(prediction_path, format)
    if format == "coco":
        write_text(out, json.dumps(to_coco(poses, image_id_offset, category_id), separators=(",", ":")))
    else:
        to_dlc_csv(poses, out, scorer)
    return out
