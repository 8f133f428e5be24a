"""``topotraj track``: a drive's path and keyframes as GPX, GeoJSON, KML or CSV, to click a route over elsewhere."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape

from ._common import console, user_errors


@user_errors
def track_command(
    source: Annotated[
        Path,
        typer.Argument(
            help="A recording ingest reads (KITTI raw drive, .mcap, .bag, ROS 2 bag folder, reference keyframe CSV) "
            "or a store made by topotraj ingest.",
            show_default=False,
        ),
    ],
    output: Annotated[
        Path,
        typer.Option(
            "--output",
            "-o",
            help="File to write: .gpx (GPX 1.1), .geojson (RFC 7946), .kml (KML 2.2) or .csv.",
            show_default=False,
        ),
    ],
    crs: Annotated[
        Optional[str],
        typer.Option(
            "--crs", help="Projected CRS for a recording's poses, e.g. EPSG:32632 (default: its UTM zone).", show_default=False
        ),
    ] = None,
    keyframe_spacing: Annotated[
        float, typer.Option("--keyframe-spacing", help="Keyframe spacing in metres for a recording (a store keeps its own).")
    ] = 2.0,
) -> None:
    """Write the drive's path (every pose) and its keyframes, for Google My Maps, JOSM, QGIS or a satellite viewer."""
    from topotraj.toolkit.driven import load_driven
    from topotraj.toolkit.export.track_files import track_format, write_track

    track_format(output)  # refuse an unknown extension before reading a large recording
    driven = load_driven(source, crs=crs, keyframe_spacing_m=keyframe_spacing, track_files=False)
    write_track(driven, output)
    lat, lon = driven.latlon[:, 0], driven.latlon[:, 1]
    console.print(
        f"Wrote [bold]{escape(str(output))}[/]: {len(driven)} poses over {driven.length_m / 1000:.3f} km and "
        f"{len(driven.keyframes)} keyframes of {escape(driven.name)} ({driven.kind}, {driven.crs}). "
        f"Bounding box: lat {lat.min():.6f}…{lat.max():.6f}, lon {lon.min():.6f}…{lon.max():.6f}.",
        highlight=False,
        soft_wrap=True,
    )
