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
"""

from __future__ import annotations

import json
import math
import os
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
    """A poses.json file in memory: the track (input-pixel coordinates) and its metadata."""

    track: Track
    source: str = ""
    width: int = 0
    height: int = 0
    fps: float = 0.0
    truth: bool = False  # whether limbs are named _left/_right

    @property
    def part_names(self) -> tuple[str, ...]:
        return TRUTH_PARTS if self.truth else PARTS


def _num(x: float, nd: int = 3) -> float:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"non-finite value {x} in a pose")
    return round(x, nd)


def to_dict(pf: PosesFile) -> dict:
    """The JSON-ready dict of a :class:`PosesFile`."""
    t = pf.track.to(device="cpu", dtype=torch.float64)
    ends = t.rects.ends()
    names = pf.part_names
    frames = []
    for f in range(len(t)):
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
        frames.append({"index": int(t.index[f]), "parts": parts})
    return {
        "format": FORMAT,
        "source": str(pf.source),
        "width": int(pf.width),
        "height": int(pf.height),
        "fps": _num(pf.fps, 4),
        "parts": list(names),
        "frames": frames,
    }


def write_poses(path: str | os.PathLike, pf: PosesFile) -> Path:
    """Write ``pf`` to ``path`` atomically (nothing half-written is ever left behind)."""
    text = json.dumps(to_dict(pf), separators=(",", ":"))
    write_text(path, text)
    return Path(path)


def from_dict(d: dict, name: str = "poses") -> PosesFile:
    """Parse a poses.json dict; raises :class:`InputError` naming what is wrong."""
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
    T, P = len(frames), len(PARTS)
    ends = torch.zeros(T, P, 2, 2, dtype=torch.float64)
    width = torch.zeros(T, P, dtype=torch.float64)
    score = torch.zeros(T, P, dtype=torch.float64)
    present = torch.zeros(T, P, dtype=torch.bool)
    index = torch.zeros(T, dtype=torch.int64)
    for f, fr in enumerate(frames):
        try:
            index[f] = int(fr["index"])
            for p, pname in enumerate(names):
                v = fr["parts"].get(pname)
                if v is None:
                    continue
                ends[f, p] = torch.tensor(v["ends"], dtype=torch.float64)
                width[f, p] = float(v["width"])
                score[f, p] = float(v.get("score", 1.0))
                present[f, p] = True
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise InputError(f"{name}: frame {f} is malformed ({type(e).__name__}: {e})") from None
    rects = Rects.from_ends(ends, width)
    track = Track(rects.to(dtype=torch.float32), score.float(), present, index)
    return PosesFile(
        track,
        str(d.get("source", "")),
        int(d.get("width", 0)),
        int(d.get("height", 0)),
        float(d.get("fps", 0.0)),
        truth,
    )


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
