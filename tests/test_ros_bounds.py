"""Recordings whose headers claim what their bytes cannot hold, written with the real writers (mcap-ros2-support,
rosbags): PointCloud2 geometry that does not fit its data, and chunks that decompress to far more than is
plausible (memory bombs). Each is refused in one line naming the file, the topic or chunk and what to do."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_ros_sources import F4, TS1, TS2, header, navsat, write_mcap_ros2, write_ros1_bag
from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.toolkit.errors import InputFormatError
from topotraj.toolkit.sources.ros import RosRecording

T0 = 1_700_000_000_000_000_000
DT = 100_000_000
PTS = np.random.default_rng(5).uniform(-10, 10, (50, 4)).astype(np.float32)


def bent_cloud(ts, t_ns: int, *, height=1, width=50, point_step=16, row_step=None, fields=None, data=None):
    """A PointCloud2 (rosbags typestore class) of PTS as x, y, z, i float32 with any header values."""
    pf = ts.types["sensor_msgs/msg/PointField"]
    fields = fields or [(n, 4 * k, F4, 1) for k, n in enumerate("xyzi")]
    return ts.types["sensor_msgs/msg/PointCloud2"](
        header=header(ts, t_ns, "lidar"),
        height=height,
        width=width,
        fields=[pf(name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields],
        is_bigendian=False,
        point_step=point_step,
        row_step=16 * 50 if row_step is None else row_step,
        data=np.frombuffer(PTS.tobytes() if data is None else data, dtype=np.uint8),
        is_dense=False,
    )


GEOMETRY = {  # name: (header values of message 1, what the refusal says)
    "point_step 2^32-1": ({"point_step": 2**32 - 1}, r"point_step 4294967295 is not a point size"),
    "point_step 0": ({"point_step": 0}, r"field .x. .* does not fit in point_step 0"),
    "row_step below width × point_step": ({"height": 2, "width": 25, "row_step": 100}, r"row_step 100 is smaller"),
    "width beyond the data": ({"width": 2**32 - 1}, r"data has 800 bytes but 1×4294967295 points .* need"),
    "rows beyond the data": ({"height": 3, "width": 25, "row_step": 400}, r"data has 800 bytes but 3×25 points"),
    "field offset beyond point_step": (
        {"fields": [("x", 0, F4, 1), ("y", 4, F4, 1), ("z", 2**32 - 4, F4, 1)]},
        r"field 'z' \(FLOAT32 × 1 at offset 4294967292\) does not fit in point_step 16",
    ),
    "field count beyond point_step": (
        {"fields": [("x", 0, F4, 1), ("y", 4, F4, 1), ("z", 8, F4, 2**32 - 1)]},
        r"field 'z' \(FLOAT32 × 4294967295 at offset 8\) does not fit",
    ),
}


def geometry_recording(path: Path, bent: dict, writer: str, bad: int = 1) -> Path:
    """3 clouds (message ``bad`` with the ``bent`` header values) and a NavSatFix each, by the real writer."""
    ts = TS2 if writer == "mcap-ros2" else TS1
    msgs = []
    for k in range(3):
        t = T0 + k * DT
        msgs.append(("/gps/fix", t, navsat(ts, t, "gps", 48.0 + k * 1e-5, 11.0)))
        msgs.append(("/points", t + 1, bent_cloud(ts, t + 1, **(bent if k == bad else {}))))
    return write_mcap_ros2(path, msgs) if writer == "mcap-ros2" else write_ros1_bag(path, msgs)


@pytest.mark.parametrize("writer", ["mcap-ros2", "rosbag1"])
@pytest.mark.parametrize("case", sorted(GEOMETRY))
def test_pointcloud2_geometry_that_does_not_fit_its_data_is_one_line_naming_topic_and_message(tmp_path, case, writer):
    bent, says = GEOMETRY[case]
    path = geometry_recording(tmp_path / ("c.mcap" if writer == "mcap-ros2" else "c.bag"), bent, writer)
    rec = RosRecording(path)
    assert next(rec.read_scans([0])).points.shape == (50, 4)
    assert next(rec.read_scans([2])).points.shape == (50, 4)  # the clouds around it are read
    with pytest.raises(InputFormatError) as e:
        next(rec.read_scans([1]))
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{path}: PointCloud2 message 1 on /points: PointCloud2 ")
    assert e.match(says) and "corrupt" in msg


def test_ingest_of_a_cloud_with_point_step_2_32_is_refused_in_one_line(tmp_path):
    path = geometry_recording(tmp_path / "c.mcap", GEOMETRY["point_step 2^32-1"][0], "mcap-ros2", bad=0)
    out = CliRunner().invoke(app, ["ingest", str(path), "-o", str(tmp_path / "s")])
    assert out.exit_code == 1 and "Traceback" not in out.output, out.output
    assert f"{path}: PointCloud2 message 0 on /points: PointCloud2 point_step 4294967295" in " ".join(out.output.split())
    assert not list((tmp_path / "s").glob("*.zarr*"))
