"""Map matching: the route through an OSM way graph that a driven path followed (``build-map --osm --along``).

The method is the hidden Markov model of Newson & Krumm, "Hidden Markov Map Matching Through Noise and
Sparseness" (ACM SIGSPATIAL 2009):

1. the driven path is sampled every ``sample_m`` metres of travel (the observations z_t; N&K thin their
   1 Hz fixes the same way, so that a vehicle standing still does not outvote the rest);
2. the candidates of z_t are its perpendicular projections x_t,i onto every way segment within
   ``radius_m`` (at most ``max_candidates``, the nearest);
3. emission: p(z_t | x_t,i) ∝ exp(−½ (‖z_t − x_t,i‖ / σ)²), Gaussian GNSS noise with ``sigma_m``;
4. transition: p(x_t+1,j | x_t,i) ∝ exp(−|d_route − d_gc| / β), where d_route is the shortest distance
   along the ways from x_t,i to x_t+1,j (Dijkstra, undirected, bounded) and d_gc the straight distance
   ‖z_t+1 − z_t‖ (great-circle distance in N&K; in UTM the two agree to < 0.1 % over a few metres);
5. Viterbi gives the most likely candidate sequence; the route is the first projection, the way nodes of
   each shortest path between consecutive candidates, and the last projection.

Everything is computed in the drive's projected CRS (metres). The match quality is the distance of every
pose of the driven path (not only the observations) to the matched route: median and maximum.
Refused in one line: a driven path that leaves the extract's bounds, an observation with no way within
``radius_m``, and a drive that no connected road path of the extract explains.
"""

from __future__ import annotations

import hashlib
import heapq
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import MapError, read_bytes
from ..geo import densify, utm_to_wgs84, wgs84_to_utm
from ..labels.keyframes import select_keyframes
from ..version import TOOL_VERSION
from .build import _drop_repeats, resolve_crs
from .osm import OsmGraph, merge_graphs, parse_osm
from .topomap import TopoMap

_BOUNDS = re.compile(rb"<bounds\s+([^>]*)/?>")
_ATTR = re.compile(rb'(\w+)="([^"]*)"')


@dataclass(frozen=True)
class MatchParams:
    """Knobs of the HMM (metres): GNSS noise σ, transition scale β, search radius, observation spacing."""

    sigma_m: float = 5.0
    beta_m: float = 5.0
    radius_m: float = 40.0
    sample_m: float = 10.0
    max_candidates: int = 8


@dataclass
class Segments:
    """The way graph's edges as straight segments in the drive's CRS.

    Attributes:
        a, b: (M, 2) float64 segment ends, metres; a is node ``u``, b is node ``v``.
        u, v: (M,) int64 OSM node ids of the ends.
        way: (M,) int64 OSM way id of each segment.
        node_xy: OSM node id → (2,) metres.
    """

    a: np.ndarray
    b: np.ndarray
    u: np.ndarray
    v: np.ndarray
    way: np.ndarray
    node_xy: dict[int, np.ndarray] = field(default_factory=dict)

    @property
    def length(self) -> np.ndarray:
        return np.hypot(*(self.b - self.a).T)


@dataclass
class MatchResult:
    """The matched route.

    Attributes:
        xy: (R, 2) route vertices in the drive's CRS: the first projection, way nodes, the last projection.
        ways: OSM way ids in the order the route uses them (consecutive repeats merged).
        nodes: OSM node ids the route passes, in order.
        distance_m: (N,) distance of every driven pose to the route, metres.
        observations: how many samples of the path the HMM matched.
    """

    xy: np.ndarray
    ways: list[int]
    nodes: list[int]
    distance_m: np.ndarray
    observations: int

    def quality(self) -> dict:
        """Median and maximum pose-to-route distance (m), rounded for the map's provenance."""
        return {
            "median_m": round(float(np.median(self.distance_m)), 3),
            "max_m": round(float(self.distance_m.max()), 3),
            "observations": self.observations,
        }


# -- geometry -------------------------------------------------------------------------------------------
def segments_of(graph: OsmGraph, crs: str) -> Segments:
    """Every consecutive node pair of every way, projected to ``crs``."""
    ids = np.array(sorted({n for _, w in graph.ways for n in w}), dtype=np.int64)
    latlon = np.array([graph.nodes[int(i)] for i in ids])
    xy = wgs84_to_utm(latlon[:, 0], latlon[:, 1], crs)
    node_xy = {int(i): p for i, p in zip(ids, xy)}
    rows = [(u, v, wid) for wid, w in graph.ways for u, v in zip(w[:-1], w[1:]) if u != v]
    u, v, way = (np.array(c, dtype=np.int64) for c in zip(*rows))
    a = np.array([node_xy[int(i)] for i in u])
    b = np.array([node_xy[int(i)] for i in v])
    return Segments(a, b, u, v, way, node_xy)


def project(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (P, 2) onto segments (M, 2)–(M, 2): fractions t (P, M) in [0, 1] and distances (P, M), metres."""
    d = b - a
    len2 = np.maximum((d**2).sum(axis=1), 1e-12)
    rel = points[:, None, :] - a[None, :, :]
    t = np.clip((rel * d[None]).sum(axis=2) / len2, 0.0, 1.0)
    foot = a[None] + t[..., None] * d[None]
    return t, np.hypot(*(points[:, None, :] - foot).transpose(2, 0, 1))


def distance_to_polyline(points: np.ndarray, poly: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """Distance (P,) in metres of each point (P, 2) to the polyline (R, 2)."""
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        _, d = project(points[s : s + chunk], poly[:-1], poly[1:])
        out[s : s + chunk] = d.min(axis=1)
    return out


# -- graph search ----------------------------------------------------------------------------------------
def _adjacency(seg: Segments) -> dict[int, list[tuple[int, float]]]:
    adj: dict[int, dict[int, float]] = {}
    for u, v, length in zip(seg.u.tolist(), seg.v.tolist(), seg.length.tolist()):
        for p, q in ((u, v), (v, u)):
            nbrs = adj.setdefault(p, {})
            nbrs[q] = min(length, nbrs.get(q, np.inf))
    return {k: list(n.items()) for k, n in adj.items()}


def bounded_dijkstra(
    adj: dict[int, list[tuple[int, float]]], source: int, limit_m: float
) -> tuple[dict[int, float], dict[int, int]]:
    """Shortest distances from ``source`` to every node within ``limit_m`` metres, and the predecessors."""
    dist = {source: 0.0}
    prev: dict[int, int] = {}
    heap = [(0.0, source)]
    done: set[int] = set()
    while heap:
        d, node = heapq.heappop(heap)
        if node in done:
            continue
        done.add(node)
        for nb, w in adj.get(node, ()):
            nd = d + w
            if nd <= limit_m and nd < dist.get(nb, np.inf):
                dist[nb] = nd
                prev[nb] = node
                heapq.heappush(heap, (nd, nb))
    return dist, prev


def _path(prev: dict[int, int], source: int, target: int) -> list[int]:
    out = [target]
    while out[-1] != source:
        out.append(prev[out[-1]])
    return out[::-1]


def drop_backtracks(nodes: list[int]) -> list[int]:
    """``nodes`` without repeats and without out-and-back spurs (… a, b, a … → … a …, also nested ones)."""
    out: list[int] = []
    for n in nodes:
        if out and out[-1] == n:
            continue
        if len(out) >= 2 and out[-2] == n:
            out.pop()
            continue
        out.append(n)
    return out


@dataclass
class _Candidate:
    seg: int
    t: float
    xy: np.ndarray
    dist_m: float


# -- the HMM ---------------------------------------------------------------------------------------------
def _extract_bounds(graph_files: Sequence[tuple[str, bytes]], graph: OsmGraph) -> tuple[float, float, float, float]:
    """(south, west, north, east) of the extracts: their ``<bounds>`` where every file has one, else their nodes."""
    boxes: list[tuple[float, ...]] = []
    for _, data in graph_files:
        m = _BOUNDS.search(data[:65536])
        if m is None:
            boxes = []
            break
        attrs = {k.decode(): v.decode() for k, v in _ATTR.findall(m.group(1))}
        try:
            boxes.append(tuple(float(attrs[k]) for k in ("minlat", "minlon", "maxlat", "maxlon")))
        except (KeyError, ValueError):
            boxes = []
            break
    if boxes:
        b = np.array(boxes)
        return float(b[:, 0].min()), float(b[:, 1].min()), float(b[:, 2].max()), float(b[:, 3].max())
    ll = np.array(list(graph.nodes.values()))
    return float(ll[:, 0].min()), float(ll[:, 1].min()), float(ll[:, 0].max()), float(ll[:, 1].max())


def _check_inside(latlon: np.ndarray, bounds: tuple[float, float, float, float], label: str, along: str) -> None:
    s, w, n, e = bounds
    out = (latlon[:, 0] < s) | (latlon[:, 0] > n) | (latlon[:, 1] < w) | (latlon[:, 1] > e)
    if out.any():
        i = int(np.argmax(out))
        raise MapError(
            f"{along} leaves the OSM extract {label}: {int(out.sum())} of {len(out)} poses lie outside its bounds "
            f"(lat {s:.5f}…{n:.5f}, lon {w:.5f}…{e:.5f}), the first at pose {i} ({latlon[i, 0]:.6f}, {latlon[i, 1]:.6f}); "
            "export an area that covers the whole drive"
        )


def match_track(
    graph: OsmGraph,
    xy: np.ndarray,
    crs: str,
    params: MatchParams = MatchParams(),
    along: str = "the drive",
) -> MatchResult:
    """The route through ``graph`` that the driven path ``xy`` (N, 2, metres in ``crs``) most likely followed."""
    seg = segments_of(graph, crs)
    adj = _adjacency(seg)
    seg_len = seg.length
    obs_rows = select_keyframes(xy, params.sample_m)
    if obs_rows[-1] != len(xy) - 1:
        obs_rows = np.append(obs_rows, len(xy) - 1)
    z = xy[obs_rows]
    if len(z) < 2:
        raise MapError(f"{along} moves less than {params.sample_m:g} m; there is no route to match")

    # candidates: nearest segments within the radius, one projection each
    cands: list[list[_Candidate]] = []
    for k in range(0, len(z), 256):
        t, d = project(z[k : k + 256], seg.a, seg.b)
        for row in range(len(t)):
            order = np.argsort(d[row])[: params.max_candidates]
            near = [int(j) for j in order if d[row, j] <= params.radius_m]
            if not near:
                i = int(obs_rows[k + row])
                ll = utm_to_wgs84(xy[i : i + 1], crs)[0]
                raise MapError(
                    f"no way of {graph.label} lies within {params.radius_m:g} m of {along} at pose {i} "
                    f"({ll[0]:.6f}, {ll[1]:.6f}; the nearest is {d[row, order[0]]:.0f} m away); the extract lacks the "
                    "road driven there: export one with it, or click the route with topotraj click"
                )
            cands.append(
                [_Candidate(j, float(t[row, j]), seg.a[j] + t[row, j] * (seg.b[j] - seg.a[j]), float(d[row, j])) for j in near]
            )

    def log_emission(c: _Candidate) -> float:
        return -0.5 * (c.dist_m / params.sigma_m) ** 2

    score = np.array([log_emission(c) for c in cands[0]])
    back: list[np.ndarray] = []
    links: list[dict[tuple[int, int], tuple[int, int] | None]] = []  # (i, j) → (from node, to node) or None: same segment
    prevs: list[dict[int, dict[int, int]]] = []
    for step in range(1, len(z)):
        gc = float(np.hypot(*(z[step] - z[step - 1])))
        limit = gc + 2 * params.radius_m + 10 * params.beta_m
        froms, tos = cands[step - 1], cands[step]
        trees: dict[int, tuple[dict[int, float], dict[int, int]]] = {}
        for c in froms:
            for node in (int(seg.u[c.seg]), int(seg.v[c.seg])):
                if node not in trees:
                    trees[node] = bounded_dijkstra(adj, node, limit)
        trans = np.full((len(froms), len(tos)), -np.inf)
        link: dict[tuple[int, int], tuple[int, int] | None] = {}
        for i, p in enumerate(froms):
            p_ends = ((int(seg.u[p.seg]), p.t * seg_len[p.seg]), (int(seg.v[p.seg]), (1 - p.t) * seg_len[p.seg]))
            for j, q in enumerate(tos):
                if p.seg == q.seg:
                    best, how = abs(q.t - p.t) * seg_len[p.seg], None
                else:
                    best, how = np.inf, None
                q_ends = ((int(seg.u[q.seg]), q.t * seg_len[q.seg]), (int(seg.v[q.seg]), (1 - q.t) * seg_len[q.seg]))
                for x, dx in p_ends:
                    dist = trees[x][0]
                    for y, dy in q_ends:
                        route = dx + dist.get(y, np.inf) + dy
                        if route < best:
                            best, how = route, (x, y)
                if np.isfinite(best):
                    trans[i, j] = -abs(best - gc) / params.beta_m
                    link[(i, j)] = how
        total = score[:, None] + trans
        arg = np.argmax(total, axis=0)
        new = total[arg, np.arange(len(tos))] + np.array([log_emission(c) for c in tos])
        if not np.isfinite(new).any():
            i0, i1 = int(obs_rows[step - 1]), int(obs_rows[step])
            raise MapError(
                f"no road path of {graph.label} joins {along} between poses {i0} and {i1} "
                f"({gc:.0f} m apart): the ways there are not connected; export the connecting roads or click the route"
            )
        score = new
        back.append(arg)
        links.append(link)
        prevs.append({x: tree[1] for x, tree in trees.items()})

    # backtrack, then the route geometry
    best = [int(np.argmax(score))]
    for arg in reversed(back):
        best.append(int(arg[best[-1]]))
    best.reverse()
    chosen = [cands[k][i] for k, i in enumerate(best)]
    nodes: list[int] = []
    for k in range(1, len(chosen)):
        how = links[k - 1][(best[k - 1], best[k])]
        if how is not None:
            nodes += _path(prevs[k - 1][how[0]], *how)
    nodes = drop_backtracks(nodes)
    first, last = chosen[0].seg, chosen[-1].seg
    ends_first = {int(seg.u[first]), int(seg.v[first])}
    if len(nodes) >= 2 and {nodes[0], nodes[1]} == ends_first:
        nodes = nodes[1:]  # the route started by going back to the far end of its own segment
    ends_last = {int(seg.u[last]), int(seg.v[last])}
    if len(nodes) >= 2 and {nodes[-1], nodes[-2]} == ends_last:
        nodes = nodes[:-1]
    pair_way = {(int(a), int(b)): int(w) for a, b, w in zip(seg.u, seg.v, seg.way)}
    pair_way.update({(b, a): w for (a, b), w in list(pair_way.items())})
    head = [(chosen[0].xy, int(seg.way[first]))]
    tail = [(chosen[-1].xy, int(seg.way[last]))]
    # a stub shorter than the GNSS noise at either end (the drive began or ended at a junction) is noise
    if len(nodes) >= 2 and np.hypot(*(chosen[0].xy - seg.node_xy[nodes[0]])) < params.sigma_m:
        head = []
    if len(nodes) >= 2 and np.hypot(*(chosen[-1].xy - seg.node_xy[nodes[-1]])) < params.sigma_m:
        tail = []
    way_seq = [w for _, w in head] + [pair_way[(a, b)] for a, b in zip(nodes[:-1], nodes[1:])] + [w for _, w in tail]
    ways = [w for i, w in enumerate(way_seq) if i == 0 or w != way_seq[i - 1]]
    route = _drop_repeats(np.array([p for p, _ in head] + [seg.node_xy[n] for n in nodes] + [p for p, _ in tail]))
    if len(route) < 2:
        raise MapError(f"{along} matches a single point of {graph.label}; there is no route to follow")
    return MatchResult(route, ways, nodes, distance_to_polyline(xy, route), len(z))


def build_map_along(
    osm_paths: Sequence[str | Path],
    driven,
    spacing_m: float = 2.0,
    crs: str | None = None,
    params: MatchParams = MatchParams(),
) -> tuple[TopoMap, MatchResult]:
    """The map ``build-map`` writes, made by matching ``driven`` (a :class:`~topotraj.toolkit.driven.DrivenPath`)
    to the ways of the OSM extracts ``osm_paths``: same schema, densified to ≤ ``spacing_m``."""
    if not (np.isfinite(spacing_m) and spacing_m > 0):
        raise MapError(f"--spacing must be a positive number of metres (got {spacing_m})")
    files = [Path(p) for p in osm_paths]
    datas = [read_bytes(p, "an OSM XML extract (.osm)") for p in files]
    graph = merge_graphs([parse_osm(p, d) for p, d in zip(files, datas)])
    _check_inside(driven.latlon, _extract_bounds([(p.name, d) for p, d in zip(files, datas)], graph), graph.label, driven.name)
    crs = resolve_crs(crs) if crs is not None else driven.crs
    xy = driven.xy if crs == driven.crs else wgs84_to_utm(driven.latlon[:, 0], driven.latlon[:, 1], crs)
    result = match_track(graph, xy, crs, params, along=driven.name)
    route = densify(result.xy, spacing_m)
    sources = [{"path": p.name, "sha256": hashlib.sha256(d).hexdigest(), "format": "osm"} for p, d in zip(files, datas)]
    meta = {
        "tool_version": TOOL_VERSION,
        "osm_match": {
            "along": driven.name,
            "along_kind": driven.kind,
            "method": "hmm-newson-krumm-2009",
            **{k: getattr(params, k) for k in ("sigma_m", "beta_m", "radius_m", "sample_m")},
            **result.quality(),
            "ways": result.ways,
            "route_nodes": len(result.nodes),
        },
    }
    topomap = TopoMap(xy=route, crs=crs, latlon=utm_to_wgs84(route, crs), spacing_m=float(spacing_m), sources=sources, meta=meta)
    return topomap, result
