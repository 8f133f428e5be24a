"""PointCloud2 decoding checked against a plain per-point ``struct.unpack`` reading of the same bytes."""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest

from topotraj.toolkit.errors import InputFormatError
from topotraj.toolkit.sources.ros.pointcloud2 import (
    CloudMessage,
    PointField,
    cloud_fields,
    decode_pointcloud2,
    guess_intensity,
    pointcloud2_to_xyzi,
)

STRUCT = {1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d"}
SIZE = {1: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4, 7: 4, 8: 8}
NUMPY = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def reference_decode(msg: CloudMessage) -> dict[str, list]:
    """The obvious slow reading: every point of every row, every field, with struct.unpack_from."""
    order = ">" if msg.is_bigendian else "<"
    out: dict[str, list] = {f.name: [] for f in msg.fields}
    data = bytes(msg.data)
    for r in range(msg.height):
        for c in range(msg.width):
            base = r * msg.row_step + c * msg.point_step
            for f in msg.fields:
                vals = struct.unpack_from(f"{order}{f.count}{STRUCT[f.datatype]}", data, base + f.offset)
                out[f.name].append(vals[0] if f.count == 1 else list(vals))
    return out


def random_cloud(rng, fields, height, width, *, big=False, row_pad=0, pad_after=0) -> CloudMessage:
    """Random values for ``fields`` [(name, datatype, count)], laid out with gaps between fields."""
    order = ">" if big else "<"
    offset, layout = 0, []
    for name, dt, count in fields:
        size = SIZE[dt]
        offset = -(-offset // size) * size  # natural alignment, which leaves padding gaps
        layout.append(PointField(name, offset, dt, count))
        offset += size * count + (3 if name == "x" else 0)  # an odd gap after x
    point_step = offset + pad_after
    row_step = width * point_step + row_pad
    buf = bytearray(rng.integers(0, 256, size=height * row_step, dtype=np.uint8).tobytes())  # garbage padding
    for r in range(height):
        for c in range(width):
            base = r * row_step + c * point_step
            for f in layout:
                code = NUMPY[f.datatype]
                if code[0] == "f":
                    vals = rng.normal(0, 50, f.count).astype(order + code)
                else:
                    info = np.iinfo(code)
                    vals = rng.integers(info.min, info.max, f.count, endpoint=True, dtype=code).astype(order + code)
                buf[base + f.offset : base + f.offset + vals.nbytes] = vals.tobytes()
    return CloudMessage(layout, point_step, row_step, height, width, big, bytes(buf))


@pytest.mark.parametrize("big", [False, True], ids=["little", "big"])
@pytest.mark.parametrize("datatype", range(1, 9), ids=lambda d: NUMPY[d])
def test_every_datatype_and_byte_order_matches_struct_unpack(datatype, big):
    rng = np.random.default_rng(datatype * 2 + big)
    fields = [("x", 7, 1), ("y", 7, 1), ("z", 7, 1), ("v", datatype, 1), ("w", datatype, 3), ("ring", 4, 1)]
    msg = random_cloud(rng, fields, height=3, width=5, big=big, row_pad=7, pad_after=5)
    got = decode_pointcloud2(msg, drop_nonfinite=False)
    ref = reference_decode(msg)
    assert set(got) == set(ref)
    for name, values in ref.items():
        datatype = next(f.datatype for f in msg.fields if f.name == name)
        np.testing.assert_array_equal(got[name], np.array(values, dtype=NUMPY[datatype]))
        assert got[name].dtype.isnative


def test_organised_cloud_with_row_padding_flattens_row_by_row():
    rng = np.random.default_rng(7)
    msg = random_cloud(rng, [("x", 7, 1), ("y", 7, 1), ("z", 7, 1), ("intensity", 7, 1)], 4, 6, row_pad=13)
    assert msg.row_step > msg.width * msg.point_step
    got = decode_pointcloud2(msg, ["x", "intensity"], drop_nonfinite=False)
    ref = reference_decode(msg)
    np.testing.assert_array_equal(got["x"], np.float32(ref["x"]))
    np.testing.assert_array_equal(got["intensity"], np.float32(ref["intensity"]))


def test_xyzi_matches_reference_and_normalises_intensity():
    rng = np.random.default_rng(3)
    msg = random_cloud(rng, [("x", 7, 1), ("y", 7, 1), ("z", 7, 1), ("intensity", 4, 1), ("t", 6, 1)], 2, 9, big=True)
    spec = guess_intensity(cloud_fields(msg), intensity_max=1000.0)
    dec = pointcloud2_to_xyzi(msg, spec)
    ref = reference_decode(msg)
    assert dec.points.dtype == np.float32 and dec.points.shape == (18, 4)
    np.testing.assert_array_equal(dec.points[:, 0], np.float32(ref["x"]))
    np.testing.assert_array_equal(dec.points[:, 2], np.float32(ref["z"]))
    np.testing.assert_allclose(dec.points[:, 3], np.clip(np.array(ref["intensity"]) / 1000.0, 0, 1), rtol=1e-6)


def test_nonfinite_points_are_dropped_and_a_bad_intensity_becomes_zero():
    pts = np.array(
        [
            [1, 2, 3, 0.5],
            [np.nan, 0, 0, 0.1],
            [1, np.inf, 0, 0.2],
            [4, 5, -np.inf, 0.3],
            [7, 8, 9, np.nan],
            [0, 0, 0, 0.9],
        ],
        dtype=np.float32,
    )
    fields = [PointField(n, 4 * k, 7) for k, n in enumerate("x y z i".split())]
    msg = CloudMessage(fields, 16, 96, 1, 6, False, pts.tobytes())
    dec = pointcloud2_to_xyzi(msg)
    assert dec.nonfinite == 3 and dec.total == 6
    np.testing.assert_array_equal(dec.points, np.float32([[1, 2, 3, 0.5], [7, 8, 9, 0.0], [0, 0, 0, 0.9]]))
    dec = pointcloud2_to_xyzi(msg, drop_zero=True)
    assert (dec.nonfinite, dec.zero, len(dec.points)) == (3, 1, 2)
    cols = decode_pointcloud2(msg)
    assert len(cols["x"]) == 3 and np.isnan(cols["i"][1])


def test_nonfinite_and_huge_points_through_a_transform_are_dropped_without_a_warning():
    pts = np.float32([[1, 2, 3, 0.5], [np.inf, 0, 0, 0.1], [-np.inf, np.inf, 0, 0.2], [3e38, 3e38, 0, 0.3]])
    fields = [PointField(n, 4 * k, 7) for k, n in enumerate("x y z i".split())]
    msg = CloudMessage(fields, 16, 64, 1, 4, False, pts.tobytes())
    tf = np.eye(4)
    a = 0.3
    tf[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]  # inf·0 and inf - inf are NaN, 3e38 · 2 is inf
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dec = pointcloud2_to_xyzi(msg, transform=tf)
    assert (dec.nonfinite, len(dec.points)) == (3, 1)
    np.testing.assert_allclose(dec.points[0, :3], tf[:3, :3] @ [1, 2, 3], rtol=1e-6)


def test_empty_cloud_gives_zero_points():
    msg = CloudMessage([PointField(n, 4 * k, 7) for k, n in enumerate("xyz")], 12, 0, 1, 0, False, b"")
    dec = pointcloud2_to_xyzi(msg)
    assert dec.points.shape == (0, 4) and dec.total == 0
    assert decode_pointcloud2(msg)["x"].shape == (0,)


def test_transform_is_applied_in_float_like_a_float64_reference():
    rng = np.random.default_rng(11)
    pts = rng.normal(0, 20, (500, 4)).astype(np.float32)
    fields = [PointField(n, 4 * k, 7) for k, n in enumerate("x y z intensity".split())]
    msg = CloudMessage(fields, 16, 16 * 500, 1, 500, False, pts.tobytes())
    a, b = 0.3, -0.02
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]) @ np.array(
        [[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]]
    )
    for r in (rot, np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])):  # general, and the KITTI axis swap
        tf = np.eye(4)
        tf[:3, :3], tf[:3, 3] = r, [0.8, -0.3, 0.93]
        got = pointcloud2_to_xyzi(msg, guess_intensity(cloud_fields(msg), intensity_max=100.0), transform=tf).points
        want = pts[:, :3].astype(np.float64) @ r.T + tf[:3, 3]
        np.testing.assert_allclose(got[:, :3], want, atol=1e-4)
        np.testing.assert_allclose(got[:, 3], np.clip(pts[:, 3] / 100.0, 0, 1), rtol=1e-6)


def test_intensity_defaults_follow_the_sensor_layout():
    f = lambda *spec: [PointField(n, 4 * k, d) for k, (n, d) in enumerate(spec)]  # noqa: E731
    kitti = guess_intensity(f(("x", 7), ("y", 7), ("z", 7), ("i", 7)))
    assert (kitti.field, kitti.max, kitti.sensor) == ("i", 1.0, "xyzi")
    ouster = f(("x", 7), ("y", 7), ("z", 7), ("intensity", 7), ("t", 6), ("reflectivity", 4), ("ring", 2), ("noise", 4))
    assert guess_intensity(ouster).max == 1000.0 and guess_intensity(ouster).sensor == "ouster"
    assert guess_intensity(ouster, field_name="reflectivity").max == 255.0
    velodyne = f(("x", 7), ("y", 7), ("z", 7), ("intensity", 7), ("ring", 4), ("time", 7))
    assert guess_intensity(velodyne).max == 255.0
    assert guess_intensity(f(("x", 7), ("y", 7), ("z", 7), ("intensity", 4), ("a", 7))).max == 65535.0
    assert guess_intensity(f(("x", 7), ("y", 7), ("z", 7))).field is None
    assert guess_intensity(velodyne, intensity_max=90.0).reason == "configured"
    with pytest.raises(InputFormatError, match="no intensity field 'refl'.*x, y, z"):
        guess_intensity(velodyne, field_name="refl")


def test_corrupt_headers_are_one_clear_error():
    fields = [PointField(n, 4 * k, 7) for k, n in enumerate("xyz")]
    with pytest.raises(InputFormatError, match="has 24 bytes but 1×3 points of 12 bytes.*need 36"):
        pointcloud2_to_xyzi(CloudMessage(fields, 12, 36, 1, 3, False, bytes(24)))
    with pytest.raises(InputFormatError, match="does not fit in point_step 8"):
        pointcloud2_to_xyzi(CloudMessage(fields, 8, 24, 1, 3, False, bytes(24)))
    with pytest.raises(InputFormatError, match="row_step 20 is smaller than width 3"):
        pointcloud2_to_xyzi(CloudMessage(fields, 12, 20, 2, 3, False, bytes(72)))
    with pytest.raises(InputFormatError, match="no field 'z'; its fields are x, y"):
        pointcloud2_to_xyzi(CloudMessage(fields[:2], 8, 24, 1, 3, False, bytes(24)))


def test_decoder_reads_a_zero_copy_view():
    pts = np.arange(40, dtype=np.float32).reshape(10, 4)
    data = bytearray(pts.tobytes())
    msg = CloudMessage([PointField(n, 4 * k, 7) for k, n in enumerate("x y z i".split())], 16, 160, 1, 10, False, data)
    from topotraj.toolkit.sources.ros.pointcloud2 import cloud_view

    view = cloud_view(msg)
    assert np.shares_memory(view, np.frombuffer(data, np.uint8))
