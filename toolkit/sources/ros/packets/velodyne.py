"""``velodyne_msgs/VelodyneScan`` → points, with ``velodyne-decoder`` (``topotraj[velodyne]``).

One VelodyneScan message is one revolution (the driver cuts the packet stream by azimuth), so one message
is one scan. The model is read from the packets' factory bytes (VLP-16, Puck Hi-Res / Lite, VLP-32A/B/C,
HDL-32E, VLS-128, Alpha Prime) and the decoder's own calibration for it is used; the HDL-64E's packets do
not name it, so it needs ``--lidar-model HDL-64E`` (with the decoder's bundled generic S3 calibration,
which is not the sensor's own). Both returns of a dual-return sensor are kept.

Frame: velodyne-decoder gives points in the driver's ``velodyne`` frame, x forward, y left, z up, metres,
the frame the ROS driver's clouds are in (the nebula driver's cloud of the same packets coincides with it:
median nearest-neighbour distance 7 mm, docs/input-handling.md). Intensity: the calibrated 0–255 return
strength.
"""

from __future__ import annotations

import importlib.metadata
from typing import Any

import numpy as np

from ....errors import SourceError
from . import VELODYNE, require

INTENSITY_MAX = 255.0
"""Velodyne intensity is calibrated return strength 0–255."""

MODEL_ALIASES = {"HDL64E": "HDL64E_S3", "VLP16HIRES": "PuckHiRes", "VLP16LITE": "PuckLite", "ALPHAPRIME": "AlphaPrime"}
"""``--lidar-model`` spellings (upper case, without ``-``/``_``/spaces) that are not a decoder model name."""

HDL64E_CALIBRATION = {
    "HDL64E_S1": "HDL-64E_S1-utexas.yml",
    "HDL64E_S2": "HDL-64E_S2.1-sztaki.yml",
    "HDL64E_S3": "HDL-64E_S3-VeloView.yml",
}
"""The calibration file velodyne-decoder bundles for each HDL-64E generation (the only models it has no
built-in calibration for)."""


def _key(name: str) -> str:
    return "".join(c for c in name.upper() if c.isalnum())


def model_names(vd: Any) -> list[str]:
    return list(vd.Model.__members__)


def resolve_model(vd: Any, name: str, topic: str) -> Any:
    """The decoder's ``Model`` for a ``--lidar-model`` spelling ("VLP-16", "vlp16", "HDL-64E", "VLS-128"…)."""
    members = vd.Model.__members__
    by_key = {_key(m): m for m in members}
    key = _key(name)
    member = by_key.get(key) or by_key.get(_key(MODEL_ALIASES.get(key, "")))
    if member is None:
        raise SourceError(
            f"--lidar-model {name!r} is not a Velodyne model velodyne-decoder knows (for {topic}); use one of "
            f"{', '.join(members)} (e.g. VLP-16, VLP-32C, HDL-32E, HDL-64E, VLS-128)"
        )
    return members[member]


class VelodyneDecoder:
    """Decodes the VelodyneScan messages of one topic.

    Args:
        topic: the packet topic (for messages).
        msgtype: its message type (for messages).
        model: ``--lidar-model`` (None: read from the packets).
    """

    intensity_max = INTENSITY_MAX

    def __init__(self, topic: str, msgtype: str, model: str | None = None) -> None:
        self.vd = vd = require(VELODYNE, topic, msgtype)
        self.topic = topic
        kw: dict[str, Any] = {}
        if model is not None:
            m = resolve_model(vd, model, topic)
            kw["model"] = m
            calib = HDL64E_CALIBRATION.get(m.name)
            if calib is not None:
                kw["calibration"] = vd.get_bundled_calibration(calib)
        self.model_flag = model
        self._decoder = vd.ScanDecoder(vd.Config(**kw))

    def decode(self, msg: Any) -> np.ndarray:
        """(N, 4) float32 x, y, z (m, sensor frame), raw intensity 0–255 of one VelodyneScan message."""
        vd = self.vd
        packets = vd.PacketVector()
        for p in msg.packets:
            stamp = float(p.stamp.sec) + 1e-9 * float(p.stamp.nanosec)
            packets.append(vd.VelodynePacket(stamp, np.asarray(p.data, dtype=np.uint8)))
        if len(packets) == 0:
            return np.zeros((0, 4), np.float32)
        try:
            _, pts = self._decoder.decode(packets)
        except RuntimeError as e:  # what the decoder raises on packets of a model it cannot tell or decode
            hint = (
                "pass --lidar-model (HDL-64E packets do not name their model)"
                if self.model_flag is None
                else f"check --lidar-model {self.model_flag}"
            )
            raise SourceError(
                f"{self.topic}: velodyne-decoder cannot decode these packets ({str(e).strip().rstrip('.')}); {hint}"
            ) from None
        return np.ascontiguousarray(pts[:, :4], dtype=np.float32)

    def note(self) -> dict:
        """What the decoder found: model (from the packets or the flag), return mode, library version."""
        d = self._decoder
        model = getattr(d.model_id, "name", None) if d.model_id is not None else None
        mode = getattr(d.return_mode, "name", None) if d.return_mode is not None else None
        return {
            "vendor": "velodyne",
            "decoder": f"velodyne-decoder {importlib.metadata.version('velodyne-decoder')}",
            "model": model,
            "model_source": "--lidar-model" if self.model_flag else "packets",
            "return_mode": mode,
        }
