"""Foxglove MCAP export: the BEV, route, ground truth, predictions and LiDAR of a recording's frames as
Foxglove's own messages, so the Foxglove app shows them in its 3-D, Image and Map panels with no extension.

Encoding: protobuf with Foxglove's official schemas (``foxglove-schemas-protobuf``; :mod:`.foxglove_protobuf`)
by default, images and point clouds as raw bytes; ``encoding="json"`` writes the JSON messages with Foxglove's
JSON Schemas (vendored in ``topotraj.schemas``, folder ``foxglove``; bytes then base64). Messages are built as
dicts shaped like the JSON Schemas either way, so both encodings carry the same content.

With the recording's ``crs``, every frame also has the vehicle's ``foxglove.LocationFix`` (WGS84) and the route
and each model's modes as ``foxglove.GeoJSON`` (WGS84 lon/lat), which the Map panel draws (protobuf only: the
JSON Schemas of those two are not vendored).

Frames: ``map`` is UTM minus an origin (x east, y north, metres; the origin keeps coordinates small for
the 3-D view's float precision); ``base_link`` is the vehicle after ROS REP-103 (x forward, y left,
z up), so an ego point (x right, y forward) is (y, -x) there (:func:`ego_to_base_link`). Every message
of a frame is logged at the frame's own recording time.
"""

from __future__ import annotations

import base64
import colorsys
import json
import math
import os
import re
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np
from mcap.exceptions import UnsupportedCompressionError
from mcap.writer import CompressionType, Writer

from ..files import discard, make_parents, remove_made, writing
from ..version import TOOL_VERSION

MAP_FRAME = "map"
BASE_FRAME = "base_link"
METADATA_NAME = "topotraj"

TOPIC_TF = "/tf"
TOPIC_BEV = "/topotraj/bev"
TOPIC_ROUTE = "/topotraj/route"
TOPIC_GROUND_TRUTH = "/topotraj/ground_truth"
TOPIC_PREDICTION = "/topotraj/prediction/"  # + sanitised model name
TOPIC_LIDAR = "/topotraj/lidar"
TOPIC_FIX = "/topotraj/fix"
TOPIC_ROUTE_GEOJSON = "/topotraj/route_geojson"
TOPIC_PREDICTION_GEOJSON = "/topotraj/prediction_geojson/"  # + sanitised model name
ENCODINGS = ("protobuf", "json")

IMAGE_FORMATS = {"png": ".png", "jpeg": ".jpg", "webp": ".webp"}
"""Foxglove CompressedImage ``format`` → OpenCV encoder extension."""

# Foxglove enums (SceneUpdate.json, PointCloud.json)
LINE_STRIP = 0
DELETE_ALL = 1
FLOAT32 = 7

# RGBA in [0, 1]; the same hues as toolkit/eval/render.py
ROUTE_RGBA = (0.0, 120 / 255, 1.0, 1.0)  # blue
GT_RGBA = (230 / 255, 40 / 255, 40 / 255, 1.0)  # red
PAST_RGBA = (160 / 255, 160 / 255, 160 / 255, 1.0)  # grey
LABEL_RGBA = (1.0, 1.0, 1.0, 1.0)

ROUTE_THICKNESS_M, GT_THICKNESS_M, PAST_THICKNESS_M = 0.3, 0.2, 0.15
ROUTE_Z_M, PAST_Z_M, GT_Z_M, PRED_Z_M, LABEL_Z_M = 0.05, 0.08, 0.10, 0.15, 2.5
TEXT_SIZE_PX = 14.0  # scale-invariant text: font size in pixels

POINT_FIELDS = ("x", "y", "z", "intensity")
POINT_STRIDE = 4 * len(POINT_FIELDS)

_RESERVED_METADATA = ("tool_version", "origin_utm_x_m", "origin_utm_y_m", "map_frame", "base_link_frame")


# -- schemas -------------------------------------------------------------------------------------------
@cache
def schema_bytes(name: str) -> bytes:
    """The vendored Foxglove JSON Schema ``name`` ("SceneUpdate", "FrameTransform", …) as stored."""
    resource = resources.files("topotraj.schemas") / "foxglove" / f"{name}.json"
    if resource.is_file():
        return resource.read_bytes()
    import topotraj.schemas  # an installation whose package data the resource API does not see

    return (Path(topotraj.schemas.__file__).parent / "foxglove" / f"{name}.json").read_bytes()


@cache
def schema_title(name: str) -> str:
    """The schema's ``title`` ("foxglove.SceneUpdate"), which is the MCAP schema name."""
    return json.loads(schema_bytes(name))["title"]


# -- small pure pieces of messages ------------------------------------------------------------------------
def stamp(t_ns: int) -> dict[str, int]:
    """Foxglove ``time`` {sec, nsec} of a non-negative ns timestamp."""
    t_ns = int(t_ns)
    if t_ns < 0:
        raise ValueError(f"timestamp {t_ns} ns is before 1970; Foxglove times are unsigned")
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def yaw_quaternion(yaw: float) -> dict[str, float]:
    """Unit quaternion {x, y, z, w} of a rotation by ``yaw`` rad about +z (CCW seen from above)."""
    half = 0.5 * float(yaw)
    return {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)}


IDENTITY_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": yaw_quaternion(0.0)}


def ego_to_base_link(xy: np.ndarray) -> np.ndarray:
    """Ego metres (..., 2) as (x right, y forward) → REP-103 ``base_link`` (..., 2) as (x forward, y left)."""
    xy = np.asarray(xy, dtype=np.float64)
    if xy.shape[-1] != 2:
        raise ValueError(f"ego points must have shape (..., 2), got {xy.shape}")
    return np.stack([xy[..., 1], -xy[..., 0]], axis=-1)


def frame_transform(pose: np.ndarray, origin: np.ndarray, t_ns: int) -> dict:
    """foxglove.FrameTransform ``map`` → ``base_link`` of a UTM pose (3,) x, y (m), yaw (rad, 0 = east, CCW).

    Translation is the pose minus ``origin`` (2,) UTM x, y (m); the rotation turns base_link's +x
    (forward) to the heading, so a point 10 m ahead lands 10 m along (cos yaw, sin yaw) in ``map``.
    """
    pose = np.asarray(pose, dtype=np.float64).reshape(-1)
    origin = np.asarray(origin, dtype=np.float64).reshape(-1)
    if pose.shape != (3,) or origin.shape != (2,):
        raise ValueError(f"pose must be (3,) x, y, yaw and origin (2,) x, y; got {pose.shape} and {origin.shape}")
    if not np.isfinite(pose).all():
        raise ValueError(f"pose {pose.tolist()} is not finite")
    return {
        "timestamp": stamp(t_ns),
        "parent_frame_id": MAP_FRAME,
        "child_frame_id": BASE_FRAME,
        "translation": {"x": float(pose[0] - origin[0]), "y": float(pose[1] - origin[1]), "z": 0.0},
        "rotation": yaw_quaternion(pose[2]),
    }


def model_topic(model: str) -> str:
    """Topic of a model's predictions: lower case, every character other than a-z and 0-9 → "_"."""
    if not model:
        raise ValueError("a prediction's model name must not be empty")
    return TOPIC_PREDICTION + re.sub(r"[^a-z0-9]", "_", model.lower())


def finite_rows(xy: np.ndarray) -> np.ndarray:
    """(N, 2) points without the rows that hold a NaN or an infinity (padding)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return xy[np.isfinite(xy).all(axis=1)]


def _rgba(c: tuple[float, float, float, float]) -> dict[str, float]:
    return {"r": float(c[0]), "g": float(c[1]), "b": float(c[2]), "a": float(c[3])}


def mode_rgba(k: int, prob: float) -> tuple[float, float, float, float]:
    """Green for mode ``k``, the hue nudged ±0.04 per mode, alpha 0.3 + 0.7·prob."""
    step = (k + 1) // 2 * (1 if k % 2 else -1)  # 0, +1, -1, +2, -2, …
    r, g, b = colorsys.hsv_to_rgb(1 / 3 + 0.04 * step, 0.7, 0.8)
    return (r, g, b, 0.3 + 0.7 * prob)


def line_strip(ego_xy: np.ndarray, rgba: tuple[float, float, float, float], thickness_m: float, z_m: float) -> dict:
    """foxglove.LinePrimitive (LINE_STRIP) through ego points (N, 2) in metres (NaN rows dropped),
    drawn in base_link at height ``z_m``."""
    bl = ego_to_base_link(finite_rows(ego_xy))
    return {
        "type": LINE_STRIP,
        "pose": IDENTITY_POSE,
        "thickness": float(thickness_m),
        "scale_invariant": False,
        "points": [{"x": x, "y": y, "z": float(z_m)} for x, y in bl.tolist()],
        "color": _rgba(rgba),
        "colors": [],
        "indices": [],
    }


def text_label(bl_xyz: tuple[float, float, float], text: str, rgba: tuple[float, float, float, float]) -> dict:
    """foxglove.TextPrimitive, billboard, :data:`TEXT_SIZE_PX` pixels, at a base_link position (m)."""
    x, y, z = (float(v) for v in bl_xyz)
    pose = {"position": {"x": x, "y": y, "z": z}, "orientation": yaw_quaternion(0.0)}
    return {
        "pose": pose,
        "billboard": True,
        "font_size": TEXT_SIZE_PX,
        "scale_invariant": True,
        "color": _rgba(rgba),
        "text": text,
    }


def scene_entity(
    t_ns: int,
    entity_id: str,
    lines: list[dict],
    texts: list[dict] | None = None,
    metadata: dict[str, str] | None = None,
) -> dict:
    """foxglove.SceneEntity in base_link with no lifetime: it stays until the next one with the same id replaces it."""
    return {
        "timestamp": stamp(t_ns),
        "frame_id": BASE_FRAME,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,  # drawn where the vehicle was at t_ns, not dragged along with it
        "metadata": [{"key": str(k), "value": str(v)} for k, v in (metadata or {}).items()],
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": list(lines),
        "triangles": [],
        "texts": list(texts or []),
        "models": [],
    }


def scene_update(entities: list[dict]) -> dict:
    """foxglove.SceneUpdate that adds (or replaces) ``entities``."""
    return {"deletions": [], "entities": list(entities)}


def scene_clear(t_ns: int) -> dict:
    """foxglove.SceneUpdate that deletes every entity of its topic older than ``t_ns``."""
    return {"deletions": [{"timestamp": stamp(t_ns), "type": DELETE_ALL, "id": ""}], "entities": []}


def bev_image(bev: np.ndarray, t_ns: int, fmt: str = "png") -> dict:
    """foxglove.CompressedImage of a BEV (3, H, W) uint8 (intensity, height, density), drawn as
    toolkit/eval/render.py does: B = density, G = height, R = intensity, row 0 the farthest ahead.
    ``data`` is the encoded image's bytes (base64 only in the JSON encoding)."""
    b = np.asarray(bev)
    if b.ndim != 3 or b.shape[0] != 3:
        raise ValueError(f"BEV must have shape (3, H, W), got {b.shape}")
    if b.dtype != np.uint8:
        b = np.clip(b * 255, 0, 255).astype(np.uint8)
    img = np.ascontiguousarray(np.stack([b[2], b[1], b[0]], axis=-1))
    ok, buf = cv2.imencode(IMAGE_FORMATS[fmt], img)
    if not ok:
        raise ValueError(f"OpenCV could not encode the BEV as {fmt}")
    return {
        "timestamp": stamp(t_ns),
        "frame_id": BASE_FRAME,
        "data": buf.tobytes(),
        "format": fmt,
    }


def point_cloud(points: np.ndarray, t_ns: int) -> dict:
    """foxglove.PointCloud of a scan (N, 4) x right, y forward, z up (m), intensity [0, 1], in base_link:
    little-endian float32 x, y, z, intensity per point, 16 bytes apart (``data``: bytes)."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 4:
        raise ValueError(f"LiDAR points must have shape (N, 4), got {p.shape}")
    packed = np.empty((len(p), 4), dtype="<f4")
    packed[:, :2] = ego_to_base_link(p[:, :2])
    packed[:, 2:] = p[:, 2:]
    return {
        "timestamp": stamp(t_ns),
        "frame_id": BASE_FRAME,
        "pose": IDENTITY_POSE,
        "point_stride": POINT_STRIDE,
        "fields": [{"name": n, "offset": 4 * i, "type": FLOAT32} for i, n in enumerate(POINT_FIELDS)],
        "data": packed.tobytes(),
    }


# -- one frame ------------------------------------------------------------------------------------------
@dataclass
class ExportFrame:
    """One keyframe or sample to show. Ego metres are x right, y forward."""

    t_ns: int
    """The recording's own timestamp of this keyframe/sample, ns since the epoch."""
    pose: np.ndarray
    """(3,) UTM x, y (m), yaw (rad, 0 = east, CCW)."""
    route: np.ndarray
    """(R, 2) local route, ego metres, near → far including the part behind; NaN rows are padding."""
    predictions: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    """Model name → (modes (K, T, 2) ego metres, probabilities (K,))."""
    bev: np.ndarray | None = None
    """(3, H, W) uint8 intensity, height, density."""
    future: np.ndarray | None = None
    """(F, 2) ground truth, ego metres, near → far (evaluation only)."""
    past: np.ndarray | None = None
    """(P, 2) previous keyframes, ego metres, nearest first, NaN padded."""
    points: np.ndarray | None = None
    """(N, 4) LiDAR scan: x right, y forward, z up (m), intensity [0, 1]."""
    label: str = ""
    """Shown as text above the vehicle ("sample 12", "keyframe 40")."""


def route_update(frame: ExportFrame) -> dict:
    """SceneUpdate of the route (blue, 0.3 m) and the frame's label above the vehicle."""
    texts = [text_label((0.0, 0.0, LABEL_Z_M), frame.label, LABEL_RGBA)] if frame.label else []
    line = line_strip(frame.route, ROUTE_RGBA, ROUTE_THICKNESS_M, ROUTE_Z_M)
    return scene_update([scene_entity(frame.t_ns, "route", [line], texts, {"label": frame.label})])


def ground_truth_update(frame: ExportFrame) -> dict | None:
    """SceneUpdate of the future (red) and the past (grey); None when the frame has neither."""
    lines = []
    if frame.future is not None:
        lines.append(line_strip(frame.future, GT_RGBA, GT_THICKNESS_M, GT_Z_M))
    if frame.past is not None:
        lines.append(line_strip(frame.past, PAST_RGBA, PAST_THICKNESS_M, PAST_Z_M))
    if not lines:
        return None
    return scene_update([scene_entity(frame.t_ns, "ground_truth", lines, [], {"label": frame.label})])


def prediction_update(model: str, modes: np.ndarray, probs: np.ndarray, t_ns: int, label: str = "") -> dict:
    """SceneUpdate of one model's K modes (K, T, 2) ego metres with probabilities (K,): a green line per
    mode, 0.1 + 0.4·p m thick and 0.3 + 0.7·p opaque, and the probability as text at its last point."""
    modes = np.asarray(modes, dtype=np.float64)
    probs = np.asarray(probs, dtype=np.float64).reshape(-1)
    if modes.ndim != 3 or modes.shape[-1] != 2 or probs.shape != (modes.shape[0],):
        raise ValueError(f"model {model!r}: modes must be (K, T, 2) and probabilities (K,); got {modes.shape} and {probs.shape}")
    lines, texts = [], []
    for k, (mode, prob) in enumerate(zip(modes, probs)):
        xy = finite_rows(mode)
        if len(xy) == 0:
            continue
        p = float(np.clip(prob, 0.0, 1.0)) if np.isfinite(prob) else 0.0
        rgba = mode_rgba(k, p)
        lines.append(line_strip(xy, rgba, 0.1 + 0.4 * p, PRED_Z_M))
        end = ego_to_base_link(xy[-1])
        texts.append(text_label((end[0], end[1], PRED_Z_M + 0.5), f"{float(prob):.2f}", (*rgba[:3], 1.0)))
    meta = {"model": model, "label": label, "modes": str(len(lines))}
    return scene_update([scene_entity(t_ns, "prediction", lines, texts, meta)])


# -- on a map (WGS84) -------------------------------------------------------------------------------------
def _hex(c: tuple[float, float, float, float]) -> str:
    return "#" + "".join(f"{int(round(255 * float(v))):02x}" for v in c[:3])


def location_fix(lat: float, lon: float, t_ns: int) -> dict:
    """foxglove.LocationFix at WGS84 ``lat``, ``lon`` (deg): no altitude, covariance unknown."""
    return {
        "timestamp": stamp(t_ns),
        "frame_id": BASE_FRAME,
        "latitude": float(lat),
        "longitude": float(lon),
        "altitude": 0.0,
        "position_covariance": [0.0] * 9,
        "position_covariance_type": 0,  # UNKNOWN
    }


def _line_feature(lonlat: np.ndarray, name: str, rgba: tuple[float, float, float, float], weight: float) -> dict:
    style = {"color": _hex(rgba), "opacity": round(float(rgba[3]), 3), "weight": weight}
    coords = [[round(float(lon), 9), round(float(lat), 9)] for lon, lat in lonlat]
    return {
        "type": "Feature",
        "properties": {"name": name, "style": style},
        "geometry": {"type": "LineString", "coordinates": coords},
    }


def geojson_message(features: list[dict]) -> dict:
    """foxglove.GeoJSON: a FeatureCollection (RFC 7946, WGS84 lon/lat) as text."""
    return {"geojson": json.dumps({"type": "FeatureCollection", "features": features}, separators=(",", ":"))}


def map_messages(frame: ExportFrame, pose: np.ndarray, crs: str, t_ns: int) -> list[tuple[str, str, dict]]:
    """The frame on a map: the vehicle's LocationFix, the route and each model's modes as GeoJSON (WGS84),
    all projected from ``crs`` in one pyproj call."""
    from ..geo import ego_to_world, utm_to_wgs84

    lines = [("route", finite_rows(frame.route))]
    for model, (modes, _) in frame.predictions.items():
        lines += [(model, finite_rows(m)) for m in np.asarray(modes, np.float64)]
    world = [pose[None, :2]] + [ego_to_world(xy, pose) for _, xy in lines]
    latlon = utm_to_wgs84(np.concatenate(world), crs)
    lonlat = np.split(latlon[:, ::-1], np.cumsum([len(w) for w in world])[:-1])
    out = [(TOPIC_FIX, "LocationFix", location_fix(latlon[0, 0], latlon[0, 1], t_ns))]
    route = [_line_feature(lonlat[1], "route", ROUTE_RGBA, 4.0)] if len(lonlat[1]) >= 2 else []
    out.append((TOPIC_ROUTE_GEOJSON, "GeoJSON", geojson_message(route)))
    at = 2
    for model, (modes, probs) in frame.predictions.items():
        feats = []
        for k, prob in enumerate(np.asarray(probs, np.float64).reshape(-1)):
            p = float(np.clip(prob, 0.0, 1.0)) if np.isfinite(prob) else 0.0
            if len(lonlat[at + k]) >= 2:
                feats.append(
                    _line_feature(lonlat[at + k], f"{model} mode {k} p={float(prob):.2f}", mode_rgba(k, p), 2.0 + 3.0 * p)
                )
        at += len(modes)
        topic = TOPIC_PREDICTION_GEOJSON + model_topic(model)[len(TOPIC_PREDICTION) :]
        out.append((topic, "GeoJSON", geojson_message(feats)))
    return out


# -- the file -------------------------------------------------------------------------------------------
def _open_writer(stream) -> tuple[Writer, str]:
    """A chunked MCAP writer with the best compression this installation has: zstd, lz4, else none."""
    for compression in (CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE):
        try:
            return Writer(stream, compression=compression), compression.name.lower()
        except UnsupportedCompressionError:
            continue
    raise AssertionError("unreachable: uncompressed chunks need no library")


class FoxgloveExport:
    """Context manager that writes one MCAP of :class:`ExportFrame` s for the Foxglove app.

    The file appears at ``path`` only when the export closes cleanly (it is written beside it under a
    temporary name and renamed); an exception inside the ``with`` removes the temporary file.

    ``origin`` (2,) UTM x, y (m) is subtracted from every pose so ``map`` has small coordinates
    (default: the first frame's pose). It is stored, with ``metadata``, in the MCAP metadata record
    "topotraj". ``image`` is the BEV's compression: "png" (lossless), "jpeg" or "webp". ``encoding``:
    "protobuf" (Foxglove's official protobuf schemas, the default) or "json" (Foxglove's JSON Schemas). ``crs``:
    the projected CRS of the poses (e.g. "EPSG:32632"); with it, and protobuf, every frame also gets the vehicle's
    LocationFix and the route and predictions as GeoJSON for the Map panel.
    """

    def __init__(
        self,
        path: Path | str,
        origin: np.ndarray | None = None,
        metadata: dict[str, str] | None = None,
        image: str = "png",
        encoding: str = "protobuf",
        crs: str | None = None,
        option: str = "",
    ) -> None:
        if image not in IMAGE_FORMATS:
            raise ValueError(f"image format {image!r} is not one of {sorted(IMAGE_FORMATS)}")
        if encoding not in ENCODINGS:
            raise ValueError(f"encoding {encoding!r} is not one of {list(ENCODINGS)}")
        self.path = Path(path)
        self.image = image
        self.encoding = encoding
        self.crs = crs or None
        if encoding == "protobuf":
            from . import foxglove_protobuf  # fails here, before a file is opened, where the package is missing

            self._pb = foxglove_protobuf
        self._origin: np.ndarray | None = None
        if origin is not None:
            self._origin = np.asarray(origin, dtype=np.float64).reshape(-1)
            if self._origin.shape != (2,) or not np.isfinite(self._origin).all():
                raise ValueError(f"origin must be a finite (2,) UTM x, y, got {np.asarray(origin).tolist()}")
        self._metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        clash = sorted(set(self._metadata) & set(_RESERVED_METADATA))
        if clash:
            raise ValueError(f"metadata keys {clash} are written by the exporter itself; rename them")
        self._option = option
        self._tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self._made: list[Path] = []
        try:
            with writing(self.path, option):
                self._made = make_parents(self.path)
                self._stream = open(self._tmp, "wb")
        except BaseException:
            remove_made(self._made)
            raise
        try:
            with writing(self.path, option):
                self._writer, self.compression = _open_writer(self._stream)
                self._writer.start(profile="", library=f"topotraj {TOOL_VERSION}")
        except BaseException:
            self._discard()
            raise
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._counts: dict[str, int] = {}
        self._model_of_topic: dict[str, str] = {}
        self._shown: set[str] = set()  # SceneUpdate topics whose latest message shows entities
        self._closed = False

    # -- writing --------------------------------------------------------------------------------------
    def _channel(self, topic: str, schema: str) -> int:
        if topic not in self._channel_ids:
            if schema not in self._schema_ids:
                if self.encoding == "protobuf":
                    name, enc, data = self._pb.full_name(schema), "protobuf", self._pb.schema_data(schema)
                else:
                    name, enc, data = schema_title(schema), "jsonschema", schema_bytes(schema)
                self._schema_ids[schema] = self._writer.register_schema(name=name, encoding=enc, data=data)
            self._channel_ids[topic] = self._writer.register_channel(
                topic=topic, message_encoding=self.encoding, schema_id=self._schema_ids[schema]
            )
        return self._channel_ids[topic]

    def _encode(self, schema: str, message: dict) -> bytes:
        if self.encoding == "protobuf":
            return self._pb.to_protobuf(schema, message).SerializeToString()
        if isinstance(message.get("data"), bytes):  # JSON carries bytes as base64
            message = {**message, "data": base64.b64encode(message["data"]).decode("ascii")}
        return json.dumps(message, separators=(",", ":"), allow_nan=False).encode("utf-8")

    def _publish(self, topic: str, schema: str, message: dict, t_ns: int) -> None:
        data = self._encode(schema, message)
        channel = self._channel(topic, schema)
        seq = self._counts.get(topic, 0)
        self._writer.add_message(channel_id=channel, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq)
        self._counts[topic] = seq + 1

    def _scene_topics(self, frame: ExportFrame) -> dict[str, dict]:
        """Every SceneUpdate of a frame by topic, except the route (always there)."""
        out: dict[str, dict] = {}
        gt = ground_truth_update(frame)
        if gt is not None:
            out[TOPIC_GROUND_TRUTH] = gt
        for model, (modes, probs) in frame.predictions.items():
            topic = model_topic(model)
            other = self._model_of_topic.setdefault(topic, model)
            if other != model or topic in out:
                raise ValueError(f"models {other!r} and {model!r} share the topic {topic}; rename one")
            out[topic] = prediction_update(model, modes, probs, frame.t_ns, frame.label)
        return out

    def write(self, frame: ExportFrame) -> None:
        """Append one frame: /tf, BEV, route, ground truth, one topic per model, LiDAR, all at ``frame.t_ns``.

        A scene topic that showed something in the previous frame but has nothing in this one (a
        model missing, no ground truth) gets a deletion, so nothing from an old frame lingers.
        """
        if self._closed:
            raise ValueError(f"the export to {self.path} is closed")
        with writing(self.path, self._option):
            self._write(frame)

    def _write(self, frame: ExportFrame) -> None:
        t_ns = int(frame.t_ns)
        stamp(t_ns)  # rejects negative times before anything is written
        pose = np.asarray(frame.pose, dtype=np.float64).reshape(-1)
        if self._origin is None:
            if pose.shape != (3,) or not np.isfinite(pose).all():
                raise ValueError(f"pose must be a finite (3,) x, y, yaw, got {pose.tolist()}")
            self._origin = pose[:2].copy()
        # build every message first, so a bad array fails before any message of the frame is written
        tf = frame_transform(pose, self._origin, t_ns)
        messages: list[tuple[str, str, dict]] = [(TOPIC_TF, "FrameTransform", tf)]
        if frame.bev is not None:
            messages.append((TOPIC_BEV, "CompressedImage", bev_image(frame.bev, t_ns, self.image)))
        messages.append((TOPIC_ROUTE, "SceneUpdate", route_update(frame)))
        scenes = self._scene_topics(frame)
        for topic in sorted(self._shown - set(scenes), key=lambda t: (t != TOPIC_GROUND_TRUTH, t)):
            scenes[topic] = scene_clear(t_ns)
        for topic, update in scenes.items():
            messages.append((topic, "SceneUpdate", update))
        if frame.points is not None:
            messages.append((TOPIC_LIDAR, "PointCloud", point_cloud(frame.points, t_ns)))
        if self.crs is not None and self.encoding == "protobuf":
            messages += map_messages(frame, pose, self.crs, t_ns)
        for topic, schema, message in messages:
            self._publish(topic, schema, message, t_ns)
        self._shown = {topic for topic, update in scenes.items() if update["entities"]}

    # -- closing --------------------------------------------------------------------------------------
    def _record(self) -> dict[str, str]:
        origin = ("", "") if self._origin is None else (repr(float(self._origin[0])), repr(float(self._origin[1])))
        return {
            **self._metadata,
            "tool_version": TOOL_VERSION,
            "origin_utm_x_m": origin[0],
            "origin_utm_y_m": origin[1],
            "map_frame": (
                "map = UTM minus (origin_utm_x_m, origin_utm_y_m): x east, y north, metres; the UTM zone is "
                "not recorded here (the exporter works in whatever projected CRS the poses use)"
            ),
            "base_link_frame": "REP-103 vehicle: x forward, y left, z up; ego (x right, y forward) -> (y, -x)",
        }

    def _discard(self) -> None:
        self._closed = True
        try:
            self._stream.close()
        except OSError:  # the buffer's flush fails again the way the write did
            pass
        finally:
            discard(self._tmp)
            remove_made(self._made)

    def close(self) -> dict[str, int]:
        """Finish the file and move it to ``path``; messages written per topic. Safe to call twice.
        A failed write (full disk, read-only folder) is one :class:`OutputError` and leaves nothing."""
        if not self._closed:
            try:
                with writing(self.path, self._option):
                    self._writer.add_metadata(METADATA_NAME, self._record())
                    self._writer.finish()
                    self._stream.close()
                    os.replace(self._tmp, self.path)
            except BaseException:
                self._discard()
                raise
            self._closed = True
        return dict(self._counts)

    def abort(self) -> None:
        """Drop the export: the temporary file is deleted and nothing appears at ``path``."""
        if not self._closed:
            self._discard()

    def __enter__(self) -> FoxgloveExport:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
