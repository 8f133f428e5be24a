"""``topotraj build-map``: clicked waypoints → one topometric map file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape

from topotraj.toolkit.errors import MapError

from ._common import console, user_errors


@user_errors
def build_map_command(
    output: Annotated[
        Path, typer.Option("--output", "-o", help="Map file to write (GeoJSON, WGS84 lon/lat).", show_default=False)
    ],
    inputs: Annotated[
        Optional[list[Path]],
        typer.Argument(
            help="Click files, concatenated in this order: CSV of lat/lon (header or the reference 0,lat,lon,0,0 "
            "layout), GeoJSON, KML/KMZ, GPX, OSM XML.",
            show_default=False,
        ),
    ] = None,
    spacing: Annotated[
        float, typer.Option("--spacing", help="Maximum distance between consecutive map vertices, in metres.")
    ] = 2.0,
    crs: Annotated[
        Optional[str],
        typer.Option(
            "--crs",
            help="Projected CRS in metres to build the map in, e.g. EPSG:32632 (UTM 32N). Default: the UTM zone of the points.",
            show_default=False,
        ),
    ] = None,
    route_from: Annotated[
        Optional[str],
        typer.Option(
            "--from",
            metavar="LAT,LON",
            help="Start of the route, WGS84 degrees; with --to, OSM inputs give the shortest road path between "
            "the nodes nearest to both points.",
            show_default=False,
        ),
    ] = None,
    route_to: Annotated[
        Optional[str],
        typer.Option("--to", metavar="LAT,LON", help="End of the route, WGS84 degrees (see --from).", show_default=False),
    ] = None,
    osm: Annotated[
        Optional[list[Path]],
        typer.Option(
            "--osm",
            help="OSM XML extract(s) to route through with --along (repeat for several; shared node ids join them).",
            show_default=False,
        ),
    ] = None,
    along: Annotated[
        Optional[Path],
        typer.Option(
            "--along",
            metavar="TRACK|RECORDING|STORE",
            help="Map-match this drive to the --osm ways (HMM, Newson & Krumm 2009): a track file (GPX, GeoJSON, KML, "
            "CSV), a recording ingest reads, or a store; the map is the matched road route.",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Import clicked waypoints, project them to UTM, densify to --spacing metres and write one map file.

    With --osm EXTRACT --along DRIVE, the map is instead the road route of the extract the drive followed."""
    if osm or along is not None:
        from ._build_map_along import build_map_along_command

        build_map_along_command(inputs or [], output, spacing, crs, route_from, route_to, osm or [], along)
        return
    if not inputs:
        raise MapError("no click files given; pass at least one CSV, GeoJSON, KML, GPX or OSM file (or --osm with --along)")
    from topotraj.toolkit.maps import build_map, parse_latlon, write_map

    start = parse_latlon(route_from, "--from") if route_from is not None else None
    end = parse_latlon(route_to, "--to") if route_to is not None else None
    topomap = build_map(inputs, spacing_m=spacing, crs=crs, route_from=start, route_to=end)
    write_map(topomap, output)

    south, west, north, east = topomap.bbox_latlon()
    names = escape(", ".join(f"{s['path']} ({s['format']})" for s in topomap.sources))
    route = ""
    if "osm_route" in topomap.meta:
        r = topomap.meta["osm_route"]
        route = (
            f" OSM route from node {r['from_node']} to node {r['to_node']} ({r['route_nodes']} nodes; --from snapped "
            f"{r['from_snap_m']:.1f} m, --to {r['to_snap_m']:.1f} m)."
        )
    console.print(
        f"Wrote [bold]{escape(str(output))}[/]: {len(topomap)} points over {topomap.length_m / 1000:.3f} km "
        f"in {topomap.crs}, "
        f"spacing ≤ {topomap.spacing_m:g} m, from {names}.{route} "
        f"Bounding box: lat {south:.6f}…{north:.6f}, lon {west:.6f}…{east:.6f}.",
        highlight=False,
        soft_wrap=True,
    )
