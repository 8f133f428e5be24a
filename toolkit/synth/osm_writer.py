"""A generated road network as real OpenStreetMap XML (OSM API 0.6, as the website's export writes it).

Every network edge is one ``highway`` way; junction nodes are shared between the ways that meet there, interior
nodes thin the edge's centreline to about one per ``node_step_m`` metres (OSM maps straight roads sparsely).
The ``<bounds>`` element is the nodes' extent plus ``margin_m``. Way ``i + 1`` is network edge ``i``, so a drive's
``edge_sequence`` names the ways it used.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..geo import utm_to_wgs84
from .roads import RoadNetwork

INTERIOR_ID0 = 1_000_000


def way_id(edge: int) -> int:
    """The OSM way id written for network edge ``edge``."""
    return edge + 1


def write_osm(net: RoadNetwork, path: Path | str, node_step_m: float = 15.0, margin_m: float = 60.0) -> Path:
    """Write ``net`` as OSM XML to ``path``; returns the path."""
    origin, crs = net.origin_utm()
    nodes: dict[int, np.ndarray] = {i + 1: origin + p for i, p in enumerate(net.nodes)}
    ways = []
    next_id = INTERIOR_ID0
    for e, ((i, j), poly) in enumerate(zip(net.edges, net.polylines)):
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poly, axis=0).T))])
        keep = np.unique(np.round(s / node_step_m).astype(int), return_index=True)[1][1:]
        refs = [i + 1]
        for k in keep:
            if 0 < k < len(poly) - 1 and s[-1] - s[k] > 0.5 * node_step_m:
                nodes[next_id] = origin + poly[k]
                refs.append(next_id)
                next_id += 1
        refs.append(j + 1)
        ways.append((way_id(e), refs))
    ids = list(nodes)
    latlon = utm_to_wgs84(np.array([nodes[i] for i in ids]), crs)
    xy = np.array([nodes[i] for i in ids])
    lo = utm_to_wgs84(xy.min(axis=0)[None] - margin_m, crs)[0]
    hi = utm_to_wgs84(xy.max(axis=0)[None] + margin_m, crs)[0]
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<osm version="0.6" generator="topotraj synth">',
        f'  <bounds minlat="{lo[0]:.7f}" minlon="{lo[1]:.7f}" maxlat="{hi[0]:.7f}" maxlon="{hi[1]:.7f}"/>',
    ]
    lines += [
        f'  <node id="{i}" visible="true" version="1" lat="{la:.7f}" lon="{lo_:.7f}"/>' for i, (la, lo_) in zip(ids, latlon)
    ]
    for wid, refs in ways:
        lines.append(f'  <way id="{wid}" visible="true" version="1">')
        lines += [f'    <nd ref="{r}"/>' for r in refs]
        lines += [
            f'    <tag k="highway" v="{"residential" if net.kind == "urban" else "track"}"/>',
            f'    <tag k="name" v="edge {wid - 1}"/>',
        ]
        lines.append("  </way>")
    lines.append("</osm>")
    path = Path(path)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
