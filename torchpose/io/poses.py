"""poses.json: the one output format of torchpose (reader and writer).

Schema (``"format": "torchpose.poses/1"``)::

    {"format": "torchpose.poses/1", "source": "<input path>", "width": W, "height": H, "fps": F,
     "parts": ["torso", "head", "upper_arm_1", ...],            # 10 names, PARTS order
     "frames": [{"index": 0, "parts": {"torso": {"ends": [[x0, y0], [x1, y1]], "width": w,
                                                  "center": [x, y], "angle": deg, "length": l,
                                                  "score": s},
                                        "head": null, ...}}, ...]}

Coordinates are pixels of the input video. ``ends`` are the long axis's two ends, the end at the parent
joint first; ``angle`` is the direction from ``ends[0]`` to ``ends[1]`` in degrees (clockwise on screen,
y down). A part not found is ``null``. Prediction files name limbs ``_1``/``_2`` (first and second limb
found); ground-truth files name them ``_left``/``_right`` (read as ``_1`` = left, ``_2`` = right).

**Several people** (keys of the same format; readers that know only ``parts`` read the primary
person). A file of more than one tracked person adds the ids of all of them, the primary one's and, per
frame, every person's parts in the same per-part dicts::

     "people": [0, 1], "primary": 0,
     "frames": [{"index": 0, "parts": {...the primary's...},
                 "people": [{"id": 0, "parts": {...}}, {"id": 1, "parts": {...}}]}, ...]

Every frame lists every person, in the order of the top-level ``people`` (a person absent from a frame has
only ``null`` parts); the primary person's entry repeats ``parts``, which is what is read for it. A file of
one person has none of these keys. Ground-truth files may carry ``people`` too.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from torchpose.core.body import PARTS, TRUTH_PARTS
from torchpose.core.errors import InputError
from torchpose.core.types import Rects, Track
from torchpose.io.atomic import write_text

FORMAT = "torchpose.poses/1"


@dataclass(frozen=True)
class PosesFile:
    """A poses.json file in memory: the track (input-pixel coordinates) and its metadata.

    Attributes:
        track: the primary person's track.
        source, width, height, fps: the input video.
        truth: whether limbs are named ``_left``/``_right`` (a ground-truth file).
        people: every tracked person as ``(id, Track)``, the primary one (whose Track is ``track``) included,
            each Track with one row per row of ``track`` and the same ``index`` (a person absent from a frame
            has ``present`` all False there); ``()`` for a file of one person (see :meth:`all_people`).

    Raises:
        ValueError: ``people`` whose ids repeat, whose tracks have other frames than ``track``, or which do not
            hold ``track``.
    """

    track: Track
    source: str = ""
    width: int = 0
    height: int = 0
    fps: float = 0.0
    truth: bool = False  # whether limbs are named _left/_right
    people: tuple[tuple[int, Track], ...] = ()

    def __post_init__(self):
        people = tuple((int(k), t) for k, t in self.people)
        object.__setattr__(self, "people", people)
        if not people:
            return
        ids = [k for k, _ in people]
        if len(set(ids)) != len(ids):
            raise ValueError(f"PosesFile.people has repeated ids {ids}")
        for k, t in people:
            if (
                not isinstance(t, Track)
                or len(t) != len(self.track)
                or not torch.equal(t.index.cpu(), self.track.index.cpu())
            ):
                raise ValueError(f"person {k} of PosesFile.people must be a Track with the frames of track")
        self.primary_id  # noqa: B018 -- raises when track is not among the people

    @property
    def part_names(self) -> tuple[str, ...]:
        return TRUTH_PARTS if self.truth else PARTS

    @property
    def primary_id(self) -> int:
        """The id of the primary person (0 for a file of one person)."""
        if not self.people:
            return 0
        for k, t in self.people:
            if t is self.track:
                return k
        for k, t in self.people:
            if _same_track(t, self.track):
                return k
        raise ValueError("PosesFile.people must hold the primary person (PosesFile.track)")

    def all_people(self) -> list[tuple[int, Track]]:
        """Every person as ``(id, Track)``: ``people``, or ``[(0, track)]`` for a file of one person."""
        return list(self.people) if self.people else [(0, self.track)]

    def person(self, id: int) -> Track:
        """The Track of person ``id``; raises ``KeyError`` for an id the file does not have."""
        for k, t in self.all_people():
            if k == int(id):
                return t
        raise KeyError(f"no person {id} (the file has {[k for k, _ in self.all_people()]})")


def _same_track(a: Track, b: Track) -> bool:
    """Whether two tracks hold the same present parts (the same rectangles where present)."""
    if not torch.equal(a.present.cpu().bool(), b.present.cpu().bool()):
        return False
    m = a.present.cpu().bool()
    return torch.equal(a.rects.ends().cpu()[m], b.rects.ends().cpu()[m])


def _num(x: float, nd: int = 3) -> float:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"non-finite value {x} in a pose")
    return round(x, nd)


def _frame_parts(t: Track, ends: torch.Tensor, f: int, names: Sequence[str]) -> dict:
    """``{part name: dict or None}`` of frame ``f`` of ``t`` (CPU float64; ``ends`` = ``t.rects.ends()``)."""
    parts = {}
    for p, name in enumerate(names):
        if not bool(t.present[f, p]):
            parts[name] = None
            continue
        parts[name] = {
            "ends": [
                [_num(ends[f, p, 0, 0]), _num(ends[f, p, 0, 1])],
                [_num(ends[f, p, 1, 0]), _num(ends[f, p, 1, 1])],
            ],
            "width": _num(t.rects.width[f, p]),
            "center": [_num(t.rects.center[f, p, 0]), _num(t.rects.center[f, p, 1])],
            "angle": _num(math.degrees(float(t.rects.angle[f, p])), 2),
            "length": _num(t.rects.length[f, p]),
            "score": _num(t.score[f, p], 5),
        }
    return parts


def to_dict(pf: PosesFile) -> dict:
    """The JSON-ready dict of a :class:`PosesFile` (``people`` only when it has more than one person)."""
    t = pf.track.to(device="cpu", dtype=torch.float64)
    ends = t.rects.ends()
    names = pf.part_names
    many = len(pf.people) > 1
    primary = pf.primary_id
    others = []
    if many:
        for k, tk in pf.people:
            tk = t if k == primary else tk.to(device="cpu", dtype=torch.float64)
            others.append((k, tk, ends if k == primary else tk.rects.ends()))
    frames = []
    for f in range(len(t)):
        parts = _frame_parts(t, ends, f, names)
        frame = {"index": int(t.index[f]), "parts": parts}
        if many:
            frame["people"] = [
                {"id": k, "parts": parts if k == primary else _frame_parts(tk, ek, f, names)} for k, tk, ek in others
            ]
        frames.append(frame)
    out = {
        "format": FORMAT,
        "source": str(pf.source),
        "width": int(pf.width),
        "height": int(pf.height),
        "fps": _num(pf.fps, 4),
        "parts": list(names),
    }
    if many:
        out["people"] = [k for k, _ in pf.people]
        out["primary"] = primary
    out["frames"] = frames
    return out


def write_poses(path: str | os.PathLike, pf: PosesFile) -> Path:
    """Write ``pf`` to ``path`` atomically (nothing half-written is ever left behind)."""
    text = json.dumps(to_dict(pf), separators=(",", ":"))
    write_text(path, text)
    return Path(path)


def _read_parts(fr_parts, names, f: int, ends, width, score, present) -> None:
    """Fill row ``f`` of the tensors from one frame's ``{part name: dict or None}``."""
    if not isinstance(fr_parts, dict):
        raise TypeError(f"'parts' must be an object, got {type(fr_parts).__name__}")
    for p, pname in enumerate(names):
        v = fr_parts.get(pname)
        if v is None:
            continue
        ends[f, p] = torch.tensor(v["ends"], dtype=torch.float64)
        width[f, p] = float(v["width"])
        score[f, p] = float(v.get("score", 1.0))
        present[f, p] = True


class _Rows:
    """The tensors of one person's track while a file is parsed."""

    def __init__(self, T: int):
        P = len(PARTS)
        self.ends = torch.zeros(T, P, 2, 2, dtype=torch.float64)
        self.width = torch.zeros(T, P, dtype=torch.float64)
        self.score = torch.zeros(T, P, dtype=torch.float64)
        self.present = torch.zeros(T, P, dtype=torch.bool)

    def read(self, fr_parts, names, f: int) -> None:
        _read_parts(fr_parts, names, f, self.ends, self.width, self.score, self.present)

    def track(self, index: torch.Tensor) -> Track:
        rects = Rects.from_ends(self.ends, self.width)
        return Track(rects.to(dtype=torch.float32), self.score.float(), self.present, index)


def _people_ids(d: dict, name: str) -> tuple[list[int], int] | None:
    """The top-level ``people`` ids and ``primary`` id, or ``None`` for a file of one person."""
    ids = d.get("people")
    if ids is None:
        return None
    if (
        not isinstance(ids, list)
        or len(ids) < 2
        or not all(isinstance(k, int) and not isinstance(k, bool) for k in ids)
        or len(set(ids)) != len(ids)
    ):
        raise InputError(f"{name}: 'people' must list two or more distinct integer person ids, got {ids!r}")
    primary = d.get("primary", ids[0])
    if primary not in ids or isinstance(primary, bool):
        raise InputError(f"{name}: 'primary' must be one of the ids in 'people' {ids}, got {primary!r}")
    return ids, primary


def from_dict(d: dict, name: str = "poses") -> PosesFile:
    """Parse a poses.json dict (one person or several); raises :class:`InputError` naming what is wrong."""
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise InputError(
            f"{name} is not a {FORMAT} file (format field is {d.get('format') if isinstance(d, dict) else None!r})"
        )
    names = d.get("parts")
    if list(names or []) == list(PARTS):
        truth = False
    elif list(names or []) == list(TRUTH_PARTS):
        truth = True
    else:
        raise InputError(f"{name}: 'parts' must list the 10 parts {list(PARTS)} (or their _left/_right names)")
    frames = d.get("frames")
    if not isinstance(frames, list):
        raise InputError(f"{name}: 'frames' must be a list")
    people = _people_ids(d, name)
    T = len(frames)
    main = _Rows(T)
    rows = {k: _Rows(T) for k in people[0]} if people else {}
    index = torch.zeros(T, dtype=torch.int64)
    for f, fr in enumerate(frames):
        try:
            index[f] = int(fr["index"])
            main.read(fr["parts"], names, f)
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise InputError(f"{name}: frame {f} is malformed ({type(e).__name__}: {e})") from None
        if not people:
            continue
        entries = fr.get("people")
        got = [e.get("id") if isinstance(e, dict) else None for e in entries] if isinstance(entries, list) else None
        if got != people[0]:
            raise InputError(
                f'{name}: frame {f} must list the people {people[0]} as \'people\': [{{"id": k, "parts": ...}}, ...] '
                f"in that order, got ids {got}"
            )
        for e in entries:
            try:
                rows[e["id"]].read(e["parts"], names, f)
            except (KeyError, TypeError, ValueError, RuntimeError) as err:
                raise InputError(
                    f"{name}: person {e['id']} of frame {f} is malformed ({type(err).__name__}: {err})"
                ) from None
    track = main.track(index)
    people_t: tuple[tuple[int, Track], ...] = ()
    if people:
        people_t = tuple((k, track if k == people[1] else rows[k].track(index)) for k in people[0])
    try:
        return PosesFile(
            track,
            str(d.get("source", "")),
            int(d.get("width", 0)),
            int(d.get("height", 0)),
            float(d.get("fps", 0.0)),
            truth,
            people_t,
        )
    except (TypeError, ValueError) as e:
        raise InputError(f"{name}: malformed header ({type(e).__name__}: {e})") from None


def read_poses(path: str | os.PathLike) -> PosesFile:
    """Read a poses.json file (prediction or ground truth)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"poses file not found: {path}")
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{path} is not valid JSON ({e.__class__.__name__}: {e})") from None
    return from_dict(d, str(path))
