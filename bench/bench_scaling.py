"""Scaling of ingest across engines and workers, local disk against a local S3 server; and a fleet run end to end.

    .venv/bin/python bench/bench_scaling.py [--recordings 6] [--length 150] [--points 2000] [--frames N] [--part scaling|fleet|all]

Starts moto's S3 server in a subprocess on 127.0.0.1, writes ``--recordings`` generated ROS 2 MCAP drives
(:func:`topotraj.toolkit.synth.plain_drive.write_plain_recording`: 10 Hz NavSatFix + Imu + uniform random
scans of ``--points`` points, each with its click file) and uploads them to ``s3://raw/drives/``.

``scaling``: the same batch ingested (labelled against each drive's clicks, with the LiDAR BEV) by every engine and
worker count — local (this process), process with 1 and 2 workers, Ray with 1 and 2 CPUs — once from local disk into
a local folder and once from the S3 server into S3 stores; samples per second over the whole batch (wall clock).
Ray's start-up is timed apart (it is started before the timed batch and reused); a process pool's start is part
of its batch, as it is for a user.

``fleet``: the issue's end-to-end run through the CLI (subprocesses of ``topotraj``): ``ingest`` of the S3 recordings
with ``--engine ray`` into ``s3://fleet/shards``, ``inspect --verify`` of them, ``train`` one epoch from them (one
torch thread), ``eval`` and ``predict`` reading them; each step's wall time and its last output line.

moto answers every ranged GET by copying the whole object (~25 ms for a 1 MB object, ~150 ms for 56 MB, measured
here): S3 figures are upper bounds of what a real endpoint costs.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_object_store import start_server  # noqa: E402  # one way of starting the local S3 server for the benches


def write_fleet(root: Path, n: int, length_m: float, points: int, frames: int | None) -> list[tuple[Path, Path]]:
    from topotraj.toolkit.synth.plain_drive import write_plain_recording

    return [
        write_plain_recording(root / f"drive_{i:02d}.mcap", seed=100 + i, length_m=length_m, points=points, frames=frames)
        for i in range(n)
    ]


def scaling(fleet: list[tuple[Path, Path]], urls: list[str], root: Path) -> None:
    from topotraj.toolkit.engine import make_engine
    from topotraj.toolkit.engine.ray_engine import RayEngine, import_ray
    from topotraj.toolkit.ingest import IngestOptions, IngestResult, ingest_many, load_map

    maps = [load_map(c) for _, c in fleet]
    opts = IngestOptions()
    configs: list[tuple[str, int]] = [("local", 1), ("process", 1), ("process", 2), ("ray", 1), ("ray", 2)]
    print(f"{'engine':8} {'workers':>7} {'storage':8} {'samples':>7} {'wall s':>7} {'samples/s':>9}", flush=True)
    for storage in ("disk", "s3"):
        for k, (name, workers) in enumerate(configs):
            sources: list = [m for m, _ in fleet] if storage == "disk" else list(urls)
            out = root / f"out-{k}" if storage == "disk" else f"s3://bench/shards-{k}"
            started = False
            if name == "ray":
                ray = import_ray()
                t0 = time.perf_counter()
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
                print(f"  (Ray start-up with {workers} CPU(s): {time.perf_counter() - t0:.1f} s, not counted)", flush=True)
                engine: object = RayEngine()
                started = True
            else:
                engine = make_engine(name, workers)
            t0 = time.perf_counter()
            outcomes = ingest_many(sources, out, maps, opts, workers, engine=engine)  # type: ignore[arg-type]
            wall = time.perf_counter() - t0
            if started:
                import ray

                ray.shutdown()
            bad = [o for o in outcomes if not isinstance(o, IngestResult)]
            if bad:
                raise SystemExit(f"{name} {workers} {storage}: {bad[0]}")
            samples = sum(o.samples for o in outcomes if isinstance(o, IngestResult))
            print(f"{name:8} {workers:>7} {storage:8} {samples:>7} {wall:>7.1f} {samples / wall:>9.1f}", flush=True)


def cli(*args: str, env: dict) -> str:
    t0 = time.perf_counter()
    proc = subprocess.run(
        ["nice", "-n", "19", str(ROOT / ".venv" / "bin" / "topotraj"), *args], env=env, capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    lines = [line for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
    print(f"$ topotraj {' '.join(args[:2])} ... -> exit {proc.returncode} in {wall:.1f} s", flush=True)
    for line in lines[-4:]:
        print(f"    {line[:160]}", flush=True)
    if proc.returncode != 0:
        raise SystemExit(f"topotraj {args[0]} failed")
    return proc.stdout


def fleet_run(fleet: list[tuple[Path, Path]], urls: list[str], root: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "COLUMNS": "160"}
    maps = [str(c) for _, c in fleet]
    args = ["ingest", *urls, "-o", "s3://fleet/shards", "--engine", "ray"]
    for m in maps:
        args += ["--map", m]
    cli(*args, env=env)
    cli("inspect", "--verify", "s3://fleet/shards", env=env)
    run = root / "run"
    cache = root / "cache"
    sets = ["--set", "train.threads=1", "--set", "train.batch_size=16", "--set", "train.val_batch_size=32"]
    cli("train", "--data", "s3://fleet/shards", "--out", str(run), "--epochs", "1", "--cache-dir", str(cache), *sets, env=env)
    ckpt = run / "checkpoints" / "last.pt"
    cli("eval", "--model", str(ckpt), "--model", "const-vel", "--data", "s3://fleet/shards", "--cache-dir", str(cache), env=env)
    cli(
        "predict",
        "s3://fleet/shards",
        "--model",
        str(ckpt),
        "-o",
        str(root / "preds"),
        "--engine",
        "process",
        "--workers",
        "2",
        env=env,
    )
    print(f"    predictions: {sorted(p.name for p in (root / 'preds').iterdir())}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recordings", type=int, default=6)
    ap.add_argument("--length", type=float, default=150.0, help="metres of road per recording (at least one 60-180 m straight)")
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--frames", type=int, default=None, help="only the first this many 10 Hz frames of each drive")
    ap.add_argument("--part", choices=("scaling", "fleet", "all"), default="all")
    args = ap.parse_args()

    import boto3

    proc, endpoint = start_server()
    os.environ.update(AWS_ACCESS_KEY_ID="x", AWS_SECRET_ACCESS_KEY="y", AWS_REGION="us-east-1", AWS_ENDPOINT_URL=endpoint)
    try:
        s3 = boto3.client("s3", endpoint_url=endpoint, region_name="us-east-1")
        for bucket in ("raw", "bench", "fleet"):
            s3.create_bucket(Bucket=bucket)
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp)
            t0 = time.perf_counter()
            fleet = write_fleet(root / "drives", args.recordings, args.length, args.points, args.frames)
            urls = []
            for mcap, _ in fleet:
                s3.upload_file(str(mcap), "raw", f"drives/{mcap.name}")
                urls.append(f"s3://raw/drives/{mcap.name}")
            size = sum(m.stat().st_size for m, _ in fleet)
            print(
                f"{len(fleet)} recordings, {size / 1e6:.1f} MB of MCAP, written and uploaded in {time.perf_counter() - t0:.1f} s; "
                f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs",
                flush=True,
            )
            if args.part in ("scaling", "all"):
                scaling(fleet, urls, root)
            if args.part in ("fleet", "all"):
                fleet_run(fleet, urls, root)
    finally:
        proc.terminate()
        proc.wait()


if __name__ == "__main__":
    main()
