"""Every command over a corpus of generated bad inputs: one line naming the input, a non-zero exit, no traceback.

The commands run in-process through Typer's test runner (the real app, arguments parsed as on the command line),
so a few hundred invocations take seconds. An exception that escapes a command is a failure here, whatever its
type; so is an exit code of 0 for input that cannot be used, and a message that does not name the bad path.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map
from topotraj.toolkit.synth.plain_drive import write_plain_drive
from topotraj.toolkit.synth.ros_writers import write_mcap

RUNNER = CliRunner()


def _random(path: Path, n: int = 4096) -> Path:
    path.write_bytes(os.urandom(n))
    return path


def _corpus(root: Path, mcap_bytes: bytes) -> dict[str, Path]:
    """Bad inputs of every kind a user hands us by mistake or that a broken disk or tool produces."""
    root.mkdir()
    c: dict[str, Path] = {"missing": root / "does-not-exist"}
    (root / "empty-dir").mkdir()
    c["empty-dir"] = root / "empty-dir"
    for suffix in ("mcap", "bag", "db3", "csv", "geojson", "json", "pt", "toml", "bin"):
        c[f"random.{suffix}"] = _random(root / f"random.{suffix}")
        (root / f"empty.{suffix}").write_bytes(b"")
        c[f"empty.{suffix}"] = root / f"empty.{suffix}"
    c["truncated.mcap"] = root / "truncated.mcap"
    c["truncated.mcap"].write_bytes(mcap_bytes[: len(mcap_bytes) // 2])
    c["header-only.mcap"] = root / "header-only.mcap"
    c["header-only.mcap"].write_bytes(mcap_bytes[:64])
    bag2 = root / "ros2-bag"
    bag2.mkdir()
    (bag2 / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    _random(bag2 / "ros2-bag_0.db3")
    c["ros2-bag"] = bag2
    kitti = root / "2011_09_30" / "2011_09_30_drive_9999_sync"
    (kitti / "oxts" / "data").mkdir(parents=True)
    c["kitti-no-packets"] = kitti
    (root / "fake.zarr").mkdir()
    (root / "fake.zarr" / "zarr.json").write_text("{not json")
    c["fake.zarr"] = root / "fake.zarr"
    (root / "hollow.zarr").mkdir()
    c["hollow.zarr"] = root / "hollow.zarr"
    (root / "other.zarr").mkdir()
    (root / "other.zarr" / "zarr.json").write_text(json.dumps({"zarr_format": 3, "node_type": "group", "attributes": {}}))
    c["other.zarr"] = root / "other.zarr"
    c["no-features.geojson"] = root / "no-features.geojson"
    c["no-features.geojson"].write_text(json.dumps({"type": "FeatureCollection", "features": []}))
    c["nul.csv"] = root / "nul.csv"
    c["nul.csv"].write_bytes(b"lat,lon\n\x00\x00\x00,\x00\n")
    c["latlon-words.csv"] = root / "latlon-words.csv"
    c["latlon-words.csv"].write_text("lat,lon\nnorth,east\nnan,inf\n")
    (root / "dir.csv").mkdir()
    c["dir.csv"] = root / "dir.csv"
    run = root / "run-without-checkpoint"
    run.mkdir()
    (run / "config.toml").write_text("[model]\nname = 'topotraj'\n")
    c["run-without-checkpoint"] = run
    return c


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A good drive, its map, a good store (no LiDAR), and the bad-input corpus."""
    root = tmp_path_factory.mktemp("bad-inputs")
    drive, clicks = write_plain_drive(root / "good", seed=2, length_m=300)
    store = ingest_recording(drive, root / "stores", load_map(clicks), IngestOptions(lidar=False)).store
    mcap = write_mcap(root / "good.mcap", *_mcap_inputs())
    return {"drive": drive, "map": clicks, "store": store, "out": root / "out", "bad": _corpus(root / "bad", mcap.read_bytes())}


def _mcap_inputs():
    """A short generated drive and three scans for a real MCAP to cut up."""
    import numpy as np

    from topotraj.toolkit.synth.plain_drive import drive_along, road_centreline
    from topotraj.toolkit.synth.ros_writers import SensorScan

    rng = np.random.default_rng(4)
    track = drive_along(road_centreline(rng, 60.0), rng)
    pts = np.c_[rng.uniform(-30, 30, (500, 3)), rng.uniform(0, 1, 500)].astype(np.float32)
    return track, [SensorScan(int(t), pts) for t in track.t_ns[::10][:3]]


# Each command with the slot the bad input goes in; {out} is a fresh output path.
TEMPLATES: dict[str, list[str]] = {
    "build-map": ["build-map", "{bad}", "-o", "{out}/m.geojson"],
    "ingest": ["ingest", "{bad}", "-o", "{out}/s"],
    "ingest --map": ["ingest", "{drive}", "--map", "{bad}", "-o", "{out}/s"],
    "label": ["label", "{bad}", "--map", "{map}"],
    "label --map": ["label", "{store}", "--map", "{bad}"],
    "train --data": ["train", "--data", "{bad}", "--out", "{out}/run", "--epochs", "1"],
    "train --config": ["train", "--data", "{store}", "--out", "{out}/run", "--config", "{bad}"],
    "eval --data": ["eval", "--model", "const-vel", "--data", "{bad}"],
    "eval --model": ["eval", "--model", "{bad}", "--data", "{store}"],
    "predict": ["predict", "{bad}", "--model", "const-vel", "--map", "{map}", "-o", "{out}/p.csv"],
    "predict --model": ["predict", "{store}", "--model", "{bad}", "-o", "{out}/p.csv"],
    "predict --map": ["predict", "{store}", "--model", "const-vel", "--map", "{bad}", "-o", "{out}/p.csv"],
    "inspect": ["inspect", "{bad}"],
    "synth --from-drive": ["synth", "--from-drive", "{bad}", "--out", "{out}/synth"],
}

# Inputs a slot accepts as good ones of its kind (so the run is not an error), e.g. a folder for ingest's -o.
NOT_BAD: dict[str, set[str]] = {
    # an empty click file is refused, but --config takes a profile name or TOML; a TOML of random bytes is bad,
    # an empty TOML is simply the defaults
    "train --config": {"empty.toml"},
}


def _args(template: list[str], world: dict, bad: Path, out: Path) -> list[str]:
    values = {"bad": bad, "drive": world["drive"], "map": world["map"], "store": world["store"], "out": out}
    return [a.format(**values) for a in template]


@pytest.mark.parametrize("command", sorted(TEMPLATES))
def test_every_bad_input_is_one_line_naming_it(command, world, tmp_path):
    problems = []
    for name, bad in sorted(world["bad"].items()):
        if name in NOT_BAD.get(command, set()):
            continue
        out = tmp_path / name
        out.mkdir()
        result = RUNNER.invoke(app, _args(TEMPLATES[command], world, bad, out))
        text = result.stdout + result.stderr
        if result.exception is not None and not isinstance(result.exception, SystemExit):
            problems.append(f"{name}: {type(result.exception).__name__}: {result.exception}")
        elif "Traceback" in text:
            problems.append(f"{name}: traceback printed")
        elif result.exit_code == 0:
            problems.append(f"{name}: exit 0")
        elif bad.name not in (text if command == "inspect" else result.stderr):  # inspect's report names it
            problems.append(f"{name}: the message does not name it: {result.stderr.strip()[:200]!r}")
    assert not problems, f"topotraj {command}:\n" + "\n".join(problems)


# Option values no run can use: (command line, the option the message must name).
BAD_VALUES: list[tuple[list[str], str]] = [
    *[(["ingest", "{drive}", "-o", "{out}/s", "--keyframe-spacing", v], "--keyframe-spacing") for v in ("0", "-2", "nan", "inf")],
    (["ingest", "{drive}", "-o", "{out}/s", "--sensor-height", "nan"], "--sensor-height"),
    (["ingest", "{drive}", "-o", "{out}/s", "--intensity-max", "0"], "--intensity-max"),
    (["ingest", "{drive}", "-o", "{out}/s", "--workers", "0"], "--workers"),
    (["ingest", "{drive}", "-o", "{out}/s", "--crs", "EPSG:4326"], "--crs"),
    (["ingest", "{drive}", "-o", "{out}/s", "--crs", "nonsense"], "--crs"),
    (["label", "{store}", "--map", "{map}", "--keyframe-spacing", "nan"], "--keyframe-spacing"),
    (["build-map", "{map}", "-o", "{out}/m.geojson", "--spacing", "0"], "--spacing"),
    (["build-map", "{map}", "-o", "{out}/m.geojson", "--from", "91,0", "--to", "0,0"], "--from"),
    (["eval", "--model", "const-vel", "--data", "{store}", "--batch-size", "0"], "--batch-size"),
    (["eval", "--model", "const-vel", "--data", "{store}", "--perturb", "nan"], "--perturb"),
    (["eval", "--model", "const-vel", "--data", "{store}", "--perturb", "1e308"], "--perturb"),
    (["eval", "--model", "const-vel", "--data", "{store}", "--seed", "-5"], "--seed"),
    (["eval", "--model", "const-vel", "--data", "{store}", "--repeats", "100000"], "--repeats"),
    (["eval", "--model", "const-vel", "--data", "{store}", "--metric", "bogus"], "--metric"),
    (["eval", "--model", "const-vel", "--data", "{store}", "--split", "nosuch"], "--split"),
    (["eval", "--model", "const-vel", "--data", "{store}", "--pictures", "{out}/p", "--samples", "-1"], "--samples"),
    (["predict", "{store}", "--model", "const-vel", "-o", "{out}/p.csv", "--batch-size", "0"], "--batch-size"),
    (["predict", "{store}", "--model", "const-vel", "-o", "{out}/p.txt"], "-o"),
    (["train", "--data", "{store}", "--out", "{out}/r", "--epochs", "0"], "epochs"),
    (["train", "--data", "{store}", "--out", "{out}/r", "--set", "nonsense"], "--set"),
    (["train", "--data", "{store}", "--out", "{out}/r", "--set", "train.lr=abc"], "train.lr"),
    (["train", "--data", "{store}", "--out", "{out}/r", "--device", "tpu"], "--device"),
    (["train", "--data", "{store}", "--out", "{out}/r", "--seed", "-1"], "--seed"),
    (["train", "--data", "{store}", "--out", "{out}/r", "--until", "0"], "--until"),
    (["inspect", "{store}", "--preview", "{out}/p.png", "--samples", "0"], "--samples"),
    (["synth", "--out", "{out}/s", "--length-m", "-5"], "--length-m"),
    (["synth", "--out", "{out}/s", "--length-m", "nan"], "--length-m"),
    (["synth", "--out", "{out}/s", "--seed", "-3"], "--seed"),
    (["synth", "--out", "{out}/s", "--every", "0"], "--every"),
    (["synth", "--out", "{out}/s", "--env", "moon"], "--env"),
    (["synth", "--out", "{out}/s", "--format", "zip"], "--format"),
    (["demo", "--out", "{out}/d", "--seed", "-1"], "--seed"),
    (["demo", "--out", "{out}/d", "--epochs", "0"], "--epochs"),
]


def test_every_bad_option_value_is_refused_naming_the_option(world, tmp_path):
    problems = []
    for i, (template, option) in enumerate(BAD_VALUES):
        out = tmp_path / str(i)
        out.mkdir()
        args = _args(template, world, Path("unused"), out)
        result = RUNNER.invoke(app, args)
        if result.exception is not None and not isinstance(result.exception, SystemExit):
            problems.append(f"{' '.join(template)}: {type(result.exception).__name__}: {result.exception}")
        elif result.exit_code == 0 or "Traceback" in result.stdout + result.stderr:
            problems.append(f"{' '.join(template)}: exit {result.exit_code}")
        elif option not in result.stderr:
            problems.append(f"{' '.join(template)}: the message does not name {option}: {result.stderr.strip()[:200]!r}")
        elif any(out.iterdir()):
            problems.append(f"{' '.join(template)}: wrote {sorted(p.name for p in out.iterdir())} before refusing")
    assert not problems, "\n".join(problems)
