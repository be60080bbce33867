"""Loaders of ground truth and reference files into one form: sticks.

Every loader of poses returns a :class:`Reference`: ``ends`` ``(T, 10, 2, 2)`` (part, end, xy; the end at
the parent joint first) in the order of :data:`torchpose.core.body.PARTS` with ``_1`` = the person's **left** and
``_2`` = the **right**, ``visible`` ``(T, 10)`` bool and the frame ``index`` ``(T,)``. The metrics of
:mod:`torchpose.eval.metrics` take exactly these. Pixel coordinates as everywhere in torchpose (x right, y down);
MATLAB-made files (MPII, JHMDB) are 1-based and shifted by -1; no other half-pixel shifts are applied.

**Sticks from keypoints** (``../shared/data/README.md``, written there for MediaPipe and applied to every
format by analogy): ``neck`` = mid-shoulders, ``pelvis`` = mid-hips, torso = neck -> pelvis;
head = neck -> head end; upper arm = shoulder -> elbow; lower arm = elbow -> wrist; upper leg = hip -> knee;
lower leg = knee -> ankle. A stick is visible only when **every** keypoint it uses is (for MediaPipe:
visibility >= 0.5; for annotations: labelled, even when marked occluded) and its coordinates are finite.
The ends of sticks that are not visible carry whatever the keypoints give (zeros for frames without a
person): ignore them. Per format:

========== ===================== =========== ============================================================
format     neck                  pelvis      head end
========== ===================== =========== ============================================================
MediaPipe  mid(11, 12) shoulders mid(23, 24) ear_mid + 0.6 (ear_mid - neck), ear_mid = mid(7, 8)
COCO-17    mid(5, 6) shoulders   mid(11, 12) the same with the ears mid(3, 4)
PoseTrack  mid(5, 6) shoulders   mid(11, 12) head_top (2) (PoseTrack18 leaves the ears unlabelled)
MPII-16    mid(12, 13) shoulders mid(2, 3)   head_top (9)
H36M-17    mid(11, 14) shoulders mid(1, 4)   head (10), the top of the head
JHMDB-15   neck (0)              mid(5, 6)   head + 0.6 (head - neck), head (2) being the head's centre
========== ===================== =========== ============================================================

**Frame indices**: a reference's ``index`` is the frame's position in the clip as torchpose reads it: the
frame number of a video, or the rank of the image in a frames folder sorted by the number in its name
(``output_image-1.jpg`` -> 0, ``00001.png`` -> 0 when the folder starts there, ``00000.jpg`` -> 0).

Unknown or corrupt input raises :class:`torchpose.core.errors.InputError` naming the file.

References:
    V. Bazarevsky et al. BlazePose: On-device Real-time Body Pose tracking. CVPR Workshops 2020 (33 landmarks).
    T.-Y. Lin et al. Microsoft COCO: Common Objects in Context. ECCV 2014 (17 keypoints).
    M. Andriluka et al. 2D Human Pose Estimation: New Benchmark and State of the Art Analysis. CVPR 2014 (MPII).
    H. Jhuang et al. Towards Understanding Action Recognition. ICCV 2013 (JHMDB).
    C. Ionescu et al. Human3.6M. PAMI 36(7), 2014. M. Andriluka et al. PoseTrack. CVPR 2018.
    F. Perazzi et al. A Benchmark Dataset and Evaluation Methodology for Video Object Segmentation. CVPR 2016.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from torchpose.core.body import DEFAULT_PROPORTIONS, PARTNER, PARTS, part_type
from torchpose.core.config import TrackConfig
from torchpose.core.errors import InputError
from torchpose.core.types import Rects, Track
from torchpose.io.export import COCO_KEYPOINTS
from torchpose.io.poses import FORMAT as POSES_FORMAT
from torchpose.io.poses import PosesFile
from torchpose.io.poses import from_dict as poses_from_dict

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")


def natural_key(name: str) -> tuple:
    """Sort key that orders the numbers inside names by value (``img-2`` before ``img-10``)."""
    return tuple((0, int(s), "") if s.isdigit() else (1, 0, s.lower()) for s in re.split(r"(\d+)", name) if s)


# -- the common form -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Reference:
    """Reference sticks of one person over ``T`` frames (or of one annotated image, ``T = 1``).

    Attributes:
        ends: ``(T, 10, 2, 2)`` float32, PARTS order, ``_1`` = left, ``_2`` = right, proximal end first.
        visible: ``(T, 10)`` bool.
        index: ``(T,)`` int64 frame index in the clip (see the module docstring).
        width, height: image size in pixels (0 when unknown).
        source: the clip, image or file the reference describes.
        fps: frames per second (0 when unknown).
        frames: ``T`` frame or image names, when the file gives them.
        meta: anything else (format, annotation ids, the file read).
    """

    ends: Tensor
    visible: Tensor
    index: Tensor
    width: int = 0
    height: int = 0
    source: str = ""
    fps: float = 0.0
    frames: tuple[str, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self):
        T = self.ends.shape[0] if self.ends.ndim else -1
        if self.ends.ndim != 4 or tuple(self.ends.shape[1:]) != (len(PARTS), 2, 2):
            raise ValueError(f"Reference.ends must have shape (T, {len(PARTS)}, 2, 2), got {tuple(self.ends.shape)}")
        if tuple(self.visible.shape) != (T, len(PARTS)) or tuple(self.index.shape) != (T,):
            raise ValueError(
                f"Reference fields disagree: ends {tuple(self.ends.shape)}, visible "
                f"{tuple(self.visible.shape)}, index {tuple(self.index.shape)}"
            )
        if self.frames and len(self.frames) != T:
            raise ValueError(f"Reference.frames names {len(self.frames)} frames, ends has {T}")

    def __len__(self) -> int:
        return int(self.ends.shape[0])

    def to(self, device=None) -> "Reference":
        return dataclasses.replace(
            self, ends=self.ends.to(device), visible=self.visible.to(device), index=self.index.to(device)
        )

    def swap_sides(self) -> "Reference":
        """The same person with left and right limbs exchanged (``_1`` <-> ``_2``)."""
        perm = torch.tensor(PARTNER, device=self.ends.device)
        return dataclasses.replace(self, ends=self.ends[:, perm], visible=self.visible[:, perm])

    def to_track(self, width_fraction: float | Sequence[float] | Tensor | None = None) -> Track:
        """The sticks as a :class:`~torchpose.core.types.Track` of rectangles.

        References have no widths: each rectangle's width is ``width_fraction`` times its stick's length,
        one number or ``(10,)`` per part; by default the body model's width/length proportion of the
        part type (:data:`torchpose.core.body.DEFAULT_PROPORTIONS`, e.g. torso 0.5, lower arm 0.28).
        ``present`` = ``visible``, ``score`` = 1 where visible.
        """
        if width_fraction is None:
            width_fraction = [DEFAULT_PROPORTIONS[part_type(p)][1] for p in PARTS]
        frac = torch.as_tensor(width_fraction, dtype=self.ends.dtype, device=self.ends.device)
        if frac.ndim and tuple(frac.shape) != (len(PARTS),):
            raise ValueError(f"width_fraction must be a number or have {len(PARTS)} values, got {tuple(frac.shape)}")
        length = torch.linalg.vector_norm(self.ends[..., 1, :] - self.ends[..., 0, :], dim=-1)
        rects = Rects.from_ends(self.ends, frac * length)
        vis = self.visible.bool()
        return Track(rects, vis.to(self.ends.dtype), vis, self.index.to(torch.int64))

    def to_poses_file(self, width_fraction: float | Sequence[float] | Tensor | None = None) -> PosesFile:
        """A ground-truth :class:`~torchpose.io.poses.PosesFile` (limbs named ``_left``/``_right``)."""
        return PosesFile(
            self.to_track(width_fraction), self.source, int(self.width), int(self.height), float(self.fps), truth=True
        )

    @staticmethod
    def from_poses_file(pf: PosesFile) -> "Reference":
        """Sticks of a poses.json (a truth file's ``_left``/``_right`` are ``_1``/``_2``)."""
        t = pf.track
        return Reference(
            t.rects.ends().float(),
            t.present.bool(),
            t.index.to(torch.int64),
            int(pf.width),
            int(pf.height),
            pf.source,
            float(pf.fps),
            meta={"format": "poses", "truth": pf.truth},
        )


# -- keypoints -> sticks -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StickSpec:
    """How one keypoint format gives the 10 sticks (indices into its keypoints).

    Attributes:
        neck, pelvis: keypoints averaged into the neck and the pelvis.
        head: keypoints averaged into the head point ``h``; the head stick ends at
            ``h + head_extend * (h - neck)``.
        limbs: 8 (proximal, distal) keypoint pairs in PARTS order from ``upper_arm_1`` on (left first).
        one_based: coordinates are MATLAB 1-based (subtract 1).
    """

    neck: tuple[int, ...]
    pelvis: tuple[int, ...]
    head: tuple[int, ...]
    head_extend: float
    limbs: tuple[tuple[int, int], ...]
    one_based: bool = False


def _limbs(sho_l, elb_l, wri_l, sho_r, elb_r, wri_r, hip_l, kne_l, ank_l, hip_r, kne_r, ank_r):
    return (
        (sho_l, elb_l),
        (elb_l, wri_l),
        (sho_r, elb_r),
        (elb_r, wri_r),
        (hip_l, kne_l),
        (kne_l, ank_l),
        (hip_r, kne_r),
        (kne_r, ank_r),
    )


MEDIAPIPE_SPEC = StickSpec((11, 12), (23, 24), (7, 8), 0.6, _limbs(11, 13, 15, 12, 14, 16, 23, 25, 27, 24, 26, 28))
COCO_SPEC = StickSpec((5, 6), (11, 12), (3, 4), 0.6, _limbs(5, 7, 9, 6, 8, 10, 11, 13, 15, 12, 14, 16))
POSETRACK_SPEC = StickSpec((5, 6), (11, 12), (2,), 0.0, _limbs(5, 7, 9, 6, 8, 10, 11, 13, 15, 12, 14, 16))
MPII_SPEC = StickSpec((12, 13), (2, 3), (9,), 0.0, _limbs(13, 14, 15, 12, 11, 10, 3, 4, 5, 2, 1, 0), one_based=True)
H36M_SPEC = StickSpec((11, 14), (1, 4), (10,), 0.0, _limbs(11, 12, 13, 14, 15, 16, 1, 2, 3, 4, 5, 6))
JHMDB_SPEC = StickSpec((0,), (5, 6), (2,), 0.6, _limbs(4, 8, 12, 3, 7, 11, 6, 10, 14, 5, 9, 13), one_based=True)

COCO_NAMES = COCO_KEYPOINTS
POSETRACK_NAMES = ("nose", "head_bottom", "head_top") + COCO_NAMES[3:]
H36M_NAMES = (
    "root (pelvis)",
    "left_hip",
    "left_knee",
    "left_foot",
    "right_hip",
    "right_knee",
    "right_foot",
    "spine",
    "thorax",
    "neck_base",
    "head",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
)
JHMDB_NAMES = (
    "neck",
    "belly",
    "head",
    "right_shoulder",
    "left_shoulder",
    "right_hip",
    "left_hip",
    "right_elbow",
    "left_elbow",
    "right_knee",
    "left_knee",
    "right_wrist",
    "left_wrist",
    "right_ankle",
    "left_ankle",
)
MPII_NAMES = (
    "right_ankle",
    "right_knee",
    "right_hip",
    "left_hip",
    "left_knee",
    "left_ankle",
    "pelvis",
    "thorax",
    "upper_neck",
    "head_top",
    "right_wrist",
    "right_elbow",
    "right_shoulder",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
)
#: COCO-style keypoint name lists (``categories[0].keypoints``) and their stick specs.
COCO_STYLE_FORMATS: dict[str, tuple[tuple[str, ...], StickSpec]] = {
    "coco": (COCO_NAMES, COCO_SPEC),
    "posetrack18": (POSETRACK_NAMES, POSETRACK_SPEC),
    "h36m": (H36M_NAMES, H36M_SPEC),
    "jhmdb": (JHMDB_NAMES, JHMDB_SPEC),
}


def sticks_from_keypoints(points: Tensor, ok: Tensor, spec: StickSpec) -> tuple[Tensor, Tensor]:
    """Sticks from keypoints by a :class:`StickSpec`.

    Args:
        points: ``(N, J, 2)`` keypoints (already 0-based).
        ok: ``(N, J)`` bool, keypoints that are known.
        spec: the format's spec.

    Returns:
        ``ends`` ``(N, 10, 2, 2)`` and ``visible`` ``(N, 10)``: a stick is visible when every keypoint it uses
        is ``ok`` and its ends are finite.
    """
    if points.ndim != 3 or points.shape[-1] != 2 or tuple(ok.shape) != tuple(points.shape[:2]):
        raise ValueError(f"points must be (N, J, 2) and ok (N, J), got {tuple(points.shape)}, {tuple(ok.shape)}")
    ok = ok.bool() & torch.isfinite(points).all(-1)

    def mid(idx):
        return points[:, list(idx)].mean(1), ok[:, list(idx)].all(1)

    neck, neck_ok = mid(spec.neck)
    pelvis, pelvis_ok = mid(spec.pelvis)
    head, head_ok = mid(spec.head)
    head_end = head + spec.head_extend * (head - neck)
    prox = [neck, neck] + [points[:, a] for a, _ in spec.limbs]
    dist = [pelvis, head_end] + [points[:, b] for _, b in spec.limbs]
    vis = [neck_ok & pelvis_ok, neck_ok & head_ok] + [ok[:, a] & ok[:, b] for a, b in spec.limbs]
    ends = torch.stack([torch.stack(prox, 1), torch.stack(dist, 1)], 2)  # (N, 10, 2, 2)
    visible = torch.stack(vis, 1) & torch.isfinite(ends).flatten(2).all(-1)
    ends = torch.nan_to_num(ends, nan=0.0, posinf=0.0, neginf=0.0)
    return ends.float(), visible


# -- file helpers ----------------------------------------------------------------------------------------------


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise InputError(f"file not found: {path}")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{path} is not valid JSON ({e.__class__.__name__}: {e})") from None


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file, (0, 0) if it cannot be read."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return (int(img.shape[1]), int(img.shape[0])) if img is not None else (0, 0)


def _sorted_images(folder: Path) -> list[Path]:
    return sorted(
        (p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()),
        key=lambda p: natural_key(p.name),
    )


def _clip_info(clip: Path) -> tuple[int, int, float]:
    """(width, height, fps) of a video or a frames folder (``frames/`` inside a clip folder too); zeros if unknown."""
    try:
        if clip.is_file() and clip.suffix.lower() in VIDEO_SUFFIXES:
            import cv2

            cap = cv2.VideoCapture(str(clip))
            try:
                return (
                    int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                    int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
                    float(cap.get(cv2.CAP_PROP_FPS) or 0.0),
                )
            finally:
                cap.release()
        if clip.is_dir():
            for folder in (clip, clip / "frames"):
                if folder.is_dir():
                    images = _sorted_images(folder)
                    if images:
                        return (*_image_size(images[0]), 0.0)
    except OSError:
        pass
    return 0, 0, 0.0


def _clip_for_reference(ref_path: Path) -> Path | None:
    """The clip a MediaPipe reference describes: ``<root>/reference/mediapipe/X.json`` -> ``<root>/clips/X[.*]``."""
    root = ref_path.resolve().parent.parent.parent
    clips = root / "clips"
    if not clips.is_dir():
        return None
    folder = clips / ref_path.stem
    if folder.is_dir():
        return folder
    for suffix in VIDEO_SUFFIXES:
        if (clips / (ref_path.stem + suffix)).is_file():
            return clips / (ref_path.stem + suffix)
    return None


# -- MediaPipe -----------------------------------------------------------------------------------------------


def load_mediapipe(path: str | os.PathLike, min_visibility: float = 0.5) -> Reference:
    """A MediaPipe reference file (``../shared/data/reference/mediapipe/*.json``) as sticks.

    The file holds ``landmark_names`` (33 BlazePose names) and ``frames``, each with ``frame`` (a name),
    optionally ``width``/``height``, and ``landmarks`` = 33 x ``[x, y, visibility]`` or ``null`` (nobody
    found: nothing visible). Sticks follow the README convention (module docstring, :data:`MEDIAPIPE_SPEC`);
    a stick is visible only when every landmark it uses has visibility ``>= min_visibility`` (the torso uses
    11, 12, 23, 24 and the head 7, 8, 11, 12).

    Frames are ordered by their names (numbers by value) and ``index`` is their rank: the frame number of a
    video, the position in the sorted frames folder. ``width``/``height`` come from the file or, where it has
    none, from the clip (``<root>/clips/<name>``); ``source`` is that clip when it exists.
    """
    path = Path(path)
    d = _read_json(path)
    if not isinstance(d, dict) or not isinstance(d.get("frames"), list):
        raise InputError(f"{path} is not a MediaPipe reference file (no 'frames' list)")
    names = d.get("landmark_names")
    if names is not None and (len(names) != 33 or names[11] != "left_shoulder" or names[24] != "right_hip"):
        raise InputError(f"{path}: 'landmark_names' are not the 33 BlazePose landmarks")
    frames = d["frames"]
    T = len(frames)
    pts = np.zeros((T, 33, 3), dtype=np.float64)
    names_list: list[str] = []
    width = height = 0
    for i, fr in enumerate(frames):
        if not isinstance(fr, dict) or "landmarks" not in fr:
            raise InputError(f"{path}: frame {i} has no 'landmarks'")
        names_list.append(str(fr.get("frame", i)))
        lm = fr["landmarks"]
        if lm is None:
            continue
        try:
            a = np.asarray(lm, dtype=np.float64)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape != (33, 3):
            raise InputError(f"{path}: frame {i} ({names_list[-1]}) landmarks must be 33 x [x, y, visibility]")
        pts[i] = a
        if not width and fr.get("width") and fr.get("height"):
            width, height = int(fr["width"]), int(fr["height"])
    order = sorted(range(T), key=lambda i: natural_key(names_list[i]))
    pts = pts[order]
    present = np.array([frames[i]["landmarks"] is not None for i in order], dtype=bool)
    names_sorted = tuple(names_list[i] for i in order)
    points = torch.from_numpy(pts[..., :2])
    ok = torch.from_numpy((pts[..., 2] >= min_visibility) & present[:, None])
    ends, visible = sticks_from_keypoints(points, ok, MEDIAPIPE_SPEC)
    clip = _clip_for_reference(path)
    fps = 0.0
    if clip is not None and (not width or clip.is_file()):
        w, h, fps = _clip_info(clip)
        if not width:
            width, height = w, h
    return Reference(
        ends,
        visible,
        torch.arange(T, dtype=torch.int64),
        width,
        height,
        str(clip) if clip is not None else str(path),
        fps,
        names_sorted,
        meta={"format": "mediapipe", "file": str(path), "tool": d.get("tool", "")},
    )


def find_reference(clip_path: str | os.PathLike, data_root: str | os.PathLike | None = None) -> Path | None:
    """The MediaPipe reference file of a clip of ``../shared/data/clips``, or None.

    ``clips/haggui_walk1`` (or a file inside it), ``clips/sports2d_run.mp4``, ``clips/davis_parkour/frames``
    map to ``reference/mediapipe/haggui_walk1.json``, ``sports2d_run.json``, ``davis_parkour.json``: the
    reference is named after the clip folder or the video's stem. The data root is the nearest folder above
    the clip that holds ``reference/mediapipe`` (or ``data_root``, or ``$TORCHPOSE_DATA``).
    """
    p = Path(clip_path).resolve()
    roots = []
    if data_root is not None:
        roots.append(Path(data_root))
    roots += [a for a in [p, *p.parents] if (a / "reference" / "mediapipe").is_dir()]
    if os.environ.get("TORCHPOSE_DATA"):
        roots.append(Path(os.environ["TORCHPOSE_DATA"]))
    chain = [p, *p.parents]
    for root in roots:
        ref_dir = Path(root) / "reference" / "mediapipe"
        for a in chain:
            if a == Path(root).resolve():
                break
            name = a.stem if a.suffix.lower() in VIDEO_SUFFIXES + IMAGE_SUFFIXES else a.name
            if (ref_dir / f"{name}.json").is_file():
                return ref_dir / f"{name}.json"
    return None


# -- Pascal VOC boxes ------------------------------------------------------------------------------------------


class Boxes(NamedTuple):
    """``boxes`` ``(T, 4)`` float32 ``(x0, y0, x1, y1)``, ``valid`` ``(T,)`` bool, ``index`` ``(T,)`` int64."""

    boxes: Tensor
    valid: Tensor
    index: Tensor


def load_voc_boxes(folder: str | os.PathLike, name: str | None = "jugador") -> Boxes:
    """Pascal VOC boxes, one XML per frame (the Haggui clips: ``output_image-K.xml``, object "jugador").

    Frames are the XML files sorted by the number in their names (:func:`natural_key`). ``index`` is the rank of the
    frame's image in the folder's images sorted the same way (``output_image-1.jpg`` -> 0, ``output_image-K.jpg`` -> K-1
    when the folder has them all), i.e. the index torchpose gives that frame when it reads the folder; without
    images beside them, the rank of the XML. A frame whose XML has no object ``name`` (any object when
    ``name`` is None) has ``valid`` False; of several, the first is taken. Coordinates are used as written.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"VOC box folder not found: {folder}")
    xmls = sorted(folder.glob("*.xml"), key=lambda p: natural_key(p.name))
    if not xmls:
        raise InputError(f"no Pascal VOC .xml files in {folder}")
    images = _sorted_images(folder)
    rank = {p.stem: i for i, p in enumerate(images)}
    T = len(xmls)
    boxes = torch.zeros(T, 4, dtype=torch.float32)
    valid = torch.zeros(T, dtype=torch.bool)
    index = torch.zeros(T, dtype=torch.int64)
    for i, x in enumerate(xmls):
        if images:
            if x.stem not in rank:
                raise InputError(f"{x} has no image {x.stem}.* beside it in {folder}")
            index[i] = rank[x.stem]
        else:
            index[i] = i
        try:
            root = ET.parse(x).getroot()
        except (ET.ParseError, OSError) as e:
            raise InputError(f"{x} is not valid XML ({e})") from None
        for obj in root.iter("object"):
            if name is not None and (obj.findtext("name") or "").strip().lower() != name.lower():
                continue
            bb = obj.find("bndbox")
            try:
                boxes[i] = torch.tensor([float(bb.findtext(k)) for k in ("xmin", "ymin", "xmax", "ymax")])
            except (AttributeError, TypeError, ValueError):
                raise InputError(f"{x}: object {name!r} has no valid bndbox (xmin, ymin, xmax, ymax)") from None
            valid[i] = True
            break
    return Boxes(boxes, valid, index)


# -- DAVIS silhouettes -----------------------------------------------------------------------------------------


def load_davis_masks(folder: str | os.PathLike, frames: Sequence[int] | None = None) -> tuple[Tensor, Tensor]:
    """DAVIS silhouettes ``masks/NNNNN.png`` (255 = person) as ``(T, H, W)`` bool.

    Args:
        folder: the clip folder (with ``masks/``) or the masks folder itself.
        frames: optional indices (ranks in the sorted mask list) to load, to limit memory; default all.

    Returns:
        ``masks`` ``(T, H, W)`` bool (pixel > 127) and ``index`` ``(T,)`` int64: the rank of each mask
        in the folder sorted by number (``00000.png`` -> 0), matching the frames folder.
    """
    import cv2

    folder = Path(folder)
    mdir = folder / "masks" if (folder / "masks").is_dir() else folder
    if not mdir.is_dir():
        raise InputError(f"mask folder not found: {folder}")
    files = [p for p in _sorted_images(mdir)]
    if not files:
        raise InputError(f"no mask images in {mdir}")
    sel = list(range(len(files))) if frames is None else [int(f) for f in frames]
    for f in sel:
        if not 0 <= f < len(files):
            raise InputError(f"mask frame {f} out of range: {mdir} has {len(files)} masks")
    masks = None
    for k, f in enumerate(sel):
        img = cv2.imread(str(files[f]), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputError(f"cannot read mask image {files[f]}")
        if masks is None:
            masks = torch.zeros(len(sel), *img.shape, dtype=torch.bool)
        if tuple(img.shape) != tuple(masks.shape[1:]):
            raise InputError(
                f"{files[f]} is {img.shape[1]}x{img.shape[0]}, the first mask {masks.shape[2]}x{masks.shape[1]}"
            )
        masks[k] = torch.from_numpy(img > 127)
    if masks is None:
        masks = torch.zeros(0, 0, 0, dtype=torch.bool)
    return masks, torch.tensor(sel, dtype=torch.int64)


# -- JHMDB -----------------------------------------------------------------------------------------------------


def load_jhmdb_mat(path: str | os.PathLike, one_based: bool = True) -> Reference:
    """A JHMDB ``joint_positions.mat`` (``pos_img`` 2 x 15 x T, JHMDB joint order) as sticks.

    JHMDB's puppet annotations were made in MATLAB and are 1-based (mmpose's JHMDB loader subtracts 1 too):
    with ``one_based`` the coordinates are shifted by -1 into torchpose's 0-based pixels. (The clip itself
    cannot settle a 1 px offset: against MediaPipe the hips differ by under 1 px either way.) Sticks per
    :data:`JHMDB_SPEC`: torso neck -> mid-hips, head neck -> head + 0.6 (head - neck), limbs from the
    shoulder/elbow/wrist/hip/knee/ankle joints; every stick is visible (JHMDB labels every joint) unless
    non-finite. ``index`` = 0..T-1 (frames ``00001.png``... of the clip's ``frames/``, which give the size).

    Args:
        path: the .mat file or the clip folder holding ``joint_positions.mat``.
        one_based: subtract 1 from the coordinates.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "joint_positions.mat"
    if not path.is_file():
        raise InputError(f"JHMDB joint file not found: {path}")
    try:
        import scipy.io

        mat = scipy.io.loadmat(str(path))
    except Exception as e:  # noqa: BLE001 - scipy raises several types for unreadable files
        raise InputError(f"{path} is not a readable MATLAB file ({e.__class__.__name__}: {e})") from None
    pos = mat.get("pos_img")
    if pos is None or pos.ndim != 3 or pos.shape[:2] != (2, 15):
        raise InputError(f"{path}: expected 'pos_img' of shape 2 x 15 x T, got {None if pos is None else pos.shape}")
    points = torch.from_numpy(np.ascontiguousarray(pos.transpose(2, 1, 0), dtype=np.float64))  # (T, 15, 2)
    if one_based:
        points = points - 1.0
    T = points.shape[0]
    ends, visible = sticks_from_keypoints(
        points, torch.ones(T, 15, dtype=torch.bool), dataclasses.replace(JHMDB_SPEC, one_based=False)
    )
    frames_dir = path.parent / "frames"
    names: tuple[str, ...] = ()
    width = height = 0
    if frames_dir.is_dir():
        images = _sorted_images(frames_dir)
        if images:
            width, height = _image_size(images[0])
            if len(images) == T:
                names = tuple(p.name for p in images)
    return Reference(
        ends,
        visible,
        torch.arange(T, dtype=torch.int64),
        width,
        height,
        str(frames_dir if frames_dir.is_dir() else path),
        0.0,
        names,
        meta={"format": "jhmdb", "file": str(path), "one_based": one_based},
    )


# -- mmpose test data (COCO-style JSON, MPII list) -------------------------------------------------------------


def _resolve_image(json_path: Path, file_name: str) -> Path:
    for base in (json_path.parent, json_path.parent.parent):
        if (base / file_name).is_file():
            return base / file_name
    return json_path.parent / file_name


def _one_person(points: np.ndarray, ok: np.ndarray, spec: StickSpec) -> tuple[Tensor, Tensor]:
    pts = torch.from_numpy(points.astype(np.float64))[None]
    if spec.one_based:
        pts = pts - 1.0
    ends, vis = sticks_from_keypoints(pts, torch.from_numpy(ok)[None], spec)
    return ends, vis


def load_mmpose(path: str | os.PathLike) -> list[Reference]:
    """The annotation files of mmpose's test data (``../shared/data/frames/mmpose``) as one
    :class:`Reference` (``T = 1``) per annotated person, in file order.

    Formats (told apart by the keypoint names of ``categories[0]``, or by the MPII list layout):

    * COCO (17 keypoints ``[x, y, v]``), PoseTrack18 (17, ``nose, head_bottom, head_top, ears, ...``),
      Human3.6M (17, ``root (pelvis), left_hip, ...``), JHMDB (15, 1-based: shifted by -1): COCO-style
      ``images`` / ``annotations``; a keypoint counts when ``v > 0`` (labelled, occluded or not); crowd
      annotations are skipped.
    * MPII (a list of ``{image, joints (16 x [x, y]), joints_vis}``, MATLAB 1-based: shifted by -1).

    The stick of each format is in the module docstring; sticks needing an unlabelled joint are not visible.
    ``index`` is the image's position in the file's image list (several people share it), ``source`` the
    image path, ``width``/``height`` from the file (MPII: read from the image), ``meta`` the format and ids.
    """
    path = Path(path)
    if path.suffix.lower() != ".json":
        raise InputError(f"{path}: only mmpose JSON annotation files are supported")
    d = _read_json(path)
    out: list[Reference] = []
    if isinstance(d, list):  # MPII
        for k, a in enumerate(d):
            try:
                joints = np.asarray(a["joints"], dtype=np.float64)
                vis = np.asarray(a.get("joints_vis", [1] * 16), dtype=np.float64) > 0
                image = str(a["image"])
            except (KeyError, TypeError, ValueError):
                raise InputError(f"{path}: entry {k} is not an MPII annotation (image, joints, joints_vis)") from None
            if joints.shape != (16, 2) or vis.shape != (16,):
                raise InputError(f"{path}: entry {k} must have 16 joints of [x, y], got {joints.shape}")
            ends, visible = _one_person(joints, vis, MPII_SPEC)
            img = _resolve_image(path, image)
            w, h = _image_size(img) if img.is_file() else (0, 0)
            out.append(
                Reference(
                    ends,
                    visible,
                    torch.tensor([k]),
                    w,
                    h,
                    str(img),
                    0.0,
                    (image,),
                    meta={"format": "mpii", "file": str(path), "person": k},
                )
            )
        return out
    if not isinstance(d, dict) or not all(isinstance(d.get(k), list) for k in ("categories", "images", "annotations")):
        raise InputError(f"{path} is neither a COCO-style keypoint file (categories, images, annotations) nor MPII")
    try:
        kp_names = tuple(d["categories"][0]["keypoints"])
    except (IndexError, KeyError, TypeError):
        raise InputError(f"{path}: categories[0] has no 'keypoints' names") from None
    fmt = next((f for f, (names, _) in COCO_STYLE_FORMATS.items() if names == kp_names), None)
    if fmt is None:
        raise InputError(
            f"{path}: unknown keypoint set of {len(kp_names)} names ({', '.join(kp_names[:4])}, ...); "
            f"known: {', '.join(COCO_STYLE_FORMATS)}"
        )
    names, spec = COCO_STYLE_FORMATS[fmt]
    J = len(names)
    images = {}
    for pos, im in enumerate(d["images"]):
        try:
            images[im["id"]] = (pos, im)
        except (KeyError, TypeError):
            raise InputError(f"{path}: image entry {pos} has no 'id'") from None
    for k, a in enumerate(d["annotations"]):
        if not isinstance(a, dict) or a.get("iscrowd"):
            continue
        try:
            kp = np.asarray(a["keypoints"], dtype=np.float64).reshape(J, 3)
            pos, im = images[a["image_id"]]
        except KeyError:
            raise InputError(f"{path}: annotation {k} lacks keypoints or names an unknown image") from None
        except (TypeError, ValueError):
            raise InputError(f"{path}: annotation {k} must have {J} x [x, y, v] keypoints") from None
        ends, visible = _one_person(kp[:, :2], kp[:, 2] > 0, spec)
        fname = str(im.get("file_name", ""))
        img = _resolve_image(path, fname)
        out.append(
            Reference(
                ends,
                visible,
                torch.tensor([pos]),
                int(im.get("width", 0) or 0),
                int(im.get("height", 0) or 0),
                str(img),
                0.0,
                (fname,),
                meta={
                    "format": fmt,
                    "file": str(path),
                    "image_id": a["image_id"],
                    "annotation_id": a.get("id"),
                    "track_id": a.get("track_id"),
                },
            )
        )
    return out


# -- any truth -------------------------------------------------------------------------------------------------


def load_reference(path: str | os.PathLike) -> Reference:
    """A single-person truth for :func:`torchpose.eval.metrics.evaluate`, whatever its file.

    * a poses.json (``torchpose.poses/1``, truth files name limbs ``_left``/``_right``);
    * a MediaPipe reference file (:func:`load_mediapipe`);
    * a JHMDB ``.mat`` or a folder holding ``joint_positions.mat`` (:func:`load_jhmdb_mat`);
    * a clip of ``../shared/data/clips`` (video or frames folder): its MediaPipe reference
      (:func:`find_reference`).
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"truth file not found: {p}")
    if p.is_dir() and (p / "joint_positions.mat").is_file():
        return load_jhmdb_mat(p)
    if p.suffix.lower() == ".mat":
        return load_jhmdb_mat(p)
    if p.suffix.lower() == ".json":
        d = _read_json(p)
        if isinstance(d, dict) and d.get("format") == POSES_FORMAT:
            return Reference.from_poses_file(poses_from_dict(d, str(p)))
        if isinstance(d, dict) and isinstance(d.get("frames"), list) and "landmark_names" in d:
            return load_mediapipe(p)
        raise InputError(f"{p}: not a truth file torchpose knows (a {POSES_FORMAT} file or a MediaPipe reference)")
    ref = find_reference(p)
    if ref is not None:
        return load_mediapipe(ref)
    raise InputError(
        f"{p}: no truth found (expected a poses.json, a MediaPipe reference .json, a JHMDB .mat, "
        f"or a clip with a reference in reference/mediapipe)"
    )


def load_references(
    path: str | os.PathLike, format: str = TrackConfig.truth_format
) -> tuple[tuple[int, Reference], ...]:
    """Every truth person of ``path`` as ``(id, Reference)``: what :func:`torchpose.eval.metrics.evaluate` matches
    predicted people to (``torchpose evaluate``, ``track truth=``). ``format`` is one of
    :data:`torchpose.core.config.TRUTH_FORMATS`; ``auto`` tells the format from the file:

    * ``poses``: a poses.json (``torchpose.poses/1``; its people when it has several, the primary first);
    * ``mediapipe``: a MediaPipe reference file (:func:`load_mediapipe`), or a clip of ``../shared/data/clips``;
    * ``coco``: COCO keypoint annotations of a clip or COCO keypoint results (:func:`load_coco_keypoints`; the
      output of ``torchpose export format=coco``);
    * ``posetrack``: a PoseTrack18 annotation file (COCO-style, :func:`load_coco_keypoints`);
    * ``dlc``: a DeepLabCut CSV (:func:`load_dlc_csv`; the output of ``torchpose export format=dlc_csv``);
    * ``jhmdb``: a JHMDB ``joint_positions.mat`` or a clip folder holding it (:func:`load_jhmdb_mat`), or a
      COCO-style file of JHMDB's 15 joints.

    Raises:
        InputError: one line: the file is missing, unreadable, not of ``format``, or of no format torchpose knows.
    """
    from torchpose.core.config import TRUTH_FORMATS

    p = Path(path)
    fmt = str(format or "auto").lower()
    if fmt not in TRUTH_FORMATS:
        raise InputError(f"truth_format must be one of {', '.join(TRUTH_FORMATS)}, got {format!r}")
    if not p.exists():
        raise InputError(f"truth file not found: {p}")
    kind, doc = truth_kind(p)
    if fmt != "auto" and kind != fmt:
        raise InputError(f"{p} is not a {fmt} truth file (it reads as {kind or 'no known format'})")
    if kind == "poses":
        if doc.get("people") is not None:
            pf = poses_from_dict(doc, str(p))
            primary = pf.primary_id
            people = sorted(pf.all_people(), key=lambda kt: kt[0] != primary)
            return tuple((k, Reference.from_poses_file(dataclasses.replace(pf, track=t, people=()))) for k, t in people)
        return ((0, Reference.from_poses_file(poses_from_dict(doc, str(p)))),)
    if kind == "mediapipe":
        return ((0, load_mediapipe(p if doc is not None else find_reference(p))),)
    if kind in ("coco", "posetrack") or (kind == "jhmdb" and doc is not None):
        return load_coco_keypoints(p, doc)
    if kind == "jhmdb":
        return ((0, load_jhmdb_mat(p)),)
    if kind == "dlc":
        return load_dlc_csv(p)
    raise InputError(
        f"{p}: not a truth file torchpose knows (a poses.json, a MediaPipe reference, COCO keypoints, a PoseTrack "
        "file, a DeepLabCut CSV, a JHMDB .mat, or a clip with a reference in reference/mediapipe)"
    )


def truth_kind(path: Path) -> tuple[str | None, Any]:
    """The truth format of ``path`` (one of :data:`torchpose.core.config.TRUTH_FORMATS` but ``auto``, or ``None``)
    and, for a JSON file, its parsed contents."""
    if path.is_dir() and (path / "joint_positions.mat").is_file() or path.suffix.lower() == ".mat":
        return "jhmdb", None
    if path.suffix.lower() == ".csv":
        return "dlc", None
    if path.suffix.lower() == ".json":
        d = _read_json(path)
        if isinstance(d, dict) and d.get("format") == POSES_FORMAT:
            return "poses", d
        if isinstance(d, dict) and isinstance(d.get("frames"), list) and "landmark_names" in d:
            return "mediapipe", d
        if isinstance(d, dict) and all(isinstance(d.get(k), list) for k in ("images", "annotations")):
            names = _coco_names(d)
            style = next((f for f, (n, _) in COCO_STYLE_FORMATS.items() if n == names), None)
            return {"coco": "coco", "posetrack18": "posetrack", "jhmdb": "jhmdb"}.get(style, "coco"), d
        if isinstance(d, list) and d and all(isinstance(a, dict) and "keypoints" in a and "image_id" in a for a in d):
            return "coco", d
        return None, d
    if find_reference(path) is not None:
        return "mediapipe", None
    return None, None


def _coco_names(d: dict) -> tuple[str, ...]:
    """The keypoint names of a COCO-style file's person category (COCO-17 when it names none)."""
    try:
        return tuple(d["categories"][0]["keypoints"])
    except (IndexError, KeyError, TypeError):
        return COCO_NAMES


def _coco_head_from_nose(points: np.ndarray, ok: np.ndarray) -> None:
    """COCO-17 in place: where the two ears are not both labelled but the nose is, the nose stands for the ear
    midpoint (``torchpose export format=coco`` writes the nose there and no ears)."""
    fill = ok[:, 0] & ~(ok[:, 3] & ok[:, 4])
    points[fill, 3] = points[fill, 0]
    points[fill, 4] = points[fill, 0]
    ok[fill, 3] = ok[fill, 4] = True


def _people_references(
    path: Path,
    fmt: str,
    spec: StickSpec,
    rows: list[tuple[int, int, np.ndarray, np.ndarray]],
    size=(0, 0),
    label: str | None = None,
) -> tuple[tuple[int, Reference], ...]:
    """``(id, Reference)`` per person from ``rows`` of ``(person id, frame index, points (J, 2), ok (J,))``: every
    person over every frame of the file (not visible where the person is not labelled)."""
    if not rows:
        raise InputError(f"{path}: no annotated person in the file")
    frames = sorted({f for _, f, _, _ in rows})
    pos = {f: i for i, f in enumerate(frames)}
    J = rows[0][2].shape[0]
    out = []
    for pid in sorted({k for k, _, _, _ in rows}):
        pts = np.zeros((len(frames), J, 2))
        ok = np.zeros((len(frames), J), dtype=bool)
        for k, f, pt, o in rows:
            if k == pid:
                if ok[pos[f]].any():
                    raise InputError(f"{path}: person {pid} is labelled twice in frame {f}")
                pts[pos[f]], ok[pos[f]] = pt, o
        if fmt == "coco":
            _coco_head_from_nose(pts, ok)
        p = torch.from_numpy(pts) - (1.0 if spec.one_based else 0.0)
        ends, visible = sticks_from_keypoints(p, torch.from_numpy(ok), spec)
        ref = Reference(
            ends,
            visible,
            torch.tensor(frames, dtype=torch.int64),
            int(size[0]),
            int(size[1]),
            str(path),
            meta={"format": label or fmt, "file": str(path), "person": pid},
        )
        out.append((int(pid), ref))
    return tuple(out)


def load_coco_keypoints(path: str | os.PathLike, doc: Any = None) -> tuple[tuple[int, Reference], ...]:
    """COCO keypoint annotations of a clip, or COCO keypoint results, as ``(id, Reference)`` per person.

    * Annotations (``images``, ``annotations``, ``categories``; COCO-17, PoseTrack18, JHMDB-15 or Human3.6M
      keypoint names, told apart by ``categories[0].keypoints``; COCO-17 when none): a frame's index is the rank
      of its image among ``images`` sorted by ``file_name`` (numbers by value), so the file lists every frame of
      the clip, as PoseTrack's files and the COCO exports of annotation tools do; a person is its ``track_id``
      (else its rank among the image's annotations); a keypoint counts when ``v > 0``; crowd annotations are
      skipped; the size is the images' when they all give the same ``width``/``height``.
    * Results (a list of ``{"image_id", "keypoints", ...}``, what ``torchpose export format=coco`` writes): the
      frame index is ``image_id``, a person its ``track_id`` (0 without), a keypoint counts when ``v > 0``.

    COCO-17 sticks follow the module docstring; where the ears are not both labelled but the nose is, the nose
    stands for the ear midpoint (the export writes the nose there, and no ears). Frames that nobody is labelled
    in are not truth frames; a person's frames without a label are frames where it is not visible.
    """
    path = Path(path)
    d = _read_json(path) if doc is None else doc
    rows = []
    if isinstance(d, list):
        names, spec, fmt, size = COCO_NAMES, COCO_SPEC, "coco", (0, 0)
        for k, a in enumerate(d):
            pt, ok = _coco_points(path, k, a, len(names))
            try:
                frame = int(a["image_id"])
            except (TypeError, ValueError):
                raise InputError(f"{path}: result {k} has no integer image_id") from None
            rows.append((int(a.get("track_id") or 0), frame, pt, ok))
    elif isinstance(d, dict) and all(isinstance(d.get(k), list) for k in ("images", "annotations")):
        names = _coco_names(d)
        style = next((f for f, (n, _) in COCO_STYLE_FORMATS.items() if n == names), None)
        if style is None:
            raise InputError(
                f"{path}: unknown keypoint set of {len(names)} names ({', '.join(names[:4])}, ...); "
                f"known: {', '.join(COCO_STYLE_FORMATS)}"
            )
        spec = COCO_STYLE_FORMATS[style][1]
        fmt = {"posetrack18": "posetrack"}.get(style, style)
        try:
            images = sorted(d["images"], key=lambda im: natural_key(str(im.get("file_name", ""))))
            rank = {im["id"]: i for i, im in enumerate(images)}
        except (AttributeError, KeyError, TypeError):
            raise InputError(f"{path}: an image entry has no 'id'") from None
        sizes = {(int(im.get("width") or 0), int(im.get("height") or 0)) for im in images}
        size = sizes.pop() if len(sizes) == 1 else (0, 0)
        seen: dict[Any, int] = {}
        for k, a in enumerate(d["annotations"]):
            if not isinstance(a, dict) or a.get("iscrowd"):
                continue
            pt, ok = _coco_points(path, k, a, len(names))
            if a.get("image_id") not in rank:
                raise InputError(f"{path}: annotation {k} names an unknown image {a.get('image_id')!r}")
            frame = rank[a["image_id"]]
            pid = a.get("track_id")
            if pid is None:
                pid = seen.get(frame, 0)
                seen[frame] = pid + 1
            rows.append((int(pid), frame, pt, ok))
    else:
        raise InputError(f"{path} is not COCO keypoint annotations (images, annotations, categories) or results")
    return _people_references(path, fmt, spec, rows, size)


def _coco_points(path: Path, k: int, a: Any, J: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        kp = np.asarray(a["keypoints"], dtype=np.float64).reshape(J, 3)
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{path}: entry {k} must have {J} x [x, y, v] keypoints") from None
    return kp[:, :2].copy(), (kp[:, 2] > 0) & np.isfinite(kp[:, :2]).all(1)


#: A DeepLabCut body part's likelihood from which it counts as labelled (a CSV of labels has none: all count).
DLC_MIN_LIKELIHOOD = 0.5


def load_dlc_csv(path: str | os.PathLike) -> tuple[tuple[int, Reference], ...]:
    """A DeepLabCut CSV as ``(id, Reference)`` per individual: a network's output (``x, y, likelihood``) or
    labelled data (``x, y``), single-animal (header rows ``scorer``, ``bodyparts``, ``coords``) or multi-animal
    (with ``individuals``), what ``torchpose export format=dlc_csv`` writes.

    Body parts are read by their COCO keypoint names (``nose``, ``left_shoulder``, ..., case and ``-``/space
    aside; others are ignored) and give the COCO-17 sticks (the nose standing for the ear midpoint, as in
    :func:`load_coco_keypoints`). A row's frame index is its first cell, or, for labelled data indexed by image
    (``labeled-data/clip/img042.png``, in one cell or in three), the number in the image's name. A body part
    counts when its coordinates are finite and its likelihood (where the file has one) is at least
    :data:`DLC_MIN_LIKELIHOOD`. The ids of individuals named ``person<id>`` (the export's) are those numbers,
    else their order.
    """
    import csv

    path = Path(path)
    if not path.is_file():
        raise InputError(f"truth file not found: {path}")
    try:
        rows = list(csv.reader(path.read_text(encoding="utf-8").splitlines()))
    except (UnicodeDecodeError, csv.Error) as e:
        raise InputError(f"{path} is not a readable CSV ({e.__class__.__name__}: {e})") from None
    head = {}
    for i, r in enumerate(rows[:4]):
        if r and r[0].strip().lower() in ("scorer", "individuals", "bodyparts", "coords"):
            head[r[0].strip().lower()] = i
    if not {"scorer", "bodyparts", "coords"} <= set(head):
        raise InputError(f"{path} is not a DeepLabCut CSV (no scorer / bodyparts / coords header rows)")
    body = rows[max(head.values()) + 1 :]
    scorer = rows[head["scorer"]]
    n_idx = 1
    while n_idx < len(scorer) and not scorer[n_idx].strip():
        n_idx += 1
    width = len(scorer)
    indiv = rows[head["individuals"]] if "individuals" in head else [""] * width
    parts, coords = rows[head["bodyparts"]], rows[head["coords"]]
    norm = lambda s: s.strip().lower().replace("-", "_").replace(" ", "_")
    names = list(dict.fromkeys(indiv[n_idx:width]))
    cols: dict[tuple[str, str], dict[str, int]] = {}
    for c in range(n_idx, width):
        cols.setdefault((indiv[c] if c < len(indiv) else "", norm(parts[c])), {})[coords[c].strip().lower()] = c
    known = [j for j, n in enumerate(COCO_NAMES) if any((who, n) in cols for who in names)]
    if not known:
        raise InputError(f"{path}: no body part has a COCO keypoint name (nose, left_shoulder, ...)")
    digits = [re.fullmatch(r"\D*(\d+)", n) for n in names]
    ids = [int(m.group(1)) for m in digits] if all(digits) else None
    if ids is not None and len(set(ids)) != len(ids):
        ids = None
    out = []
    for r_num, r in enumerate(body):
        if not r or not any(c.strip() for c in r):
            continue
        if len(r) < width:
            raise InputError(f"{path}: row {r_num + 1} has {len(r)} cells, the header {width}")
        frame = _dlc_frame(r[:n_idx])
        if frame is None:
            raise InputError(f"{path}: row {r_num + 1} has no frame index ({','.join(r[:n_idx])})")
        for w, who in enumerate(names):
            pt = np.zeros((len(COCO_NAMES), 2))
            ok = np.zeros(len(COCO_NAMES), dtype=bool)
            for j in known:
                c = cols.get((who, COCO_NAMES[j]))
                if not c or "x" not in c or "y" not in c:
                    continue
                try:
                    x, y = float(r[c["x"]] or "nan"), float(r[c["y"]] or "nan")
                    lk = float(r[c["likelihood"]] or "nan") if "likelihood" in c else 1.0
                except ValueError:
                    raise InputError(f"{path}: row {r_num + 1} has a value that is not a number") from None
                pt[j] = (x, y)
                ok[j] = math.isfinite(x) and math.isfinite(y) and lk >= DLC_MIN_LIKELIHOOD
            if ok.any():
                out.append((ids[w] if ids is not None else w, frame, pt, ok))
    return _people_references(path, "coco", COCO_SPEC, out, label="dlc")


def _dlc_frame(cells: Sequence[str]) -> int | None:
    """A DeepLabCut row's frame index: its index cell as an integer, or the number in the image's name."""
    last = cells[-1].strip()
    if re.fullmatch(r"\d+", last):
        return int(last)
    m = re.findall(r"(\d+)", Path(last.replace("\\", "/")).stem)
    return int(m[-1]) if m else None


#: The names a truth of the input ``<stem>`` may have in a folder of truths (``track truth=FOLDER``), in order.
TRUTH_NAMES: tuple[str, ...] = (
    "{}.json",
    "{}.poses.json",
    "{}.coco.json",
    "{}.csv",
    "{}.dlc.csv",
    "{}.mat",
    "{}/truth.json",
    "{}/joint_positions.mat",
)


def truth_file(truth: Any, video: str | os.PathLike) -> Path | None:
    """The truth of ``video``: ``truth`` itself, or in a folder of truths the file named after the video's stem
    (a clip folder: its name; :data:`TRUTH_NAMES`); ``None`` when ``truth`` is unset (``None``, ``""``, ``none``).

    Raises:
        InputError: ``truth`` does not exist, or the folder holds no truth of the video.
    """
    if truth is None or str(truth).strip().lower() in ("", "none", "null"):
        return None
    t = Path(str(truth))
    if not t.exists():
        raise InputError(f"truth file not found: {t}")
    if t.is_dir() and not (t / "joint_positions.mat").is_file():
        v = Path(str(video))
        stem = v.name if v.is_dir() else v.stem
        for name in TRUTH_NAMES:
            if (t / name.format(stem)).is_file():
                return t / name.format(stem)
        raise InputError(f"no truth for {v.name} in {t} (looked for {stem}.json, {stem}.csv, ...)")
    return t


def read_truth(path: str | os.PathLike, video: str | os.PathLike, format: str = TrackConfig.truth_format) -> tuple:
    """The truth people of ``path`` (:func:`load_references`) checked against ``video`` before anything is
    tracked: its frames must be frames of the video, and its image size (where it gives one) the video's.

    Raises:
        InputError: one line, for a truth that cannot be read or does not fit the video.
    """
    from torchpose.io.video import VideoSource

    truth = load_references(path, format)
    source = VideoSource(video)
    for _, ref in truth:
        if ref.index.numel() and int(ref.index.max()) >= source.num_frames:
            raise InputError(
                f"truth {path} has frame {int(ref.index.max())}, the video {source.path} has {source.num_frames}"
            )
        if ref.index.numel() and int(ref.index.min()) < 0:
            raise InputError(f"truth {path} has a negative frame index {int(ref.index.min())}")
        if ref.width and ref.height and (int(ref.width), int(ref.height)) != (source.width, source.height):
            raise InputError(
                f"truth {path} is for {int(ref.width)}x{int(ref.height)} frames, the video {source.path} is "
                f"{source.width}x{source.height}"
            )
    return truth
