"""Routes from OpenStreetMap XML (``.osm``, as the OSM website's export or JOSM saves it).

The file's ways form a graph: OSM nodes are vertices, consecutive nodes of a way are undirected edges
weighted by their geodesic length in metres (WGS84 ellipsoid). When any way carries a ``highway`` tag only
those are used, so buildings and land use in a website export do not join the graph. Edges are undirected
on purpose: the map says where the road is, not which way traffic may flow.

- With ``from``/``to`` points, the route is the shortest path (Dijkstra) from the graph node nearest to
  ``from`` to the node nearest to ``to``.
- Without them, the file must hold one way, or ways that chain end to end (each way's end is the next one's
  start, either direction); they are joined into one polyline.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pyproj import Geod

from ..errors import InputFormatError, MapError
from ._common import Clicks, check_latlon, parse_number, parse_xml

_GEOD = Geod(ellps="WGS84")


@dataclass
class OsmGraph:
    """Nodes and (filtered) ways of one or more OSM files.

    Attributes:
        nodes: node id → (lat, lon) in WGS84 degrees.
        ways: (way id, node ids in way order); ways whose nodes are missing from the file are split at the gap.
        names: the file names the graph came from, for messages.
    """

    nodes: dict[int, tuple[float, float]] = field(default_factory=dict)
    ways: list[tuple[int, list[int]]] = field(default_factory=list)
    names: list[str] = field(default_factory=list)

    @property
    def label(self) -> str:
        return ", ".join(self.names)

    def adjacency(self) -> dict[int, list[tuple[int, float]]]:
        """node → [(neighbour, edge length in metres)], both directions, shortest parallel edge kept."""
        a = np.array([(u, v) for _, ids in self.ways for u, v in zip(ids[:-1], ids[1:]) if u != v], dtype=np.int64)
        adj: dict[int, dict[int, float]] = {}
        if len(a) == 0:
            return {}
        lat1, lon1 = np.array([self.nodes[u] for u in a[:, 0]]).T
        lat2, lon2 = np.array([self.nodes[v] for v in a[:, 1]]).T
        _, _, length_m = _GEOD.inv(lon1, lat1, lon2, lat2)
        for (u, v), d in zip(a.tolist(), np.abs(length_m).tolist()):
            for p, q in ((u, v), (v, u)):
                nbrs = adj.setdefault(p, {})
                nbrs[q] = min(d, nbrs.get(q, np.inf))
        return {u: list(n.items()) for u, n in adj.items()}


def parse_osm(path: Path, data: bytes) -> OsmGraph:
    """Nodes and ways of an OSM XML file (bytes of ``path``)."""
    root = parse_xml(data, path, "OSM XML")
    if root.tag != "osm":
        raise InputFormatError(f"{path.name} is XML but not OSM XML (root <{root.tag}>); export it from OpenStreetMap")
    nodes: dict[int, tuple[float, float]] = {}
    for el in root.iter("node"):
        where = f"node {el.get('id')}"
        try:
            nid = int(el.attrib["id"])
            lat_s, lon_s = el.attrib["lat"], el.attrib["lon"]
        except (KeyError, ValueError):
            raise InputFormatError(f"{path.name} {where} lacks a numeric id, lat or lon; export it again") from None
        lat = parse_number(lat_s, path, where, "latitude")
        lon = parse_number(lon_s, path, where, "longitude")
        check_latlon(lat, lon, path, where)
        nodes[nid] = (lat, lon)

    all_ways = []
    for el in root.iter("way"):
        try:
            wid = int(el.attrib["id"])
            refs = [int(nd.attrib["ref"]) for nd in el.iter("nd")]
        except (KeyError, ValueError):
            raise InputFormatError(f"{path.name} way {el.get('id')} lacks a numeric id or node ref; export it again") from None
        is_road = any(tag.get("k") == "highway" for tag in el.iter("tag"))
        all_ways.append((wid, refs, is_road))
    if not all_ways:
        raise InputFormatError(f"{path.name} contains no ways; export an area that includes the roads of the route")
    roads_only = any(is_road for _, _, is_road in all_ways)

    ways = []
    for wid, refs, is_road in all_ways:
        if roads_only and not is_road:
            continue
        run: list[int] = []
        for ref in refs + [None]:  # None flushes the last run
            if ref is not None and ref in nodes:
                run.append(ref)
                continue
            if len(run) >= 2:
                ways.append((wid, run))
            run = []
    if not ways:
        raise InputFormatError(f"{path.name} has ways but none with 2 or more of its nodes in the file; export it again")
    return OsmGraph(nodes, ways, [path.name])


def merge_graphs(graphs: list[OsmGraph]) -> OsmGraph:
    """One graph from several exports (OSM ids are global, so shared nodes join them)."""
    out = OsmGraph()
    for g in graphs:
        out.nodes.update(g.nodes)
        out.ways.extend(g.ways)
        out.names.extend(g.names)
    return out


def dijkstra(adj: dict[int, list[tuple[int, float]]], source: int, target: int) -> tuple[list[int], float] | None:
    """Shortest path ``source`` → ``target`` as (node list, length), or None when they are not connected."""
    dist = {source: 0.0}
    prev: dict[int, int] = {}
    heap = [(0.0, source)]
    done = set()
    while heap:
        d, u = heapq.heappop(heap)
        if u in done:
            continue
        if u == target:
            path = [u]
            while path[-1] != source:
                path.append(prev[path[-1]])
            return path[::-1], d
        done.add(u)
        for v, w in adj.get(u, ()):
            nd = d + w
            if nd < dist.get(v, np.inf):
                dist[v] = nd
                prev[v] = u
                heapq.heappush(heap, (nd, v))
    return None


def _nearest(graph: OsmGraph, ids: np.ndarray, lat: float, lon: float) -> tuple[int, float]:
    latlon = np.array([graph.nodes[i] for i in ids])
    _, _, d = _GEOD.inv(np.full(len(ids), lon), np.full(len(ids), lat), latlon[:, 1], latlon[:, 0])
    k = int(np.argmin(np.abs(d)))
    return int(ids[k]), float(abs(d[k]))


def route_between(graph: OsmGraph, route_from: tuple[float, float], route_to: tuple[float, float]) -> Clicks:
    """Shortest path through ``graph`` between the nodes nearest to ``route_from`` and ``route_to`` (lat, lon)."""
    adj = graph.adjacency()
    ids = np.array(sorted(adj), dtype=np.int64)
    src, src_m = _nearest(graph, ids, *route_from)
    dst, dst_m = _nearest(graph, ids, *route_to)
    if src == dst:
        raise MapError(f"--from and --to both snap to node {src} of {graph.label}; pick points further apart along the route")
    found = dijkstra(adj, src, dst)
    if found is None:
        raise MapError(
            f"{graph.label} has no route between node {src} (nearest to --from, {src_m:.0f} m away) and node {dst} "
            f"(nearest to --to, {dst_m:.0f} m away); export an area that covers the whole route or move the points"
        )
    path, length_m = found
    meta = {
        "from_node": src,
        "to_node": dst,
        "from_snap_m": round(src_m, 3),
        "to_snap_m": round(dst_m, 3),
        "route_length_m": round(length_m, 3),
        "route_nodes": len(path),
    }
    return Clicks(np.array([graph.nodes[i] for i in path], dtype=np.float64), "osm", meta)


def chain_ways(graph: OsmGraph) -> Clicks:
    """Join the ways end to end, starting from the first, into one polyline."""
    rest = [list(ids) for _, ids in graph.ways[1:]]
    rest_ids = [wid for wid, _ in graph.ways[1:]]
    chain = list(graph.ways[0][1])
    while rest:
        for k, ids in enumerate(rest):
            if ids[0] == chain[-1]:
                chain += ids[1:]
            elif ids[-1] == chain[-1]:
                chain += ids[-2::-1]
            elif ids[-1] == chain[0]:
                chain = ids[:-1] + chain
            elif ids[0] == chain[0]:
                chain = ids[:0:-1] + chain
            else:
                continue
            del rest[k], rest_ids[k]
            break
        else:
            left = ", ".join(str(w) for w in rest_ids[:5]) + (" ..." if len(rest_ids) > 5 else "")
            raise MapError(
                f"{graph.label}: {'ways' if len(rest_ids) > 1 else 'way'} {left} "
                f"{'do' if len(rest_ids) > 1 else 'does'} not join end to end with way {graph.ways[0][0]}; "
                "pass --from LAT,LON --to LAT,LON to route through the road graph instead"
            )
    meta = {"ways": [wid for wid, _ in graph.ways]}
    return Clicks(np.array([graph.nodes[i] for i in chain], dtype=np.float64), "osm", meta)


def read_osm(path: Path, data: bytes) -> Clicks:
    """An OSM file without from/to: its single way, or its ways chained end to end."""
    return chain_ways(parse_osm(path, data))
