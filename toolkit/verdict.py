"""Whether a recording (or a store) is usable for training, and if not, why: facts in, one verdict out.

``ingest`` and ``inspect RECORDING`` end with a verdict per recording, and ``label``, ``eval`` and ``train``
refuse zero samples with it; all of them gather :class:`RecordingFacts` (``toolkit/sources/facts.py`` from
a recording, :func:`store_facts` from a store's attributes) and call :func:`verdict`. Nothing here reads a
file: the rules are small pure functions, each with one sentence that says what to do.

A sample (SPEC §3) needs ``min_past`` keyframes before it and ``num_future`` after it (counting itself when
``include_current``), keyframes ``keyframe_spacing_m`` apart, a LiDAR BEV and a map to label it against.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .labels.samples import LabelParams

LASERSCAN = "sensor_msgs/msg/LaserScan"

WORLD_FRAMES = frozenset({"map", "world", "earth", "odom", "odom_combined", "utm", "enu", "local_enu", "camera_init"})
"""Parents of a /tf or Odometry pose that name a world frame (REP-105 and common SLAM names); a constant
transform from any other frame is a sensor-to-sensor mounting, not the vehicle's motion."""

PLANE_TOLERANCE_M = 0.03
"""A cloud whose points (99th percentile) lie within this of one plane is a 2-D scan."""

STATIONARY_S = 5.0
"""A drive that lasts at least this long (s) and never moves one keyframe spacing is a stationary vehicle; a
shorter one is a drive too short (a fraction of a second of a moving car)."""

CONSTANT_M, CONSTANT_RAD = 0.01, 1e-3
"""A pose track that moves less than this (position, yaw) over its whole length is constant."""


def raw_packet_reason(msgtype: str) -> str | None:
    """ "raw velodyne packets (VelodyneScan) rather than a point cloud, not decoded; decoding needs pip install
    'topotraj[velodyne]'" for a raw-packet message type, else None. A verdict gives it only where the packets
    were not decoded (the decoder missing, or packets it cannot read); decoded packets are the LiDAR."""
    from .sources.ros.packets import PACKET_TYPES  # the decoders' own table: a verdict and a decoder agree

    kind = PACKET_TYPES.get(msgtype)
    if kind is None:
        return None
    return (
        f"raw {kind.vendor} packets ({msgtype.split('/')[-1]}) rather than a point cloud, not decoded; "
        f"decoding needs {kind.library} ({kind.install})"
    )


def plane_distance_m(points: np.ndarray) -> float:
    """99th percentile of the points' distances (m) to their best-fit plane; ``points`` (N, ≥3) x, y, z.

    inf for fewer than 3 finite points (no plane to speak of)."""
    xyz = np.asarray(points, np.float64)[:, :3]
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if len(xyz) < 3:
        return float("inf")
    centred = xyz - xyz.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    return float(np.percentile(np.abs(centred @ vt[-1]), 99))


def is_constant(xy: np.ndarray, yaw_rad: np.ndarray) -> bool:
    """True when a pose track (N, 2) m / (N,) rad never moves: every position within :data:`CONSTANT_M` of
    the first, every yaw within :data:`CONSTANT_RAD`."""
    if len(xy) == 0:
        return True
    d = np.hypot(*(np.asarray(xy, np.float64) - xy[0]).T)
    turn = np.abs(np.angle(np.exp(1j * (np.asarray(yaw_rad, np.float64) - yaw_rad[0]))))
    return bool(d.max() < CONSTANT_M and turn.max() < CONSTANT_RAD)


def keyframes_needed(params: LabelParams) -> int:
    """Keyframes a drive needs for one sample: ``min_past`` before, the current one, and the future after it."""
    return params.min_past + (0 if params.include_current else 1) + params.num_future


def length_needed_m(params: LabelParams) -> float:
    """Travel (m) that gives :func:`keyframes_needed` keyframes ``keyframe_spacing_m`` apart."""
    return (keyframes_needed(params) - 1) * params.keyframe_spacing_m


@dataclass(frozen=True)
class RecordingFacts:
    """What the verdict rules look at; every field is optional so each caller gives what it knows.

    Attributes:
        pose: the pose source, e.g. "/fix (navsatfix)"; None where no pose track could be built.
        no_pose: why there is no pose track (where ``pose`` is None).
        sensor_transform: the pose source is a sensor-to-sensor transform (a sentence saying which), or None.
        lidar: the LiDAR topic or folder ingest rasterises; None where there is none.
        lidar_skipped: ``--no-lidar`` was given.
        laser_scans: sensor_msgs/LaserScan topics (2-D scans, not read).
        planar: the LiDAR's points all lie in one plane (a sentence saying so), or None.
        packets: (topic, message type) of raw LiDAR packet topics (not decoded).
        keyframes: keyframes of the drive; travel_m: its path length, m; duration_s: how long its poses last, s.
        labelled: a map was given (True), not (False), or labelling was not asked (None: inspect).
        samples: samples labelled (None: not labelled).
        drops: the label statistics (``dropped_short_future``, ``samples_without_scan``, …) of a labelled drive.
        clocks: the scan and pose clocks do not overlap (the sentence of ``clock_mismatch``), or None.
        skipped: topics skipped because their message definitions cannot be read (topic → sentence).
        error: why ingest failed where none of the rules explains it.
        store: the facts are a store's (its reasons say what to do with the store, not the recording).
        params: the label parameters (keyframe spacing, past and future lengths).
    """

    pose: str | None = None
    no_pose: str = ""
    sensor_transform: str | None = None
    lidar: str | None = None
    lidar_skipped: bool = False
    laser_scans: tuple[str, ...] = ()
    planar: str | None = None
    packets: tuple[tuple[str, str], ...] = ()
    keyframes: int | None = None
    travel_m: float | None = None
    duration_s: float | None = None
    labelled: bool | None = None
    samples: int | None = None
    drops: dict[str, Any] = field(default_factory=dict)
    clocks: str | None = None
    skipped: dict[str, str] = field(default_factory=dict)
    error: str | None = None
    store: bool = False
    params: LabelParams = field(default_factory=LabelParams)


@dataclass(frozen=True)
class Verdict:
    """Usable for training or not, the reasons (one sentence each, with what to do) and, for a usable
    recording that still needs a step (a map), a hint."""

    usable: bool
    reasons: list[str]
    hint: str | None = None

    def line(self) -> str:
        """ "usable for training: yes" or "usable for training: no, because A; and B"."""
        if self.usable:
            return "usable for training: yes" + (f" ({self.hint})" if self.hint else "")
        return "usable for training: no, because " + "; and ".join(self.reasons)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _pose_reasons(f: RecordingFacts) -> list[str]:
    if f.pose is None:
        why = f" ({f.no_pose})" if f.no_pose else ""
        return [
            f"no pose source{why}: record sensor_msgs/NavSatFix, nav_msgs/Odometry or a /tf map→base_link, or pass --pose-topic"
        ]
    if f.sensor_transform:
        return [f"the pose is a sensor-to-sensor transform, not the vehicle's motion: {f.sensor_transform}; pass --pose-topic"]
    return []


def _lidar_reasons(f: RecordingFacts) -> list[str]:
    if f.lidar_skipped:
        return ["poses only: --no-lidar leaves out the LiDAR BEV that training needs; ingest without --no-lidar"]
    if f.lidar is not None:
        if f.planar:
            return [f"a 2-D laser scan rather than a 3-D point cloud: {f.planar}"]
        return []
    out = [f"{topic}: {raw_packet_reason(typ)}" for topic, typ in f.packets if raw_packet_reason(typ)]
    if f.laser_scans:
        out.append(
            f"a 2-D laser scan ({LASERSCAN.split('/')[-1]} on {', '.join(f.laser_scans)}) rather than a 3-D point "
            "cloud; the BEV needs a 3-D LiDAR (sensor_msgs/PointCloud2)"
        )
    if not out and f.store:
        out.append("poses only / no LiDAR: the store lacks a LiDAR BEV (its recording has no point cloud, or --no-lidar)")
    if not out:
        out.append(
            "poses only / no LiDAR: no point cloud (a sensor_msgs/PointCloud2 topic, a KITTI velodyne_points folder), "
            "so there is no BEV to train on"
        )
    return out


def _motion_reasons(f: RecordingFacts) -> list[str]:
    if f.keyframes is None or f.pose is None or f.sensor_transform:
        return []
    p = f.params
    travel = "" if f.travel_m is None else f", {f.travel_m:.1f} m of travel"
    if f.keyframes <= 1 and (f.duration_s or 0.0) >= STATIONARY_S:
        return [
            f"the vehicle is stationary: in {f.duration_s:.0f} s it never moves {p.keyframe_spacing_m:g} m from where "
            f"it starts{travel}"
        ]
    need = keyframes_needed(p)
    if f.keyframes < need:
        return [
            f"the drive is too short for past + future: {f.keyframes} keyframe{'' if f.keyframes == 1 else 's'}{travel}; "
            f"a sample needs {need} keyframes "
            f"{p.keyframe_spacing_m:g} m apart ({p.min_past} past, {p.num_future} future), at least "
            f"{length_needed_m(p):g} m of travel"
        ]
    return []


def _label_reasons(f: RecordingFacts) -> list[str]:
    if f.labelled is False and f.store:
        return ["the store lacks labels (ingested without --map): label it with topotraj label STORE --map MAP"]
    if f.labelled is False:
        return [
            "no map given, so it is unlabelled: pass --map MAP (from topotraj build-map or topotraj click, or any "
            "click file), or label the store later with topotraj label STORE --map MAP"
        ]
    if f.labelled and f.samples == 0:
        d = f.drops
        parts = [
            f"{d[k]} {what}"
            for k, what in (
                ("samples_without_scan", "keyframes without a LiDAR scan"),
                ("samples_across_pose_gap", "keyframes whose past or future spans a gap in the poses"),
                ("dropped_short_future", "keyframes without enough future"),
            )
            if d.get(k)
        ]
        return ["no sample was labelled" + (f" ({', '.join(parts)})" if parts else "")]
    return []


def verdict(f: RecordingFacts) -> Verdict:
    """The verdict on a recording (or store) from what is known of it; reasons in the order pose, LiDAR,
    motion, clocks, labels, skipped topics, and a failed ingest's own error where no rule explains it."""
    reasons = _pose_reasons(f) + _lidar_reasons(f) + _motion_reasons(f)
    if f.clocks:
        reasons.append(f"{f.clocks}; pass --time-source log to pair them by the recording's log time")
    if not (f.labelled and reasons):  # "no sample was labelled" adds nothing to a reason that says why
        reasons += _label_reasons(f)
    if f.skipped:
        reasons.append("topics ingest would read were skipped: " + "; ".join(f.skipped.values()))
    if f.error and not reasons:
        reasons.append(f.error)
    hint = None
    if not reasons and f.labelled is None:
        hint = "ingest it with --map MAP to label it"
    return Verdict(not reasons, reasons, hint)


def store_facts(attrs: dict[str, Any], samples: int) -> RecordingFacts:
    """What a store's attributes tell of its recording: LiDAR BEV or not, labelled or not, keyframes and
    label statistics (``samples``: the rows it holds)."""
    stats = attrs.get("stats", {}) or {}
    params = LabelParams.from_dict(attrs["label_params"]) if attrs.get("label_params") else LabelParams()
    source = attrs.get("source", {}) or {}
    return RecordingFacts(
        pose=str(source.get("path", "the store")),
        lidar=str(source.get("path")) if stats.get("bev") else None,
        keyframes=stats.get("keyframes"),
        labelled=bool(attrs.get("labelled")),
        samples=samples,
        drops=stats,
        store=True,
        params=params,
    )


def no_samples_reason(stores: list[tuple[str, dict[str, Any], int]]) -> str | None:
    """Why stores (name, attributes, samples) hold no usable sample, one clause per store; None where some
    sample is there."""
    if sum(n for _, _, n in stores) > 0:
        return None
    parts = []
    for name, attrs, n in stores:
        found = verdict(store_facts(attrs, n))
        parts.append(f"{name}: " + ("; ".join(found.reasons) if found.reasons else "no sample"))
    return " | ".join(parts)


def require_samples(where: str, stores: list[tuple[str, dict[str, Any], int]], command: str) -> None:
    """Refuse (:class:`~topotraj.toolkit.errors.NoSamplesError`) a ``command`` over stores that hold no sample,
    with the verdict on each; nothing where one sample is there."""
    from .errors import NoSamplesError

    why = no_samples_reason(stores)
    if why is not None:
        raise NoSamplesError(f"{command}: {where} holds no usable sample, because {why}")
