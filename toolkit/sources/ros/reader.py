"""``RosRecording``: the :class:`~topotraj.toolkit.sources.base.Recording` protocol over ROS logs.

Reads ``.mcap`` (ROS2 CDR and ROS1 profiles, indexed or not), ROS1 ``.bag`` (any chunk compression) and
ROS2 bag folders (sqlite3 or mcap storage). Topics are found by message type and can be overridden:

- LiDAR: ``sensor_msgs/PointCloud2`` (the busiest one);
- pose, first that works: ``sensor_msgs/NavSatFix`` (+ ``sensor_msgs/Imu`` orientation for the heading) →
  UTM; ``/tf`` (a world frame such as ``map``/``world`` → the moving body) → local metric frame;
  ``nav_msgs/Odometry`` → local metric frame. Local tracks have ``crs = "LOCAL"`` and say which frame in
  ``meta["local_frame"]``: they are not georeferenced, so a map must be given in that same frame;
- LiDAR extrinsics from ``/tf_static`` (cloud frame → vehicle frame), else the KITTI Velodyne mounting.

Ego frame of the scans (SPEC §2): origin at the vehicle frame (the pose's frame), x right, y forward,
z up with ``sensor_height_m − (LiDAR height above the vehicle frame origin)`` added so that the ground is
near z = 0 when ``sensor_height_m`` is the LiDAR's height above the ground. Everything assumed or
repaired is written to ``info.notes``.

Reading: the scan header stamps, the pose topics and /tf_static are collected in one pass over the file,
kept on the recording (where topics share chunks, i.e. everything but sqlite3 bags; fallback pose
sources are read in a pass of their own when they are needed). In an indexed MCAP that pass decompresses
each chunk once and only as far as the last message it needs, the LiDAR header included, and notes where
each scan is, so :meth:`RosRecording.read_scans` decompresses just the chunks of the scans asked for.
Elsewhere scans are read through one open reader that moves forward across ``read_scans`` calls (an
ingest reading its keyframes block by block streams through the file once); :meth:`RosRecording.close`
releases it.
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import InputFormatError, SourceError, TopotrajError
from ...geo import meridian_convergence, track_heading, utm_crs_for, utm_to_wgs84, wgs84_to_utm, wrap_angle
from ...track import PoseTrack
from ..base import DEFAULT_SENSOR_HEIGHT_M, Scan, SourceInfo
from .backend import Backend, RawMessage, TopicInfo, header_stamp, open_backend
from .mcap_chunks import Location
from .pointcloud2 import INTENSITY_NAMES, IntensitySpec, cloud_fields, guess_intensity, pointcloud2_to_xyzi
from .transforms import DynamicEdge, TfGraph, make_transform, quat_to_matrix

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
IMU = "sensor_msgs/msg/Imu"
ODOMETRY = "nav_msgs/msg/Odometry"
TFMESSAGE = "tf2_msgs/msg/TFMessage"
POSE_TYPES = {NAVSATFIX: "navsatfix", TFMESSAGE: "tf", ODOMETRY: "odometry"}

LOCAL_CRS = "LOCAL"
"""``PoseTrack.crs`` of a track in a recording's own metric frame (Odometry, /tf): not georeferenced."""

VEHICLE_FRAME_NAMES = ("base_link", "base_footprint", "vehicle", "ego")
"""Frames taken as the vehicle when the pose gives none (LiDAR-only recordings), if /tf_static has them."""

# Vehicle frame (REP 103: x forward, y left, z up) → ego frame (x right, y forward, z up).
EGO_FROM_VEHICLE = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

MAX_IMU_TILT_DEG = 30.0
"""An IMU whose z axis is further than this from vertical is mounted rotated: without /tf_static to the
vehicle frame its yaw is not the vehicle heading, so the track direction is used instead."""


def _stamp_ns(stamp: Any) -> int:
    """Nanoseconds of a ROS time from any decoder (rosbags/mcap-ros2: sec, nanosec; genpy: secs, nsecs)."""
    if hasattr(stamp, "nanosec"):
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)


def _frame(name: str) -> str:
    return name.lstrip("/")


def _order(t_ns: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Indices that sort ``t_ns`` and keep the first of equal stamps; (#steps back in time, #duplicates)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    backwards = int(np.count_nonzero(np.diff(t_ns) < 0))
    order = np.argsort(t_ns, kind="stable")
    ts = t_ns[order]
    first = np.concatenate([[True], np.diff(ts) > 0]) if len(ts) else np.zeros(0, bool)
    return order[first], backwards, int(np.count_nonzero(~first))


def _log_order(log_ns: list[int]) -> np.ndarray | None:
    """Stable order by log time of messages listed in file order; None where they already are in it."""
    a = np.asarray(log_ns, dtype=np.int64)
    if len(a) < 2 or bool(np.all(np.diff(a) >= 0)):
        return None
    return np.argsort(a, kind="stable")


def _in_log_order(log_ns: list[int], rows: list) -> list:
    order = _log_order(log_ns)
    return rows if order is None else [rows[k] for k in order]


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


class _NoPose(Exception):
    """A pose source that exists but gives no usable track (the reason is the message)."""


SEEK_GAP = 64
"""Scans a forward-moving reader skips by reading through them; a later scan is sought by log time."""


@dataclass
class _ScanIndex:
    log_ns: np.ndarray  # (S,) log time of each scan message, in reading order
    t_ns: np.ndarray  # (S,) header stamp, log time where the stamp is zero
    frames: list[str]  # cloud frame_id per scan
    locs: list[Location] | None = None  # where each scan's bytes are (indexed MCAP), else None

    @property
    def log_sorted(self) -> bool:
        return len(self.log_ns) > 1 and bool(np.all(np.diff(self.log_ns) >= 0))


@dataclass
class _Cursor:
    """A forward-moving read of the LiDAR topic: ``it`` yields scan ``next`` next."""

    it: Iterator[RawMessage]
    next: int


# -- what the pass keeps of each pose-topic message (decoded once, in the pass) -------------------
def _row_navsatfix(raw: RawMessage, m: Any) -> tuple:
    return (_stamp_ns(m.header.stamp), raw.log_ns, _frame(m.header.frame_id), m.latitude, m.longitude,
            m.altitude, int(m.status.status))


def _row_imu(raw: RawMessage, m: Any) -> tuple:
    q = m.orientation
    return (_stamp_ns(m.header.stamp), raw.log_ns, _frame(m.header.frame_id), q.x, q.y, q.z, q.w,
            float(m.orientation_covariance[0]))


def _row_odometry(raw: RawMessage, m: Any) -> tuple:
    p, q = m.pose.pose.position, m.pose.pose.orientation
    return (_stamp_ns(m.header.stamp), raw.log_ns, _frame(m.header.frame_id), _frame(m.child_frame_id),
            p.x, p.y, p.z, q.x, q.y, q.z, q.w)


def _row_tf(raw: RawMessage, m: Any) -> tuple:
    out = []
    for ts in m.transforms:
        tr, q = ts.transform.translation, ts.transform.rotation
        out.append((_stamp_ns(ts.header.stamp), _frame(ts.header.frame_id), _frame(ts.child_frame_id),
                     tr.x, tr.y, tr.z, q.x, q.y, q.z, q.w))
    return (raw.log_ns, out)


_ROWS = {NAVSATFIX: _row_navsatfix, IMU: _row_imu, ODOMETRY: _row_odometry, TFMESSAGE: _row_tf}


@dataclass
class _PoseResult:
    track: PoseTrack | None
    frame: str | None  # the vehicle frame the track describes
    reason: str = ""  # why there is no track


class RosRecording:
    """One MCAP file, ROS1 bag or ROS2 bag folder as a :class:`Recording`.

    Args:
        path: ``.mcap``, ``.bag``, a ROS2 bag folder (with ``metadata.yaml``) or a ``.db3``.
        lidar_topic: PointCloud2 topic (default: the busiest PointCloud2 topic).
        pose_topic: a NavSatFix, Odometry or TFMessage (``/tf``) topic (default: first usable of
            NavSatFix, /tf, Odometry).
        imu_topic: Imu topic for the heading of a NavSatFix track (default: the busiest Imu topic).
        frame: the vehicle frame (tf child frame, e.g. ``base_link``) for /tf poses and the scans' ego frame.
        sensor_height_m: LiDAR height above the ground (SPEC §2; KITTI 1.73 m).
        intensity_field: PointCloud2 field to use as intensity (default: first of ``intensity``, ``i``,
            ``reflectivity``, ``reflectance``).
        intensity_max: raw intensity that maps to 1.0 (default: per detected sensor, see
            :func:`~.pointcloud2.guess_intensity`).
        drop_zero_points: drop points at exactly (0, 0, 0), the "no return" marker of Ouster and others.
        crs: UTM CRS for a NavSatFix track (default: the zone of the data).
        allow_truncated: read a truncated MCAP up to where it ends (noted) instead of failing.
        use_calib: apply the /tf_static LiDAR extrinsics (default); False uses the KITTI Velodyne mounting
            for every cloud, as the reference code does (``topotraj ingest --no-calib``).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        lidar_topic: str | None = None,
        pose_topic: str | None = None,
        imu_topic: str | None = None,
        frame: str | None = None,
        sensor_height_m: float = DEFAULT_SENSOR_HEIGHT_M,
        intensity_field: str | None = None,
        intensity_max: float | None = None,
        drop_zero_points: bool = True,
        crs: str | None = None,
        allow_truncated: bool = True,
        use_calib: bool = True,
    ) -> None:
        self.path = Path(path)
        self.sensor_height_m = float(sensor_height_m)
        self.frame = _frame(frame) if frame else None
        self.intensity_field = intensity_field
        self.intensity_max = intensity_max
        self.drop_zero_points = drop_zero_points
        self.crs = crs
        self.use_calib = use_calib
        backend = open_backend(self.path, allow_truncated=allow_truncated)
        self._backend = backend  # kept only as the template for reopen(); holds no open file
        try:
            self.topics: dict[str, TopicInfo] = dict(backend.topics)
            self.kind = backend.kind
            self.start_ns, self.end_ns = backend.start_ns, backend.end_ns
            files = list(backend.files)
            backend_notes = dict(backend.notes)
        finally:
            backend.close()
        self._files = files
        name = self.path.name if self.path.is_dir() else self.path.stem
        self._info = SourceInfo(name=name, kind=self.kind, notes={"format": self.kind, **backend_notes})
        notes = self._info.notes
        self.lidar_topic = self._pick("LiDAR", {POINTCLOUD2}, lidar_topic)
        self.imu_topic = self._pick("IMU", {IMU}, imu_topic)
        self.tf_topic = "/tf" if self.topics.get("/tf", TopicInfo("", "", 0)).msgtype == TFMESSAGE else None
        self.tf_static_topic = (
            "/tf_static" if self.topics.get("/tf_static", TopicInfo("", "", 0)).msgtype == TFMESSAGE else None
        )
        if pose_topic is not None:
            self._pose_candidates = [(POSE_TYPES[self._check_topic("pose", set(POSE_TYPES), pose_topic)], pose_topic)]
        else:
            cands: list[tuple[str, str]] = []
            gnss = self._pick("GNSS", {NAVSATFIX}, None)
            if gnss:
                cands.append(("navsatfix", gnss))
            if self.tf_topic and self.topics[self.tf_topic].count:
                cands.append(("tf", self.tf_topic))
            odom = self._pick("odometry", {ODOMETRY}, None)
            if odom:
                cands.append(("odometry", odom))
            self._pose_candidates = cands
        notes["topics"] = {
            "lidar": self.lidar_topic,
            "pose_candidates": [t for _, t in self._pose_candidates],
            "imu": self.imu_topic,
            "tf": self.tf_topic,
            "tf_static": self.tf_static_topic,
        }
        notes["sensor_height_m"] = self.sensor_height_m
        self._pose: _PoseResult | None = None
        self._scan_index: _ScanIndex | None = None
        self._rows: dict[str, list[tuple]] = {}  # per topic, what the pass kept of each message, reading order
        self._passes = 0  # passes over the file for metadata (tests pin it)
        self._scan_be: Backend | None = None  # the open reader read_scans uses, kept across calls
        self._cursor: _Cursor | None = None
        self._graph: TfGraph | None = None
        self._dyn_graph: TfGraph | None = None
        self._extrinsics: dict[str, np.ndarray] = {}
        self._specs: dict[tuple, IntensitySpec] = {}
        self._stats = {"decoded": 0, "empty": 0, "nonfinite_dropped": 0, "zero_dropped": 0}

    # -- protocol -----------------------------------------------------------------------------
    @property
    def info(self) -> SourceInfo:
        """Provenance; file hashes are computed on first access (a multi-GB bag takes seconds)."""
        if not self._info.files:
            self._info.files = [
                {"path": str(p), "sha256": _sha256(p), "bytes": p.stat().st_size} for p in self._files if p.is_file()
            ]
        return self._info

    @property
    def has_lidar(self) -> bool:
        return self.lidar_topic is not None and self.topics[self.lidar_topic].count > 0

    @property
    def has_poses(self) -> bool:
        """Whether some pose source gives a track (decodes the pose topics on first use)."""
        return self._resolve_pose().track is not None

    def pose_track(self) -> PoseTrack:
        res = self._resolve_pose()
        if res.track is None:
            what = "LiDAR-only" if self.has_lidar else "without LiDAR either"
            raise SourceError(
                f"{self.path} has no usable pose ({res.reason}), so it is {what}; its topics are "
                f"{self.topic_listing()}; take poses from another source or pass --pose-topic"
            )
        return res.track

    def scan_times_ns(self) -> np.ndarray:
        return self._index().t_ns.copy()

    def read_scans(self, indices: np.ndarray | Sequence[int]) -> Iterator[Scan]:
        """Scans at ``indices`` (positions in :meth:`scan_times_ns`), decoded one at a time, in the order given.

        Arguments are checked here, before the first scan is read. Sorted indices stream (one scan in
        memory at a time); the reader stays open for the next call until :meth:`close`, so calls for
        consecutive blocks of keyframes cost what one call for all of them costs.
        """
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if len(idx) == 0:
            return iter(())
        if not self.has_lidar:
            raise SourceError(self._no_lidar_message())
        index = self._index()
        n = len(index.t_ns)
        if idx.min() < 0 or idx.max() >= n:
            bad = int(idx[(idx < 0) | (idx >= n)][0])
            raise IndexError(f"scan index {bad} is out of range: {self.path} has {n} scans on {self.lidar_topic}")
        if np.all(np.diff(idx) >= 0):
            return self._read_sorted(idx, index)
        return self._read_any_order(idx, index)

    def _read_any_order(self, idx: np.ndarray, index: _ScanIndex) -> Iterator[Scan]:
        got = {s.index: s for s in self._read_sorted(np.unique(idx), index)}  # one pass, then reorder
        for i in idx:
            yield got[int(i)]

    # -- context manager (read_scans keeps one reader open across calls; close releases it) ------
    def close(self) -> None:
        """Release the reader that :meth:`read_scans` keeps open; later reads open a new one."""
        cur, self._cursor = self._cursor, None
        be, self._scan_be = self._scan_be, None
        if cur is not None:
            close = getattr(cur.it, "close", None)
            if close is not None:
                close()
        if be is not None:
            be.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    def __enter__(self) -> "RosRecording":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- topics -------------------------------------------------------------------------------
    def topic_listing(self, limit: int = 20) -> str:
        """"/a (Type, 12), /b (Type, 3), …" for error messages."""
        items = [f"{t} ({i.msgtype.split('/')[-1]}, {i.count})" for t, i in sorted(self.topics.items())]
        if not items:
            return "none"
        more = len(items) - limit
        return ", ".join(items[:limit]) + (f" and {more} more" if more > 0 else "")

    def _check_topic(self, role: str, types: set[str], topic: str) -> str:
        info = self.topics.get(topic)
        if info is None:
            raise SourceError(
                f"{self.path} has no topic {topic!r} for the {role}; its topics are {self.topic_listing()}"
            )
        if info.msgtype not in types:
            raise SourceError(
                f"{self.path}: topic {topic} is {info.msgtype}, not {' or '.join(sorted(types))} as the {role} needs; "
                f"its topics are {self.topic_listing()}"
            )
        return info.msgtype

    def _pick(self, role: str, types: set[str], override: str | None) -> str | None:
        if override is not None:
            self._check_topic(role, types, override)
            return override
        cands = [i for i in self.topics.values() if i.msgtype in types and i.count > 0]
        if not cands:
            return None
        best = sorted(cands, key=lambda i: (-i.count, i.topic))[0]
        if len(cands) > 1:
            self._info.notes.setdefault("topic_choices", {})[role] = (
                f"{best.topic} chosen (most messages) over {', '.join(sorted(i.topic for i in cands if i is not best))}"
            )
        return best.topic

    def _open(self) -> Backend:
        return self._backend.reopen()

    def _no_lidar_message(self) -> str:
        return (
            f"{self.path} has no sensor_msgs/PointCloud2 messages, so it has no LiDAR scans; its topics are "
            f"{self.topic_listing()}; pass --lidar-topic if the cloud is on one of them"
        )

    # -- the metadata pass ------------------------------------------------------------------------
    def _first_pass_topics(self) -> set[str]:
        """What the first pass collects besides the scan index: /tf_static and the first pose source
        with the IMU its heading needs."""
        topics = {self.tf_static_topic} if self.tf_static_topic else set()
        if self._pose_candidates:
            kind, topic = self._pose_candidates[0]
            topics.add(topic)
            if kind == "navsatfix" and self.imu_topic:
                topics.add(self.imu_topic)
        return topics

    def _collect(self, topics: set[str], lidar: bool) -> None:
        """Read ``topics`` (into ``_rows``) and with ``lidar`` the scan index, in one pass over the file.

        Where topics share chunks the pass takes everything of :meth:`_first_pass_topics` and the scan
        index along, so that an ingest reads the file's metadata once.
        """
        if self._backend.interleaved:
            topics = topics | self._first_pass_topics()
            lidar = True
        topics = {t for t in topics if t not in self._rows}
        lidar = lidar and self._scan_index is None and self.has_lidar
        if not topics and not lidar:
            return
        rows: dict[str, tuple[list[int], list[tuple]]] = {t: ([], []) for t in topics}
        extract = {t: _ROWS[self.topics[t].msgtype] for t in topics}
        logs: list[int] = []
        stamps: list[int] = []
        frames: list[str] = []
        locs: list[Location | None] = []
        lidar_topic = self.lidar_topic if lidar else None
        self._passes += 1
        with self._open() as be:
            for raw, loc, partial in be.pass_messages(topics, [lidar_topic] if lidar_topic else []):
                if raw.topic == lidar_topic:
                    try:
                        stamp, frame = header_stamp(raw.data, be.raw_encoding(raw))
                    except (struct.error, IndexError):
                        m = be.decode(be.read_located(loc, raw.log_ns) if partial else raw)
                        stamp, frame = _stamp_ns(m.header.stamp), m.header.frame_id
                    logs.append(raw.log_ns)
                    stamps.append(stamp)
                    frames.append(_frame(frame))
                    locs.append(loc)
                else:
                    log_list, row_list = rows[raw.topic]
                    log_list.append(raw.log_ns)
                    row_list.append(extract[raw.topic](raw, be.decode(raw)))
            file_order = be.pass_order == "file"
        for topic, (log_list, row_list) in rows.items():
            if file_order:  # the order the per-topic log-time readers give: stable by log time
                row_list = _in_log_order(log_list, row_list)
            self._rows[topic] = row_list
        if lidar:
            order = None
            if file_order:
                order = _log_order(logs)
            self._scan_index = self._make_index(logs, stamps, frames, locs, order)

    def _tf(self, dynamic: bool) -> TfGraph:
        """The /tf_static graph (and with ``dynamic`` the /tf time series), read once and kept."""
        if self._graph is None:
            g = TfGraph()
            if self.tf_static_topic:
                for _, transforms in self._topic_rows(self.tf_static_topic):
                    for _, parent, child, tx, ty, tz, qx, qy, qz, qw in transforms:
                        g.static[(parent, child)] = make_transform([tx, ty, tz], [qx, qy, qz, qw])
            self._graph = g
        if not dynamic:
            return self._graph
        if self._dyn_graph is None:
            series: dict[tuple[str, str], list[list[float]]] = {}
            zero = 0
            if self.tf_topic:
                for log_ns, transforms in self._topic_rows(self.tf_topic):
                    for t, parent, child, tx, ty, tz, qx, qy, qz, qw in transforms:
                        if t == 0:
                            t, zero = log_ns, zero + 1
                        series.setdefault((parent, child), []).append([t, tx, ty, tz, qx, qy, qz, qw])
            g = TfGraph(static=dict(self._graph.static))
            repaired = {}
            for edge, rows in series.items():
                t_ns = np.array([r[0] for r in rows], dtype=np.int64)
                vals = np.array([r[1:] for r in rows], dtype=np.float64)
                keep, back, dup = _order(t_ns)
                if back or dup:
                    repaired[f"{edge[0]}->{edge[1]}"] = {"time_backwards": back, "duplicate_stamps": dup}
                t_ns, vals = t_ns[keep], vals[keep]
                if len(vals) > 1 and np.ptp(vals, axis=0).max() < 1e-9 and edge not in g.static:
                    # A constant transform republished on /tf (ROS1 static_transform_publisher): static.
                    g.static[edge] = make_transform(vals[0, :3], vals[0, 3:])
                g.dynamic[edge] = DynamicEdge(t_ns, vals[:, :3], vals[:, 3:])
            if repaired:
                self._info.notes["tf_repaired"] = repaired
            if zero:
                self._info.notes["tf_zero_stamps"] = f"{zero} /tf transforms had a zero stamp; their log time is used"
            self._dyn_graph = g
        return self._dyn_graph

    # -- poses --------------------------------------------------------------------------------
    def _resolve_pose(self) -> _PoseResult:
        if self._pose is not None:
            return self._pose
        builders = {"navsatfix": self._gnss_track, "tf": self._tf_track, "odometry": self._odom_track}
        reasons = []
        for kind, topic in self._pose_candidates:
            try:
                track, frame = builders[kind](topic)
            except _NoPose as e:
                reasons.append(f"{topic}: {e}")
                continue
            if reasons:
                track.meta["pose_fallback"] = "; ".join(reasons)
            self._info.notes["pose"] = {
                "topic": topic,
                "kind": kind,
                "vehicle_frame": frame,
                "crs": track.crs,
                "heading_source": track.heading_source,
                "count": len(track),
                **{k: v for k, v in track.meta.items() if k not in ("topic", "kind")},
            }
            self._info.notes.pop("lidar_only", None)
            self._pose = _PoseResult(track, frame)
            return self._pose
        if not self._pose_candidates:
            reasons.append("no sensor_msgs/NavSatFix, nav_msgs/Odometry or /tf topic")
        reason = "; ".join(reasons)
        self._info.notes["lidar_only"] = f"no pose: {reason}"
        self._pose = _PoseResult(None, None, reason)
        return self._pose

    def _gnss_track(self, topic: str) -> tuple[PoseTrack, str | None]:
        rows, frame, zero = [], None, 0
        for i, (t, log_ns, msg_frame, lat, lon, alt, status) in enumerate(self._topic_rows(topic)):
            if t == 0:
                t, zero = log_ns, zero + 1
            frame = frame or msg_frame
            rows.append((t, lat, lon, alt, status, i))
        if not rows:
            raise _NoPose("no messages")
        a = np.array(rows, dtype=np.float64)
        t_ns = np.array([r[0] for r in rows], dtype=np.int64)
        lat, lon, alt, status, msg_idx = a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5].astype(np.int64)
        meta: dict[str, Any] = {"topic": topic, "kind": "navsatfix", "messages": len(rows)}
        no_fix = status < 0
        bad = ~no_fix & ~(np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180))
        if no_fix.any():
            meta["gnss_no_fix_dropped"] = int(no_fix.sum())
        if bad.any():
            meta["gnss_invalid_dropped"] = int(bad.sum())
        if zero:
            meta["zero_stamps_log_time_used"] = zero
        ok = ~no_fix & ~bad
        if not ok.any():
            raise _NoPose(f"none of its {len(rows)} NavSatFix messages has a fix (status < 0 or invalid lat/lon)")
        t_ns, lat, lon, alt, msg_idx = t_ns[ok], lat[ok], lon[ok], alt[ok], msg_idx[ok]
        keep, back, dup = _order(t_ns)
        if back:
            meta["time_backwards"] = back
        if dup:
            meta["duplicate_stamps_dropped"] = dup
        t_ns, lat, lon, alt, msg_idx = t_ns[keep], lat[keep], lon[keep], alt[keep], msg_idx[keep]
        kinds, counts = np.unique(status[ok][keep].astype(int), return_counts=True)
        meta["gnss_status_counts"] = {int(k): int(c) for k, c in zip(kinds, counts)}  # 0 fix, 1 SBAS, 2 GBAS
        if len(t_ns) > 2:
            dt = np.diff(t_ns)
            long = dt > max(5 * np.median(dt), 1_000_000_000)
            if long.any():
                meta["gnss_gaps"] = (
                    f"{int(long.sum())} gaps longer than 5× the median step; the longest is "
                    f"{dt.max() / 1e9:.1f} s after {int(t_ns[int(np.argmax(dt))])} ns"
                )
        crs = self.crs or utm_crs_for(lat, lon)
        xy = wgs84_to_utm(lat, lon, crs)
        vehicle = self.frame or frame
        yaw, heading = self._imu_yaw(t_ns, vehicle)
        meta["heading"] = heading
        if yaw is None:
            yaw, source = track_heading(xy), "track"
        else:
            # ENU yaw is measured from true east; UTM grid east differs by the meridian convergence
            # (as for KITTI OXTS, see sources/kitti.py), so the ego frame is exact in UTM.
            gamma = meridian_convergence(lat, lon, crs)
            yaw = wrap_angle(yaw + gamma)
            meta["yaw_frame"] = "utm-grid (ENU yaw + meridian convergence)"
            meta["meridian_convergence_rad"] = float(np.mean(gamma))
            source = "ins"
        meta["imu_topic"] = self.imu_topic if source == "ins" else None
        if self.frame and frame and self.frame != frame and self.use_calib:
            t_vf = self._tf(dynamic=False).static_transform(self.frame, frame)  # the antenna in the vehicle frame
            if t_vf is not None:
                ox, oy = float(t_vf[0, 3]), float(t_vf[1, 3])
                c, s = np.cos(yaw), np.sin(yaw)
                xy = xy - np.column_stack([c * ox - s * oy, s * ox + c * oy])
                lat, lon = utm_to_wgs84(xy, crs).T
                meta["lever_arm"] = f"moved from NavSatFix frame '{frame}' to '{self.frame}' by ({ox:.3f}, {oy:.3f}) m"
            else:
                meta["lever_arm"] = f"not applied: no /tf_static between '{frame}' and '{self.frame}'"
        track = PoseTrack(
            t_ns=t_ns,
            xy=xy,
            yaw_rad=yaw,
            crs=crs,
            heading_source=source,  # type: ignore[arg-type]
            latlon=np.column_stack([lat, lon]),
            alt_m=alt,
            frame_index=msg_idx,
            source=f"{self.kind} {topic}" + (f" + {self.imu_topic}" if source == "ins" else ""),
            meta=meta,
        )
        return track, vehicle

    def _imu_yaw(self, t_ns: np.ndarray, vehicle: str | None) -> tuple[np.ndarray | None, str]:
        """INS heading of ``vehicle`` at ``t_ns`` from the Imu orientation, or (None, why not)."""
        if self.imu_topic is None:
            return None, "track: no sensor_msgs/Imu topic"
        rows, frame = [], None
        for stamp, log_ns, msg_frame, qx, qy, qz, qw, cov0 in self._topic_rows(self.imu_topic):
            rows.append((stamp or log_ns, qx, qy, qz, qw, cov0))
            frame = frame or msg_frame
        if not rows:
            return None, f"track: {self.imu_topic} has no messages"
        t_imu = np.array([r[0] for r in rows], dtype=np.int64)
        a = np.array([r[1:] for r in rows], dtype=np.float64)
        q, cov0 = a[:, :4], a[:, 4]
        norm = np.linalg.norm(q, axis=1)
        valid = (cov0 != -1.0) & np.isfinite(norm) & (norm > 0.5)
        if not valid.any():
            return None, (
                f"track: {self.imu_topic} has no orientation (orientation_covariance[0] = -1 or a zero quaternion)"
            )
        t_imu, q = t_imu[valid], q[valid]
        keep, _, _ = _order(t_imu)
        t_imu, q = t_imu[keep], q[keep]
        rot = quat_to_matrix(q)  # (M, 3, 3) R_world_imu
        how = f"ins: {self.imu_topic} orientation"
        if vehicle and frame and vehicle != frame:
            t_iv = self._tf(dynamic=False).static_transform(frame, vehicle)
            if t_iv is not None:
                rot = rot @ t_iv[:3, :3]
                how += f" rotated by /tf_static {frame}->{vehicle}"
            else:
                how += f" (no /tf_static {frame}->{vehicle}; IMU axes taken as the vehicle's)"
        tilt = np.degrees(np.arccos(np.clip(np.median(rot[:, 2, 2]), -1.0, 1.0)))
        if tilt > MAX_IMU_TILT_DEG:
            return None, (
                f"track: the {frame} frame of {self.imu_topic} has its z axis {tilt:.0f}° from vertical, so its yaw "
                "is not the vehicle heading (no /tf_static to the vehicle frame)"
            )
        span = 1_000_000_000  # 1 s of slack around the IMU stamps
        if t_ns[-1] < t_imu[0] - span or t_ns[0] > t_imu[-1] + span:
            return None, (
                f"track: {self.imu_topic} stamps ({t_imu[0]}..{t_imu[-1]} ns) do not overlap the pose stamps "
                f"({t_ns[0]}..{t_ns[-1]} ns)"
            )
        yaw = np.unwrap(np.arctan2(rot[:, 1, 0], rot[:, 0, 0]))
        out = wrap_angle(np.interp((t_ns - t_imu[0]).astype(np.float64), (t_imu - t_imu[0]).astype(np.float64), yaw))
        outside = int(np.count_nonzero((t_ns < t_imu[0] - span // 5) | (t_ns > t_imu[-1] + span // 5)))
        if outside:
            how += f"; {outside} poses outside the IMU time span take the nearest IMU heading"
        return np.asarray(out, dtype=np.float64), how

    def _tf_track(self, topic: str) -> tuple[PoseTrack, str]:
        g = self._tf(dynamic=True)
        if not g.dynamic:
            raise _NoPose("no transforms")
        moving = g.moving_frames()
        if self.frame:
            body = self.frame
        elif "base_link" in moving:
            body = "base_link"
        else:
            body = max(moving, key=lambda f: sum(len(e.t_ns) for (p, c), e in g.dynamic.items() if c == f))
        for world in g.world_frames():
            if world == body:
                continue
            series = g.pose_series(world, body)
            if series is not None:
                break
        else:
            worlds = ", ".join(g.world_frames()) or "none"
            raise _NoPose(f"no chain of transforms from a world frame ({worlds}) to {body}")
        t_ns, tfs, chain = series
        meta = {
            "topic": topic,
            "kind": "tf",
            "local_frame": world,
            "chain": "->".join(chain),
            "georeferenced": False,
            "crs_note": f"positions are metres in the recording's '{world}' frame, not UTM",
        }
        track = PoseTrack(
            t_ns=t_ns,
            xy=tfs[:, :2, 3],
            yaw_rad=np.arctan2(tfs[:, 1, 0], tfs[:, 0, 0]),
            crs=LOCAL_CRS,
            heading_source="ins",
            alt_m=tfs[:, 2, 3],
            source=f"{self.kind} {topic} {world}->{body}",
            meta=meta,
        )
        return track, body

    def _odom_track(self, topic: str) -> tuple[PoseTrack, str | None]:
        rows, parent, child, zero = [], None, None, 0
        for i, (t, log_ns, msg_parent, msg_child, px, py, pz, qx, qy, qz, qw) in enumerate(self._topic_rows(topic)):
            if t == 0:
                t, zero = log_ns, zero + 1
            rows.append((t, px, py, pz, qx, qy, qz, qw, i))
            parent = parent or msg_parent
            child = child or msg_child
        if not rows:
            raise _NoPose("no messages")
        t_ns = np.array([r[0] for r in rows], dtype=np.int64)
        a = np.array([r[1:] for r in rows], dtype=np.float64)
        ok = np.isfinite(a[:, :3]).all(axis=1)
        meta: dict[str, Any] = {
            "topic": topic,
            "kind": "odometry",
            "local_frame": parent,
            "georeferenced": False,
            "crs_note": f"positions are metres in the recording's '{parent}' frame, not UTM",
        }
        if not ok.all():
            meta["nonfinite_dropped"] = int((~ok).sum())
        if zero:
            meta["zero_stamps_log_time_used"] = zero
        if not ok.any():
            raise _NoPose("no finite positions")
        t_ns, a = t_ns[ok], a[ok]
        keep, back, dup = _order(t_ns)
        if back:
            meta["time_backwards"] = back
        if dup:
            meta["duplicate_stamps_dropped"] = dup
        t_ns, a = t_ns[keep], a[keep]
        xy = a[:, :2]
        q = a[:, 3:7]
        qn = np.linalg.norm(q, axis=1)
        if np.all(np.isfinite(qn) & (qn > 0.5)):
            yaw, source = np.arctan2(quat_to_matrix(q)[:, 1, 0], quat_to_matrix(q)[:, 0, 0]), "ins"
            meta["heading"] = f"ins: {topic} orientation"
        else:
            yaw, source = track_heading(xy), "track"
            meta["heading"] = f"track: {topic} has zero quaternions"
        track = PoseTrack(
            t_ns=t_ns,
            xy=xy,
            yaw_rad=yaw,
            crs=LOCAL_CRS,
            heading_source=source,  # type: ignore[arg-type]
            alt_m=a[:, 2],
            frame_index=a[:, 7].astype(np.int64),
            source=f"{self.kind} {topic}",
            meta=meta,
        )
        return track, self.frame or child

    # -- scans --------------------------------------------------------------------------------
    def _topic_rows(self, topic: str) -> list[tuple]:
        """What the pass kept of each message on ``topic``, in reading order (read on first use)."""
        if topic not in self._rows:
            self._collect({topic}, lidar=False)
        return self._rows[topic]

    def _index(self) -> _ScanIndex:
        """Log time, header stamp and frame of every scan, read from the raw header bytes (no point decoding)."""
        if self._scan_index is None:
            if self.has_lidar:
                self._collect(set(), lidar=True)
            else:
                self._scan_index = self._make_index([], [], [], [], None)
        return self._scan_index

    def _make_index(
        self, logs: list[int], stamps: list[int], frames: list[str], locs: list, order: np.ndarray | None
    ) -> _ScanIndex:
        log_ns = np.array(logs, dtype=np.int64)
        t_ns = np.array(stamps, dtype=np.int64)
        if order is not None:
            log_ns, t_ns = log_ns[order], t_ns[order]
            frames = [frames[k] for k in order]
            locs = [locs[k] for k in order]
        zero = t_ns == 0
        notes = self._info.notes
        if zero.any():
            t_ns[zero] = log_ns[zero]
            notes["scan_stamps"] = (
                f"{int(zero.sum())} of {len(t_ns)} scans have a zero header stamp; their log time is used"
            )
        elif len(t_ns):
            notes["scan_stamps"] = "header stamps"
        back = int(np.count_nonzero(np.diff(t_ns) < 0))
        dup = int(np.count_nonzero(np.diff(np.sort(t_ns)) == 0))
        if back or dup:
            notes["scan_stamp_order"] = (
                f"{back} scans are stamped earlier than the one before and {dup} share a stamp; scans keep their "
                "message order"
            )
        located = bool(locs) and all(loc is not None for loc in locs)
        return _ScanIndex(log_ns, t_ns, frames, list(locs) if located else None)

    def _read_sorted(self, idx: np.ndarray, index: _ScanIndex) -> Iterator[Scan]:
        """Scans at the sorted positions ``idx``, each decoded once (repeated positions repeat the scan)."""
        k = 0
        while k < len(idx):
            pos = int(idx[k])
            be, raw = self._scan_message(pos, index)
            scan = self._decode_scan(be, raw, pos, index)
            while k < len(idx) and idx[k] == pos:
                yield scan
                k += 1

    def _scan_message(self, pos: int, index: _ScanIndex) -> tuple[Backend, RawMessage]:
        """The raw message of scan ``pos``: read at its location, or by moving the open reader forward."""
        if self._scan_be is None:
            self._scan_be = self._open()
        be = self._scan_be
        if index.locs is not None:
            return be, be.read_located(index.locs[pos], int(index.log_ns[pos]))
        cur = self._cursor
        if cur is None or cur.next > pos or (be.cheap_seek and pos - cur.next > SEEK_GAP):
            cur = self._seek(be, pos, index)
        while True:
            try:
                raw = next(cur.it)
            except StopIteration:
                self._cursor = None
                raise SourceError(
                    f"{self.path}: scan {pos} on {self.lidar_topic} could not be read back (only {cur.next} "
                    "messages on a second pass); the file changed or is corrupt"
                ) from None
            p = cur.next
            cur.next += 1
            if p >= len(index.log_ns) or raw.log_ns != index.log_ns[p]:
                self._cursor = None
                found = "more scans than" if p >= len(index.log_ns) else f"scan {p} logged at {raw.log_ns} ns, not as"
                raise SourceError(
                    f"{self.path}: a second pass over {self.lidar_topic} found {found} in the first pass; the file "
                    "changed or is corrupt"
                )
            if p == pos:
                return be, raw

    def _seek(self, be: Backend, pos: int, index: _ScanIndex) -> _Cursor:
        """A new forward read of the LiDAR topic that reaches scan ``pos`` first or soon."""
        if self._cursor is not None:
            close = getattr(self._cursor.it, "close", None)
            if close is not None:
                close()
        if index.log_sorted and be.cheap_seek:  # from the scan's log time on
            start = int(index.log_ns[pos])
            first = int(np.searchsorted(index.log_ns, start, side="left"))
            self._cursor = _Cursor(be.messages([self.lidar_topic], start), first)
        else:
            self._cursor = _Cursor(be.messages([self.lidar_topic]), 0)
        return self._cursor

    def _decode_scan(self, be: Backend, raw: RawMessage, pos: int, index: _ScanIndex) -> Scan:
        msg = be.decode(raw)
        frame = _frame(msg.header.frame_id)
        try:
            spec = self._intensity(msg)
            dec = pointcloud2_to_xyzi(
                msg, spec, drop_zero=self.drop_zero_points, transform=self._lidar_to_ego(frame)
            )
        except InputFormatError as e:
            raise InputFormatError(f"{self.path}: PointCloud2 message {pos} on {self.lidar_topic}: {e}") from e
        st = self._stats
        st["decoded"] += 1
        st["empty"] += int(len(dec.points) == 0)
        st["nonfinite_dropped"] += dec.nonfinite
        st["zero_dropped"] += dec.zero
        self._info.notes["scan_stats"] = dict(st)
        return Scan(t_ns=int(index.t_ns[pos]), points=dec.points, index=pos)

    def _intensity(self, msg: Any) -> IntensitySpec:
        fields = cloud_fields(msg)
        key = tuple((f.name, f.datatype) for f in fields)
        spec = self._specs.get(key)
        if spec is None:
            spec = guess_intensity(
                fields,
                field_name=self.intensity_field,
                intensity_max=self.intensity_max,
                names=INTENSITY_NAMES,
            )
            self._specs[key] = spec
            self._info.notes["intensity"] = spec.as_note()
        return spec

    def vehicle_frame(self) -> str | None:
        """The frame the scans' ego frame is attached to (see the module docstring), or None (KITTI default)."""
        if self.frame:
            return self.frame
        graph = self._tf(dynamic=False)
        frames = graph.frames
        try:
            pose_frame = self._resolve_pose().frame
        except TopotrajError:
            pose_frame = None
        if pose_frame and (pose_frame in frames or (self._dyn_graph and pose_frame in self._dyn_graph.frames)):
            return pose_frame
        lidar_frame = self._index().frames[0] if self.has_lidar and len(self._index().frames) else None
        if lidar_frame is None or lidar_frame not in frames:
            return None
        for cand in VEHICLE_FRAME_NAMES:
            if cand in frames and graph.path(cand, lidar_frame, static_only=True) is not None:
                return cand
        root = graph.static_root(lidar_frame)
        return root

    def _lidar_to_ego(self, lidar_frame: str) -> np.ndarray:
        """4 × 4 transform from the cloud's frame to the ego frame (cached per frame, noted once)."""
        tf = self._extrinsics.get(lidar_frame)
        if tf is not None:
            return tf
        vehicle = self.vehicle_frame()
        t_vl = None
        if not self.use_calib:
            vehicle = None
        if vehicle and lidar_frame:
            graph = self._tf(dynamic=False)
            t_vl = np.eye(4) if vehicle == lidar_frame else graph.static_transform(vehicle, lidar_frame)
        if t_vl is None:
            t_vl = np.eye(4)
            why = (
                "calibration off (use_calib=False)"
                if not self.use_calib
                else f"no /tf_static from '{lidar_frame}' to {repr(vehicle) if vehicle else 'a vehicle frame'}"
            )
            how = f"KITTI default: '{lidar_frame}' taken as x forward, y left, z up at the vehicle origin ({why})"
            source = "kitti-default"
        elif vehicle == lidar_frame:
            how, source = f"'{lidar_frame}' is the vehicle frame", "identity"
        else:
            how, source = f"/tf_static {vehicle}->{lidar_frame}", "tf_static"
        z_shift = self.sensor_height_m - float(t_vl[2, 3])
        ego = np.eye(4)
        ego[:3, :3] = EGO_FROM_VEHICLE
        ego[2, 3] = z_shift
        tf = ego @ t_vl
        r = t_vl[:3, :3]
        rpy = np.degrees(
            [np.arctan2(r[2, 1], r[2, 2]), np.arcsin(np.clip(-r[2, 0], -1, 1)), np.arctan2(r[1, 0], r[0, 0])]
        )
        self._info.notes.setdefault("lidar_extrinsics", {})[lidar_frame] = {
            "source": source,
            "applied": how,
            "vehicle_frame": vehicle,
            "translation_m": [round(float(v), 6) for v in t_vl[:3, 3]],
            "rpy_deg": [round(float(v), 4) for v in rpy],
            "z_shift_m": round(z_shift, 6),
        }
        self._extrinsics[lidar_frame] = tf
        return tf
