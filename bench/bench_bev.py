"""Benchmark: BEV rasterisation of the 6 real KITTI scans on one core (DESIGN.md target: ≤ 2 ms median).

    .venv/bin/python bench/bench_bev.py [--runs 300] [--cpu 0]

Times topotraj.toolkit.bev.rasterize (the compiled C kernel) and two numpy versions: rasterize_numpy,
the bincount fallback, and rasterize_reference. When torch or numba can be imported it also times
them as candidate kernels. Neither is shipped; they are here so that the choice of C in
docs/benchmarks.md can be re-checked. Every candidate is first checked for bitwise equality with
rasterize_reference on every scan. The script prints the figures and the machine they came from.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np
from machine_info import machine

SCANS = (
    Path(__file__).resolve().parents[1].parent
    / "shared/data/realdata/kitti_raw_2011_10_03_drive_0027_f0-5/2011_10_03/2011_10_03_drive_0027_sync"
    / "velodyne_points/data"
)
KITTI_SENSOR_HEIGHT_M = 1.73


def pin_to_one_core(cpu: int | None) -> int:
    """Pin this process to one CPU. Also cap the thread pools, so that no library can use a second core."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[var] = "1"
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[0] if cpu is None else cpu
    os.sched_setaffinity(0, {cpu})
    return cpu


def load_scans(folder: Path) -> list[np.ndarray]:
    """The KITTI .bin scans in the ego frame (x right, y forward, z + sensor height), float32 (N, 4)."""
    files = sorted(folder.glob("*.bin"))
    if not files:
        sys.exit(f"no KITTI scans in {folder}: this benchmark needs the project's ../shared data")
    scans = []
    for f in files:
        velo = np.fromfile(f, dtype=np.float32).reshape(-1, 4)
        ego = np.empty_like(velo)
        ego[:, 0] = -velo[:, 1]
        ego[:, 1] = velo[:, 0]
        ego[:, 2] = velo[:, 2] + np.float32(KITTI_SENSOR_HEIGHT_M)
        ego[:, 3] = velo[:, 3]
        scans.append(ego)
    return scans


# -- candidate kernels that are not shipped (see the module docstring) -----------------------------------


def torch_candidate(grid) -> Callable[[np.ndarray], np.ndarray] | None:
    if importlib.util.find_spec("torch") is None:
        return None
    import torch

    torch.set_num_threads(1)
    g = grid
    n_cells = g.height * g.width
    from topotraj.toolkit.bev import _DENSITY_LUT

    lut = torch.from_numpy(_DENSITY_LUT)

    def run(points: np.ndarray) -> np.ndarray:
        p = torch.from_numpy(points).double()
        x, y, z, i = p.unbind(1)
        keep = (x >= g.x_min_m) & (x <= g.x_max_m) & (y >= g.y_min_m) & (y <= g.y_max_m)
        keep &= (z >= g.z_min_m) & (z <= g.z_max_m) & torch.isfinite(i)
        x, y, z, i = x[keep], y[keep], z[keep], i[keep]
        col = ((x - g.x_min_m) / g.cell_m).long().clamp_(max=g.width - 1)
        row = ((g.y_max_m - y) / g.cell_m).long().clamp_(max=g.height - 1)
        cell = row * g.width + col
        count = torch.bincount(cell, minlength=n_cells)
        total = torch.zeros(n_cells, dtype=torch.float64).index_add_(0, cell, i)
        height = torch.zeros(n_cells, dtype=torch.float64).scatter_reduce_(
            0, cell, (z - g.z_min_m) / (g.z_max_m - g.z_min_m), "amax"
        )
        mean = torch.where(count > 0, total / count.clamp(min=1), 0.0)
        out = torch.stack([mean.float(), height.float(), lut[count.clamp(max=len(lut) - 1)]])
        return out.view(3, g.height, g.width).numpy()

    return run


def numba_candidate(grid) -> Callable[[np.ndarray], np.ndarray] | None:
    if importlib.util.find_spec("numba") is None:
        return None
    import numba

    numba.set_num_threads(1)
    from topotraj.toolkit.bev import _DENSITY_LUT

    @numba.njit(cache=True, nogil=True)
    def kernel(p, x0, y0, z0, x1, y1, z1, cell, imax, height, width, lut):
        n_cells = height * width
        total = np.zeros(n_cells)
        count = np.zeros(n_cells, np.uint32)
        z_top = np.full(n_cells, -np.inf, np.float32)
        for k in range(p.shape[0]):
            x, y, z, i = np.float64(p[k, 0]), np.float64(p[k, 1]), np.float64(p[k, 2]), np.float64(p[k, 3])
            if not ((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1) & (z >= z0) & (z <= z1) & np.isfinite(i)):
                continue
            c = min(int((y1 - y) / cell), height - 1) * width + min(int((x - x0) / cell), width - 1)
            total[c] += i
            count[c] += 1
            if p[k, 2] > z_top[c]:
                z_top[c] = p[k, 2]
        out = np.empty((3, n_cells), np.float32)
        for c in range(n_cells):
            m = count[c]
            out[0, c] = (total[c] / m) / imax if m else 0.0
            out[1, c] = (np.float64(z_top[c]) - z0) / (z1 - z0) if m else 0.0
            out[2, c] = lut[min(m, lut.shape[0] - 1)]
        return out.reshape(3, height, width)

    g = grid
    args = (g.x_min_m, g.y_min_m, g.z_min_m, g.x_max_m, g.y_max_m, g.z_max_m, g.cell_m, 1.0, g.height, g.width)
    return lambda points: kernel(points, *args, _DENSITY_LUT)


# -- timing ---------------------------------------------------------------------------------------------------


def first_call_ms(fn: Callable[[np.ndarray], np.ndarray], scan: np.ndarray) -> float:
    """Time of the very first call: JIT compile, cache load, first allocations."""
    t0 = time.perf_counter()
    fn(scan)
    return (time.perf_counter() - t0) * 1e3


def time_interleaved(
    candidates: dict[str, Callable[[np.ndarray], np.ndarray]], scans: list[np.ndarray], runs: int, rounds: int = 10
) -> dict[str, list[float]]:
    """Per-call times in ms, ``runs`` per candidate. The candidates take turns in ``rounds`` blocks, so a
    slow spell of a shared machine hits them all alike. Each call gets the next of the scans, so the
    input comes from memory, as in an ingest, and not from a warm cache."""
    times: dict[str, list[float]] = {name: [] for name in candidates}
    for fn in candidates.values():  # warm-up: allocator, caches, branch predictors
        for scan in scans:
            fn(scan)
    per_round = -(-runs // rounds)
    for _ in range(rounds):
        for name, fn in candidates.items():
            for _ in range(per_round):
                scan = scans[len(times[name]) % len(scans)]
                t0 = time.perf_counter()
                fn(scan)
                times[name].append((time.perf_counter() - t0) * 1e3)
    return times


def main(argv: list[str] | None = None) -> dict[str, dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=300, help="timed calls per candidate (default 300)")
    parser.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: the first allowed)")
    parser.add_argument("--no-candidates", action="store_true", help="skip the unshipped torch/numba kernels")
    args = parser.parse_args(argv)
    if args.runs < 200:
        parser.error("use at least 200 runs, so that the p90 means something")

    cpu = pin_to_one_core(args.cpu)
    t0 = time.perf_counter()
    from topotraj.toolkit import bev

    import_ms = (time.perf_counter() - t0) * 1e3
    from topotraj.toolkit.grid import PAPER_GRID

    scans = load_scans(SCANS)
    points = [len(s) for s in scans]
    print("BEV rasterisation benchmark")
    print(f"  machine : {machine()}")
    print(f"  pinned  : CPU {cpu} only (sched_setaffinity), thread pools capped at 1")
    print(f"  data    : {len(scans)} real KITTI scans ({min(points)}-{max(points)} points), {SCANS}")
    print(f"  grid    : {PAPER_GRID.height} x {PAPER_GRID.width} cells of {PAPER_GRID.cell_m} m")
    print(f"  kernel  : bev.KERNEL = {bev.KERNEL!r}; import topotraj.toolkit.bev took {import_ms:.1f} ms")

    candidates: dict[str, Callable[[np.ndarray], np.ndarray]] = {}
    if bev.KERNEL == "c":
        candidates["C kernel (rasterize)"] = bev.rasterize
    else:
        print("  WARNING : the C kernel is not built; rasterize() runs the numpy fallback")
    candidates["numpy bincount (rasterize_numpy)"] = bev.rasterize_numpy
    candidates["numpy reference (rasterize_reference)"] = bev.rasterize_reference
    if not args.no_candidates:
        for name, make in (("torch scatter (candidate)", torch_candidate), ("numba (candidate)", numba_candidate)):
            t0 = time.perf_counter()
            fn = make(PAPER_GRID)
            if fn is None:
                print(f"  skipped : {name}, not installed")
                continue
            print(f"  setup   : {name}: import took {(time.perf_counter() - t0) * 1e3:.0f} ms")
            candidates[name] = fn

    first = {name: first_call_ms(fn, scans[0]) for name, fn in candidates.items()}
    for name, fn in candidates.items():
        for scan in scans:
            if not np.array_equal(fn(scan), bev.rasterize_reference(scan)):
                sys.exit(f"{name} differs from rasterize_reference on a real scan: not timing a wrong kernel")
    print(f"  checked : every implementation equals rasterize_reference bit for bit on all {len(scans)} scans")

    results: dict[str, dict] = {}
    print(f"\n  {'implementation':40s} {'median ms':>10s} {'p90 ms':>8s} {'first call ms':>14s}  (runs)")
    for name, times in time_interleaved(candidates, scans, args.runs).items():
        times.sort()
        r = {
            "median_ms": statistics.median(times),
            "p90_ms": times[int(0.9 * (len(times) - 1))],
            "first_ms": first[name],
            "runs": len(times),
        }
        results[name] = r
        print(f"  {name:40s} {r['median_ms']:10.3f} {r['p90_ms']:8.3f} {r['first_ms']:14.1f}  ({r['runs']})")
    shipped = next(iter(results.values()))
    verdict = "meets" if shipped["median_ms"] <= 2.0 else "MISSES"
    print(f"\n  rasterize(): median {shipped['median_ms']:.3f} ms per scan, which {verdict} the <= 2 ms target")
    return results


if __name__ == "__main__":
    main()
