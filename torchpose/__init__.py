"""torchpose: tensorised tracking of human pose in video by model building and detection.

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. IEEE PAMI 29(1), 2007.
"""

from .body import PARTS, Body
from .types import Candidates, Pose, Rects, Track

__version__ = "0.1.0"

__all__ = ["PARTS", "Body", "Candidates", "Pose", "Rects", "Track", "__version__"]
