"""Pose tracks from the pose-topic rows the metadata pass collected: pure functions, no file access.

NavSatFix (+ Imu orientation or the track direction for the heading) → UTM; Odometry and /tf chains →
the recording's own metric frame (``crs = LOCAL_CRS``). Each builder raises :class:`NoPose` when its
topic exists but gives no usable track. Times are int64 nanoseconds throughout.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...geo import meridian_convergence, track_heading, utm_crs_for, utm_to_wgs84, wgs84_to_utm, wrap_angle
from ...track import PoseTrack
from .base import RawMessage
from .topics import IMU, NAVSATFIX, ODOMETRY, TFMESSAGE
from .transforms import DynamicEdge, TfGraph, make_transform, quat_to_matrix

LOCAL_CRS = "LOCAL"
"""``PoseTrack.crs`` of a track in a recording's own metric frame (Odometry, /tf): not georeferenced."""

MAX_IMU_TILT_DEG = 30.0
"""An IMU whose z axis is further than this from vertical is mounted rotated: without /tf_static to the
vehicle frame its yaw is not the vehicle heading, so the track direction is used instead."""

StaticLookup = Callable[[str, str], "np.ndarray | None"]
"""``(target, source) → 4 × 4 T_target_source`` from /tf_static, or None (:meth:`TfGraph.static_transform`)."""


class NoPose(Exception):
    """A pose source that exists but gives no usable track (the reason is the message)."""


# -- stamps and frame names ---------------------------------------------------------------------
def stamp_ns(stamp: Any) -> int:
    """Nanoseconds of a ROS time from any decoder (rosbags/mcap-ros2: sec, nanosec; genpy: secs, nsecs)."""
    if hasattr(stamp, "nanosec"):
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)


def frame_name(name: str) -> str:
    """A tf frame name without its leading slash (ROS1 bags often write ``/base_link``)."""
    return name.lstrip("/")


def first_frame(frames: list[str]) -> str | None:
    """The first non-empty frame name; "" when all are empty, None when there are none."""
    return next((f for f in frames if f), frames[-1] if frames else None)


def order_stamps(t_ns: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Indices that sort ``t_ns`` (N,) and keep the first of equal stamps; (#steps back in time, #duplicates)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    backwards = int(np.count_nonzero(np.diff(t_ns) < 0))
    order = np.argsort(t_ns, kind="stable")
    ts = t_ns[order]
    first = np.concatenate([[True], np.diff(ts) > 0]) if len(ts) else np.zeros(0, bool)
    return order[first], backwards, int(np.count_nonzero(~first))


def fill_zero_stamps(t_ns: np.ndarray, log_ns: np.ndarray) -> tuple[np.ndarray, int]:
    """(N,) header stamps with each zero (unset) one replaced by its message's log time; and how many were."""
    t_ns = np.array(t_ns, dtype=np.int64)
    zero = t_ns == 0
    t_ns[zero] = np.asarray(log_ns, dtype=np.int64)[zero]
    return t_ns, int(zero.sum())


def clean_stamps(
    t_ns: np.ndarray, log_ns: np.ndarray, valid: np.ndarray | None = None, meta: dict | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The time clean-up of a pose topic: zero stamps → log time, ``valid`` rows only, sorted by stamp and
    the first of equal stamps kept.

    Args:
        t_ns, log_ns: (N,) header stamps (0 = unset) and log times of the rows, in reading order.
        valid: (N,) bool, the rows to keep (default all).
        meta: where given, gets ``zero_stamps_log_time_used``, ``time_backwards`` and
            ``duplicate_stamps_dropped`` (each only when non-zero).

    Returns:
        ``(t_ns, rows)``: (K,) int64 sorted unique stamps and (K,) int64 row indices into the inputs.
    """
    t_ns, zero = fill_zero_stamps(t_ns, log_ns)
    rows = np.arange(len(t_ns), dtype=np.int64) if valid is None else np.flatnonzero(valid)
    keep, back, dup = order_stamps(t_ns[rows])
    if meta is not None:
        if zero:
            meta["zero_stamps_log_time_used"] = zero
        if back:
            meta["time_backwards"] = back
        if dup:
            meta["duplicate_stamps_dropped"] = dup
    rows = rows[keep]
    return t_ns[rows], rows


# -- what the metadata pass keeps of each pose-topic message (decoded once, in the pass) -----------
def _stamped(raw: RawMessage, m: Any) -> tuple[int, int, str]:
    """(header stamp ns, log time ns, frame) that every row of a stamped message starts with."""
    return stamp_ns(m.header.stamp), raw.log_ns, frame_name(m.header.frame_id)


def _row_navsatfix(raw: RawMessage, m: Any) -> tuple:
    return (*_stamped(raw, m), m.latitude, m.longitude, m.altitude, int(m.status.status))


def _row_imu(raw: RawMessage, m: Any) -> tuple:
    q = m.orientation
    return (*_stamped(raw, m), q.x, q.y, q.z, q.w, float(m.orientation_covariance[0]))


def _row_odometry(raw: RawMessage, m: Any) -> tuple:
    p, q = m.pose.pose.position, m.pose.pose.orientation
    return (*_stamped(raw, m), frame_name(m.child_frame_id), p.x, p.y, p.z, q.x, q.y, q.z, q.w)


def _row_tf(raw: RawMessage, m: Any) -> tuple:
    out = []
    for ts in m.transforms:
        tr, q = ts.transform.translation, ts.transform.rotation
        out.append(
            (
                stamp_ns(ts.header.stamp),
                frame_name(ts.header.frame_id),
                frame_name(ts.child_frame_id),
                tr.x,
                tr.y,
                tr.z,
                q.x,
                q.y,
                q.z,
                q.w,
            )
        )
    return (raw.log_ns, out)


ROW_EXTRACTORS: dict[str, Callable[[RawMessage, Any], tuple]] = {
    NAVSATFIX: _row_navsatfix,
    IMU: _row_imu,
    ODOMETRY: _row_odometry,
    TFMESSAGE: _row_tf,
}
"""Message type → (raw message, decoded message) → the row the pass keeps of it."""


# -- the rows as arrays ---------------------------------------------------------------------------
@dataclass(frozen=True)
class FixRows:
    """NavSatFix messages in reading order (N rows)."""

    t_ns: np.ndarray  # (N,) int64 header stamps, 0 = unset
    log_ns: np.ndarray  # (N,) int64 log times
    frame: str | None  # the first non-empty frame_id ("" if all are empty, None without messages)
    lat: np.ndarray  # (N,) float64 degrees
    lon: np.ndarray  # (N,) float64 degrees
    alt: np.ndarray  # (N,) float64 metres
    status: np.ndarray  # (N,) int64 NavSatStatus: -1 no fix, 0 fix, 1 SBAS, 2 GBAS

    @classmethod
    def from_rows(cls, rows: list[tuple]) -> FixRows:
        a = np.array([r[3:] for r in rows], dtype=np.float64).reshape(-1, 4)
        lat, lon, alt = a[:, 0], a[:, 1], a[:, 2]
        status = np.array([r[6] for r in rows], dtype=np.int64)
        return cls(_ints(rows, 0), _ints(rows, 1), first_frame([r[2] for r in rows]), lat, lon, alt, status)


@dataclass(frozen=True)
class ImuRows:
    """Imu messages in reading order (M rows)."""

    t_ns: np.ndarray  # (M,) int64 header stamps, 0 = unset
    log_ns: np.ndarray  # (M,) int64 log times
    frame: str | None  # the first non-empty frame_id
    quat: np.ndarray  # (M, 4) float64 orientation x, y, z, w (of the IMU frame in the world frame)
    cov0: np.ndarray  # (M,) float64 orientation_covariance[0]; -1 = no orientation

    @classmethod
    def from_rows(cls, rows: list[tuple]) -> ImuRows:
        a = np.array([r[3:] for r in rows], dtype=np.float64).reshape(-1, 5)
        return cls(_ints(rows, 0), _ints(rows, 1), first_frame([r[2] for r in rows]), a[:, :4], a[:, 4])


@dataclass(frozen=True)
class OdomRows:
    """Odometry messages in reading order (N rows)."""

    t_ns: np.ndarray  # (N,) int64 header stamps, 0 = unset
    log_ns: np.ndarray  # (N,) int64 log times
    parent: str | None  # the first non-empty header.frame_id (the odometry's world frame)
    child: str | None  # the first non-empty child_frame_id (the body the poses are of)
    position: np.ndarray  # (N, 3) float64 metres in ``parent``
    quat: np.ndarray  # (N, 4) float64 orientation x, y, z, w
    children: tuple[str, ...] = ()  # (N,) child_frame_id of each message ("" = unset)

    @classmethod
    def from_rows(cls, rows: list[tuple]) -> OdomRows:
        a = np.array([r[4:] for r in rows], dtype=np.float64).reshape(-1, 7)
        return cls(
            _ints(rows, 0),
            _ints(rows, 1),
            first_frame([r[2] for r in rows]),
            first_frame([r[3] for r in rows]),
            a[:, :3],
            a[:, 3:],
            tuple(r[3] for r in rows),
        )


@dataclass(frozen=True)
class TfRows:
    """Every transform of a TFMessage topic in reading order, flattened over its messages (T rows)."""

    t_ns: np.ndarray  # (T,) int64 stamps, 0 = unset
    log_ns: np.ndarray  # (T,) int64 log time of the message each came in
    parent: list[str]  # header.frame_id of each
    child: list[str]  # child_frame_id of each
    translation: np.ndarray  # (T, 3) float64 metres, T_parent_child
    quat: np.ndarray  # (T, 4) float64 x, y, z, w

    @classmethod
    def from_rows(cls, rows: list[tuple]) -> TfRows:
        flat = [(tr, log_ns) for log_ns, transforms in rows for tr in transforms]
        a = np.array([tr[3:] for tr, _ in flat], dtype=np.float64).reshape(-1, 7)
        return cls(
            np.array([tr[0] for tr, _ in flat], dtype=np.int64),
            np.array([log for _, log in flat], dtype=np.int64),
            [tr[1] for tr, _ in flat],
            [tr[2] for tr, _ in flat],
            a[:, :3],
            a[:, 3:],
        )


def _ints(rows: list[tuple], k: int) -> np.ndarray:
    return np.array([r[k] for r in rows], dtype=np.int64)


# -- /tf_static and /tf ---------------------------------------------------------------------------
def static_graph(rows: TfRows | None) -> TfGraph:
    """The /tf_static graph (a later transform of the same edge replaces an earlier one)."""
    g = TfGraph()
    if rows is not None:
        for k, edge in enumerate(zip(rows.parent, rows.child)):
            g.static[edge] = make_transform(rows.translation[k], rows.quat[k])
    return g


def dynamic_graph(static: TfGraph, rows: TfRows | None) -> tuple[TfGraph, dict]:
    """/tf as time series on top of the static graph, and notes on what was repaired.

    Each edge's stamps are cleaned (zero → log time, sorted, first of equal stamps kept); an edge whose
    transform never changes (ROS1 ``static_transform_publisher`` on /tf) is also made static. The notes
    may hold ``tf_repaired`` (per edge: steps back in time, duplicates) and ``tf_zero_stamps``.
    """
    g = TfGraph(static=dict(static.static))
    notes: dict[str, Any] = {}
    if rows is None:
        return g, notes
    t_all, zero = fill_zero_stamps(rows.t_ns, rows.log_ns)
    vals_all = np.column_stack([rows.translation, rows.quat])
    groups: dict[tuple[str, str], list[int]] = {}
    for k, edge in enumerate(zip(rows.parent, rows.child)):
        groups.setdefault(edge, []).append(k)
    repaired = {}
    for edge, idx in groups.items():
        t_ns, vals = t_all[idx], vals_all[idx]
        keep, back, dup = order_stamps(t_ns)
        if back or dup:
            repaired[f"{edge[0]}->{edge[1]}"] = {"time_backwards": back, "duplicate_stamps": dup}
        t_ns, vals = t_ns[keep], vals[keep]
        if len(vals) > 1 and np.ptp(vals, axis=0).max() < 1e-9 and edge not in g.static:
            # A constant transform republished on /tf (ROS1 static_transform_publisher): static.
            g.static[edge] = make_transform(vals[0, :3], vals[0, 3:])
        g.dynamic[edge] = DynamicEdge(t_ns, vals[:, :3], vals[:, 3:])
    if repaired:
        notes["tf_repaired"] = repaired
    if zero:
        notes["tf_zero_stamps"] = f"{zero} /tf transforms had a zero stamp; their log time is used"
    return g, notes


BODY_FRAMES = ("base_link", "base_footprint")
"""REP-105 names of the vehicle body frame, preferred over wheel, joint and sensor frames."""


def body_candidates(graph: TfGraph, frame: str | None) -> list[str]:
    """The frames :func:`tf_track` tries as the vehicle body, in order."""
    if frame:
        return [frame]
    rep = [f for f in BODY_FRAMES if f in graph.frames]

    def busy(f: str) -> int:
        return sum(len(e.t_ns) for (_, c), e in graph.dynamic.items() if c == f)

    moving = sorted(graph.moving_frames(), key=lambda f: (-busy(f), f))
    return rep + [f for f in moving if f not in rep]


def _world_series(graph: TfGraph, body: str) -> tuple[str, tuple[np.ndarray, np.ndarray, list[str]]] | None:
    """(world frame, pose series of ``body`` in it) for the first world frame with a chain to ``body``."""
    for world in graph.world_frames():
        if world != body:
            series = graph.pose_series(world, body)
            if series is not None:
                return world, series
    return None


def tf_track(graph: TfGraph, topic: str, source: str, frame: str | None = None) -> tuple[PoseTrack, str]:
    """The pose of the body in a world frame along the chain of /tf edges; (track, body frame).

    The body is ``frame``, else the first REP-105 body frame (:data:`BODY_FRAMES`) with a chain from a world
    frame (also where wheels or sensors move below it), else the moving frame with the most transforms; the
    world is the first of :meth:`TfGraph.world_frames` with a chain to it. ``source`` prefixes
    :attr:`PoseTrack.source` (the recording kind).
    """
    if not graph.dynamic:
        raise NoPose("no transforms")
    tried = body_candidates(graph, frame)
    found = None
    for body in tried:
        found = _world_series(graph, body)
        if found is not None:
            break
    if found is None:
        worlds = ", ".join(graph.world_frames()) or "none"
        raise NoPose(f"no chain of transforms from a world frame ({worlds}) to {' or '.join(tried) or 'a moving frame'}")
    world, series = found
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
        source=f"{source} {topic} {world}->{body}",
        meta=meta,
    )
    return track, body


# -- Odometry -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class OdomBody:
    """The frame Odometry poses are turned into: the vehicle frame and how it is reached from the child frame."""

    frame: str | None  # the vehicle frame the track describes (None: the child frame is unknown)
    t_child_body: np.ndarray | None  # 4 × 4 T_child_vehicle from /tf_static; None where the poses stay as they are
    note: str | None  # which frame the poses are of and why (None for a child frame that is the body)


def odometry_body(child: str | None, frame: str | None, frames: set[str], static: StaticLookup | None) -> OdomBody:
    """The vehicle frame for Odometry poses of ``child`` (their child_frame_id), by the rule of :func:`tf_track`.

    ``frame`` (the one asked for) where given, else ``child`` where it is a REP-105 body frame
    (:data:`BODY_FRAMES`), else the first body frame of ``frames`` that /tf_static (``static``; None when
    calibration is off) links to ``child``. A chain from ``child`` moves the poses to it (a sensor or
    wheel frame's lever arm and mounting rotation); without one the poses stay of ``child``, said in ``note``.
    """
    if not child:
        return OdomBody(frame, None, f"the Odometry has no child_frame_id; its poses are taken as of {frame or 'the vehicle'}")
    if frame == child or (frame is None and child in BODY_FRAMES):
        return OdomBody(child, None, None)
    wanted = [frame] if frame else [f for f in BODY_FRAMES if f in frames]
    for body in wanted:
        t = static(child, body) if static is not None else None
        if t is not None:
            return OdomBody(body, t, f"poses of '{body}': the Odometry child frame '{child}' moved by /tf_static {child}->{body}")
    if static is None:
        why = "no /tf_static used (calibration off)"
    elif wanted:
        why = f"/tf_static has no chain from it to {' or '.join(repr(f) for f in wanted)}"
    else:
        why = f"/tf_static has no vehicle body frame ({' or '.join(BODY_FRAMES)})"
    if frame:
        return OdomBody(frame, None, f"poses of the Odometry child frame '{child}', taken as '{frame}' unmoved: {why}")
    return OdomBody(
        child,
        None,
        f"poses of the Odometry child frame '{child}', not a vehicle body frame: {why}; the ego frame is at '{child}'",
    )


def _yaw_rotations(yaw: np.ndarray) -> np.ndarray:
    """(N,) yaw in rad → (N, 3, 3) rotations about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.zeros((len(yaw), 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    return r


def odometry_track(
    rows: OdomRows,
    topic: str,
    source: str,
    frame: str | None = None,
    static: StaticLookup | None = None,
    frames: set[str] | frozenset[str] = frozenset(),
) -> tuple[PoseTrack, str | None]:
    """The Odometry poses in their parent frame, of the vehicle frame :func:`odometry_body` picks; heading
    from the orientation (or the direction of travel where the quaternions are zero); (track, vehicle frame).

    Messages of another child_frame_id than the first one are dropped (noted); ``static`` is the
    /tf_static lookup (None: calibration off), ``frames`` the frames /tf_static knows.
    """
    if not len(rows.t_ns):
        raise NoPose("no messages")
    parent = rows.parent
    child = rows.child
    ok = np.isfinite(rows.position).all(axis=1)
    meta: dict[str, Any] = {
        "topic": topic,
        "kind": "odometry",
        "local_frame": parent,
        "georeferenced": False,
        "crs_note": f"positions are metres in the recording's '{parent}' frame, not UTM",
    }
    if not ok.all():
        meta["nonfinite_dropped"] = int((~ok).sum())
    if rows.children:
        ids = np.array(rows.children, dtype=object)
        other = (ids != child) & (ids != "")
        if other.any():
            names = ", ".join(sorted({str(c) for c in ids[other]}))
            meta["other_child_frames_dropped"] = f"{int(other.sum())} messages of child frame {names} (not '{child}')"
            ok &= ~other
    if not ok.any():
        raise NoPose("no finite positions")
    t_ns, idx = clean_stamps(rows.t_ns, rows.log_ns, ok, meta)
    pos, q = rows.position[idx], rows.quat[idx]
    body = odometry_body(child, frame, set(frames), static)
    qn = np.linalg.norm(q, axis=1)
    if np.all(np.isfinite(qn) & (qn > 0.5)):
        rot, heading = quat_to_matrix(q), "ins"
        meta["heading"] = f"ins: {topic} orientation"
    else:
        # The direction of travel is the vehicle's heading; the child frame is turned from it by its mounting.
        rot, heading = _yaw_rotations(track_heading(pos[:, :2])), "track"
        if body.t_child_body is not None:
            rot = rot @ body.t_child_body[:3, :3].T
        meta["heading"] = f"track: {topic} has zero quaternions"
    if body.t_child_body is not None:
        t_pc = np.zeros((len(pos), 4, 4))
        t_pc[:, :3, :3], t_pc[:, :3, 3], t_pc[:, 3, 3] = rot, pos, 1.0
        t_pv = t_pc @ body.t_child_body
        pos, rot = t_pv[:, :3, 3], t_pv[:, :3, :3]
    if body.note:
        meta["odometry_frame"] = body.note
    track = PoseTrack(
        t_ns=t_ns,
        xy=pos[:, :2],
        yaw_rad=np.arctan2(rot[:, 1, 0], rot[:, 0, 0]),
        crs=LOCAL_CRS,
        heading_source=heading,  # type: ignore[arg-type]
        alt_m=pos[:, 2],
        frame_index=idx,
        source=f"{source} {topic}",
        meta=meta,
    )
    return track, body.frame


# -- NavSatFix + Imu ------------------------------------------------------------------------------
@dataclass
class GnssFixes:
    """The usable NavSatFix fixes (K, sorted by stamp) in UTM, before the heading is known."""

    t_ns: np.ndarray  # (K,) int64
    lat: np.ndarray  # (K,) float64 degrees
    lon: np.ndarray  # (K,) float64 degrees
    alt: np.ndarray  # (K,) float64 metres
    xy: np.ndarray  # (K, 2) float64 UTM easting, northing in metres
    crs: str
    frame_index: np.ndarray  # (K,) int64 message number on the topic
    frame: str | None  # the NavSatFix frame_id (the antenna)
    meta: dict


def gnss_fixes(rows: FixRows, topic: str, crs: str | None = None) -> GnssFixes:
    """Fixes with status ≥ 0 and valid lat/lon, time-cleaned, in ``crs`` (default: their UTM zone)."""
    n = len(rows.t_ns)
    if not n:
        raise NoPose("no messages")
    lat, lon, status = rows.lat, rows.lon, rows.status
    meta: dict[str, Any] = {"topic": topic, "kind": "navsatfix", "messages": n}
    no_fix = status < 0
    bad = ~no_fix & ~(np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180))
    if no_fix.any():
        meta["gnss_no_fix_dropped"] = int(no_fix.sum())
    if bad.any():
        meta["gnss_invalid_dropped"] = int(bad.sum())
    ok = ~no_fix & ~bad
    if not ok.any():
        raise NoPose(f"none of its {n} NavSatFix messages has a fix (status < 0 or invalid lat/lon)")
    t_ns, idx = clean_stamps(rows.t_ns, rows.log_ns, ok, meta)
    lat, lon, alt = lat[idx], lon[idx], rows.alt[idx]
    kinds, counts = np.unique(status[idx], return_counts=True)
    meta["gnss_status_counts"] = {int(k): int(c) for k, c in zip(kinds, counts)}  # 0 fix, 1 SBAS, 2 GBAS
    if len(t_ns) > 2:
        dt = np.diff(t_ns)
        long = dt > max(5 * np.median(dt), 1_000_000_000)
        if long.any():
            meta["gnss_gaps"] = (
                f"{int(long.sum())} gaps longer than 5× the median step; the longest is "
                f"{dt.max() / 1e9:.1f} s after {int(t_ns[int(np.argmax(dt))])} ns"
            )
    crs = crs or utm_crs_for(lat, lon)
    return GnssFixes(t_ns, lat, lon, alt, wgs84_to_utm(lat, lon, crs), crs, idx, rows.frame, meta)


def imu_yaw(
    imu: ImuRows | None, imu_topic: str | None, t_ns: np.ndarray, vehicle: str | None, static: StaticLookup
) -> tuple[np.ndarray | None, str]:
    """ENU heading (N,) in rad of ``vehicle`` at ``t_ns`` (N,) from the Imu orientation, or (None, why not).

    The IMU frame is rotated into ``vehicle`` by /tf_static (``static``) where it has that transform;
    an IMU tilted more than :data:`MAX_IMU_TILT_DEG` without it gives no heading, nor does one whose
    stamps do not overlap ``t_ns`` (±1 s). The second value says where the heading came from.
    """
    if imu is None or imu_topic is None:
        return None, "track: no sensor_msgs/Imu topic"
    if not len(imu.t_ns):
        return None, f"track: {imu_topic} has no messages"
    norm = np.linalg.norm(imu.quat, axis=1)
    valid = (imu.cov0 != -1.0) & np.isfinite(norm) & (norm > 0.5)
    if not valid.any():
        return None, f"track: {imu_topic} has no orientation (orientation_covariance[0] = -1 or a zero quaternion)"
    t_imu, idx = clean_stamps(imu.t_ns, imu.log_ns, valid)
    rot = quat_to_matrix(imu.quat[idx])  # (M, 3, 3) R_world_imu
    frame = imu.frame
    how = f"ins: {imu_topic} orientation"
    if vehicle and frame and vehicle != frame:
        t_iv = static(frame, vehicle)
        if t_iv is not None:
            rot = rot @ t_iv[:3, :3]
            how += f" rotated by /tf_static {frame}->{vehicle}"
        else:
            how += f" (no /tf_static {frame}->{vehicle}; IMU axes taken as the vehicle's)"
    tilt = np.degrees(np.arccos(np.clip(np.median(rot[:, 2, 2]), -1.0, 1.0)))
    if tilt > MAX_IMU_TILT_DEG:
        return None, (
            f"track: the {frame} frame of {imu_topic} has its z axis {tilt:.0f}° from vertical, so its yaw "
            "is not the vehicle heading (no /tf_static to the vehicle frame)"
        )
    span = 1_000_000_000  # 1 s of slack around the IMU stamps
    if t_ns[-1] < t_imu[0] - span or t_ns[0] > t_imu[-1] + span:
        return None, (
            f"track: {imu_topic} stamps ({t_imu[0]}..{t_imu[-1]} ns) do not overlap the pose stamps ({t_ns[0]}..{t_ns[-1]} ns)"
        )
    yaw = np.unwrap(np.arctan2(rot[:, 1, 0], rot[:, 0, 0]))
    out = wrap_angle(np.interp((t_ns - t_imu[0]).astype(np.float64), (t_imu - t_imu[0]).astype(np.float64), yaw))
    outside = int(np.count_nonzero((t_ns < t_imu[0] - span // 5) | (t_ns > t_imu[-1] + span // 5)))
    if outside:
        how += f"; {outside} poses outside the IMU time span take the nearest IMU heading"
    return np.asarray(out, dtype=np.float64), how


def gnss_track(
    fixes: GnssFixes,
    yaw: np.ndarray | None,
    heading: str,
    *,
    topic: str,
    imu_topic: str | None,
    source: str,
    frame: str | None = None,
    static: StaticLookup | None = None,
) -> PoseTrack:
    """The NavSatFix track with the Imu heading ``yaw`` (ENU, from :func:`imu_yaw`) turned to UTM grid
    north, or the direction of travel where ``yaw`` is None; ``heading`` says which (``meta["heading"]``).

    With ``frame`` other than the fixes' frame and a ``static`` lookup, the positions are moved by the
    antenna's /tf_static offset (lever arm) from the NavSatFix frame to ``frame``.
    """
    meta = dict(fixes.meta)
    xy, lat, lon, crs = fixes.xy, fixes.lat, fixes.lon, fixes.crs
    meta["heading"] = heading
    if yaw is None:
        yaw, kind = track_heading(xy), "track"
    else:
        # ENU yaw is measured from true east; UTM grid east differs by the meridian convergence
        # (as for KITTI OXTS, see sources/kitti.py), so the ego frame is exact in UTM.
        gamma = meridian_convergence(lat, lon, crs)
        yaw = wrap_angle(yaw + gamma)
        meta["yaw_frame"] = "utm-grid (ENU yaw + meridian convergence)"
        meta["meridian_convergence_rad"] = float(np.mean(gamma))
        kind = "ins"
    meta["imu_topic"] = imu_topic if kind == "ins" else None
    antenna = fixes.frame
    if frame and antenna and frame != antenna and static is not None:
        t_vf = static(frame, antenna)  # the antenna in the vehicle frame
        if t_vf is not None:
            ox, oy = float(t_vf[0, 3]), float(t_vf[1, 3])
            c, s = np.cos(yaw), np.sin(yaw)
            xy = xy - np.column_stack([c * ox - s * oy, s * ox + c * oy])
            lat, lon = utm_to_wgs84(xy, crs).T
            meta["lever_arm"] = f"moved from NavSatFix frame '{antenna}' to '{frame}' by ({ox:.3f}, {oy:.3f}) m"
        else:
            meta["lever_arm"] = f"not applied: no /tf_static between '{antenna}' and '{frame}'"
    return PoseTrack(
        t_ns=fixes.t_ns,
        xy=xy,
        yaw_rad=yaw,
        crs=crs,
        heading_source=kind,  # type: ignore[arg-type]
        latlon=np.column_stack([lat, lon]),
        alt_m=fixes.alt,
        frame_index=fixes.frame_index,
        source=f"{source} {topic}" + (f" + {imu_topic}" if kind == "ins" else ""),
        meta=meta,
    )
