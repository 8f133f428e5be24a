"""Click files as CSV: latitude/longitude rows, with or without a header.

Accepted layouts:
- a header row naming the columns, in any order: ``lat``/``latitude`` and ``lon``/``lng``/``long``/``longitude``
  (case-insensitive; a unit suffix such as ``lat (deg)`` or ``lat_deg`` is fine); other columns are ignored;
- no header, 2 or 3 columns: ``lat, lon[, alt]``;
- no header, 5 columns: the reference ``*_hmi.csv`` layout ``0, lat, lon, 0, 0`` (the reference keyframe files
  ``time, lat, lon, alt, 0`` share it).
The delimiter is ``;`` (then a decimal comma is accepted), ``,``, a tab, or spaces, decided from the first row.
Blank lines and lines starting with ``#`` are skipped.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

from ..errors import InputFormatError
from ._common import Clicks, check_latlon, finish, parse_number

LAT_NAMES = {"lat", "latitude"}
LON_NAMES = {"lon", "lng", "long", "longitude"}
_UNIT_SUFFIX = re.compile(r"[\s_]*(\(.*\)|\[.*\]|_?deg(rees?)?|_?wgs84)$")


def _column_name(field: str) -> str:
    name = field.strip().strip("\"'").strip().lower()
    return _UNIT_SUFFIX.sub("", name)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _splitter(line: str):
    """A function that splits one line into fields, chosen from the first row of the file."""
    if ";" in line:
        return lambda s: [f.replace(",", ".") for f in next(csv.reader([s], delimiter=";"))]
    if "," in line:
        return lambda s: next(csv.reader([s], delimiter=","))
    if "\t" in line:
        return lambda s: next(csv.reader([s], delimiter="\t"))
    return lambda s: s.split()


def read_csv_clicks(path: Path, data: bytes) -> Clicks:
    """Parse a CSV click file (bytes of ``path``) into WGS84 vertices in file order."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise InputFormatError(
            f"{path.name} is not UTF-8 text (byte {e.start}); save it as UTF-8 CSV with lat and lon columns"
        ) from None

    rows = [(n, line) for n, line in enumerate(text.splitlines(), start=1) if line.strip() and not line.lstrip().startswith("#")]
    if not rows:
        raise InputFormatError(f"{path.name} contains no points; a click file needs at least 2 lat, lon rows")

    split = _splitter(rows[0][1])
    first_line, first = rows[0][0], [f.strip() for f in split(rows[0][1])]
    fmt = "csv"
    if all(_is_number(f) for f in first if f):
        if len(first) in (2, 3):
            lat_col, lon_col = 0, 1
        elif len(first) == 5:
            lat_col, lon_col, fmt = 1, 2, "csv-hmi"
        else:
            raise InputFormatError(
                f"{path.name} has {len(first)} columns and no header; add a header row naming the lat and lon "
                "columns (or use 2 columns lat,lon, or the reference layout 0,lat,lon,0,0)"
            )
        data_rows = rows
    else:
        names = [_column_name(f) for f in first]
        lat_cols = [i for i, c in enumerate(names) if c in LAT_NAMES]
        lon_cols = [i for i, c in enumerate(names) if c in LON_NAMES]
        if len(lat_cols) != 1 or len(lon_cols) != 1:
            raise InputFormatError(
                f"{path.name} line {first_line} is neither numbers nor a header naming one latitude and one "
                f"longitude column (found {', '.join(repr(f) for f in first)}); name the columns lat and lon"
            )
        lat_col, lon_col = lat_cols[0], lon_cols[0]
        data_rows = rows[1:]

    need = max(lat_col, lon_col) + 1
    points = []
    for n, line in data_rows:
        fields = split(line)
        if len(fields) < need:
            raise InputFormatError(
                f"{path.name} line {n} has {len(fields)} field(s) but the latitude and longitude are in columns "
                f"{lat_col + 1} and {lon_col + 1}; fix or delete that line"
            )
        lat = parse_number(fields[lat_col], path, f"line {n}", "latitude")
        lon = parse_number(fields[lon_col], path, f"line {n}", "longitude")
        check_latlon(lat, lon, path, f"line {n}")
        points.append((lat, lon))
    return finish(points, path, fmt, "points (only a header row)")
