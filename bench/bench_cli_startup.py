"""Benchmark of the CLI's start: wall time of ``topotraj --help`` and of a refusal, each in a fresh interpreter.

Run: ``.venv/bin/python bench/bench_cli_startup.py [--runs 15] [--top 12]``

Runs the installed console script (``.venv/bin/topotraj``, what a user types) ``--runs`` times each for
``--help``, ``-h`` of a command (``ingest -h``) and a refusal (``ingest`` of a path that does not exist), and
prints the median and the range of the wall times; then ``python -X importtime`` of ``import topotraj.cli.app``
and its ``--top`` slowest imports (cumulative, microseconds), which is where a regression shows first. The
target (issue 22) is ≤ 0.5 s for ``--help`` and every refusal. Prints the machine and its load average, since
a shared machine's load changes the figures more than anything else.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_S = 0.5


def script() -> list[str]:
    """The console script beside this interpreter (a venv's bin/), else ``python -m topotraj.cli.app``."""
    exe = Path(sys.executable).with_name("topotraj")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "topotraj.cli.app"]


def wall_times(argv: list[str], runs: int, expect_rc: int) -> list[float]:
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        proc = subprocess.run(argv, capture_output=True, text=True)
        out.append(time.perf_counter() - t)
        if proc.returncode != expect_rc:
            raise SystemExit(f"{' '.join(argv)} exited {proc.returncode}, expected {expect_rc}: {proc.stderr[-400:]}")
    return out


def import_offenders(top: int) -> list[tuple[int, str]]:
    """(cumulative µs, module) of the slowest imports of ``import topotraj.cli.app`` in a fresh interpreter."""
    proc = subprocess.run([sys.executable, "-X", "importtime", "-c", "import topotraj.cli.app"], capture_output=True, text=True)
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
    args = ap.parse_args()
    base = script()
    missing = Path(tempfile.gettempdir()) / "topotraj-bench-no-such-recording.mcap"
    cases = {
        "topotraj --help": (base + ["--help"], 0),
        "topotraj ingest -h": (base + ["ingest", "-h"], 0),
        "refusal: ingest MISSING.mcap": (base + ["ingest", str(missing), "-o", str(missing.with_suffix(""))], 1),
    }
    load = os.getloadavg()
    print(
        f"machine: {platform.machine()} {os.cpu_count()} logical CPUs, {platform.platform()}, "
        f"python {platform.python_version()}; load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}"
    )
    print(f"{args.runs} runs each, fresh interpreter per run ({' '.join(base)}):")
    for name, (argv, rc) in cases.items():
        times = wall_times(argv, args.runs, rc)
        med = statistics.median(times)
        flag = "ok" if med <= TARGET_S else f"over the {TARGET_S} s target"
        print(f"  {name:<30} median {med:.3f} s  (min {min(times):.3f}, max {max(times):.3f})  {flag}")
    print(f"python -X importtime -c 'import topotraj.cli.app': the {args.top} slowest (cumulative):")
    for cum, name in import_offenders(args.top):
        print(f"  {cum / 1000:8.1f} ms  {name}")


if __name__ == "__main__":
    main()
