"""Options every command with store paths shares: ``s3://`` (gs://, az://, file://) locations, their
``--storage-option k=v`` and, for readers, the local read-through cache (``--cache-dir``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, List, Optional

import typer

from topotraj.toolkit.shards.remote import DEFAULT_CACHE_BYTES, RemotePath, parse_location, parse_storage_options


def storage_option_flag() -> Any:
    return typer.Option(
        None,
        "--storage-option",
        help="Object storage setting KEY=VALUE for s3:// paths (endpoint, region, access_key_id, ...); repeatable. "
        "Default: the AWS_* environment variables.",
    )


def cache_dir_flag() -> Any:
    return typer.Option(
        None, "--cache-dir", help="Local read-through cache of remote stores (s3://...): a second epoch downloads nothing."
    )


def cache_size_flag() -> Any:
    return typer.Option(
        DEFAULT_CACHE_BYTES / 1024**3, "--cache-size", min=0.001, help="Bound of --cache-dir in GB (least recently used out)."
    )


def location(text: str, options: Optional[List[str]] = None, cache_dir: Optional[Path] = None, cache_gb: float = 0) -> Any:
    """A CLI path as a local :class:`Path` or a :class:`RemotePath` with its options (and cache)."""
    loc = parse_location(text, parse_storage_options(options))
    if isinstance(loc, RemotePath) and cache_dir is not None:
        loc = loc.with_cache(str(cache_dir), int(cache_gb * 1024**3))
    return loc


def engine_flag(what: str = "stores") -> Any:
    return typer.Option(
        "process",
        "--engine",
        help=f"Where the {what} are worked on, one job each: local (this process), process (--workers processes), "
        "ray (a Ray cluster).",
    )


def workers_flag(what: str = "stores") -> Any:
    return typer.Option(1, "--workers", min=1, help=f"{what.capitalize()} worked on in parallel (--engine process).")


def ray_address_flag() -> Any:
    return typer.Option(
        None,
        "--ray-address",
        help="--engine ray: auto (the cluster of this machine) or ray://HOST:PORT; absent: a local Ray for this run.",
    )
