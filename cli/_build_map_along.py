"""``build-map --osm EXTRACT --along DRIVE``: the road route a drive followed, by map matching (kept apart from
the click import so the two stay small)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from rich.markup import escape

from topotraj.toolkit.errors import MapError

from ._common import console


def build_map_along_command(
    inputs: list[Path],
    output: Path,
    spacing: float,
    crs: Optional[str],
    route_from: Optional[str],
    route_to: Optional[str],
    osm: list[Path],
    along: Optional[Path],
) -> None:
    """Match ``along`` to the ways of ``osm``, write the map, and print the match quality."""
    from topotraj.toolkit.driven import load_driven
    from topotraj.toolkit.maps import write_map
    from topotraj.toolkit.maps.matching import build_map_along

    if not osm or along is None:
        raise MapError("--osm and --along go together: pass the OSM extract and the drive (track file, recording or store)")
    if inputs or route_from is not None or route_to is not None:
        raise MapError("--osm/--along make the map from the drive alone; drop the click files and --from/--to")
    driven = load_driven(along, crs=crs)
    topomap, result = build_map_along(osm, driven, spacing_m=spacing, crs=crs)
    write_map(topomap, output)
    q = result.quality()
    ways = ", ".join(str(w) for w in result.ways[:12]) + (" …" if len(result.ways) > 12 else "")
    console.print(
        f"Wrote [bold]{escape(str(output))}[/]: {len(topomap)} points over {topomap.length_m / 1000:.3f} km in "
        f"{topomap.crs}, spacing ≤ {topomap.spacing_m:g} m, the route of {escape(driven.name)} ({driven.kind}, "
        f"{len(driven)} poses) through {escape(', '.join(p.name for p in osm))}: {len(result.ways)} ways ({ways}), "
        f"{len(result.nodes)} nodes. Match: median {q['median_m']:.2f} m, max {q['max_m']:.2f} m from the drive "
        f"({q['observations']} observations).",
        highlight=False,
        soft_wrap=True,
    )
