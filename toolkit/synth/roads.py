"""Road networks for synthetic worlds, and drives routed through them.

Everything here is in a local metric frame (metres east, north of the world origin); a world's
``origin_xy`` places it in UTM. A network is a graph of nodes (intersections, dead ends) and edges
(road centrelines as polylines); each edge carries a :class:`RoadStyle` that fixes its cross-section,
so the lane a drive uses is known before the world is built.

    net = grid_network(seed=3)                  # or curvy_network / rural_network
    drive = route_drive(net, seed=3, length_m=1500)
    drive.track                                 # PoseTrack, 10 Hz, realistic speeds and stops
    drive.centreline                            # the road centre under the drive (what a person clicks)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from ..geo import (
    arc_length,
    densify,
    interpolate_at,
    utm_crs_for,
    wgs84_to_utm,
)
from ..track import PoseTrack, ins_track

KARLSRUHE_LATLON = (49.0110, 8.4160)
"""Default world origin (the KITTI city; UTM zone 32N)."""

DEFAULT_START_NS = int(np.datetime64("2011-09-26T13:00:00", "ns").astype(np.int64))
"""Default start of a synthetic drive: KITTI-style local wall-clock time read as UTC."""


# -- cross-sections ----------------------------------------------------------------------------
@dataclass(frozen=True)
class RoadStyle:
    """Cross-section of a road, all widths in metres; "left"/"right" are relative to the polyline direction.

    Urban: asphalt of ``width_m`` (parking lanes included) between curbs of ``curb_height_m``, sidewalks
    beyond. Rural: an unpaved track of ``width_m`` with grass verges and optional ditches, no curbs.
    """

    kind: str  # "urban" | "rural"
    width_m: float
    parking_left_m: float = 0.0
    parking_right_m: float = 0.0
    sidewalk_left_m: float = 0.0
    sidewalk_right_m: float = 0.0
    curb_height_m: float = 0.0
    centre_line: int = 0  # 0 none, 1 dashed, 2 solid
    edge_lines: bool = False
    grass_strip: bool = False  # rural: grass between the wheel ruts
    verge_m: float = 0.0
    ditch_left_m: float = 0.0  # ditch width, 0 = none
    ditch_right_m: float = 0.0
    ditch_depth_m: float = 0.0

    @property
    def driving_centre_m(self) -> float:
        """Lateral offset (left positive) of the middle of the driving lanes from the polyline."""
        return 0.5 * (self.parking_right_m - self.parking_left_m)

    @property
    def driving_width_m(self) -> float:
        return self.width_m - self.parking_left_m - self.parking_right_m

    def lane_offset_m(self, forward: bool = True) -> float:
        """Lateral offset (left positive, in the polyline's frame) of a vehicle driving on the right.

        Two-lane urban roads: the middle of the right lane. Rural tracks (one lane): slightly right of centre.
        """
        sign = 1.0 if forward else -1.0
        if self.kind == "rural":
            return -sign * min(0.4, 0.1 * self.width_m)
        return self.driving_centre_m - sign * 0.25 * self.driving_width_m

    @property
    def half_extent_m(self) -> float:
        """Largest lateral reach of the road's surface features (sidewalks, verges, ditches) from the centre."""
        side = max(self.sidewalk_left_m, self.sidewalk_right_m) + self.verge_m + max(self.ditch_left_m, self.ditch_right_m)
        return 0.5 * self.width_m + side


def random_style(kind: str, rng: np.random.Generator) -> RoadStyle:
    """A plausible cross-section drawn from ``rng``: urban 6–9 m asphalt, rural 3–5 m tracks."""
    if kind == "urban":
        width = float(rng.uniform(6.0, 9.0))
        park_l = park_r = 0.0
        # Residential streets: cars parked along the curb on one or both sides when there is room.
        if width >= 7.2:
            u = rng.random()
            if width >= 8.4 and u < 0.35:
                park_l = park_r = 2.0
            elif u < 0.75:
                park_r = 2.0
            elif u < 0.9:
                park_l = 2.0
        return RoadStyle(
            kind="urban",
            width_m=width,
            parking_left_m=park_l,
            parking_right_m=park_r,
            sidewalk_left_m=float(rng.uniform(1.5, 4.0)),
            sidewalk_right_m=float(rng.uniform(1.5, 4.0)),
            curb_height_m=float(rng.uniform(0.12, 0.15)),
            centre_line=int(rng.choice([0, 1, 2], p=[0.45, 0.4, 0.15])),
            edge_lines=bool(rng.random() < 0.25),
        )
    if kind == "rural":
        width = float(rng.uniform(3.0, 5.0))
        has_ditch = rng.random() < 0.6
        return RoadStyle(
            kind="rural",
            width_m=width,
            grass_strip=bool(width < 4.2 and rng.random() < 0.6),
            verge_m=float(rng.uniform(0.5, 2.0)),
            ditch_left_m=float(rng.uniform(1.0, 2.0)) if has_ditch and rng.random() < 0.7 else 0.0,
            ditch_right_m=float(rng.uniform(1.0, 2.0)) if has_ditch and rng.random() < 0.7 else 0.0,
            ditch_depth_m=float(rng.uniform(0.3, 0.7)),
        )
    raise ValueError(f"road kind {kind!r} is not 'urban' or 'rural'")


@dataclass
class Road:
    """One road section: a centreline polyline (N, 2) in local metres with one cross-section."""

    xy: np.ndarray
    style: RoadStyle
    name: str = ""


# -- networks --------------------------------------------------------------------------------
@dataclass
class RoadNetwork:
    """A road graph in a local metric frame.

    Attributes:
        nodes: (K, 2) node positions, local metres.
        edges: list of (i, j) node pairs.
        polylines: one (N_e, 2) centreline per edge, from ``nodes[i]`` to ``nodes[j]``, ≤ 2 m spacing.
        styles: one :class:`RoadStyle` per edge.
        kind: "urban" or "rural".
        origin_latlon: WGS84 position of the local origin.
    """

    nodes: np.ndarray
    edges: list[tuple[int, int]]
    polylines: list[np.ndarray]
    styles: list[RoadStyle]
    kind: str
    origin_latlon: tuple[float, float] = KARLSRUHE_LATLON

    def roads(self) -> list[Road]:
        return [Road(xy=p, style=s, name=f"edge{e}") for e, (p, s) in enumerate(zip(self.polylines, self.styles))]

    def graph(self) -> nx.Graph:
        g = nx.Graph()
        for e, (i, j) in enumerate(self.edges):
            g.add_edge(i, j, index=e, length=float(arc_length(self.polylines[e])[-1]))
        return g

    def junctions(self) -> np.ndarray:
        """(J, 2) nodes where three or more edges meet."""
        deg = np.zeros(len(self.nodes), int)
        for i, j in self.edges:
            deg[i] += 1
            deg[j] += 1
        return self.nodes[deg >= 3]

    def origin_utm(self) -> tuple[np.ndarray, str]:
        lat, lon = self.origin_latlon
        crs = utm_crs_for(np.array([lat]), np.array([lon]))
        return wgs84_to_utm(np.array([lat]), np.array([lon]), crs)[0], crs


def _keep_connected(nodes: np.ndarray, edges: list[tuple[int, int]], drop: np.ndarray) -> list[tuple[int, int]]:
    """Remove the edges flagged in ``drop`` unless that disconnects the graph."""
    g = nx.Graph()
    g.add_nodes_from(range(len(nodes)))
    g.add_edges_from(edges)
    kept = list(edges)
    for e in np.flatnonzero(drop):
        i, j = edges[e]
        g.remove_edge(i, j)
        if nx.is_connected(g):
            kept.remove((i, j))
        else:
            g.add_edge(i, j)
    return kept


def grid_network(
    seed: int,
    size_m: tuple[float, float] = (900.0, 900.0),
    block_m: tuple[float, float] = (80.0, 160.0),
    jitter_m: float = 6.0,
    drop_fraction: float = 0.12,
    origin_latlon: tuple[float, float] = KARLSRUHE_LATLON,
) -> RoadNetwork:
    """A city grid: blocks of ``block_m`` (min, max), slightly skewed, a few streets missing."""
    rng = np.random.default_rng([seed, 101])
    xs = np.cumsum(np.r_[0.0, rng.uniform(*block_m, size=int(size_m[0] / block_m[0]) + 1)])
    ys = np.cumsum(np.r_[0.0, rng.uniform(*block_m, size=int(size_m[1] / block_m[0]) + 1)])
    xs, ys = xs[xs <= size_m[0]], ys[ys <= size_m[1]]
    gx, gy = np.meshgrid(xs, ys)
    nodes = np.stack([gx.ravel(), gy.ravel()], axis=1) - np.array([xs[-1], ys[-1]]) / 2
    skew = rng.uniform(-0.08, 0.08)  # the whole grid slightly sheared, as many real grids are
    nodes[:, 0] += skew * nodes[:, 1]
    nodes += rng.normal(0, jitter_m / 2, nodes.shape)
    nx_, ny_ = len(xs), len(ys)
    edges = [(r * nx_ + c, r * nx_ + c + 1) for r in range(ny_) for c in range(nx_ - 1)]
    edges += [(r * nx_ + c, (r + 1) * nx_ + c) for r in range(ny_ - 1) for c in range(nx_)]
    edges = _keep_connected(nodes, edges, rng.random(len(edges)) < drop_fraction)
    polys = [densify(nodes[[i, j]], 2.0) for i, j in edges]
    styles = _street_styles(len(edges), "urban", rng)
    return RoadNetwork(nodes, edges, polys, styles, "urban", origin_latlon)


def _street_styles(n: int, kind: str, rng: np.random.Generator) -> list[RoadStyle]:
    return [random_style(kind, rng) for _ in range(n)]


def _bend(a: np.ndarray, b: np.ndarray, bow_m: float, rng: np.random.Generator, wiggle_m: float = 0.0) -> np.ndarray:
    """A smooth curve from a to b bowed sideways by ``bow_m`` (quadratic Bézier), plus low wiggles."""
    d = b - a
    length = float(np.hypot(*d))
    n = max(2, int(np.ceil(length / 2.0)) + 1)
    u = np.linspace(0.0, 1.0, n)[:, None]
    normal = np.array([-d[1], d[0]]) / max(length, 1e-9)
    ctrl = (a + b) / 2 + normal * 2 * bow_m
    pts = (1 - u) ** 2 * a + 2 * u * (1 - u) * ctrl + u**2 * b
    if wiggle_m > 0:
        k = rng.integers(2, 5)
        w = sum(rng.normal(0, wiggle_m / k) * np.sin(np.pi * (i + 1) * u[:, 0]) for i in range(k))
        assert isinstance(w, np.ndarray)  # k >= 2 terms, never the empty sum's 0
        pts = pts + normal * w[:, None]
    return densify(pts, 2.0)


def curvy_network(
    seed: int,
    size_m: tuple[float, float] = (900.0, 900.0),
    block_m: tuple[float, float] = (90.0, 170.0),
    origin_latlon: tuple[float, float] = KARLSRUHE_LATLON,
) -> RoadNetwork:
    """Old-town streets: a warped grid whose edges bow and wiggle; intersections at odd angles."""
    rng = np.random.default_rng([seed, 202])
    base = grid_network(seed, size_m, block_m, jitter_m=25.0, drop_fraction=0.18, origin_latlon=origin_latlon)
    # A smooth warp of the whole plane bends the streets consistently (neighbouring streets stay parallel-ish).
    k = rng.normal(0, 1 / 350.0, (3, 2))
    ph = rng.uniform(0, 2 * np.pi, (3, 2))
    amp = rng.uniform(15, 40, 3)

    def warp(p: np.ndarray) -> np.ndarray:
        out = p.copy()
        for i in range(3):
            out[:, 0] += amp[i] * np.sin(p @ k[i] + ph[i, 0])
            out[:, 1] += amp[i] * np.sin(p @ k[i][::-1] + ph[i, 1])
        return out

    nodes = warp(base.nodes)
    polys = []
    for i, j in base.edges:
        length = float(np.hypot(*(nodes[j] - nodes[i])))
        bow = rng.normal(0, 0.06 * length)
        polys.append(_bend(nodes[i], nodes[j], bow, rng, wiggle_m=0.03 * length))
    return RoadNetwork(nodes, list(base.edges), polys, list(base.styles), "urban", origin_latlon)


def rural_network(
    seed: int,
    size_m: tuple[float, float] = (2500.0, 2500.0),
    n_nodes: int = 18,
    origin_latlon: tuple[float, float] = (48.80, 8.90),
) -> RoadNetwork:
    """Farm and forest tracks: a sparse tree of meandering 3–5 m tracks with a few loops."""
    rng = np.random.default_rng([seed, 303])
    # Nodes: rejection-sampled so they keep ≥ 250 m apart.
    pts: list[np.ndarray] = []
    while len(pts) < n_nodes:
        p = rng.uniform(-0.5, 0.5, 2) * np.asarray(size_m)
        if all(np.hypot(*(p - q)) > 250.0 for q in pts):
            pts.append(p)
    nodes = np.array(pts)
    g = nx.Graph()
    for i in range(n_nodes):
        for j in range(i + 1, n_nodes):
            g.add_edge(i, j, weight=float(np.hypot(*(nodes[i] - nodes[j]))))
    tree = nx.minimum_spanning_tree(g)
    edges = [tuple(sorted(e)) for e in tree.edges()]
    # A few loops: the shortest non-tree edges.
    extra = sorted((d["weight"], i, j) for i, j, d in g.edges(data=True) if not tree.has_edge(i, j))
    for _, i, j in extra[: max(2, n_nodes // 5)]:
        edges.append((i, j))
    polys = []
    for i, j in edges:
        length = float(np.hypot(*(nodes[j] - nodes[i])))
        polys.append(_bend(nodes[i], nodes[j], rng.normal(0, 0.1 * length), rng, wiggle_m=0.05 * length))
    styles = _street_styles(len(edges), "rural", rng)
    return RoadNetwork(nodes, edges, polys, styles, "rural", origin_latlon)


# -- routing a drive ----------------------------------------------------------------------
@dataclass
class Drive:
    """A drive through a network: the vehicle's path, its timing, and the roads it used.

    Attributes:
        track: 10 Hz PoseTrack in UTM (``alt_m`` is NaN until a world fills it in).
        path: (N, 2) local metres, the vehicle's path (in its lane, corners rounded).
        centreline: (M, 2) local metres, the road centre under the drive, in drive order.
        edge_sequence: edge indices used, in order.
        stops: (S, 2) local positions where the vehicle stopped.
    """

    track: PoseTrack
    path: np.ndarray
    centreline: np.ndarray
    edge_sequence: list[int]
    stops: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


def offset_polyline(poly: np.ndarray, offset_m: float) -> np.ndarray:
    """Shift a polyline (N, 2) sideways by ``offset_m`` metres (left positive) along its local normal."""
    poly = np.asarray(poly, np.float64)
    if len(poly) < 2 or offset_m == 0.0:
        return poly.copy()
    t = np.gradient(poly, axis=0)
    t /= np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-9)[:, None]
    n = np.stack([-t[:, 1], t[:, 0]], axis=1)
    return poly + offset_m * n


def _fillet(pieces: list[np.ndarray], radius_m: float) -> np.ndarray:
    """Join consecutive polylines, rounding each joint with a quadratic Bézier of ≈ ``radius_m`` reach."""
    out = [pieces[0]]
    for nxt in pieces[1:]:
        prev = out[-1]
        sp, sn = arc_length(prev), arc_length(nxt)
        r = min(radius_m, 0.45 * sp[-1], 0.45 * sn[-1])
        a = interpolate_at(prev, np.array([sp[-1] - r]))[0]
        b = interpolate_at(nxt, np.array([r]))[0]
        c = 0.5 * (prev[-1] + nxt[0])
        u = np.linspace(0, 1, max(3, int(2 * r / 1.0)))[:, None]
        arc = (1 - u) ** 2 * a + 2 * u * (1 - u) * c + u**2 * b
        out[-1] = np.vstack([prev[sp < sp[-1] - r], arc])
        out.append(nxt[sn > r])
    return np.vstack([p for p in out if len(p)])


def route_drive(
    net: RoadNetwork,
    seed: int,
    length_m: float = 1500.0,
    start_ns: int = DEFAULT_START_NS,
    rate_hz: float = 10.0,
    stop_probability: float = 0.25,
) -> Drive:
    """Route a random drive of about ``length_m`` through ``net`` and time it like a real driver.

    The route is a random walk over the graph that never U-turns and prefers to go straight; the
    vehicle keeps to the right lane, rounds corners, slows for curves (lateral acceleration ≤ 2 m/s²),
    accelerates and brakes smoothly and sometimes stops at intersections for 1–6 s.
    """
    rng = np.random.default_rng([seed, 404])
    g = net.graph()
    node = int(rng.choice([n for n in g.nodes if g.degree(n) >= 2] or list(g.nodes)))
    prev_dir = None
    seq: list[tuple[int, bool]] = []  # (edge, forward)
    total = 0.0
    visited_edges: dict[int, int] = {}
    while total < length_m and len(seq) < 500:
        options = []
        for nb in g.neighbors(node):
            e = g.edges[node, nb]["index"]
            fwd = net.edges[e][0] == node
            poly = net.polylines[e] if fwd else net.polylines[e][::-1]
            d0 = poly[min(3, len(poly) - 1)] - poly[0]
            d0 = d0 / max(np.hypot(*d0), 1e-9)
            if prev_dir is None:
                w = 1.0
            else:
                c = float(np.dot(prev_dir, d0))
                if c < -0.7:  # a U-turn
                    continue
                w = 0.25 + 2.5 * max(c, 0.0) ** 4
            w /= 1 + 3 * visited_edges.get(e, 0)
            options.append((e, fwd, nb, w, poly))
        if not options:
            break
        ws = np.array([o[3] for o in options])
        e, fwd, nb, _, poly = options[int(rng.choice(len(options), p=ws / ws.sum()))]
        seq.append((e, fwd))
        visited_edges[e] = visited_edges.get(e, 0) + 1
        total += float(arc_length(poly)[-1])
        d1 = poly[-1] - poly[max(0, len(poly) - 4)]
        prev_dir = d1 / max(np.hypot(*d1), 1e-9)
        node = nb
    lane_pieces = []
    centre_pieces = []
    for e, fwd in seq:
        style = net.styles[e]
        poly = net.polylines[e] if fwd else net.polylines[e][::-1]
        centre_pieces.append(poly)
        lane_pieces.append(offset_polyline(poly, style.lane_offset_m(True)))
    radius = 9.0 if net.kind == "urban" else 14.0
    path = densify(_fillet(lane_pieces, radius), 1.0)
    centre = np.vstack(centre_pieces)
    keep = np.concatenate([[True], np.hypot(*np.diff(centre, axis=0).T) > 1e-6])
    centre = centre[keep]
    # Stop candidates: the ends of edges (intersections) with a real turn or a junction.
    ends = np.cumsum([arc_length(lane_pieces[k])[-1] for k in range(len(lane_pieces))])[:-1]
    v_max = rng.uniform(8.5, 13.0) if net.kind == "urban" else rng.uniform(7.0, 14.0)
    stops = [float(s) for s in ends if rng.random() < stop_probability]
    track, stop_xy = time_path(path, v_max, start_ns, rate_hz, stops, rng, net)
    return Drive(track=track, path=path, centreline=centre, edge_sequence=[e for e, _ in seq], stops=stop_xy)


def speed_profile(
    path: np.ndarray,
    v_max: float,
    a_lat: float = 2.0,
    a_acc: float = 1.2,
    a_dec: float = 2.0,
    stops_s: list[float] | None = None,
    step_m: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Speed (m/s) at arc lengths (m) every ``step_m`` along ``path``: curve-, acceleration- and stop-limited.

    Returns (s, v). The drive starts and ends at rest; ``stops_s`` are arc lengths where v = 0.
    """
    s_path = arc_length(path)
    s = np.arange(0.0, s_path[-1], step_m)
    s = np.append(s, s_path[-1])
    xy = interpolate_at(path, s)
    # Curvature from the heading change over ±5 m (robust to the 1 m densification).
    h = 10
    a = np.arctan2(*np.flip(np.gradient(xy, axis=0), axis=1).T)
    a = np.unwrap(a)
    kappa = np.abs(np.gradient(a, s)) if len(s) > 2 else np.zeros_like(s)
    kappa = np.convolve(kappa, np.ones(h) / h, mode="same")
    v = np.minimum(v_max, np.sqrt(a_lat / np.maximum(kappa, 1e-6)))
    v[0] = v[-1] = 0.0
    for st in stops_s or []:
        v[np.argmin(np.abs(s - st))] = 0.0
    ds = np.diff(s)
    for i in range(1, len(s)):  # forward pass: acceleration limit
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * a_acc * ds[i - 1]))
    for i in range(len(s) - 2, -1, -1):  # backward pass: braking limit
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * a_dec * ds[i]))
    return s, v


def time_path(
    path: np.ndarray,
    v_max: float,
    start_ns: int,
    rate_hz: float,
    stops_s: list[float],
    rng: np.random.Generator,
    net: RoadNetwork,
) -> tuple[PoseTrack, np.ndarray]:
    """Sample a path at ``rate_hz`` under :func:`speed_profile`; stops last 1–6 s. UTM via the network origin."""
    s, v = speed_profile(path, v_max, stops_s=stops_s)
    # Constant acceleration between profile nodes: dt = 2 ds / (v0 + v1), s(τ) = s0 + v0 τ + a τ² / 2.
    dt = 2 * np.diff(s) / np.maximum(v[1:] + v[:-1], 1e-3)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    stop_idx = sorted({int(np.argmin(np.abs(s - st))) for st in stops_s})
    dwell = {i: rng.uniform(1.0, 6.0) for i in stop_idx}
    # A stop is a node repeated in time at v = 0.
    t_l: list[float] = []
    s_l: list[float] = []
    v_l: list[float] = []
    shift = 0.0
    for i in range(len(s)):
        t_l.append(t[i] + shift)
        s_l.append(s[i])
        v_l.append(v[i])
        if i in dwell:
            shift += dwell[i]
            t_l.append(t[i] + shift)
            s_l.append(s[i])
            v_l.append(v[i])
    t_k, s_k, v_k = np.array(t_l), np.array(s_l), np.array(v_l)
    frames = np.arange(0.0, t_k[-1], 1.0 / rate_hz)
    j = np.clip(np.searchsorted(t_k, frames, side="right") - 1, 0, len(t_k) - 2)
    ds = s_k[j + 1] - s_k[j]
    acc = np.where(ds > 0, (v_k[j + 1] ** 2 - v_k[j] ** 2) / np.maximum(2 * ds, 1e-12), 0.0)
    tau = frames - t_k[j]
    s_at = np.minimum(s_k[j] + np.where(ds > 0, v_k[j] * tau + 0.5 * acc * tau**2, 0.0), s_k[j + 1])
    xy = interpolate_at(path, s_at)
    yaw = _path_heading(path, s_at)
    origin, crs = net.origin_utm()
    utm = xy + origin
    track = ins_track(frames, utm, yaw, crs, start_ns, np.nan, "synthetic drive", {"v_max_mps": float(v_max), "rate_hz": rate_hz})
    stop_xy = interpolate_at(path, np.array(stops_s)) if stops_s else np.zeros((0, 2))
    return track, stop_xy


def _path_heading(path: np.ndarray, s: np.ndarray, half_window_m: float = 1.5) -> np.ndarray:
    """Heading (rad, 0 = east, CCW) of ``path`` at arc lengths ``s``: direction of the chord ±``half_window_m``."""
    a = interpolate_at(path, s - half_window_m)
    b = interpolate_at(path, s + half_window_m)
    d = b - a
    return np.arctan2(d[:, 1], d[:, 0])
