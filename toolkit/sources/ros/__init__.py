"""ROS recordings: MCAP (ROS1 and ROS2 profiles), ROS1 bags and ROS2 bag folders as topotraj sources.

- :class:`RosRecording` — the :class:`~topotraj.toolkit.sources.base.Recording` protocol over one log;
- :func:`summarize_recording` — what ``topotraj inspect`` prints for one;
- :func:`decode_pointcloud2` / :func:`pointcloud2_to_xyzi` — PointCloud2 → numpy, no per-point Python.
"""

from .pointcloud2 import (
    CloudMessage,
    IntensitySpec,
    PointField,
    decode_pointcloud2,
    fit_intensity_scale,
    guess_intensity,
    pointcloud2_to_xyzi,
)
from .reader import LOCAL_CRS, RosRecording
from .summary import summarize_recording

__all__ = [
    "CloudMessage",
    "IntensitySpec",
    "LOCAL_CRS",
    "PointField",
    "RosRecording",
    "decode_pointcloud2",
    "fit_intensity_scale",
    "guess_intensity",
    "pointcloud2_to_xyzi",
    "summarize_recording",
]
