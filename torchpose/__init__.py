"""torchpose: tensorised tracking of human pose in video by model building and detection.

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. IEEE PAMI 29(1), 2007.
"""

import os as _os

# Decoder chatter (FFmpeg's "moov atom not found", OpenCV warnings) would add lines to our one-line errors;
# users can still turn it on by setting these variables themselves.
_os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
_os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")

from torchpose.core.body import PARTS, Body
from torchpose.core.types import Candidates, Pose, Rects, Track

__version__ = "0.1.0"

__all__ = ["PARTS", "Body", "Candidates", "Pose", "Rects", "Track", "__version__"]
