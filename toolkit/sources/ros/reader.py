"""``RosRecording``: the :class:`~topotraj.toolkit.sources.base.Recording` protocol over ROS logs.

Reads ``.mcap`` (ROS2 CDR and ROS1 profiles, indexed or not), ROS1 ``.bag`` (any chunk compression) and
ROS2 bag folders (sqlite3 or mcap storage). Topics are found by message type and can be overridden
(:mod:`.topics`):

- LiDAR: ``sensor_msgs/PointCloud2`` (the busiest one), else raw packets decoded to points (:mod:`.packets`:
  Velodyne, Hesai, Ouster);
- pose, first that works (:mod:`.poses`): ``sensor_msgs/NavSatFix`` (+ ``sensor_msgs/Imu`` orientation for
  the heading) → UTM; ``/tf`` (a world frame such as ``map``/``world`` → the moving body) → local metric
  frame; ``nav_msgs/Odometry`` → local metric frame. Both prefer the REP-105 body frame (``base_link``,
  ``base_footprint``): Odometry of a sensor or wheel frame is moved to it along /tf_static. Local tracks have ``crs = "LOCAL"`` and say which frame
  in ``meta["local_frame"]``: they are not georeferenced, so a map must be given in that same frame;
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
Elsewhere scans are read through one open reader that moves forward across ``read_scans`` calls
(:mod:`.scans`; an ingest reading its keyframes block by block streams through the file once);
:meth:`RosRecording.close` releases it.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import InputFormatError, SourceError, TopotrajError
from ...track import PoseTrack
from ..base import DEFAULT_SENSOR_HEIGHT_M, Scan, SourceInfo
from ..remote_file import as_path, file_record
from .base import Backend, RawMessage, TopicInfo, header_stamp
from .mcap_chunks import Location
from .open import open_backend
from .packets import PACKET_TYPES
from .packets.source import PacketScans
from .pointcloud2 import (
    INTENSITY_NAMES,
    IntensitySpec,
    cloud_fields,
    decode_pointcloud2,
    fit_intensity_scale,
    guess_intensity,
    pointcloud2_to_xyzi,
)
from .poses import (
    LOCAL_CRS,
    MAX_IMU_TILT_DEG,
    ROW_EXTRACTORS,
    FixRows,
    ImuRows,
    NoPose,
    OdomRows,
    TfRows,
    dynamic_graph,
    frame_name,
    gnss_fixes,
    gnss_track,
    imu_yaw,
    odometry_track,
    stamp_ns,
    static_graph,
    tf_track,
)
from .scans import SEEK_GAP, ScanCursor, ScanIndex, make_scan_index, read_any_order, read_sorted
from .topics import IMU, NAVSATFIX, ODOMETRY, POINTCLOUD2, POSE_TYPES, TFMESSAGE, choose_topics, topic_listing
from .transforms import EGO_FROM_VEHICLE, TfGraph, lidar_extrinsics

# The constants that lived here before topics/poses/scans were split out stay importable from here.
__all__ = [
    "EGO_FROM_VEHICLE",
    "IMU",
    "LOCAL_CRS",
    "MAX_IMU_TILT_DEG",
    "NAVSATFIX",
    "ODOMETRY",
    "POINTCLOUD2",
    "POSE_TYPES",
    "SEEK_GAP",
    "TFMESSAGE",
    "VEHICLE_FRAME_NAMES",
    "RosRecording",
]

VEHICLE_FRAME_NAMES = ("base_link", "base_footprint", "vehicle", "ego")
"""Frames taken as the vehicle when the pose gives none (LiDAR-only recordings), if /tf_static has them."""


TIME_SOURCES = ("header", "log")
"""What times scans and poses: their header stamps, or the recording's log time of each message."""


def log_timed(msgtype: str, rows: list[tuple]) -> list[tuple]:
    """Pose-topic rows (:data:`~.poses.ROW_EXTRACTORS`) with each header stamp replaced by its message's log
    time: stamped rows start (stamp, log time, …), /tf rows are (log time, [(stamp, …) per transform])."""
    if msgtype == TFMESSAGE:
        return [(log, [(log, *tr[1:]) for tr in transforms]) for log, transforms in rows]
    return [(row[1], *row[1:]) for row in rows]


def _log_order(log_ns: list[int]) -> np.ndarray | None:
    """Stable order by log time of messages listed in file order; None where they already are in it."""
    a = np.asarray(log_ns, dtype=np.int64)
    if len(a) < 2 or bool(np.all(np.diff(a) >= 0)):
        return None
    return np.argsort(a, kind="stable")


def sample_cloud_points(be: Backend) -> dict[str, int]:
    """Points (width × height, else data bytes / point_step) in the first message of each PointCloud2 topic,
    where there are several to choose the LiDAR from; a topic whose sample cannot be read is left out."""
    clouds = sorted(t for t, i in be.topics.items() if i.msgtype == POINTCLOUD2 and i.count > 0)
    if len(clouds) < 2:
        return {}
    out = {}
    for topic in clouds:
        it = be.messages([topic])
        try:
            raw = next(it, None)
            msg = be.decode(raw) if raw is not None else None
        except TopotrajError:  # a corrupt first message: the topic is ranked last, reading it fails later
            msg = None
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()
        if msg is not None:
            n = int(msg.width) * int(msg.height)
            out[topic] = n if n else len(msg.data) // max(1, int(msg.point_step))
    return out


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
        salvage: read an MCAP whose data section is cut off or corrupt up to the damage, keeping every
            complete message (noted in ``info.notes["salvaged"]``), instead of refusing it
            (``topotraj ingest --salvage``). A damaged summary section or footer loses no message and is
            read either way (``info.notes["damage"]``).
        use_calib: apply the /tf_static LiDAR extrinsics (default); False uses the KITTI Velodyne mounting
            for every cloud, as the reference code does (``topotraj ingest --no-calib``).
        lidar_model: the LiDAR model of a raw packet topic where its packets do not name it (``--lidar-model``,
            e.g. ``HDL-64E``; :mod:`.packets.velodyne`).
        time_source: "header" (default): scans and poses are timed by their header stamps; "log": by the
            recording's log time of each message, for recordings whose sensors stamp on clocks that do not
            overlap (``topotraj ingest --time-source log``).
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
        salvage: bool = False,
        use_calib: bool = True,
        lidar_model: str | None = None,
        time_source: str = "header",
    ) -> None:
        if time_source not in TIME_SOURCES:
            raise SourceError(f"time source must be {' or '.join(TIME_SOURCES)} (got {time_source!r})")
        self.time_source = time_source
        self.path = as_path(path)  # a Path, or a RemoteRecordingFile read through ranged GETs
        self.sensor_height_m = float(sensor_height_m)
        self.frame = frame_name(frame) if frame else None
        self.intensity_field = intensity_field
        self.intensity_max = intensity_max
        self.drop_zero_points = drop_zero_points
        self.crs = crs
        self.use_calib = use_calib
        backend = open_backend(self.path, salvage=salvage)
        self._backend = backend  # kept only as the template for reopen(); holds no open file
        try:
            self.topics: dict[str, TopicInfo] = dict(backend.topics)
            self.kind = backend.kind
            self.start_ns, self.end_ns = backend.start_ns, backend.end_ns
            files = list(backend.files)
            backend_notes = dict(backend.notes)
            cloud_points = sample_cloud_points(backend) if lidar_topic is None else {}
        finally:
            backend.close()
        self._files = files
        name = self.path.name if self.path.is_dir() else self.path.stem
        if self.path.name.lower().endswith(".bag.active"):  # a recording rosbag record did not close
            name = self.path.name[: -len(".bag.active")]
        self._info = SourceInfo(name=name, kind=self.kind, notes={"format": self.kind, **backend_notes})
        notes = self._info.notes
        chosen = choose_topics(
            self.path,
            self.topics,
            notes,
            lidar_topic=lidar_topic,
            pose_topic=pose_topic,
            imu_topic=imu_topic,
            cloud_points=cloud_points,
        )
        self.lidar_topic, self.imu_topic = chosen.lidar, chosen.imu
        self.tf_topic, self.tf_static_topic = chosen.tf, chosen.tf_static
        self._pose_candidates = chosen.pose_candidates
        notes["topics"] = {
            "lidar": self.lidar_topic,
            "pose_candidates": [t for _, t in self._pose_candidates],
            "imu": self.imu_topic,
            "tf": self.tf_topic,
            "tf_static": self.tf_static_topic,
        }
        notes["sensor_height_m"] = self.sensor_height_m
        self._packets: PacketScans | None = None  # a LiDAR topic of raw packets, read through .packets
        if self.lidar_topic is not None and self.topics[self.lidar_topic].msgtype in PACKET_TYPES:
            self._packets = PacketScans(self.path, self.topics, self.lidar_topic, lidar_model)
            notes["lidar_packets"] = self._packets.status()
        if lidar_model is not None and (self._packets is None or self._packets.kind.vendor != "velodyne"):
            notes["lidar_model"] = (
                f"--lidar-model {lidar_model} not used: the LiDAR topic {self.lidar_topic} is not raw Velodyne packets"
            )
        self._pose: _PoseResult | None = None
        self._scan_index: ScanIndex | None = None
        self._rows: dict[str, list[tuple]] = {}  # per topic, what the pass kept of each message, reading order
        self._passes = 0  # passes over the file for metadata (tests pin it)
        self._scans = ScanCursor(self.path, self.lidar_topic, self._open)  # kept open across read_scans calls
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
            self._info.files = [file_record(p) for p in self._files if p.is_file()]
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

        def fetch(pos: int) -> Scan:
            if self._packets is not None:
                return self._packet_scan(pos, index)
            return self._decode_scan(*self._scan_message(pos, index), pos, index)

        if np.all(np.diff(idx) >= 0):
            return read_sorted(idx, fetch)
        return read_any_order(idx, fetch)

    # -- context manager (read_scans keeps one reader open across calls; close releases it) ------
    def close(self) -> None:
        """Release the reader that :meth:`read_scans` keeps open; later reads open a new one."""
        self._scans.close()

    @property
    def _scan_be(self) -> Backend | None:
        """The reader :meth:`read_scans` keeps open, or None (tests pin it)."""
        return self._scans.backend

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # never raise from a finaliser (also when __init__ failed half-way)
            pass

    def __enter__(self) -> RosRecording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- topics -------------------------------------------------------------------------------
    def topic_listing(self, limit: int = 20) -> str:
        """ "/a (Type, 12), /b (Type, 3), …" for error messages."""
        return topic_listing(self.topics, limit)

    def _open(self) -> Backend:
        return self._backend.reopen()

    def _no_lidar_message(self) -> str:
        return (
            f"{self.path} has no sensor_msgs/PointCloud2 messages (nor raw Velodyne, Hesai or Ouster packets), so it has "
            "no LiDAR scans; its topics are "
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
        lidar = lidar and not (self._packets is not None and self._packets.grouped)  # indexed by the packets' frame ids
        if not topics and not lidar:
            return
        rows: dict[str, tuple[list[int], list[tuple]]] = {t: ([], []) for t in topics}
        extract = {t: ROW_EXTRACTORS[self.topics[t].msgtype] for t in topics}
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
                        full = raw
                        if partial:
                            assert loc is not None  # a partial (head-only) message always comes with its location
                            full = be.read_located(loc, raw.log_ns)
                        m = be.decode(full)
                        stamp, frame = stamp_ns(m.header.stamp), m.header.frame_id
                    logs.append(raw.log_ns)
                    stamps.append(stamp)
                    frames.append(frame_name(frame))
                    locs.append(loc)
                else:
                    log_list, row_list = rows[raw.topic]
                    log_list.append(raw.log_ns)
                    row_list.append(extract[raw.topic](raw, be.decode(raw)))
            file_order = be.pass_order == "file"
        for topic, (log_list, row_list) in rows.items():
            order = _log_order(log_list) if file_order else None  # as the per-topic log-time readers give
            kept = row_list if order is None else [row_list[k] for k in order]
            self._rows[topic] = log_timed(self.topics[topic].msgtype, kept) if self.time_source == "log" else kept
        if lidar:
            order = _log_order(logs) if file_order else None
            self._scan_index = make_scan_index(
                logs, list(logs) if self.time_source == "log" else stamps, frames, locs, order, self._info.notes
            )
            if self.time_source == "log":
                self._info.notes["scan_stamps"] = "log times (--time-source log)"

    def _topic_rows(self, topic: str) -> list[tuple]:
        """What the pass kept of each message on ``topic``, in reading order (read on first use)."""
        if topic not in self._rows:
            self._collect({topic}, lidar=False)
        return self._rows[topic]

    def _index(self) -> ScanIndex:
        """Log time, header stamp and frame of every scan, read from the raw header bytes (no point decoding)."""
        if self._scan_index is None:
            if self.has_lidar and self._packets is not None and self._packets.grouped:
                self._scan_index = self._packets.build_index(self._open, self._info.notes)
            elif self.has_lidar:
                self._collect(set(), lidar=True)
            else:
                self._scan_index = make_scan_index([], [], [], [], None, self._info.notes)
        assert self._scan_index is not None  # _collect(lidar=True) sets it
        return self._scan_index

    def _tf(self, dynamic: bool) -> TfGraph:
        """The /tf_static graph (and with ``dynamic`` the /tf time series), read once and kept."""
        if self._graph is None:
            rows = TfRows.from_rows(self._topic_rows(self.tf_static_topic)) if self.tf_static_topic else None
            self._graph = static_graph(rows)
        if not dynamic:
            return self._graph
        if self._dyn_graph is None:
            rows = TfRows.from_rows(self._topic_rows(self.tf_topic)) if self.tf_topic else None
            self._dyn_graph, notes = dynamic_graph(self._graph, rows)
            self._info.notes.update(notes)
        return self._dyn_graph

    def _static_transform(self, target: str, source: str) -> np.ndarray | None:
        """4 × 4 ``T_target_source`` from /tf_static, or None."""
        return self._tf(dynamic=False).static_transform(target, source)

    # -- poses --------------------------------------------------------------------------------
    def _resolve_pose(self) -> _PoseResult:
        if self._pose is not None:
            return self._pose
        builders = {"navsatfix": self._gnss_track, "tf": self._tf_track, "odometry": self._odom_track}
        reasons = []
        for kind, topic in self._pose_candidates:
            try:
                track, frame = builders[kind](topic)
            except NoPose as e:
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
        fixes = gnss_fixes(FixRows.from_rows(self._topic_rows(topic)), topic, self.crs)
        vehicle = self.frame or fixes.frame
        imu = ImuRows.from_rows(self._topic_rows(self.imu_topic)) if self.imu_topic else None
        yaw, heading = imu_yaw(imu, self.imu_topic, fixes.t_ns, vehicle, self._static_transform)
        track = gnss_track(
            fixes,
            yaw,
            heading,
            topic=topic,
            imu_topic=self.imu_topic,
            source=self.kind,
            frame=self.frame,
            static=self._static_transform if self.use_calib else None,
        )
        return track, vehicle

    def _tf_track(self, topic: str) -> tuple[PoseTrack, str]:
        return tf_track(self._tf(dynamic=True), topic, self.kind, self.frame)

    def _odom_track(self, topic: str) -> tuple[PoseTrack, str | None]:
        graph = self._tf(dynamic=False)
        static = graph.static_transform if self.use_calib else None
        return odometry_track(OdomRows.from_rows(self._topic_rows(topic)), topic, self.kind, self.frame, static, graph.frames)

    # -- scans --------------------------------------------------------------------------------
    def _scan_message(self, pos: int, index: ScanIndex) -> tuple[Backend, RawMessage]:
        """The raw message of scan ``pos`` (through the reader kept open across calls)."""
        return self._scans.message(pos, index)

    def _decode_scan(self, be: Backend, raw: RawMessage, pos: int, index: ScanIndex) -> Scan:
        msg = be.decode(raw)
        frame = frame_name(msg.header.frame_id)
        try:
            spec = self._intensity(msg)
            dec = pointcloud2_to_xyzi(msg, spec, drop_zero=self.drop_zero_points, transform=self._lidar_to_ego(frame))
        except InputFormatError as e:
            raise InputFormatError(f"{self.path}: PointCloud2 message {pos} on {self.lidar_topic}: {e}") from e
        return self._scan(dec, pos, index)

    def _packet_scan(self, pos: int, index: ScanIndex) -> Scan:
        """Scan ``pos`` of a raw packet topic: decoded (:mod:`.packets`), then as a PointCloud2 scan."""
        packets = self._packets
        assert packets is not None  # only called for a packet topic
        cloud, frame = packets.read(pos, index, self._scans)
        dec = pointcloud2_to_xyzi(
            cloud, packets.intensity(self.intensity_max), drop_zero=self.drop_zero_points, transform=self._lidar_to_ego(frame)
        )
        self._info.notes["lidar_packets"] = packets.note()
        self._info.notes["intensity"] = packets.intensity(self.intensity_max).as_note()
        return self._scan(dec, pos, index)

    def _scan(self, dec: Any, pos: int, index: ScanIndex) -> Scan:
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
            if spec.field is not None:  # the first cloud of this layout checks the scale the layout suggests
                values = decode_pointcloud2(msg, [spec.field], drop_nonfinite=False)[spec.field]
                spec = fit_intensity_scale(spec, values)
            self._specs[key] = spec
            self._info.notes["intensity"] = spec.as_note()
        return spec

    # -- extrinsics ---------------------------------------------------------------------------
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
        tf, note = lidar_extrinsics(lidar_frame, vehicle, t_vl, self.sensor_height_m, self.use_calib)
        self._info.notes.setdefault("lidar_extrinsics", {})[lidar_frame] = note
        self._extrinsics[lidar_frame] = tf
        return tf
