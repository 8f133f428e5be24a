"""Writing recordings as MCAP (ROS 2 profile, CDR) and ROS1 bags (the kitti2bag layout).

Messages are built with the rosbags type stores and serialised by rosbags (CDR for ROS 2, ROS1 wire
format for bags); the MCAP container is written by the ``mcap`` library with zstd chunks and a full
index, the bag by ``rosbags.rosbag1.Writer``. Both are read back by the independent readers in the tests.

Topics (kitti2bag names, used by both writers):
    /kitti/velo/pointcloud  sensor_msgs/PointCloud2  frame velo_link; ROS1: x, y, z, i float32 (kitti2bag);
                                                     ROS 2: x, y, z, intensity (0–255) float32, ring uint16 (Velodyne driver)
    /kitti/oxts/gps/fix     sensor_msgs/NavSatFix    frame imu_link
    /kitti/oxts/imu         sensor_msgs/Imu          frame imu_link, orientation = INS attitude (ENU, true north)
    /tf_static              tf2_msgs/TFMessage       base_link → imu_link (identity), imu_link → velo_link
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar, Iterable, Iterator, Protocol

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ..geo import meridian_convergence
from ..track import PoseTrack

if TYPE_CHECKING:
    from rosbags.interfaces import Connection


class RosMessage(Protocol):
    """A rosbags message object: every generated message class carries its ROS type name."""

    __msgtype__: ClassVar[str]


TS1 = get_typestore(Stores.ROS1_NOETIC)
if "tf2_msgs/msg/TFMessage" not in TS1.types:  # the noetic store lacks it; kitti2bag writes it
    TS1.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
TS2 = get_typestore(Stores.ROS2_HUMBLE)

LIDAR_TOPIC = "/kitti/velo/pointcloud"
GPS_TOPIC = "/kitti/oxts/gps/fix"
IMU_TOPIC = "/kitti/oxts/imu"
TF_STATIC_TOPIC = "/tf_static"

# PointField datatypes
_FLOAT32, _UINT16 = 7, 4


@dataclass(frozen=True)
class SensorScan:
    """One sweep in the sensor frame (x forward, y left, z up, like a Velodyne).

    Attributes:
        t_ns: stamp, ns.
        points: (N, 4) float32 x, y, z, intensity in [0, 1].
        ring: (N,) uint16 beam index (0 = top beam), or None.
    """

    t_ns: int
    points: np.ndarray
    ring: np.ndarray | None = None


@dataclass(frozen=True)
class Extrinsics:
    """The Velodyne in the IMU frame (KITTI calib_imu_to_velo inverted): translation (m) and rotation."""

    translation_m: tuple[float, float, float] = (-0.81, 0.32, 0.80)
    rotation: tuple[tuple[float, ...], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _quat_from_matrix(r: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (3, 3)."""
    w = np.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    return float(x), float(y), float(z), float(w)


def _quat_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return (
        float(sr * cp * cy - cr * sp * sy),
        float(cr * sp * cy + sr * cp * sy),
        float(cr * cp * sy - sr * sp * cy),
        float(cr * cp * cy + sr * sp * sy),
    )


class _Messages:
    """Builds the messages of one type store (ROS1 or ROS 2 differ in Header and field names)."""

    def __init__(self, ts, ros1: bool):
        self.ts, self.ros1, self.t = ts, ros1, ts.types

    def header(self, t_ns: int, frame: str):
        stamp = self.t["builtin_interfaces/msg/Time"](sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))
        if self.ros1:
            return self.t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return self.t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def vec3(self, v):
        return self.t["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(self, q):
        return self.t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])

    def cloud(self, scan: SensorScan):
        """ROS1: kitti2bag's layout (x, y, z, i float32, i = reflectance in [0, 1], 16-byte points).
        ROS 2: a Velodyne driver's layout (x, y, z, intensity 0–255 float32, ring uint16, padded to 20 bytes)."""
        n = len(scan.points)
        if self.ros1:
            names, formats, offsets, step, scale = ["x", "y", "z", "i"], ["<f4"] * 4, [0, 4, 8, 12], 16, 1.0
        else:
            names, formats, offsets, step, scale = (
                ["x", "y", "z", "intensity", "ring"],
                ["<f4"] * 4 + ["<u2"],
                [0, 4, 8, 12, 16],
                20,
                255.0,
            )
        rec = np.zeros(n, np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step}))
        for k, name in enumerate(names[:4]):
            rec[name] = scan.points[:, k] * (scale if k == 3 else 1.0)
        if "ring" in names:
            rec["ring"] = scan.ring if scan.ring is not None else 0
        fields = [
            self.t["sensor_msgs/msg/PointField"](name=name, offset=off, datatype=_UINT16 if name == "ring" else _FLOAT32, count=1)
            for name, off in zip(names, offsets)
        ]
        return self.t["sensor_msgs/msg/PointCloud2"](
            header=self.header(scan.t_ns, "velo_link"),
            height=1,
            width=n,
            fields=fields,
            is_bigendian=False,
            point_step=step,
            row_step=step * n,
            data=rec.view(np.uint8).ravel(),
            is_dense=bool(np.isfinite(scan.points).all()),
        )

    def fix(self, t_ns: int, lat: float, lon: float, alt: float):
        status = self.t["sensor_msgs/msg/NavSatStatus"](status=2, service=1)  # GBAS fix (RTK), GPS
        return self.t["sensor_msgs/msg/NavSatFix"](
            header=self.header(t_ns, "imu_link"),
            status=status,
            latitude=float(lat),
            longitude=float(lon),
            altitude=float(alt),
            position_covariance=np.diag([0.02**2] * 3).ravel(),
            position_covariance_type=2,
        )

    def imu(self, t_ns: int, q, yaw_rate: float):
        cov = np.zeros(9)
        return self.t["sensor_msgs/msg/Imu"](
            header=self.header(t_ns, "imu_link"),
            orientation=self.quat(q),
            orientation_covariance=cov,
            angular_velocity=self.vec3((0.0, 0.0, yaw_rate)),
            angular_velocity_covariance=cov,
            linear_acceleration=self.vec3((0.0, 0.0, 9.81)),
            linear_acceleration_covariance=cov,
        )

    def tf_static(self, t_ns: int, extrinsics: Extrinsics):
        def tf(parent, child, trans, q):
            return self.t["geometry_msgs/msg/TransformStamped"](
                header=self.header(t_ns, parent),
                child_frame_id=child,
                transform=self.t["geometry_msgs/msg/Transform"](translation=self.vec3(trans), rotation=self.quat(q)),
            )

        r = np.asarray(extrinsics.rotation, np.float64)
        return self.t["tf2_msgs/msg/TFMessage"](
            transforms=[
                tf("base_link", "imu_link", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
                tf("imu_link", "velo_link", extrinsics.translation_m, _quat_from_matrix(r)),
            ]
        )


@dataclass(frozen=True)
class Attitude:
    """Per-pose roll and pitch (N,) in rad for the IMU orientation, in the OXTS / pykitti convention
    R = Rz(yaw)·Ry(pitch)·Rx(roll) (what ``World.vehicle_states`` reports). Without one the body is level."""

    roll_rad: np.ndarray
    pitch_rad: np.ndarray


def recording_messages(
    msgs: _Messages, track: PoseTrack, scans: Iterable[SensorScan], extrinsics: Extrinsics, attitude: Attitude | None = None
) -> Iterator[tuple[str, int, RosMessage]]:
    """(topic, log time ns, message) in time order: /tf_static first, then GNSS + IMU per pose and the
    scans interleaved by stamp. The IMU orientation is the true-north ENU attitude (grid yaw − γ)."""
    if track.latlon is None:
        raise ValueError("the track needs latlon to write NavSatFix")
    gamma = meridian_convergence(track.latlon[:, 0], track.latlon[:, 1], track.crs)
    yaw_true = track.yaw_rad - gamma
    t = track.t_ns
    rate = np.gradient(np.unwrap(track.yaw_rad), t / 1e9) if len(t) > 1 else np.zeros(len(t))
    alt = track.alt_m if track.alt_m is not None else np.zeros(len(t))
    yield TF_STATIC_TOPIC, int(t[0]), msgs.tf_static(int(t[0]), extrinsics)
    roll = attitude.roll_rad if attitude is not None else np.zeros(len(t))
    pitch = attitude.pitch_rad if attitude is not None else np.zeros(len(t))
    scan_iter = iter(scans)
    nxt = next(scan_iter, None)
    for i in range(len(t)):
        while nxt is not None and nxt.t_ns < t[i]:
            yield LIDAR_TOPIC, int(nxt.t_ns), msgs.cloud(nxt)
            nxt = next(scan_iter, None)
        yield GPS_TOPIC, int(t[i]), msgs.fix(int(t[i]), track.latlon[i, 0], track.latlon[i, 1], alt[i])
        q = _quat_from_rpy(float(roll[i]), float(pitch[i]), float(yaw_true[i]))
        yield IMU_TOPIC, int(t[i]), msgs.imu(int(t[i]), q, float(rate[i]))
    while nxt is not None:
        yield LIDAR_TOPIC, int(nxt.t_ns), msgs.cloud(nxt)
        nxt = next(scan_iter, None)


def write_mcap(
    path: Path | str,
    track: PoseTrack,
    scans: Iterable[SensorScan],
    extrinsics: Extrinsics = Extrinsics(),
    attitude: Attitude | None = None,
) -> Path:
    """A ROS 2 MCAP (CDR, zstd chunks, indexed) with the kitti2bag topics."""
    msgs = _Messages(TS2, ros1=False)
    return write_ros2_mcap(path, recording_messages(msgs, track, scans, extrinsics, attitude))


def write_ros2_mcap(path: Path | str, messages: Iterable[tuple[str, int, RosMessage]], chunk_size: int = 1024 * 1024) -> Path:
    """(topic, log time ns, rosbags ROS 2 message) in order → a ROS 2 MCAP (CDR, zstd chunks of about
    ``chunk_size`` bytes, mcap's default; indexed), written under a temporary name and renamed when complete."""
    from mcap.writer import CompressionType, Writer

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial")
    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=chunk_size)
        w.start(profile="ros2", library="topotraj synth")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        for topic, t_ns, msg in messages:
            typ = msg.__msgtype__
            if typ not in schemas:
                schemas[typ] = w.register_schema(typ, "ros2msg", TS2.generate_msgdef(typ, ros_version=2)[0].encode())
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "cdr", schemas[typ])
            w.add_message(channels[topic], log_time=t_ns, data=bytes(TS2.serialize_cdr(msg, typ)), publish_time=t_ns)
        w.finish()
    tmp.replace(path)
    return path


def write_bag(
    path: Path | str,
    track: PoseTrack,
    scans: Iterable[SensorScan],
    extrinsics: Extrinsics = Extrinsics(),
    attitude: Attitude | None = None,
) -> Path:
    """A ROS1 bag (v2.0, lz4 chunks) in the kitti2bag layout, via rosbags' writer."""
    from rosbags.rosbag1 import Writer

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial")
    if tmp.exists():
        tmp.unlink()
    msgs = _Messages(TS1, ros1=True)
    w = Writer(tmp)
    w.set_compression(Writer.CompressionFormat.LZ4)
    with w:
        conns: dict[str, Connection] = {}
        for topic, t_ns, msg in recording_messages(msgs, track, scans, extrinsics, attitude):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msg.__msgtype__, typestore=TS1)
            w.write(conns[topic], t_ns, TS1.serialize_ros1(msg, msg.__msgtype__))
    tmp.replace(path)
    return path
