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

Confidence: a part's score is used when every present part score of the file lies in ``[0, 1]`` (the
detector's support fractions, the score 1 of truth files); otherwise (model building's log-probabilities)
every present part counts 1. A keypoint's confidence is the mean of its present source parts'; a frame's
COCO ``score`` is the mean over its present parts.

Example:
    >>> write_export("out/poses.json", "coco")        # -> out/poses.coco.json   # doctest: +SKIP
    >>> write_export("out/poses.json", "dlc_csv")     # -> out/poses.dlc.csv     # doctest: +SKIP
"""

from __future__ import annotations

import csv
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


def part_confidence(poses: PosesFile) -> Tensor:
    """``(T, 10)`` float64 confidence in ``[0, 1]`` of each part (0 where absent); see the module notes."""
    t = poses.track
    present = t.present.bool()
    score = t.score.to(torch.float64)
    s = score[present]
    if bool(((s >= 0) & (s <= 1)).all()):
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
    """COCO keypoint *results* (the list ``COCO.loadRes`` and ``COCOeval`` read), one person per frame.

    Each entry: ``{"image_id": frame index + image_id_offset, "category_id", "keypoints": [x, y, v] x 17,
    "score"}`` with ``v = 2`` for a keypoint the puppet places and ``x = y = v = 0`` otherwise; ``score`` is
    the mean confidence of the frame's present parts. Frames where no keypoint can be placed (no part found,
    or only the torso) are omitted: an all-zero result would only count as a false positive.
    """
    conf_p = part_confidence(poses)
    xy, vis, _ = coco_keypoints(poses, conf_p)
    present = poses.track.present.bool()
    n = present.sum(1)
    score = (conf_p.sum(1) / n.clamp_min(1)).tolist()
    index = poses.track.index.tolist()
    out = []
    for f in range(len(index)):
        if not bool(vis[f].any()):
            continue
        kp = []
        for k in range(len(COCO_KEYPOINTS)):
            if bool(vis[f, k]):
                kp += [_r(xy[f, k, 0]), _r(xy[f, k, 1]), 2]
            else:
                kp += [0.0, 0.0, 0]
        out.append(
            {
                "image_id": int(index[f]) + int(image_id_offset),
                "category_id": int(category_id),
                "keypoints": kp,
                "score": _r(score[f], 5),
            }
        )
    return out


def dlc_csv_text(poses: PosesFile, scorer: str = ExportConfig.scorer) -> str:
    """The DeepLabCut CSV text of ``poses`` (see :func:`to_dlc_csv`)."""
    xy, vis, conf = coco_keypoints(poses)
    cols = [COCO_KEYPOINTS.index(k) for k in PUPPET_KEYPOINTS]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["scorer"] + [scorer] * (3 * len(cols)))
    w.writerow(["bodyparts"] + [k for k in PUPPET_KEYPOINTS for _ in range(3)])
    w.writerow(["coords"] + ["x", "y", "likelihood"] * len(cols))
    for f, i in enumerate(poses.track.index.tolist()):
        row: list = [int(i)]
        for k in cols:
            if bool(vis[f, k]):
                row += [_r(xy[f, k, 0]), _r(xy[f, k, 1]), _r(conf[f, k], 5)]
            else:
                row += ["NaN", "NaN", 0.0]
        w.writerow(row)
    return buf.getvalue()


def to_dlc_csv(poses: PosesFile, path: str | os.PathLike, scorer: str = ExportConfig.scorer) -> Path:
    """Write ``poses`` as a DeepLabCut single-animal CSV, atomically.

    Layout: three header rows ``scorer`` / ``bodyparts`` / ``coords`` (``x, y, likelihood`` per body part),
    then one row per frame whose first cell is the frame index. Body parts are :data:`PUPPET_KEYPOINTS`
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
