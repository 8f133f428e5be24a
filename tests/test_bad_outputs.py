"""Every output path of eval, predict, export, build-map and inspect when the output cannot be written,
the store is corrupt, the model is broken or the data do not fit the model: one line, exit 1, no
traceback, nothing left behind.

Full disks and read-only folders are real: a small tmpfs mounted by the test (root only; skipped with a
reason where mounting is not allowed), filled to the last page, or mounted read-only. The commands run
in-process through Typer's runner; the one case that only shows at interpreter exit (zarr's event loop
closed under pending chunk reads) runs the real CLI in a fresh interpreter.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import shutil
import subprocess
import sys
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest
import torch
from conftest import make_lidar_drive
from test_training import FAST
from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.models.config import load_config
from topotraj.models.training.checkpoint import load_checkpoint, save_checkpoint
from topotraj.models.training.run import TrainRequest, train
from topotraj.toolkit.errors import ConfigError, MapError, StoreError
from topotraj.toolkit.geo import MAX_SCALE_ERROR, check_metric_scale
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map
from topotraj.toolkit.labels.meaning import check_same_meaning, meaning_differences, sample_meaning
from topotraj.toolkit.labels.samples import LabelParams
from topotraj.toolkit.maps import build_map

RUNNER = CliRunner()


# -- the world: one drive, stores at two keyframe spacings, a trained model, a broken one, a corrupt store --
@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bad-outputs")
    drive, clicks = make_lidar_drive(root / "rec", length_m=120, seed=31, points=1500, drive=9331)
    w = {"root": root, "drive": drive, "clicks": clicks}
    w["store"] = ingest_recording(drive, root / "s2", load_map(clicks)).store
    wide = IngestOptions(labels=LabelParams(keyframe_spacing_m=6.5, num_future=10))
    w["store65"] = ingest_recording(drive, root / "s65", load_map(clicks), wide).store
    train(TrainRequest(data=[w["store"]], out=root / "run", cfg=load_config("lite", [*FAST, "train.epochs=1"])))
    w["run"] = root / "run"
    w["broken_run"] = _overflowing_copy(root / "run", root / "broken-run")
    w["corrupt"] = _corrupt_copy(w["store"], root / "corrupt" / w["store"].name)
    return w


def _overflowing_copy(run: Path, dest: Path) -> Path:
    """A run whose first convolution's weights are 3e38: finite, but every output overflows to NaN
    (what a diverged run looks like when its weights are not yet inf)."""
    (dest / "checkpoints").mkdir(parents=True)
    for name in ("run.json", "config.toml"):
        shutil.copy2(run / name, dest / name)
    state = load_checkpoint(run / "checkpoints" / "best.pt")
    first = next(k for k, v in state["model"].items() if v.dtype.is_floating_point and v.ndim == 4)
    state["model"][first] = torch.full_like(state["model"][first], 3e38)
    save_checkpoint({k: v for k, v in state.items() if k not in ("format", "format_version")}, dest / "checkpoints" / "best.pt")
    return dest


def _corrupt_copy(store: Path, dest: Path) -> Path:
    """``store`` with 64 bytes flipped in the middle of its first BEV shard (samples read it)."""
    shutil.copytree(store, dest)
    shard = dest / "bev" / "c" / "0" / "0" / "0" / "0"
    data = bytearray(shard.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 64] = bytes(b ^ 0xFF for b in data[mid : mid + 64])
    shard.write_bytes(bytes(data))
    return dest


# -- file systems that refuse: full and read-only tmpfs ----------------------------------------------------
def _mount(target: Path, options: str) -> None:
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs (a full or read-only output folder) needs root")
    target.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(target)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"this machine does not allow mounting a tmpfs ({done.stderr.strip()})")


def _umount(target: Path) -> None:
    subprocess.run(["umount", str(target)], check=True, capture_output=True)


FILLER = ".filler"


@contextmanager
def full_disk(parent: Path, free: int = 0) -> Iterator[Path]:
    """A 256 KiB tmpfs with ``free`` bytes (whole 4 KiB pages) left: a filler file takes the rest."""
    target = parent / f"full-{uuid.uuid4().hex[:8]}"
    _mount(target, "size=256k,mode=0777")
    try:
        filler = target / FILLER
        with open(filler, "wb") as f:
            try:
                while True:
                    f.write(b"\0" * 4096)
                    f.flush()
            except OSError:
                pass
            try:
                f.close()
            except OSError:
                pass
        if free:
            os.truncate(filler, max(0, filler.stat().st_size - free))
        yield target
    finally:
        _umount(target)


@contextmanager
def read_only(parent: Path) -> Iterator[Path]:
    target = parent / f"ro-{uuid.uuid4().hex[:8]}"
    _mount(target, "ro,size=64k")
    try:
        yield target
    finally:
        _umount(target)


def _leftovers(folder: Path, before: set[Path] = frozenset()) -> list[str]:  # type: ignore[assignment]
    """Files and folders under ``folder`` that were not there before (the filler excepted)."""
    if not folder.exists():
        return []
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.name != FILLER and p not in before)


def _one_line(result, *words: str) -> str:
    """The single error line of a failed in-process run; asserts exit 1, no traceback, the ``words``."""
    text = result.stdout + result.stderr
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert result.exit_code == 1, f"exit {result.exit_code}: {text[-2000:]}"
    assert "Traceback" not in text, text
    lines = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, result.stderr  # progress bars share stderr; nothing else may be there
    others = [line for line in result.stderr.splitlines() if line.strip() and line not in lines]
    assert not any(w in line for line in others for w in ("Error", "error", "Exception", "Warning")), result.stderr
    for w in words:
        assert w in lines[0], f"{w!r} not in {lines[0]!r}"
    return lines[0]


# Every output path: (name, command line, the output that refuses). {d}: the refusing folder, {ok}: a
# writable folder for the other outputs of the same command (all or nothing: nothing may stay there).
CASES: list[tuple[str, list[str], str]] = [
    ("predict csv", ["predict", "{store}", "--model", "const-vel", "-o", "{d}/p.csv"], "{d}/p.csv"),
    ("predict json", ["predict", "{store}", "--model", "const-vel", "-o", "{d}/p.json"], "{d}/p.json"),
    ("predict zarr", ["predict", "{store}", "--model", "const-vel", "-o", "{d}/p.zarr"], "{d}/p.zarr"),
    ("predict learned", ["predict", "{store}", "--model", "{run}", "-o", "{d}/sub/p.csv"], "{d}/sub/p.csv"),
    (
        "predict --export-mcap",
        ["predict", "{store}", "--model", "const-vel", "-o", "{ok}/p.csv", "--export-mcap", "{d}/p.mcap"],
        "{d}/p.mcap",
    ),
    ("predict recording", ["predict", "{drive}", "--model", "const-vel", "--map", "{clicks}", "-o", "{d}/p.csv"], "{d}"),
    ("eval --report", ["eval", "--model", "const-vel", "--data", "{store}", "--report", "{d}/r.json"], "{d}/r."),
    (
        "eval --report plot",
        ["eval", "--model", "route", "--data", "{store}", "--perturb", "0,1", "--repeats", "1", "--report", "{d}/r.json"],
        "{d}/r",
    ),
    (
        "eval --pictures",
        [
            "eval",
            "--model",
            "const-vel",
            "--data",
            "{store}",
            "--report",
            "{ok}/r.json",
            "--pictures",
            "{d}/pics",
            "--samples",
            "2",
        ],
        "{d}/pics",
    ),
    (
        "eval --export-mcap",
        ["eval", "--model", "const-vel", "--data", "{store}", "--report", "{ok}/r.json", "--export-mcap", "{d}/e.mcap"],
        "{d}/e.mcap",
    ),
    ("build-map", ["build-map", "{clicks}", "-o", "{d}/m.geojson"], "{d}/m.geojson"),
    ("inspect --preview", ["inspect", "{store}", "--preview", "{d}/p.png", "--samples", "2"], "{d}/p.png"),
]


def _run_case(world, args: list[str], d: Path, ok: Path):
    values = {k: str(v) for k, v in world.items()} | {"d": str(d), "ok": str(ok)}
    return RUNNER.invoke(app, [a.format(**values) for a in args])


@pytest.mark.parametrize("name,args,target", CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("kind", ["full", "nearly-full", "read-only"])
def test_an_output_that_cannot_be_written_is_one_line_and_leaves_nothing(world, tmp_path, kind, name, args, target):
    ok = tmp_path / "ok"
    ok.mkdir()
    if kind == "read-only":
        place = read_only(tmp_path)
    else:  # nearly full: 8 KiB left, so the write starts and fails part-way (the files here are larger)
        place = full_disk(tmp_path, free=8192 if kind == "nearly-full" else 0)
    with place as d:
        result = _run_case(world, args, d, ok)
        if kind == "nearly-full" and result.exit_code == 0:
            pytest.skip(f"{name}: the output fits in 8 KiB, so the nearly-full disk does not refuse it")
        why = "read-only" if kind == "read-only" else "no space"
        line = _one_line(result, target.format(d=d), why)
        assert "Errno" not in line.split(";")[0] or "cannot write" in line
        assert _leftovers(d) == [], f"left on the refusing disk: {_leftovers(d)}"
    assert _leftovers(ok) == [], f"left beside it: {_leftovers(ok)}"


# -- corrupt stores: one line, and no zarr work left in flight --------------------------------------------
def _pending_zarr_tasks() -> int:
    from zarr.core import sync as zsync

    async def count() -> int:
        me = asyncio.current_task()
        return sum(1 for t in asyncio.all_tasks() if t is not me and not t.done())

    return zsync.sync(count())


def test_a_corrupt_bev_chunk_in_predict_is_one_line_with_nothing_in_flight(world, tmp_path):
    out = tmp_path / "p.csv"
    result = RUNNER.invoke(app, ["predict", str(world["corrupt"]), "--model", str(world["run"]), "-o", str(out)])
    _one_line(result, str(world["corrupt"]), "array bev cannot be read", "inspect --verify")
    assert _leftovers(tmp_path) == []
    # the cause of the "Event loop is closed" tracebacks: sibling chunk reads still queued when the error left
    assert _pending_zarr_tasks() == 0


def test_a_corrupt_bev_chunk_in_the_training_loader_leaves_nothing_in_flight(world):
    from topotraj.models.data import TrajectoryDataset

    ds = TrajectoryDataset([world["corrupt"]])
    with pytest.raises(StoreError, match="array bev cannot be read"):
        ds.__getitems__(list(range(len(ds))))
    assert _pending_zarr_tasks() == 0


@pytest.mark.parametrize("command", ["predict", "train"])
def test_a_corrupt_bev_chunk_ends_the_real_cli_with_exactly_one_line(world, tmp_path, command):
    """In a fresh interpreter: zarr's exit hook closes its loop, which is where the tracebacks came from."""
    if command == "predict":
        cmd = ["predict", str(world["corrupt"]), "--model", str(world["run"]), "-o", str(tmp_path / "p.json")]
    else:
        sets = sum((["--set", s] for s in [*FAST, "train.threads=1"]), [])
        cmd = [
            "train",
            "--data",
            str(world["corrupt"]),
            "--out",
            str(tmp_path / "run"),
            "--config",
            "lite",
            "--epochs",
            "1",
            *sets,
        ]
    proc = subprocess.run([sys.executable, "-m", "topotraj.cli.app", *cmd], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "Event loop is closed" not in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "array bev cannot be read" in lines[0], proc.stderr
    assert _leftovers(tmp_path) in ([], ["run.lock"])  # train's lock stays beside its --out, as a store's does


# -- samples made differently: across --data and --val, and between a model and a store -------------------
def test_sample_meaning_names_every_difference():
    a = sample_meaning(LabelParams().to_dict(), {"cell_m": 0.16, "x_min_m": -32})
    b = sample_meaning(LabelParams(keyframe_spacing_m=6.5, include_current=False).to_dict(), {"cell_m": 0.2, "x_min_m": -32})
    assert meaning_differences(a, a) == []
    assert meaning_differences(a, b) == [
        ("keyframe_spacing_m", 2.0, 6.5),
        ("include_current", True, False),
        ("grid.cell_m", 0.16, 0.2),
    ]
    # what does not change a sample's meaning is not compared
    assert meaning_differences(a, sample_meaning(LabelParams(min_past=1, road_width_m=3.0).to_dict(), {})) == []
    with pytest.raises(ConfigError) as e:
        check_same_meaning([("a.zarr", a), ("a2.zarr", a), ("b.zarr", b)], "they differ", "fix it")
    assert str(e.value) == (
        "they differ: keyframe_spacing_m 2 (a.zarr) vs 6.5 (b.zarr), include_current true vs false, "
        "grid.cell_m 0.16 vs 0.2; fix it"
    )


def test_training_refuses_to_mix_keyframe_spacings(world, tmp_path):
    both = tmp_path / "both"
    both.mkdir()
    for key in ("store", "store65"):
        (both / f"{key}.zarr").symlink_to(world[key])
    for args in (
        ["--data", str(world["store"]), "--val", str(world["store65"])],
        ["--data", str(both)],
    ):
        out = tmp_path / f"run-{len(args)}"
        result = RUNNER.invoke(app, ["train", *args, "--out", str(out), "--config", "lite", "--epochs", "1"])
        _one_line(result, "keyframe_spacing_m 2 (", "vs 6.5 (", ".zarr")
        assert not (out / "checkpoints").exists()


@pytest.mark.parametrize("command", ["eval", "predict"])
def test_a_model_is_refused_on_a_store_of_another_spacing(world, tmp_path, command):
    store = str(world["store65"])
    args = (
        ["eval", "--model", str(world["run"]), "--data", store]
        if command == "eval"
        else ["predict", store, "--model", str(world["run"]), "-o", str(tmp_path / "p.json")]
    )
    _one_line(RUNNER.invoke(app, args), store, "keyframe_spacing_m 2 (model) vs 6.5 (store)")
    assert _leftovers(tmp_path) == []


# -- non-finite predictions and strict JSON -----------------------------------------------------------------
def _strict_json(path: Path):
    def refuse(token: str):
        raise AssertionError(f"{path} holds the non-JSON token {token}")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_eval_of_a_model_that_predicts_nan_fails_in_one_line(world, tmp_path):
    report = tmp_path / "r.json"
    result = RUNNER.invoke(
        app, ["eval", "--model", str(world["broken_run"]), "--data", str(world["store"]), "--report", str(report)]
    )
    _one_line(result, str(world["broken_run"] / "checkpoints" / "best.pt"), "non-finite", str(world["store"]))
    assert "nan" not in result.stdout.lower() and _leftovers(tmp_path) == []


@pytest.mark.parametrize("suffix", [".json", ".csv", ".zarr"])
def test_predict_with_a_model_that_predicts_nan_writes_nothing(world, tmp_path, suffix):
    out = tmp_path / f"p{suffix}"
    result = RUNNER.invoke(app, ["predict", str(world["store"]), "--model", str(world["broken_run"]), "-o", str(out)])
    _one_line(result, "non-finite", "keyframe")
    assert _leftovers(tmp_path) == []


def test_predictions_json_and_report_are_strict_json(world, tmp_path):
    """const-vel has no heading at the first keyframe (no past): its modes there are null, never NaN."""
    out = tmp_path / "p.json"
    result = RUNNER.invoke(app, ["predict", str(world["store"]), "--model", "const-vel", "-o", str(out)])
    assert result.exit_code == 0, result.output
    doc = _strict_json(out)
    first = doc["predictions"][0]
    assert first["keyframe"] == 0 and first["modes"][0][0] == [None, None]
    later = doc["predictions"][5]["modes"][0]
    assert all(isinstance(v, float) and math.isfinite(v) for pt in later for v in pt)
    report = tmp_path / "r.json"
    result = RUNNER.invoke(
        app,
        ["eval", "--model", "const-vel", "--model", str(world["run"]), "--data", str(world["store"]), "--report", str(report)],
    )
    assert result.exit_code == 0, result.output
    _strict_json(report)


def test_csv_outputs_leave_a_missing_value_empty(world, tmp_path):
    """The CSV twin of null: const-vel's modes at the first keyframe (no past) are empty cells, never ``nan``,
    which only some readers parse; the other keyframes are numbers."""
    import csv

    out = tmp_path / "p.csv"
    result = RUNNER.invoke(app, ["predict", str(world["store"]), "--model", "const-vel", "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "nan" not in out.read_text().lower()
    with out.open(newline="") as f:
        rows = list(csv.DictReader(f))
    first = [r for r in rows if r["keyframe"] == "0"]
    assert first and all(r["x0"] == "" and r["y0"] == "" for r in first)
    assert float(first[0]["utm_x"]) and float(first[0]["prob"]) >= 0  # what it has is still written
    later = [r for r in rows if r["keyframe"] == "5"]
    assert later and all(math.isfinite(float(r["x0"])) for r in later)
    report = tmp_path / "r.json"
    result = RUNNER.invoke(app, ["eval", "--model", "const-vel", "--data", str(world["store"]), "--report", str(report)])
    assert result.exit_code == 0, result.output
    assert "nan" not in report.with_suffix(".csv").read_text().lower()


# -- build-map's CRS: true metres or refused ----------------------------------------------------------------
def test_build_map_refuses_web_mercator_naming_its_scale(world, tmp_path):
    out = tmp_path / "m.geojson"
    line = _one_line(
        RUNNER.invoke(app, ["build-map", str(world["clicks"]), "-o", str(out), "--crs", "EPSG:3857"]), "--crs EPSG:3857"
    )
    lat = np.loadtxt(world["clicks"], delimiter=",", usecols=1)
    # an independent figure: Web Mercator's scale factor is sec(latitude)
    assert (
        f"{1 / math.cos(math.radians(float(lat.max()))):.3f}" in line
        or f"{1 / math.cos(math.radians(float(lat.min()))):.3f}" in line
    )
    assert not out.exists()


def test_the_map_length_is_true_metres_on_the_ellipsoid(world):
    from pyproj import Geod

    for crs in (None, "EPSG:32633"):  # the data's own UTM zone and the next one east
        m = build_map([world["clicks"]], crs=crs)
        geod = Geod(ellps="WGS84").line_length(m.latlon[:, 1], m.latlon[:, 0])
        assert abs(m.length_m - geod) / geod < MAX_SCALE_ERROR, (crs, m.length_m, geod)


@pytest.mark.parametrize(
    "crs,lat,lon,ok",
    [
        ("EPSG:32632", 49.0, 8.4, True),  # KITTI in its own zone
        ("EPSG:32633", 49.0, 8.4, True),  # one zone over: 0.25 %
        ("EPSG:32631", 49.0, 15.0, False),  # two zones over: 0.9 %
        ("EPSG:3857", 0.5, 10.0, True),  # Mercator is true to scale at the equator
        ("EPSG:3857", 49.0, 8.4, False),
        ("EPSG:4326", 49.0, 8.4, False),  # degrees
    ],
)
def test_check_metric_scale(crs, lat, lon, ok):
    if ok:
        check_metric_scale(np.array([lat]), np.array([lon]), crs)
    else:
        with pytest.raises(MapError, match=crs):
            check_metric_scale(np.array([lat]), np.array([lon]), crs)


# -- the sweep of bad checkpoints over every command that loads one -----------------------------------------
def _bad_checkpoints(run: Path, root: Path) -> dict[str, Path]:
    """What a broken disk, a diverged run or a foreign tool leaves where a checkpoint should be, each made from
    ``run``'s best.pt: cut in half, empty, random bytes, 4 bytes of bit rot in its largest weight, a NaN weight
    (checksummed afresh), the format marker with the grid and optimiser missing, a plain torch pickle."""
    best = run / "checkpoints" / "best.pt"
    raw = best.read_bytes()
    state = torch.load(best, weights_only=True)
    root.mkdir()
    out: dict[str, Path] = {}

    def put(name: str, data: bytes) -> None:
        out[name] = root / name
        out[name].write_bytes(data)

    put("truncated.pt", raw[: len(raw) // 2])
    put("empty.pt", b"")
    put("random.pt", os.urandom(4096))
    weights = [k for k, v in state["model"].items() if k.endswith("weight") and v.is_contiguous() and v.numel() > 64]
    name = max(weights, key=lambda k: state["model"][k].numel())
    data = state["model"][name].numpy().tobytes()
    at = raw.find(data) + len(data) // 2
    assert at > len(data) // 2
    put("bit-rot.pt", raw[:at] + bytes(b ^ 0x5A for b in raw[at : at + 4]) + raw[at + 4 :])
    plain = {k: v for k, v in state.items() if k not in ("format", "format_version", "checksums")}
    nan = {**plain, "model": {**plain["model"], name: plain["model"][name].clone()}}
    nan["model"][name].view(-1)[0] = float("nan")
    save_checkpoint(nan, root / "nan-weight.pt")
    out["nan-weight.pt"] = root / "nan-weight.pt"
    save_checkpoint({k: v for k, v in plain.items() if k not in ("grid", "optimizer")}, root / "missing-keys.pt")
    out["missing-keys.pt"] = root / "missing-keys.pt"
    torch.save({"weights": torch.zeros(3)}, root / "foreign.pt")
    out["foreign.pt"] = root / "foreign.pt"
    return out


FILE_COMMANDS = {  # {ckpt}: the bad checkpoint file, {o}: an empty output folder
    "eval": ["eval", "--model", "{ckpt}", "--data", "{store}"],
    "eval --report --export-mcap": [
        "eval",
        "--model",
        "{ckpt}",
        "--data",
        "{store}",
        "--report",
        "{o}/r.json",
        "--export-mcap",
        "{o}/e.mcap",
    ],
    "predict -o csv": ["predict", "{store}", "--model", "{ckpt}", "-o", "{o}/p.csv"],
    "predict -o zarr --export-mcap": [
        "predict",
        "{store}",
        "--model",
        "{ckpt}",
        "-o",
        "{o}/p.zarr",
        "--export-mcap",
        "{o}/p.mcap",
    ],
}
RUN_COMMANDS = {  # {run}: a run folder whose best.pt and last.pt are the bad checkpoint
    "eval RUN": ["eval", "--model", "{run}", "--data", "{store}", "--report", "{o}/r.json"],
    "predict RUN": ["predict", "{store}", "--model", "{run}", "-o", "{o}/p.json"],
    "train --resume": ["train", "--data", "{store}", "--out", "{run}", "--resume", "--config", "{run}/config.toml"],
    "inspect --verify": ["inspect", "{run}", "--verify"],
}


def test_every_bad_checkpoint_in_every_command_is_one_line_and_leaves_nothing(world, tmp_path):
    """Issue 20's sweep over training, eval, predict and export: 7 bad checkpoints × 8 command lines (as a file
    and as a run folder's checkpoints). Each must exit 1 without a traceback, in one ``error:`` line naming the
    checkpoint (inspect --verify: its report saying DAMAGED), and leave no output and no change in the run."""
    bad = _bad_checkpoints(world["run"], tmp_path / "bad")
    problems, cases = [], 0
    for ckpt_name, ckpt in sorted(bad.items()):
        run = tmp_path / f"run-{ckpt_name}"
        shutil.copytree(world["run"], run)
        for name in ("best.pt", "last.pt"):
            shutil.copy2(ckpt, run / "checkpoints" / name)
        run_files = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
        for label, template, named in [
            *((k, v, ckpt_name) for k, v in FILE_COMMANDS.items()),
            *((k, v, f"{run.name}/checkpoints/") for k, v in RUN_COMMANDS.items()),
        ]:
            cases += 1
            o = tmp_path / "o" / f"{ckpt_name}-{cases}"
            o.mkdir(parents=True)
            values = {"ckpt": ckpt, "store": world["store"], "o": o, "run": run}
            result = RUNNER.invoke(app, [a.format(**values) for a in template])
            text = result.stdout + result.stderr
            errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
            where = f"{label} with {ckpt_name}"
            if result.exception is not None and not isinstance(result.exception, SystemExit):
                problems.append(f"{where}: {type(result.exception).__name__}: {result.exception}")
            elif "Traceback" in text:
                problems.append(f"{where}: traceback printed")
            elif result.exit_code != 1:
                problems.append(f"{where}: exit {result.exit_code} (silent): {text.strip()[-300:]!r}")
            elif label == "inspect --verify":
                if "DAMAGED" not in result.stdout or "best.pt" not in result.stdout:
                    problems.append(f"{where}: the report does not say best.pt is damaged: {result.stdout[-300:]!r}")
            elif len(errors) != 1 or named not in errors[0]:
                problems.append(f"{where}: not one line naming {named}: {result.stderr.strip()[-300:]!r}")
            if _leftovers(o):
                problems.append(f"{where}: left {_leftovers(o)}")
            now = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
            if now != run_files:
                problems.append(
                    f"{where}: changed the run folder ({sorted(str(p.relative_to(run)) for p in set(now) ^ set(run_files))})"
                )
                for p in set(now) - set(run_files):
                    p.unlink()
    assert cases == 7 * 8
    assert not problems, f"{len(problems)} of {cases} cases:\n" + "\n".join(problems)


def test_a_later_failure_of_eval_leaves_no_folder_it_made_for_an_earlier_output(world, tmp_path):
    """The report is written first, in folders eval makes for it; when --export-mcap then fails (under a file),
    the report goes (all or nothing) and so do those folders."""
    (tmp_path / "a-file").write_text("")
    for late in (["--export-mcap", str(tmp_path / "a-file" / "e.mcap")], ["--pictures", str(tmp_path / "a-file" / "p")]):
        result = RUNNER.invoke(
            app,
            ["eval", "--model", "const-vel", "--data", str(world["store"]), "--report", str(tmp_path / "new/sub/r.json"), *late],
        )
        _one_line(result, str(tmp_path / "a-file"), late[0])
        assert not (tmp_path / "new").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]
