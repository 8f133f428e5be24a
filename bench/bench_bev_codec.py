"""The BEV store write by codec: time to compress and write one 64-keyframe shard, bytes per keyframe, time to read it back.

    .venv/bin/python bench/bench_bev_codec.py [--rounds 5]

Rasterises the six real 124k-point KITTI scans of ../shared/data/realdata (uniform random scans where it is
absent, which compress worse) on the paper grid, stacks them into a 64-row BEV block (cycled, as
bench_ingest.py does), and writes it into an in-memory zarr v3 array with the BEV's chunks and shards
(``toolkit.shards.store.chunking``) and a crc32c after each codec — once per codec setting and round, in
alternating order — then reads it back and checks every byte. Prints the best of the rounds per setting.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import BloscCodec, Crc32cCodec
from zarr.storage import MemoryStore

sys.path.insert(0, str(Path(__file__).resolve().parent))

SETTINGS = {
    "blosc zstd 3 (today)": dict(cname="zstd", clevel=3, shuffle="noshuffle"),
    "blosc zstd 1": dict(cname="zstd", clevel=1, shuffle="noshuffle"),
    "blosc zstd 1 bitshuffle": dict(cname="zstd", clevel=1, shuffle="bitshuffle"),
    "blosc lz4 5": dict(cname="lz4", clevel=5, shuffle="noshuffle"),
    "blosc lz4 5 bitshuffle": dict(cname="lz4", clevel=5, shuffle="bitshuffle"),
    "blosc lz4hc 3": dict(cname="lz4hc", clevel=3, shuffle="noshuffle"),
}


def bev_block() -> np.ndarray:
    from bench_ingest import real_scans

    from topotraj.toolkit.bev import quantize, rasterize
    from topotraj.toolkit.grid import PAPER_GRID
    from topotraj.toolkit.shards import layout

    rows = [quantize(rasterize(s, PAPER_GRID)) for s in real_scans()]
    n = layout.SAMPLES_PER_SHARD
    return np.stack([rows[k % len(rows)] for k in range(n)])


def one(block: np.ndarray, codec: dict) -> tuple[float, float, int]:
    """(write s, read s, stored bytes) of ``block`` as a BEV shard with ``codec``."""
    from topotraj.toolkit.grid import PAPER_GRID
    from topotraj.toolkit.labels.samples import LabelParams
    from topotraj.toolkit.shards import layout
    from topotraj.toolkit.shards.store import WRITE_CONFIG, chunking

    spec = layout.specs_by_name(PAPER_GRID, LabelParams())["bev"]
    chunks, shards = chunking(spec, len(block))
    store = MemoryStore()
    arr = zarr.create_array(
        store,
        name="bev",
        shape=block.shape,
        dtype=block.dtype,
        chunks=chunks,
        shards=shards,
        compressors=(BloscCodec(**codec), Crc32cCodec()),
        fill_value=0,
        config=WRITE_CONFIG,
    )
    t0 = time.perf_counter()
    arr[:] = block
    write = time.perf_counter() - t0
    t0 = time.perf_counter()
    back = zarr.open_array(store, path="bev", mode="r")[:]
    read = time.perf_counter() - t0
    assert np.array_equal(back, block)
    size = sum(len(v.to_bytes()) for k, v in store._store_dict.items() if k.startswith("bev/c"))
    return write, read, size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    block = bev_block()
    n = len(block)
    best: dict[str, list[float]] = {k: [np.inf, np.inf, 0] for k in SETTINGS}
    for r in range(args.rounds):
        names = list(SETTINGS) if r % 2 == 0 else list(SETTINGS)[::-1]
        for name in names:
            w, rd, size = one(block, SETTINGS[name])
            b = best[name]
            b[0], b[1], b[2] = min(b[0], w), min(b[1], rd), size
    print(f"BEV block {block.shape} uint8 ({block.nbytes / n / 1e3:.0f} kB per keyframe raw), best of {args.rounds} rounds")
    print(f"{'codec':26} {'write ms/keyframe':>17} {'read ms/keyframe':>16} {'kB/keyframe':>11}")
    for name, (w, rd, size) in best.items():
        print(f"{name:26} {w / n * 1e3:>17.2f} {rd / n * 1e3:>16.2f} {size / n / 1e3:>11.1f}")


if __name__ == "__main__":
    main()
