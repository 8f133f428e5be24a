"""Raw message access to MCAP files, ROS1 bags and ROS2 bag folders behind one small interface: the names
the rest of :mod:`topotraj.toolkit.sources.ros` (and older imports) use, from the modules that hold them.

- :mod:`.base` — :class:`Backend` (the ABC), :class:`RawMessage`, :class:`TopicInfo`, :func:`header_stamp`,
  :func:`guarded` (the one loop that turns a library's error into a one-line :class:`SourceError`);
- :mod:`.bag_backend` — :class:`RosbagsBackend` (rosbags' ``AnyReader``: ROS1 bags, ROS2 bag folders and
  ``.db3`` files, ROS2-profile MCAP with a complete summary) and :class:`SalvagedBagBackend`;
- :mod:`.mcap_backend` — :class:`McapBackend` (the ``mcap`` reader: ROS1-profile MCAP, files without a
  usable summary, damaged ones) and :func:`read_head`;
- :mod:`.open` — :func:`sniff_format` and :func:`open_backend`, which picks one of them.

Both backends yield messages as :class:`RawMessage` (bytes, not decoded) in log-time order where the file
has an index, so callers can skip what they do not need without paying for deserialisation.
"""

from __future__ import annotations

from ...errors import reason
from .bag_backend import RosbagsBackend, SalvagedBagBackend
from .base import Backend, RawMessage, TopicInfo, guarded, header_stamp, normalize_msgtype
from .mcap_backend import McapBackend, McapHead, read_head, summary_gaps
from .open import open_backend, sniff_format

__all__ = [
    "Backend",
    "McapBackend",
    "McapHead",
    "RawMessage",
    "RosbagsBackend",
    "SalvagedBagBackend",
    "TopicInfo",
    "guarded",
    "header_stamp",
    "normalize_msgtype",
    "open_backend",
    "read_head",
    "reason",
    "sniff_format",
    "summary_gaps",
]
