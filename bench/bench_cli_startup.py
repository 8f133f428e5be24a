"""Benchmark of the CLI's start: wall time of ``topotraj --help`` and of a refusal, each in a fresh interpreter.

Run: ``.venv/bin/python bench/bench_cli_startup.py [--runs 15] [--top 12] [--against DIR]``

Runs the installed console script (``.venv/bin/topotraj``, what a user types) ``--runs`` times each for
``--help``, a command's ``--help`` (``ingest --help``) and a refusal (``ingest`` of a path that does not exist), and
prints the median and the range of the wall times; then ``python -X importtime`` of ``import topotraj.cli.app``
and its ``--top`` slowest imports (cumulative, microseconds), which is where a regression shows first. The
target (issue 22) is ≤ 0.5 s for ``--help`` and every refusal. Prints the machine and its load average, since
a shared machine's load changes the figures more than anything else. ``--against DIR``: also time another
checkout, run by turns with this one so both see the same load; DIR holds ``topotraj/{cli,models,toolkit,schemas}``
(links to an older tree's folders, as ``make typecheck`` builds them) and goes first on ``PYTHONPATH``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine_info import machine

TARGET_S = 0.5


def script() -> list[str]:
    """The console script beside this interpreter (a venv's bin/), else ``python -m topotraj.cli.app``."""
    exe = Path(sys.executable).with_name("topotraj")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "topotraj.cli.app"]


def wall_times(argv: list[str], expect_rc: int, env: dict[str, str] | None) -> float:
    t = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, env=env)
    dt = time.perf_counter() - t
    if proc.returncode != expect_rc:
        raise SystemExit(f"{' '.join(argv)} exited {proc.returncode}, expected {expect_rc}: {proc.stderr[-400:]}")
    return dt


def import_offenders(top: int, env: dict[str, str] | None = None) -> list[tuple[int, str]]:
    """(cumulative µs, module) of the slowest imports of ``import topotraj.cli.app`` in a fresh interpreter."""
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", "import topotraj.cli.app"], capture_output=True, text=True, env=env
    )
    rows = []
    for line in proc.stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _, cum, name = (part.strip() for part in line[len("import time:") :].split("|"))
        rows.append((int(cum), name))
    return sorted(rows, reverse=True)[:top]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--top", type=int, default=12)
    ap.add_argument("--against", type=Path, help="a folder holding topotraj/ of another checkout, timed by turns")
    args = ap.parse_args()
    base = script()
    missing = Path(tempfile.gettempdir()) / "topotraj-bench-no-such-recording.mcap"
    cases = {
        "topotraj --help": (base + ["--help"], 0),
        "topotraj ingest --help": (base + ["ingest", "--help"], 0),
        "refusal: ingest MISSING.mcap": (base + ["ingest", str(missing), "-o", str(missing.with_suffix(""))], 1),
    }
    trees: dict[str, dict[str, str] | None] = {"this checkout": None}
    if args.against is not None:
        trees[f"--against {args.against}"] = {**os.environ, "PYTHONPATH": str(args.against.resolve())}
    load = os.getloadavg()
    print(f"machine: {machine()}; load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")
    print(f"{args.runs} runs each, fresh interpreter per run ({' '.join(base)}), the trees by turns:")
    for name, (argv, rc) in cases.items():
        times: dict[str, list[float]] = {t: [] for t in trees}
        for _ in range(args.runs):
            for tree, env in trees.items():
                times[tree].append(wall_times(argv, rc, env))
        for tree, ts in times.items():
            med = statistics.median(ts)
            flag = "ok" if med <= TARGET_S else f"over the {TARGET_S} s target"
            print(f"  {name:<30} {tree:<24} median {med:.3f} s  (min {min(ts):.3f}, max {max(ts):.3f})  {flag}")
    for tree, env in trees.items():
        print(f"python -X importtime -c 'import topotraj.cli.app' ({tree}): the {args.top} slowest (cumulative):")
        for cum, mod in import_offenders(args.top, env):
            print(f"  {cum / 1000:8.1f} ms  {mod}")
    print(f"load average at the end: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
