"""Recordings whose headers claim what their bytes cannot hold, written with the real writers (mcap-ros2-support,
rosbags): PointCloud2 geometry that does not fit its data, and chunks that decompress to far more than is
plausible (memory bombs). Each is refused in one line naming the file, the topic or chunk and what to do."""

from __future__ import annotations

import re
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from test_ros_sources import F4, TS1, TS2, header, navsat, write_mcap_ros2, write_ros1_bag
from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.toolkit.errors import InputFormatError, SourceError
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


# -- memory bombs -------------------------------------------------------------------------------------
BOMB = 512 << 20  # zero bytes a bomb chunk decompresses to beyond its records (512 MiB; ~16 KB of zstd)
ZEROS = bytes(1 << 20)


def zstd_bomb(head: bytes, zeros: int) -> bytes:
    """One zstd frame (content size in its header, as every zstd writer sets it) of ``head`` + ``zeros`` zero
    bytes, compressed piece by piece so that the test never holds the zeros."""
    import zstandard

    c = zstandard.ZstdCompressor().compressobj(size=len(head) + zeros)
    return b"".join([c.compress(head), *(c.compress(ZEROS) for _ in range(zeros >> 20)), c.flush()])


def drive(n: int = 6) -> list[tuple[str, int, object]]:
    out: list[tuple[str, int, object]] = []
    for k in range(n):
        t = T0 + k * DT
        out += [("/gps/fix", t, navsat(TS2, t, "gps", 48.0 + k * 1e-5, 11.0)), ("/points", t + 1, bent_cloud(TS2, t + 1))]
    return out


def bomb_mcap(path: Path, monkeypatch, *, declared: str, index: str = "all", target: int = 2) -> Path:
    """An MCAP written by the ``mcap`` writer (one chunk per NavSatFix + cloud pair) whose chunk ``target`` is a
    bomb: a zstd frame of its records followed by :data:`BOMB` zero bytes (zero records to a reader). It
    declares its records' size (``declared="records"``: the writer's own value) or, patched in the chunk
    record, its chunk index and the summary CRC, the bomb's true size (``"all"``)."""
    import types
    import zlib

    import mcap.writer
    import zstandard
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, IndexType, Writer

    calls = [0]

    def compress(data: bytes) -> bytes:
        calls[0] += 1
        return zstd_bomb(data, BOMB) if calls[0] == target + 1 else zstandard.compress(data)

    with monkeypatch.context() as patched, path.open("wb") as f:
        patched.setattr(mcap.writer, "zstandard", types.SimpleNamespace(compress=compress))
        w = Writer(
            f, chunk_size=512, compression=CompressionType.ZSTD, index_types=IndexType.ALL if index == "all" else IndexType.NONE
        )
        w.start(profile="ros2", library="topotraj-tests")
        ids: dict[str, int] = {}
        for topic, t_log, msg in drive():
            typ = msg.__msgtype__
            if topic not in ids:
                schema = w.register_schema(typ, "ros2msg", TS2.generate_msgdef(typ, ros_version=2)[0].encode())
                ids[topic] = w.register_channel(topic, "cdr", schema)
            w.add_message(ids[topic], t_log, bytes(TS2.serialize_cdr(msg, typ)), t_log)
        w.finish()
    if declared == "all":
        data = bytearray(path.read_bytes())
        at = chunk_starts(path)[target]  # chunk record: opcode, length, start, end, uncompressed size, crc, …
        (size,) = struct.unpack_from("<Q", data, at + 25)
        struct.pack_into("<QI", data, at + 25, size + BOMB, 0)
        footer = len(data) - 8 - 29  # footer record: opcode, length, summary start, summary offset start, crc
        (summary_start,) = struct.unpack_from("<Q", data, footer + 9)
        struct.pack_into("<I", data, (summary_start or footer) - 4, 0)  # the Data End CRC: not computed
        if index == "all":
            with path.open("rb") as f:
                ci = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)[target]
            summary_at = data.rindex(struct.pack("<QQ", ci.compressed_size, ci.uncompressed_size))
            struct.pack_into("<Q", data, summary_at + 8, ci.uncompressed_size + BOMB)
            struct.pack_into("<I", data, footer + 25, zlib.crc32(data[summary_start : footer + 25]))
        path.write_bytes(bytes(data))
    return path


def chunk_starts(path: Path) -> list[int]:
    """File offsets of the chunk records of an MCAP file, in file order (by mcap's stream reader)."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    out = []
    with path.open("rb") as f:
        records = StreamReader(f, emit_chunks=True).records
        while True:
            at = f.tell()
            record = next(records, None)
            if record is None:
                return out
            if isinstance(record, Chunk):
                out.append(at)


PEAK = """
import json, resource, sys
import numpy as np
from topotraj.toolkit.errors import SourceError
from topotraj.toolkit.sources.ros import RosRecording

def read_all(path, salvage=False):
    rec = RosRecording(path, salvage=salvage)
    try:
        rec.pose_track()
        list(rec.read_scans(np.arange(len(rec.scan_times_ns()))))
        return "read"
    except SourceError as e:
        return str(e)
    finally:
        rec.close()

def peak():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024

out = {"good": read_all(sys.argv[1])}
out["baseline"] = peak()
for p in sys.argv[2:]:
    try:
        out[p] = read_all(p, salvage=True)
    except SourceError as e:
        out[p] = str(e)
out["peak"] = peak()
print(json.dumps(out))
"""


def peak_reading(good: Path, *bombs: Path) -> dict:
    """Read ``good`` and then each of ``bombs`` whole (with ``salvage``) in a fresh process: what each gave
    ("read" or the refusal) and the process's peak RSS after ``good`` ("baseline") and at the end ("peak"), in bytes."""
    import json
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", PEAK, str(good), *map(str, bombs)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout)


BOUND = 64 << 20  # the most a bomb may add to the reader's peak memory (its 512 MiB would be 8 times that)


def test_mcap_chunks_that_decompress_to_512_mib_are_refused_in_one_line_within_bounded_memory(tmp_path, monkeypatch):
    good = write_mcap_ros2(tmp_path / "good.mcap", drive())
    cases = {  # file: what its refusal says
        bomb_mcap(
            tmp_path / "declared.mcap", monkeypatch, declared="all"
        ): r"chunk 2 at byte \d+ declares 512\.\d MiB uncompressed",
        bomb_mcap(tmp_path / "lying.mcap", monkeypatch, declared="records"): r"the chunk at byte \d+ decompresses to more than",
        bomb_mcap(tmp_path / "unindexed-declared.mcap", monkeypatch, declared="all", index="none"): (
            r"the chunk ending at byte \d+ declares 512\.\d MiB uncompressed"
        ),
        bomb_mcap(tmp_path / "unindexed-lying.mcap", monkeypatch, declared="records", index="none"): (
            r"the chunk ending at byte \d+ decompresses to more than"
        ),
    }
    got = peak_reading(good, *cases)
    assert got["good"] == "read"
    for path, says in cases.items():
        msg = got[str(path)]
        assert "\n" not in msg and msg.startswith(f"{path}: ") and re.search(says, msg), msg
        assert "decompression bomb or a corrupt chunk" in msg and "re-export the recording" in msg
    assert got["peak"] - got["baseline"] < BOUND, (got["peak"] - got["baseline"]) >> 20


def ros1_records(data: bytes, at: int) -> list[tuple[int, int, dict[bytes, bytes]]]:
    """(start, end, header fields) of each ROS1 bag record from byte ``at`` on (format 2.0: uint32 header
    length, ``uint32 len + name=value`` fields, uint32 data length, data)."""
    out = []
    while at + 4 <= len(data):
        (n,) = struct.unpack_from("<I", data, at)
        fields, pos = {}, at + 4
        while pos < at + 4 + n:
            (m,) = struct.unpack_from("<I", data, pos)
            name, _, value = data[pos + 4 : pos + 4 + m].partition(b"=")
            fields[name], pos = value, pos + 4 + m
        (size,) = struct.unpack_from("<I", data, pos)
        out.append((at, pos + 4 + size, fields))
        at = pos + 4 + size
    return out


def ros1_bomb(path: Path, compression: str, *, declared: str, target: int = 2, closed: bool = False) -> Path:
    """A ROS1 bag written by rosbags (``compression`` chunks, one NavSatFix + cloud pair each), left as
    ``rosbag record`` leaves one it never closed (no index, so ``--salvage`` rebuilds it from its chunks), whose
    chunk ``target`` is replaced by a bomb: its records followed by :data:`BOMB` zero bytes, declaring the
    records' size (``"records"``) or the bomb's (``"all"``). ``closed``: the bag keeps its index (read as it
    is, through rosbags), and the bomb is its last chunk, so that only ``index_pos`` moves."""
    import bz2

    import lz4.frame

    data = bytearray(write_ros1_bag(path, ros1_drive(), compression, chunk_bytes=512).read_bytes())
    bag_header = ros1_records(bytes(data), 13)[0]
    (index_pos,) = struct.unpack("<Q", bag_header[2][b"index_pos"])
    records = ros1_records(bytes(data[:index_pos]), 13)
    chunks = [r for r in records if r[2][b"op"] == b"\x05"]
    start, end, fields = chunks[-1 if closed else target]
    assert fields[b"compression"] == compression.encode()
    (hlen,) = struct.unpack_from("<I", data, start)
    payload = bytes(data[start + 4 + hlen + 4 : end])
    inner = bz2.decompress(payload) if compression == "bz2" else lz4.frame.decompress(payload)
    if compression == "bz2":  # concatenated bz2 streams, as bz2.decompress and bzip2 read them
        zero = bz2.compress(ZEROS)
        bomb = bz2.compress(inner) + zero * (BOMB >> 20)
    else:
        c = lz4.frame.LZ4FrameCompressor()
        bomb = b"".join([c.begin(), c.compress(inner), *(c.compress(ZEROS) for _ in range(BOMB >> 20)), c.flush()])
    size = len(inner) + (BOMB if declared == "all" else 0)
    header = b"".join(
        struct.pack("<I", len(f)) + f
        for f in (b"op=\x05", b"compression=" + compression.encode(), b"size=" + struct.pack("<I", size))
    )
    chunk = struct.pack("<I", len(header)) + header + struct.pack("<I", len(bomb)) + bomb
    at = data.index(b"index_pos=") + len(b"index_pos=")
    if closed:
        struct.pack_into("<Q", data, at, index_pos + len(chunk) - (end - start))
    else:
        del data[index_pos:]  # cut where the index starts …
        data[at : at + 8] = bytes(8)  # … and say there is none
    data[start:end] = chunk
    path.write_bytes(bytes(data))
    return path


def test_ros1_bag_chunks_that_decompress_to_512_mib_are_refused_by_salvage_within_bounded_memory(tmp_path):
    good = write_ros1_bag(tmp_path / "good.bag", ros1_drive())
    cases = {
        ros1_bomb(tmp_path / f"{compression}-{declared}.bag", compression, declared=declared): says
        for compression in ("bz2", "lz4")
        for declared, says in (
            ("all", r"the chunk at byte \d+ declares 512\.\d MiB uncompressed from [\d.]+ \w+ of " + compression),
            ("records", r"the chunk at byte \d+ decompresses to more than the [\d.]+ \w+ it declares"),
        )
    }
    got = peak_reading(good, *cases)
    assert got["good"] == "read"
    for path, says in cases.items():
        msg = got[str(path)]
        assert "\n" not in msg and msg.startswith(f"{path}: ") and re.search(says, msg), msg
        assert "decompression bomb or a corrupt chunk" in msg
    assert got["peak"] - got["baseline"] < BOUND, (got["peak"] - got["baseline"]) >> 20


def ros1_drive() -> list[tuple[str, int, object]]:
    out: list[tuple[str, int, object]] = []
    for k in range(6):
        t = T0 + k * DT
        out += [("/gps/fix", t, navsat(TS1, t, "gps", 48.0 + k * 1e-5, 11.0)), ("/points", t + 1, bent_cloud(TS1, t + 1))]
    return out


@pytest.mark.parametrize("compression", ["bz2", "lz4"])
def test_ros1_bag_read_through_its_index_refuses_a_chunk_declaring_512_mib(tmp_path, compression):
    bag = ros1_bomb(tmp_path / "b.bag", compression, declared="all", closed=True)
    with pytest.raises(SourceError) as e:
        RosRecording(bag)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{bag}: the chunk at byte ")
    assert re.search(r"declares 512\.\d MiB uncompressed from [\d.]+ \w+ of " + compression, msg) and "re-export" in msg


# -- bombs that rosbags decompresses in its own code (rosbags_inflate) ------------------------------------
UNSIZED_BOUND = 2 * (64 << 20)
"""The most a bomb that declares no size may add to peak memory: it is read up to the 64 MiB any chunk or message
may hold, never to its 512 MiB."""


def zstd_unsized_bomb(head: bytes, zeros: int) -> bytes:
    """A zstd frame of ``head`` + ``zeros`` zero bytes whose header gives no content size (as a streaming
    compressor writes it), so that only decompressing it shows its size."""
    import zstandard

    c = zstandard.ZstdCompressor(write_content_size=False).compressobj()
    return b"".join([c.compress(head), *(c.compress(ZEROS) for _ in range(zeros >> 20)), c.flush()])


def write_ros2_compressed(path: Path, mode: str, storage: str = "sqlite3", messages=None) -> Path:
    """``messages`` (the :func:`drive`) as a ROS 2 bag folder written by rosbags with zstd ``compression_mode``
    ``mode`` ("message", "file" or "storage": MCAP chunks)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    w = Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP)
    w.set_compression(getattr(CompressionMode, mode.upper()), CompressionFormat.ZSTD)
    with w:
        conns: dict[str, object] = {}
        for topic, t_log, msg in drive() if messages is None else messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msg.__msgtype__, typestore=TS2)
            w.write(conns[topic], t_log, TS2.serialize_cdr(msg, msg.__msgtype__))
    return path


def ros2_message_bomb(path: Path, *, declared: bool, target: int = 2) -> Path:
    """A ROS 2 bag in ``compression_mode: message`` whose cloud ``target`` is replaced (in its sqlite3 storage) by a
    zstd frame of its message followed by :data:`BOMB` zero bytes, declaring that size in its header or not."""
    import sqlite3

    import zstandard

    write_ros2_compressed(path, "message")
    (db,) = path.glob("*.db3")
    with sqlite3.connect(db) as con:
        rows = con.execute(
            "SELECT m.id, m.data FROM messages m JOIN topics t ON m.topic_id = t.id WHERE t.name = '/points' ORDER BY m.timestamp"
        ).fetchall()
        row_id, data = rows[target]
        inner = zstandard.ZstdDecompressor().decompress(data)
        bomb = zstd_bomb(inner, BOMB) if declared else zstd_unsized_bomb(inner, BOMB)
        con.execute("UPDATE messages SET data = ? WHERE id = ?", (bomb, row_id))
    con.close()
    return path


def ros2_file_bomb(path: Path, *, declared: bool) -> Path:
    """A ROS 2 bag in ``compression_mode: file`` whose ``.db3.zstd`` is replaced by its storage followed by
    :data:`BOMB` zero bytes, compressed by zstd declaring that size in the frame header or not."""
    import zstandard

    write_ros2_compressed(path, "file")
    (zst,) = path.glob("*.zstd")
    with zst.open("rb") as f:  # rosbags streams it: no content size in the header
        inner = zstandard.ZstdDecompressor().stream_reader(f).read()
    zst.write_bytes(zstd_bomb(inner, BOMB) if declared else zstd_unsized_bomb(inner, BOMB))
    return path


def split_ros2_bag(path: Path, parts: list[Path]) -> Path:
    """One ROS 2 bag folder of the MCAP storage files of the one-file bags ``parts`` (as ``ros2 bag record
    --max-bag-size`` splits one), with their metadata.yaml merged."""
    from ruamel.yaml import YAML

    yaml = YAML(typ="safe")
    metas = [yaml.load((p / "metadata.yaml").read_text())["rosbag2_bagfile_information"] for p in parts]
    path.mkdir()
    merged, files, counts = metas[0], [], {}
    for k, (part, meta) in enumerate(zip(parts, metas)):
        (storage,) = part.glob("*.mcap")
        shutil.copy(storage, path / f"{path.name}_{k}.mcap")
        files.append({**meta["files"][0], "path": f"{path.name}_{k}.mcap"})
        for t in meta["topics_with_message_count"]:
            counts[t["topic_metadata"]["name"]] = counts.get(t["topic_metadata"]["name"], 0) + t["message_count"]
    start = metas[0]["starting_time"]["nanoseconds_since_epoch"]
    end = max(m["starting_time"]["nanoseconds_since_epoch"] + m["duration"]["nanoseconds"] for m in metas)
    merged.update(
        files=files,
        relative_file_paths=[f["path"] for f in files],
        message_count=sum(m["message_count"] for m in metas),
        duration={"nanoseconds": end - start},
    )
    for t in merged["topics_with_message_count"]:
        t["message_count"] = counts[t["topic_metadata"]["name"]]
    with (path / "metadata.yaml").open("w") as f:
        yaml.dump({"rosbag2_bagfile_information": merged}, f)
    return path


def ros2_mcap_storage_bomb(path: Path, monkeypatch) -> Path:
    """A ROS 2 bag folder split into two MCAP storage files in rosbags' storage compression (zstd chunks), which
    rosbags reads itself (topotraj reads the chunks of a one-file bag directly); the second written by rosbags
    with its compressor made to append :data:`BOMB` zero bytes to the chunk: the chunk declares its records'
    size (the writer's own value) and decompresses to 512 MiB more."""
    import types

    import rosbags.rosbag2.storage_mcap as storage_mcap

    msgs = drive()
    first = write_ros2_compressed(path.with_name(path.name + "-a"), "storage", "mcap", msgs[:6])
    with monkeypatch.context() as patched:
        patched.setattr(storage_mcap, "zstd", types.SimpleNamespace(compress=lambda data: zstd_bomb(data, BOMB)))
        second = write_ros2_compressed(path.with_name(path.name + "-b"), "storage", "mcap", msgs[6:])
    split_ros2_bag(path, [first, second])
    shutil.rmtree(first)
    shutil.rmtree(second)
    return path


def test_ros2_compressed_bags_read_as_their_uncompressed_twin(tmp_path):
    """The bounded decompression reads good bags as rosbags does: every mode gives the uncompressed bag's scans."""
    from test_ros_sources import write_ros2_bag

    plain = RosRecording(write_ros2_bag(tmp_path / "plain", drive()))
    want = [s.points for s in plain.read_scans(np.arange(len(plain.scan_times_ns())))]
    msgs = drive()
    halves = [write_ros2_compressed(tmp_path / f"half{k}", "storage", "mcap", msgs[6 * k : 6 * k + 6]) for k in (0, 1)]
    bags = [write_ros2_compressed(tmp_path / f"{m}-{s}", m, s) for m, s in (("message", "sqlite3"), ("file", "sqlite3"))]
    bags += [write_ros2_compressed(tmp_path / "storage-mcap", "storage", "mcap"), split_ros2_bag(tmp_path / "split", halves)]
    bags += [write_ros2_compressed(tmp_path / "message-mcap", "message", "mcap")]
    for bag in bags:
        rec = RosRecording(bag)
        assert len(rec.pose_track()) == len(plain.pose_track())
        got = [s.points for s in rec.read_scans(np.arange(len(rec.scan_times_ns())))]
        assert len(got) == len(want) == 6
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)


def test_bombs_that_rosbags_decompresses_are_refused_in_one_line_within_bounded_memory(tmp_path, monkeypatch):
    """ROS1 bags read through their index (bz2, lz4), ROS 2 bags in message and file compression mode and a ROS 2
    MCAP storage's chunk: a chunk or message that declares its true 512 MiB is refused before anything is
    decompressed; one that declares less (or nothing) is refused where it passes what it declares (or 64 MiB)."""
    good = write_ros1_bag(tmp_path / "good.bag", ros1_drive())
    says = {
        ros1_bomb(tmp_path / "bz2-records-closed.bag", "bz2", declared="records", closed=True): (
            r"the chunk at byte \d+ decompresses to more than the [\d.]+ \w+ it declares"
        ),
        ros1_bomb(tmp_path / "lz4-records-closed.bag", "lz4", declared="records", closed=True): (
            r"the chunk at byte \d+ decompresses to more than the [\d.]+ \w+ it declares"
        ),
        ros2_message_bomb(tmp_path / "message-declared", declared=True): (
            r"a zstd-compressed message declares 512\.\d MiB uncompressed from [\d.]+ KiB of zstd"
        ),
        ros2_message_bomb(tmp_path / "message-unsized", declared=False): (
            r"a zstd-compressed message decompresses to more than 64\.0 MiB from [\d.]+ KiB of zstd"
        ),
        ros2_file_bomb(tmp_path / "file-declared", declared=True): (
            r"\.db3\.zstd: the zstd-compressed storage file declares 512\.\d MiB uncompressed"
        ),
        ros2_file_bomb(tmp_path / "file-unsized", declared=False): (
            r"\.db3\.zstd: the zstd-compressed storage file decompresses to more than 64 MiB"
        ),
        ros2_mcap_storage_bomb(tmp_path / "mcap-split", monkeypatch): (
            r": a chunk of its MCAP storage decompresses to more than the [\d.]+ \w+ it declares"
        ),
    }
    got = peak_reading(good, *says)
    assert got["good"] == "read"
    for path, pattern in says.items():
        msg = got[str(path)]
        assert "\n" not in msg and msg.startswith(str(path)) and re.search(pattern, msg), msg
        assert "decompression bomb or" in msg and "re-export" in msg, msg
    assert got["peak"] - got["baseline"] < UNSIZED_BOUND, (got["peak"] - got["baseline"]) >> 20
