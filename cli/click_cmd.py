"""``topotraj click``: a local page to click a route over a drive (its track, keyframes and LiDAR mosaic)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape

from ._common import console, user_errors

DEFAULT_ATTRIBUTION = "background tiles: see the provider's terms"


@user_errors
def click_command(
    source: Annotated[
        Path,
        typer.Argument(
            help="A store made by topotraj ingest (shows its LiDAR mosaic) or a recording ingest reads.", show_default=False
        ),
    ],
    output: Annotated[
        Optional[Path],
        typer.Option("--output", "-o", help="Map file Save writes (default: <name>.geojson here).", show_default=False),
    ] = None,
    existing: Annotated[
        Optional[Path], typer.Option("--map", help="An existing map file to open for editing.", show_default=False)
    ] = None,
    clicks: Annotated[
        Optional[Path],
        typer.Option("--clicks", help="Also write the waypoints to this CSV (lat,lon) on every save.", show_default=False),
    ] = None,
    spacing: Annotated[float, typer.Option("--spacing", help="Maximum vertex spacing of the saved map, metres.")] = 2.0,
    port: Annotated[int, typer.Option("--port", help="Port on 127.0.0.1 (0: a random free one).")] = 0,
    tiles: Annotated[
        Optional[str],
        typer.Option(
            "--tiles",
            metavar="URL",
            help="Background tiles, e.g. https://tile.openstreetmap.org/{z}/{x}/{y}.png (needs a network; the map "
            "is then shown in Web Mercator). Offline, the drive and its LiDAR mosaic are the background.",
            show_default=False,
        ),
    ] = None,
    attribution: Annotated[
        Optional[str],
        typer.Option("--attribution", help="Attribution shown for --tiles (the provider's terms).", show_default=False),
    ] = None,
    no_browser: Annotated[bool, typer.Option("--no-browser", help="Print the URL only; do not open a browser.")] = False,
    once: Annotated[bool, typer.Option("--once", help="End after the first successful save (for scripts).")] = False,
) -> None:
    """Serve a page on 127.0.0.1 to click, drag, insert and delete route waypoints over the drive; Save writes
    the map build-map writes. Ctrl-C ends it."""
    import webbrowser

    from topotraj.toolkit.click.mosaic import store_mosaic
    from topotraj.toolkit.click.server import start_server
    from topotraj.toolkit.click.session import ClickSession, start_waypoints
    from topotraj.toolkit.driven import load_driven
    from topotraj.toolkit.errors import MapError

    if not spacing > 0:
        raise MapError(f"--spacing must be a positive number of metres (got {spacing})")
    if tiles is not None and not all(k in tiles for k in ("{z}", "{x}", "{y}")):
        raise MapError(
            f"--tiles {tiles!r} is not a tile URL template; it needs {{z}}, {{x}} and {{y}}, e.g. https://tile.openstreetmap.org/{{z}}/{{x}}/{{y}}.png"
        )
    driven = load_driven(source, track_files=False)
    start = start_waypoints(existing, driven.crs) if existing is not None else None
    mosaic = store_mosaic(driven.store) if driven.store is not None else None
    out = output if output is not None else Path(f"{driven.name}.geojson")
    tile_spec = (tiles, attribution or DEFAULT_ATTRIBUTION) if tiles is not None else None
    session = ClickSession(driven, out, spacing, clicks, mosaic, start, tile_spec)
    try:
        server, thread = start_server(session, port)
    except OSError as e:
        raise MapError(f"cannot listen on 127.0.0.1:{port} ({e.strerror}); pass another --port or 0 for a free one") from None
    try:
        what = (
            f"mosaic of {mosaic.keyframes} BEVs"
            if mosaic is not None
            else "no LiDAR mosaic (pass a store made with LiDAR for one)"
        )
        if existing is not None and start is not None:
            what += f", editing {escape(existing.name)} ({len(start)} waypoints)"
        console.print(
            f"{escape(driven.name)}: {len(driven)} poses, {len(driven.keyframes)} keyframes, {what}. "
            f"Save writes [bold]{escape(str(out))}[/]. Open:\n{server.url}\nCtrl-C ends it.",
            highlight=False,
            soft_wrap=True,
        )
        if not no_browser:
            webbrowser.open(server.url)
        while thread.is_alive():
            if server.saved.wait(0.5):
                server.saved.clear()
                s = session.saves[-1]
                console.print(
                    f"saved {escape(s['output'])}: {s['points']} points, {s['length_m'] / 1000:.3f} km", highlight=False
                )
                if once:
                    break
    except KeyboardInterrupt:
        pass
    finally:
        server.shutdown()
        server.server_close()
    if not session.saves:
        console.print("ended without saving a map", highlight=False)
