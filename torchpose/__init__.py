"""torchpose: tensorised tracking of human pose in video by model building and detection.

The pipeline, top to bottom (each a sub-package): :mod:`torchpose.core` (types, body, config), :mod:`torchpose.ops`
(batched primitives), :mod:`torchpose.model` (appearance, potentials, inference, motion), :mod:`torchpose.stage1`
(model building), :mod:`torchpose.stage2` (detection), :mod:`torchpose.temporal` (inference across frames), with
:mod:`torchpose.io` and :mod:`torchpose.eval` beside them, :mod:`torchpose.train` (training the learned part maps)
and :class:`Tracker` on top; :mod:`torchpose.api` is the public API of the batched pieces.

Example:
    >>> import torchpose
    >>> torchpose.load("track", ["video=clip.mp4"]).variant.name
    'mode_parent'

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. IEEE PAMI 29(1), 2007.
"""

import os as _os

# Decoder chatter (FFmpeg's "moov atom not found", OpenCV warnings) would add lines to our one-line errors;
# users can still turn it on by setting these variables themselves.
_os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
_os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")

from torchpose.core.body import PARTS, Body  # noqa: E402
from torchpose.core.config import PipelineConfig, TrackConfig, load  # noqa: E402
from torchpose.core.types import Candidates, Pose, Rects, Track  # noqa: E402

__version__ = "0.2.0"

__all__ = [
    "PARTS",
    "Body",
    "Candidates",
    "PipelineConfig",
    "Pose",
    "Rects",
    "Track",
    "TrackConfig",
    "Tracker",
    "load",
    "__version__",
]


def __getattr__(name: str):
    if name == "Tracker":  # imported on first use: it pulls in every stage, OpenCV and tqdm
        from torchpose.tracker import Tracker

        return Tracker
    raise AttributeError(f"module 'torchpose' has no attribute {name!r}")
