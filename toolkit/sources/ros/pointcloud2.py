"""Decode ``sensor_msgs/PointCloud2`` into numpy arrays, with no Python work per point.

A cloud's bytes are viewed through one numpy structured dtype built from its field list (names, offsets,
datatypes, counts, ``point_step`` as the item size, byte order from ``is_bigendian``). The view handles
any field set and order, padding between fields, organised H × W clouds whose rows carry padding
(``row_step > width · point_step``) and big-endian data without copying; only the columns asked for are
copied out.

Works on any message-like object with the PointCloud2 attributes (rosbags, mcap-ros1 and mcap-ros2
decoders all qualify), on mappings with the same keys, and on :class:`CloudMessage`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...errors import InputFormatError

# sensor_msgs/PointField datatype constants → numpy type codes (byte order added per cloud).
POINTFIELD_TYPES: dict[int, str] = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
POINTFIELD_NAMES: dict[int, str] = {
    1: "INT8",
    2: "UINT8",
    3: "INT16",
    4: "UINT16",
    5: "INT32",
    6: "UINT32",
    7: "FLOAT32",
    8: "FLOAT64",
}

INTENSITY_NAMES: tuple[str, ...] = ("intensity", "i", "reflectivity", "reflectance")
"""Field names tried, in this order, for the intensity channel (kitti2bag writes ``i``, most drivers
``intensity``, Ouster also ``reflectivity``)."""

# Default normalisation per detected sensor: the value that maps to intensity 1.0 (clipped above).
OUSTER_INTENSITY_MAX = 1000.0
"""Ouster ``intensity`` is a signal-photon count, not a reflectance: the real OS1-64 scan in
shared/realdata has median 3, 99th percentile ≈ 500 and max ≈ 850, so 1000 keeps nearly all of it below 1."""
OUSTER_REFLECTIVITY_MAX = 255.0
"""Ouster calibrated ``reflectivity`` (firmware ≥ 2.1): 0–100 Lambertian, up to 255 for retro-reflectors."""
SPINNING_INTENSITY_MAX = 255.0
"""Velodyne / Hesai / Livox drivers publish intensity as a float or uint8 in 0–255."""
UNIT_INTENSITY_MAX = 1.0
"""A float intensity of a layout with no sensor-specific fields (KITTI reflectance: kitti2bag's ``i``,
kitti2mcap's ``intensity``) is taken as already in [0, 1], unless its values say otherwise."""


@dataclass(frozen=True)
class PointField:
    """One ``sensor_msgs/PointField``: ``datatype`` is a PointField constant (1 = INT8 … 8 = FLOAT64)."""

    name: str
    offset: int
    datatype: int
    count: int = 1


@dataclass
class CloudMessage:
    """The PointCloud2 attributes the decoder reads; a plain stand-in for a decoded ROS message."""

    fields: list[PointField]
    point_step: int
    row_step: int
    height: int
    width: int
    is_bigendian: bool
    data: bytes | bytearray | memoryview | np.ndarray
    frame_id: str = ""


@dataclass(frozen=True)
class IntensitySpec:
    """Which field is the intensity and how it is normalised to [0, 1].

    Attributes:
        field: the field name, or None when the cloud has none (intensity is then 0).
        max: the raw value that maps to 1.0; larger values are clipped.
        sensor: what the field layout looks like ("xyzi": only x, y, z and the intensity, "ouster",
            "spinning", "unknown").
        reason: one phrase saying why ``max`` was chosen (recorded in the source notes).
        datatype: the field's PointField type name ("FLOAT32", "UINT16"…), "" without a field.
    """

    field: str | None
    max: float
    sensor: str
    reason: str
    datatype: str = ""

    @property
    def scale(self) -> str:
        """One line: the field, its type and the scale mapped to [0, 1], and why, e.g. "intensity field
        'intensity' FLOAT32, 0-1000 mapped to 0-1 (Ouster signal photons, default 1000)"."""
        if self.field is None:
            return f"no intensity field; intensity set to 0 ({self.reason})"
        mapped = "0-1 used as is" if self.max == 1.0 else f"0-{self.max:g} mapped to 0-1"
        why = f"configured: --intensity-max {self.max:g}" if self.reason == "configured" else self.reason
        return f"intensity field '{self.field}' {self.datatype}, {mapped} ({why})"

    def as_note(self) -> dict:
        return {
            "field": self.field,
            "datatype": self.datatype or None,
            "max": self.max,
            "sensor": self.sensor,
            "reason": self.reason,
            "scale": self.scale,
        }


@dataclass
class DecodedCloud:
    """(N, 4) float32 x, y, z, intensity in [0, 1], in the cloud's own frame, plus what was dropped."""

    points: np.ndarray
    total: int  # height × width points in the message
    nonfinite: int = 0  # rows dropped because x, y or z was NaN or ±inf
    zero: int = 0  # rows dropped because x = y = z = 0 (no return), when asked


# -- message access ---------------------------------------------------------------------------
def _get(obj: Any, name: str) -> Any:
    if isinstance(obj, Mapping):
        return obj[name]
    return getattr(obj, name)


def cloud_fields(msg: Any) -> list[PointField]:
    """The field list of a PointCloud2-like message as :class:`PointField` records."""
    return [
        PointField(str(_get(f, "name")), int(_get(f, "offset")), int(_get(f, "datatype")), int(_get(f, "count")))
        for f in _get(msg, "fields")
    ]


def _as_buffer(data: Any) -> np.ndarray:
    """The message's data as a flat uint8 array, without copying where the type allows it."""
    if isinstance(data, np.ndarray):
        return data.reshape(-1).view(np.uint8) if data.dtype.itemsize == 1 else data.view(np.uint8).reshape(-1)
    if isinstance(data, (bytes, bytearray, memoryview)):
        return np.frombuffer(data, dtype=np.uint8)
    if isinstance(data, str):  # genpy under Python 2 conventions; kept for odd decoders
        return np.frombuffer(data.encode("latin-1"), dtype=np.uint8)
    return np.asarray(data, dtype=np.uint8).reshape(-1)


def cloud_dtype(fields: Sequence[PointField], point_step: int, is_bigendian: bool) -> np.dtype:
    """The structured dtype of one point: every named, known-type field at its offset; size ``point_step``.

    Fields with an empty name, an unknown datatype, a zero count or a repeated name are left out (they are
    padding as far as the decoder is concerned). A field that runs past ``point_step`` is an error.
    """
    order = ">" if is_bigendian else "<"
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    for f in fields:
        code = POINTFIELD_TYPES.get(f.datatype)
        if not f.name or code is None or f.count < 1 or f.name in names:
            continue
        fmt = np.dtype(order + code)
        if f.offset < 0 or f.offset + fmt.itemsize * f.count > point_step:
            raise InputFormatError(
                f"PointCloud2 field {f.name!r} ({POINTFIELD_NAMES[f.datatype]} × {f.count} at offset {f.offset}) "
                f"does not fit in point_step {point_step}; the message header is corrupt"
            )
        names.append(f.name)
        formats.append(fmt if f.count == 1 else (fmt, (f.count,)))
        offsets.append(f.offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(point_step)})


def cloud_view(msg: Any) -> np.ndarray:
    """A zero-copy (height, width) structured view of the cloud's points.

    Rows start every ``row_step`` bytes and points every ``point_step`` bytes, so row padding is skipped
    without copying. Raises :class:`InputFormatError` when the geometry is impossible (:func:`check_geometry`)
    or a field does not fit in a point.
    """
    height, width = int(_get(msg, "height")), int(_get(msg, "width"))
    point_step, row_step = int(_get(msg, "point_step")), int(_get(msg, "row_step"))
    buf = _as_buffer(_get(msg, "data"))
    check_point_step(point_step)  # before numpy sees it as an item size
    dtype = cloud_dtype(cloud_fields(msg), point_step, bool(_get(msg, "is_bigendian")))
    if height * width == 0:
        return np.zeros((height, width), dtype=dtype)
    row_step = check_geometry(height, width, point_step, row_step, buf.size)
    return np.ndarray((height, width), dtype=dtype, buffer=buf, offset=0, strides=(row_step, point_step))


MAX_POINT_STEP = 1 << 16
"""Bytes per point accepted (64 KiB). LiDAR drivers write 16–64, feature clouds a few hundred; a larger
``point_step`` is a corrupt header (2³²−1 would otherwise reach numpy as an item size)."""


def check_point_step(point_step: int) -> None:
    """Refuse a ``point_step`` that is negative or beyond :data:`MAX_POINT_STEP` bytes."""
    if not 0 <= point_step <= MAX_POINT_STEP:
        raise InputFormatError(
            f"PointCloud2 point_step {point_step} is not a point size (0 to {MAX_POINT_STEP} bytes); the message "
            "header is corrupt — re-export the recording"
        )


def check_geometry(height: int, width: int, point_step: int, row_step: int, nbytes: int) -> int:
    """The row stride (bytes) of a cloud of ``height`` × ``width`` (> 0) points in ``nbytes`` bytes of data.

    ``point_step`` must be > 0, ``row_step`` ≥ width × point_step (for one row it is not used: some writers
    leave it 0), and the last point must end inside the data: (height − 1) · row_step + width · point_step ≤
    ``nbytes``. Anything else is an :class:`InputFormatError`; Python integers, so no product overflows.
    """
    if point_step <= 0:
        raise InputFormatError(f"PointCloud2 has point_step {point_step} for {height}×{width} points; the message is corrupt")
    if height == 1 or row_step == 0:
        row_step = width * point_step
    if row_step < width * point_step:
        raise InputFormatError(
            f"PointCloud2 row_step {row_step} is smaller than width {width} × point_step {point_step}; "
            "the message header is corrupt"
        )
    need = (height - 1) * row_step + width * point_step
    if nbytes < need:
        raise InputFormatError(
            f"PointCloud2 data has {nbytes} bytes but {height}×{width} points of {point_step} bytes "
            f"(row_step {row_step}) need {need}; the message is truncated or corrupt"
        )
    return row_step


# -- decoding ---------------------------------------------------------------------------------
def decode_pointcloud2(msg: Any, columns: Sequence[str] | None = None, *, drop_nonfinite: bool = True) -> dict[str, np.ndarray]:
    """Columns of a PointCloud2 as flat arrays in the field's own dtype (native byte order).

    Args:
        msg: a PointCloud2-like message (attributes or mapping keys ``fields``, ``point_step``, ``row_step``,
            ``height``, ``width``, ``is_bigendian``, ``data``).
        columns: field names to return (default: every decodable field).
        drop_nonfinite: drop points whose x, y or z is NaN or ±inf (when the cloud has x, y, z).

    Returns:
        {name: (N,) or (N, count) array}, N = points kept, organised clouds flattened row by row.
    """
    view = cloud_view(msg)
    names = list(view.dtype.names or ()) if columns is None else list(columns)
    missing = [n for n in names if n not in (view.dtype.names or ())]
    if missing:
        raise InputFormatError(
            f"PointCloud2 has no field {missing[0]!r}; its fields are {', '.join(view.dtype.names or ()) or 'none'}"
        )
    keep = None
    if drop_nonfinite and {"x", "y", "z"} <= set(view.dtype.names or ()):
        keep = np.ones(view.shape, dtype=bool)
        for axis in ("x", "y", "z"):
            col = view[axis]
            if col.dtype.kind == "f":
                keep &= np.isfinite(col if col.ndim == 2 else col[..., 0])
        if keep.all():
            keep = None
    out: dict[str, np.ndarray] = {}
    for n in names:
        col = view[n]
        col = col.astype(col.dtype.newbyteorder("="), copy=True) if col.dtype.byteorder == ">" else np.array(col)
        col = col.reshape((-1,) + col.shape[2:])
        out[n] = col if keep is None else col[keep.reshape(-1)]
    return out


def guess_intensity(
    fields: Sequence[PointField],
    *,
    field_name: str | None = None,
    intensity_max: float | None = None,
    names: Sequence[str] = INTENSITY_NAMES,
) -> IntensitySpec:
    """Pick the intensity field and its normalisation from a cloud's field layout.

    The field is ``field_name`` when given, else the first of ``names`` present. The maximum is
    ``intensity_max`` when given, else a documented default for the sensor the layout looks like:
    Ouster (``reflectivity``/``noise``/``range`` fields) 1000 for ``intensity``, 255 for ``reflectivity``;
    spinning LiDAR drivers with a ``ring`` or Livox ``tag``/``line`` field 255; an integer field its type's
    maximum; a float field of any other layout (only x, y, z and ``i``/``intensity`` as KITTI writes, or
    unknown) 1.0, i.e. taken as already in [0, 1] — :func:`fit_intensity_scale` corrects that from the
    values where they exceed 1.
    """
    by_name = {f.name: f for f in fields if f.name}
    present = set(by_name)
    if field_name is not None:
        if field_name not in by_name:
            raise InputFormatError(
                f"PointCloud2 has no intensity field {field_name!r}; its fields are {', '.join(by_name) or 'none'}"
            )
        chosen: str | None = field_name
    else:
        chosen = next((n for n in names if n in by_name), None)
    xyz = {"x", "y", "z"}
    if {"reflectivity", "noise"} & present and ({"ring", "range", "t"} & present):
        sensor = "ouster"
    elif "ring" in present or {"tag", "line"} <= present:
        sensor = "spinning"
    elif chosen is not None and present == xyz | {chosen} and chosen in ("i", "intensity"):
        sensor = "xyzi"
    else:
        sensor = "unknown"
    if chosen is None:
        return IntensitySpec(None, 1.0, sensor, f"none of the fields {', '.join(names)}")
    f = by_name[chosen]
    datatype = POINTFIELD_NAMES.get(f.datatype, str(f.datatype))
    if intensity_max is not None:
        if not intensity_max > 0:
            raise InputFormatError(f"intensity_max must be > 0, got {intensity_max}")
        return IntensitySpec(chosen, float(intensity_max), sensor, "configured", datatype)
    kind = np.dtype(POINTFIELD_TYPES.get(f.datatype, "f4")).kind
    if sensor == "ouster":
        if chosen == "reflectivity":
            return IntensitySpec(chosen, OUSTER_REFLECTIVITY_MAX, sensor, "Ouster calibrated reflectivity", datatype)
        return IntensitySpec(chosen, OUSTER_INTENSITY_MAX, sensor, "Ouster signal photons, default 1000", datatype)
    if sensor == "spinning" and (kind == "f" or f.datatype == 2):
        return IntensitySpec(chosen, SPINNING_INTENSITY_MAX, sensor, "spinning-LiDAR driver intensity", datatype)
    if kind in "iu":
        top = float(np.iinfo(np.dtype(POINTFIELD_TYPES[f.datatype])).max)
        return IntensitySpec(chosen, top, sensor, f"the full {datatype} range", datatype)
    if sensor == "xyzi":
        why = "only x, y, z and an intensity field, as KITTI's reflectance: taken as in [0, 1]"
    else:
        why = "a float field of an unknown sensor: taken as in [0, 1]"
    return IntensitySpec(chosen, UNIT_INTENSITY_MAX, sensor, why, datatype)


def fit_intensity_scale(spec: IntensitySpec, values: np.ndarray) -> IntensitySpec:
    """``spec``, or where it takes a float field as already in [0, 1] (not configured) but ``values`` (the
    field in a sample cloud) exceed 1, the scale they fit: 0-255 up to 255 (8-bit intensity sent as a
    float), else 0 to their maximum."""
    if spec.field is None or spec.max != 1.0 or spec.reason == "configured" or spec.datatype not in ("FLOAT32", "FLOAT64"):
        return spec
    finite = np.asarray(values, dtype=np.float64)
    finite = finite[np.isfinite(finite)]
    top = float(finite.max()) if len(finite) else 0.0
    if top <= 1.0:
        return spec
    scale = SPINNING_INTENSITY_MAX if top <= SPINNING_INTENSITY_MAX else top
    what = "taken as 0-255" if scale == SPINNING_INTENSITY_MAX else "scaled by that maximum; pass --intensity-max to set it"
    why = f"values up to {top:g} in the first scan are not in [0, 1]: {what}"
    return IntensitySpec(spec.field, scale, spec.sensor, why, spec.datatype)


def pointcloud2_to_xyzi(
    msg: Any,
    intensity: IntensitySpec | None = None,
    *,
    drop_zero: bool = False,
    transform: np.ndarray | None = None,
) -> DecodedCloud:
    """(N, 4) float32 x, y, z, intensity ∈ [0, 1] from a PointCloud2.

    Points with a non-finite x, y or z are dropped (a non-finite intensity becomes 0). With ``drop_zero``,
    points at exactly (0, 0, 0), the "no return" marker of Ouster and some Velodyne drivers, are dropped
    too. ``intensity`` defaults to :func:`guess_intensity` of the cloud's fields. ``transform`` (4, 4) maps
    the cloud's frame to the output frame (homogeneous, applied to x, y, z); without it the points stay in
    the cloud's own frame.
    """
    view = cloud_view(msg)
    have = view.dtype.names or ()
    missing = [a for a in ("x", "y", "z") if a not in have]
    if missing:
        raise InputFormatError(f"PointCloud2 has no field {missing[0]!r}; its fields are {', '.join(have) or 'none'}")
    spec = intensity if intensity is not None else guess_intensity(cloud_fields(msg))
    if spec.field is not None and spec.field not in have:
        raise InputFormatError(f"PointCloud2 has no intensity field {spec.field!r}; its fields are {', '.join(have)}")
    h, w = view.shape
    total = h * w
    src = [_plane(view, a) for a in ("x", "y", "z")]  # (h, w) strided views, no copies
    pts = np.empty((total, 4), dtype=np.float32)
    cols = pts.reshape(h, w, 4)
    zero = 0
    nz = None
    if drop_zero:  # tested in the cloud's own frame, before any transform
        nz = (src[0] != 0) | (src[1] != 0) | (src[2] != 0)
    if transform is None:
        for k in range(3):
            cols[..., k] = src[k]  # one strided copy with type conversion
    else:
        with np.errstate(invalid="ignore", over="ignore"):  # inf or huge points: non-finite, dropped below
            _transform_into(cols, src, np.asarray(transform, dtype=np.float64))
    if spec.field is None:
        pts[:, 3] = 0.0
    else:
        cols[..., 3] = _plane(view, spec.field)
    nonfinite = 0
    keep = None if nz is None else nz.reshape(-1)
    if not np.isfinite(pts).all():  # whole-array test is ~30x faster than a per-row one; rows only when needed
        fin = np.isfinite(pts[:, 0]) & np.isfinite(pts[:, 1]) & np.isfinite(pts[:, 2])
        nonfinite = total - int(np.count_nonzero(fin))
        keep = fin if keep is None else keep & fin
        bad_i = ~np.isfinite(pts[:, 3])
        if bad_i.any():
            pts[bad_i, 3] = 0.0
    if nz is not None:
        assert keep is not None  # keep starts as nz and is only ever narrowed
        zero = total - int(np.count_nonzero(keep)) - nonfinite  # zero-and-finite points
    if keep is not None and (nonfinite or zero):
        pts = np.compress(keep, pts, axis=0)
    if spec.field is not None:
        inten = pts[:, 3]
        if spec.max != 1.0:
            inten *= np.float32(1.0 / spec.max)
        np.clip(inten, 0.0, 1.0, out=inten)
    return DecodedCloud(points=pts, total=total, nonfinite=nonfinite, zero=zero)


def _plane(view: np.ndarray, name: str) -> np.ndarray:
    col = view[name]
    return col if col.ndim == 2 else col[..., 0]


def _transform_into(cols: np.ndarray, src: list[np.ndarray], tf: np.ndarray) -> None:
    """cols[..., r] = Σ_k tf[r, k] · src[k] + tf[r, 3] for r = 0..2, skipping zero coefficients.

    Elementwise on purpose: a BLAS matmul is faster in isolation, but its worker threads keep spinning
    after the call and slow every numpy operation that follows on a small machine.
    """
    for r in range(3):
        out = cols[..., r]
        first = True
        for k in range(3):
            c = tf[r, k]
            if c == 0.0:
                continue
            if first:
                if c == 1.0:
                    out[...] = src[k]
                elif c == -1.0:
                    # not np.negative: numpy 2.4's float32 negative reads strided input wrongly when the
                    # output is strided too (checked against 2.4.6); multiply is correct.
                    np.multiply(src[k], np.float32(-1.0), out=out, casting="unsafe")
                else:
                    np.multiply(src[k], np.float32(c), out=out, casting="unsafe")
                first = False
            elif c == 1.0:
                np.add(out, src[k], out=out, casting="unsafe")
            elif c == -1.0:
                np.subtract(out, src[k], out=out, casting="unsafe")
            else:
                out += np.multiply(src[k], np.float32(c), dtype=np.float32)
        if first:
            out[...] = 0.0
        if tf[r, 3] != 0.0:
            out += np.float32(tf[r, 3])
