"""``pandar_msgs/PandarScan`` → points, with ``hydra4`` (``topotraj[hesai]``) for the Pandar XT32 and OT128.

hydra4 (MapIV, Apache-2.0) is the one Hesai packet decoder on the package index: numpy + pypcd4, the
XT32 (UDP protocol 6.1) and OT128 (1.4) only, decoding in a Python loop (about 0.5 s per XT32 scan on a
loaded 2-vCPU VM). On the real XT32 recording in shared/ it reproduces the nebula driver's cloud of the
same packets to 2 µm (docs/input-handling.md). The model is read from each packet's protocol version;
packets of other Hesai models (Pandar40P/64/QT/AT…) are refused with one line: record the driver's
PointCloud2 instead.

One PandarScan message is one revolution. hydra4 keeps state across messages (it cuts frames where the
azimuth wraps); a fresh decoder per message and the points it still holds at the end give exactly the
message's revolution. In dual-return mode hydra4 keeps one return per firing (the XT32's even blocks),
where nebula also keeps the second return when it differs (3.5 % more points on that recording).

Frame: hydra4 (as the Hesai manuals and the nebula cloud above) gives Hesai's native frame: y forward
(azimuth 0°), x right, z up, azimuth clockwise seen from above. The scan path expects the ROS sensor frame,
x forward, y left, z up (REP 103, as velodyne-decoder and ouster-sdk give), so points are turned by +90°
about z: (x, y, z) → (y, −x, z). Intensity: the 0–255 reflectivity byte.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ....errors import SourceError
from . import HESAI, require

INTENSITY_MAX = 255.0
"""Hesai reflectivity is one byte, 0–255."""

PROTOCOLS = {(6, 1): "PandarXT32", (1, 4): "PandarOT128"}
"""UDP protocol version (major, minor) of a packet → the hydra4 model that decodes it."""

HESAI_NATIVE_TO_ROS = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
"""3 × 3 rotation taking Hesai's native frame (x right, y forward) to the ROS sensor frame (x forward, y left)."""


def protocol(data: Any) -> tuple[int, int] | None:
    """(major, minor) UDP protocol version of one Pandar packet, or None where it lacks the 0xEE 0xFF start."""
    b = bytes(np.asarray(data[:4], dtype=np.uint8))
    if len(b) < 4 or b[0] != 0xEE or b[1] != 0xFF:
        return None
    return b[2], b[3]


def refusal(topic: str, why: str) -> str:
    """One line: the packets on ``topic`` cannot be decoded here (``why``) and what to record instead."""
    return (
        f"{topic}: raw Hesai packets {why} cannot be decoded here (hydra4 decodes the Pandar XT32 and OT128 only); "
        "record the driver's decoded sensor_msgs/PointCloud2 (e.g. nebula's /pandar_points) and ingest that"
    )


class HesaiDecoder:
    """Decodes the PandarScan messages of one topic (the model found from the first packet of each message)."""

    intensity_max = INTENSITY_MAX

    def __init__(self, topic: str, msgtype: str, model: str | None = None) -> None:
        self.hydra4 = require(HESAI, topic, msgtype)
        self.topic = topic
        self.model_flag = model
        self.model: str | None = None
        self.protocol: tuple[int, int] | None = None

    def decode(self, msg: Any) -> np.ndarray:
        """(N, 4) float32 x, y, z (m, ROS sensor frame), raw intensity 0–255 of one PandarScan message."""
        if not len(msg.packets):
            return np.zeros((0, 4), np.float32)
        proto = protocol(msg.packets[0].data)
        model = PROTOCOLS.get(proto) if proto is not None else None
        if model is None:
            why = "without the 0xEE 0xFF packet start" if proto is None else f"of UDP protocol {proto[0]}.{proto[1]}"
            raise SourceError(refusal(self.topic, why))
        self.model, self.protocol = model, proto
        Hydra = self.hydra4.Hydra
        hydra = Hydra(model=Hydra.Model[model])
        try:
            clouds = [pc.numpy(("x", "y", "z", "intensity")) for pc in hydra.to_pypcd4(msg)]
        except ValueError as e:  # hydra4's refusal of a packet (bad start, protocol, return mode)
            raise SourceError(refusal(self.topic, f"({e})")) from None
        # The points after the last azimuth wrap, which hydra4 holds for the next message (its `arrays`).
        held = [np.stack([a[f] for f in ("x", "y", "z", "intensity")], axis=1) for a in hydra.arrays if len(a)]
        parts = [c for c in clouds + held if len(c)]
        if not parts:
            return np.zeros((0, 4), np.float32)
        pts = np.concatenate(parts).astype(np.float32)
        xyz = pts[:, :3] @ HESAI_NATIVE_TO_ROS.T.astype(np.float32)
        return np.ascontiguousarray(np.column_stack([xyz, pts[:, 3]]), dtype=np.float32)

    def note(self) -> dict:
        import importlib.metadata

        return {
            "vendor": "hesai",
            "decoder": f"hydra4 {importlib.metadata.version('hydra4')}",
            "model": self.model,
            "model_source": "packet protocol version",
            "protocol": None if self.protocol is None else f"{self.protocol[0]}.{self.protocol[1]}",
            "frame": "Hesai native (x right, y forward) turned +90° about z to x forward, y left",
        }
