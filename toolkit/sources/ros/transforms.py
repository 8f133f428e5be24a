"""Rigid transforms for ROS recordings: quaternions, 4 × 4 matrices and the /tf, /tf_static graph.

Convention (ROS tf): a ``TransformStamped`` with ``header.frame_id = P`` and ``child_frame_id = C``
is ``T_P_C``, the pose of C in P: a point p_C in C is ``T_P_C · p_C`` in P. Quaternions are (x, y, z, w).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions x, y, z, w (any norm > 0) → (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def make_transform(translation: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """(..., 3) translation and (..., 4) quaternion → (..., 4, 4) homogeneous transforms."""
    translation = np.asarray(translation, dtype=np.float64)
    rot = quat_to_matrix(quat)
    t = np.zeros(rot.shape[:-2] + (4, 4))
    t[..., :3, :3] = rot
    t[..., :3, 3] = translation
    t[..., 3, 3] = 1.0
    return t


# Vehicle frame (REP 103: x forward, y left, z up) → ego frame (x right, y forward, z up).
EGO_FROM_VEHICLE = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def lidar_to_ego(t_vl: np.ndarray, sensor_height_m: float) -> tuple[np.ndarray, float]:
    """4 × 4 cloud frame → ego frame (SPEC §2) from ``T_vehicle_lidar`` (4 × 4), and the z shift in metres.

    The ego frame is the vehicle frame turned to x right, y forward, z up and raised by
    ``sensor_height_m − (LiDAR height above the vehicle origin)``, so the ground is near z = 0.
    """
    z_shift = sensor_height_m - float(t_vl[2, 3])
    ego = np.eye(4)
    ego[:3, :3] = EGO_FROM_VEHICLE
    ego[2, 3] = z_shift
    return ego @ t_vl, z_shift


def rpy_deg(r: np.ndarray) -> np.ndarray:
    """(3,) roll, pitch, yaw in degrees (ZYX) of a 3 × 3 rotation matrix."""
    return np.degrees([np.arctan2(r[2, 1], r[2, 2]), np.arcsin(np.clip(-r[2, 0], -1, 1)), np.arctan2(r[1, 0], r[0, 0])])


def lidar_extrinsics(
    lidar_frame: str, vehicle: str | None, t_vl: np.ndarray | None, sensor_height_m: float, use_calib: bool = True
) -> tuple[np.ndarray, dict]:
    """4 × 4 cloud frame → ego frame, and the ``lidar_extrinsics`` note that says how it was made.

    Args:
        lidar_frame: the cloud's frame_id.
        vehicle: the vehicle frame (None: none known, or calibration off).
        t_vl: 4 × 4 ``T_vehicle_lidar`` (identity where the cloud is in the vehicle frame), or None where
            /tf_static does not have it: then the KITTI Velodyne mounting (x forward, y left, z up at the
            vehicle origin) is taken.
        sensor_height_m: LiDAR height above the ground.
        use_calib: False when calibration is off (only changes what the note says).
    """
    if t_vl is None:
        t_vl = np.eye(4)
        why = (
            "calibration off (use_calib=False)"
            if not use_calib
            else f"no /tf_static from '{lidar_frame}' to {repr(vehicle) if vehicle else 'a vehicle frame'}"
        )
        how = f"KITTI default: '{lidar_frame}' taken as x forward, y left, z up at the vehicle origin ({why})"
        source = "kitti-default"
    elif vehicle == lidar_frame:
        how, source = f"'{lidar_frame}' is the vehicle frame", "identity"
    else:
        how, source = f"/tf_static {vehicle}->{lidar_frame}", "tf_static"
    tf, z_shift = lidar_to_ego(t_vl, sensor_height_m)
    note = {
        "source": source,
        "applied": how,
        "vehicle_frame": vehicle,
        "translation_m": [round(float(v), 6) for v in t_vl[:3, 3]],
        "rpy_deg": [round(float(v), 4) for v in rpy_deg(t_vl[:3, :3])],
        "z_shift_m": round(z_shift, 6),
    }
    return tf, note


def invert(t: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms."""
    t = np.asarray(t, dtype=np.float64)
    out = np.zeros_like(t)
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def interpolate_pose(t_ns: np.ndarray, trans: np.ndarray, quat: np.ndarray, at_ns: np.ndarray) -> np.ndarray:
    """A pose sampled at sorted ``t_ns`` (M,) as translation (M, 3) and quaternion (M, 4) → (K, 4, 4) at ``at_ns``.

    Translation is linear, rotation a normalised linear blend of sign-aligned quaternions (close to slerp
    for the small steps between tf samples); times outside the samples take the nearest end.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    at_ns = np.asarray(at_ns, dtype=np.int64)
    if len(t_ns) == 1:
        return np.repeat(make_transform(trans[:1], quat[:1]), len(at_ns), axis=0)
    tt = (t_ns - t_ns[0]).astype(np.float64)
    aa = np.clip((at_ns - t_ns[0]).astype(np.float64), tt[0], tt[-1])
    hi = np.clip(np.searchsorted(tt, aa, side="right"), 1, len(tt) - 1)
    lo = hi - 1
    span = tt[hi] - tt[lo]
    frac = np.where(span > 0, (aa - tt[lo]) / np.where(span > 0, span, 1.0), 0.0)
    tr = trans[lo] + (trans[hi] - trans[lo]) * frac[:, None]
    q = np.asarray(quat, dtype=np.float64)
    flip = np.concatenate([[1.0], np.where(np.einsum("ij,ij->i", q[1:], q[:-1]) < 0, -1.0, 1.0)])
    q = q * np.cumprod(flip)[:, None]
    qi = q[lo] * (1 - frac)[:, None] + q[hi] * frac[:, None]
    return make_transform(tr, qi)


@dataclass
class DynamicEdge:
    """A moving parent → child transform: (M,) sorted unique stamps, (M, 3) translations, (M, 4) quaternions."""

    t_ns: np.ndarray
    trans: np.ndarray
    quat: np.ndarray

    @property
    def tfs(self) -> np.ndarray:
        """(M, 4, 4) ``T_parent_child`` at the stamps."""
        return make_transform(self.trans, self.quat)


@dataclass
class TfGraph:
    """The frames of a recording, from /tf_static (constant) and /tf (time series).

    Frame names are stored without a leading slash (ROS1 bags often write ``/base_link``).
    """

    static: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    dynamic: dict[tuple[str, str], DynamicEdge] = field(default_factory=dict)

    @property
    def frames(self) -> set[str]:
        return {f for edge in (*self.static, *self.dynamic) for f in edge}

    def _neighbours(self, static_only: bool) -> dict[str, list[tuple[str, tuple[str, str], bool]]]:
        nb: dict[str, list[tuple[str, tuple[str, str], bool]]] = {}
        edges = list(self.static) + ([] if static_only else list(self.dynamic))
        for parent, child in edges:
            nb.setdefault(parent, []).append((child, (parent, child), True))
            nb.setdefault(child, []).append((parent, (parent, child), False))
        return nb

    def path(self, source: str, target: str, static_only: bool = False) -> list[tuple[tuple[str, str], bool]] | None:
        """Shortest chain of edges from ``source`` to ``target`` (either direction), or None.

        Each step is (edge, forward): forward means the step goes parent → child along the edge.
        """
        if source == target:
            return []
        nb = self._neighbours(static_only)
        prev: dict[str, tuple[str, tuple[str, str], bool]] = {}
        seen = {source}
        queue = deque([source])
        while queue:
            f = queue.popleft()
            for g, edge, fwd in nb.get(f, []):
                if g in seen:
                    continue
                seen.add(g)
                prev[g] = (f, edge, fwd)
                if g == target:
                    steps = []
                    cur = target
                    while cur != source:
                        p, e, d = prev[cur]
                        steps.append((e, d))
                        cur = p
                    return steps[::-1]
                queue.append(g)
        return None

    def static_transform(self, target: str, source: str) -> np.ndarray | None:
        """``T_target_source`` from /tf_static alone (maps points in ``source`` into ``target``), or None."""
        steps = self.path(target, source, static_only=True)
        if steps is None:
            return None
        out = np.eye(4)
        for edge, fwd in steps:
            out = out @ (self.static[edge] if fwd else invert(self.static[edge]))
        return out

    def static_root(self, frame: str) -> str:
        """The top of ``frame``'s /tf_static tree (follow parents until there is none)."""
        parents = {child: parent for parent, child in self.static}
        seen = {frame}
        while frame in parents and parents[frame] not in seen:
            frame = parents[frame]
            seen.add(frame)
        return frame

    def moving_frames(self) -> list[str]:
        """Children of /tf edges that are not parents of another /tf edge (the tracked bodies)."""
        parents = {p for p, _ in self.dynamic}
        return sorted({c for _, c in self.dynamic if c not in parents})

    def world_frames(self) -> list[str]:
        """Parents of /tf edges that are children of none (map, world, odom…), preferred names first."""
        children = {c for _, c in (*self.static, *self.dynamic)}
        roots = {p for p, _ in self.dynamic if p not in children}
        order = {name: i for i, name in enumerate(("map", "world", "earth", "odom"))}
        return sorted(roots, key=lambda f: (order.get(f, len(order)), f))

    def pose_series(self, world: str, body: str) -> tuple[np.ndarray, np.ndarray, list[str]] | None:
        """``T_world_body`` over time: (M,) stamps, (M, 4, 4), and the frames of the chain; or None.

        The stamps are those of the busiest /tf edge on the chain; other moving edges are interpolated to
        them and static edges are constant.
        """
        steps = self.path(world, body)
        if steps is None:
            return None
        moving = [e for e, _ in steps if e in self.dynamic]
        if not moving:
            return None
        base = max(moving, key=lambda e: len(self.dynamic[e].t_ns))
        t_ns = self.dynamic[base].t_ns
        out = np.broadcast_to(np.eye(4), (len(t_ns), 4, 4)).copy()
        frames = [world]
        for edge, fwd in steps:
            if edge in self.dynamic:
                d = self.dynamic[edge]
                tf = d.tfs if edge == base else interpolate_pose(d.t_ns, d.trans, d.quat, t_ns)
            else:
                tf = np.broadcast_to(self.static[edge], (len(t_ns), 4, 4))
            out = out @ (tf if fwd else invert(tf))
            frames.append(edge[1] if fwd else edge[0])
        return t_ns, out, frames
