"""bench/results.py: the tables of docs/results.md come from eval reports, number for number."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map
from topotraj.toolkit.synth.plain_drive import write_plain_drive

BENCH = Path(__file__).resolve().parents[1] / "bench" / "results.py"


def _results_module():
    spec = importlib.util.spec_from_file_location("bench_results", BENCH)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_tables_hold_the_reports_numbers_and_say_what_is_missing(tmp_path, monkeypatch):
    results = _results_module()
    drive, clicks = write_plain_drive(tmp_path / "rec", seed=4, length_m=300)
    ingest_recording(drive, tmp_path / "s", load_map(clicks), IngestOptions(lidar=False))
    out = tmp_path / "repro"
    runs = (("kitti-10-paper", "0", "paper"), ("kitti-10-offsets", "0,1,2,3", "paper"))
    runs += (("rural-paper", "0", "paper"), ("rural-aligned", "0", "aligned"))
    for name, perturb, metric in runs:
        args = ["eval", "--model", "const-vel", "--model", "route", "--data", str(tmp_path / "s"), "--perturb", perturb]
        args += ["--metric", metric, "--repeats", "2", "--report", str(out / "eval" / f"{name}.json")]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 0, result.stderr
    doc = tmp_path / "results.md"
    doc.write_text("# Results\n\nprose kept\n\n<!-- tables:begin -->\nstale\n<!-- tables:end -->\n\nafter\n")
    text = results.tables(out)
    report = json.loads((out / "eval" / "kitti-10-paper.json").read_text())
    fde = {r["model"]: r["perturbation"][0]["mean"]["FDE"] for r in report["reports"]}
    k10 = text[text.index("**KITTI-10** (") : text.index("#### The same")]
    assert f"| constant velocity & yaw | {fde['const-vel']:.2f} |" in k10
    assert f"| route (follow the map) | {fde['route']:.2f} |" in k10
    assert "| full model | no report yet |" in k10 and "| MTP | no report yet | | | | | | | not trained yet |" in k10
    assert "| *paper: full model* | *0.61* | *0.25* |" in k10
    assert "**KITTI-08** (— samples" in text  # no report: no numbers
    rural = text[text.index("### Rural") :]
    cv_rural = json.loads((out / "eval" / "rural-paper.json").read_text())["reports"][0]
    assert cv_rural["model"] == "const-vel"
    assert f"| constant velocity & yaw | {cv_rural['perturbation'][0]['mean']['FDE']:.2f}" in rural
    assert "| full model | no report yet | | | | | not trained yet |" in rural
    # the block is replaced in place, the prose around it kept
    monkeypatch.setattr(sys, "argv", ["results.py", "--out", str(out), "--doc", str(doc)])
    results.main()
    written = doc.read_text()
    assert written.startswith("# Results\n\nprose kept\n") and written.endswith("\n\nafter\n") and "stale" not in written


def test_route_reliance_keeps_two_runs_of_one_architecture_apart():
    spec = importlib.util.spec_from_file_location("route_reliance", BENCH.with_name("route_reliance.py"))
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.predictor("mtp (/r/runs/cnn/checkpoints/last.pt)") == "cnn"
    assert mod.predictor("mtp (/r/runs/mtp/checkpoints/last.pt)") == "mtp"
    assert mod.predictor("mtp (/elsewhere/model.pt)") == "mtp"
    assert mod.predictor("const-vel") == "const-vel"
    assert mod.predictor("topotraj (topotraj-history, last.pt)") == "topotraj-history"  # eval's label: the run name


def test_rows_without_a_report_keep_the_numbers_an_earlier_run_folder_gave_them():
    results = _results_module()
    previous = "\n".join(
        [
            "### Table A",
            "**KITTI-10** (355 samples, metric `paper`)",
            "| model | FDE | training |",
            "| route (follow the map) | 2.10 | — |",
            "| full model | 0.46 | 40/40 epochs, 3.4 h |",
            "| MTP | no report yet | not trained yet |",
            "### Table C",
            "| full model | 0.46 | 40/40 epochs, 3.4 h |",
            "### Pointwise",
            "| KITTI-10 | full model | 1.02 |",
        ]
    )
    block = "\n".join(
        [
            "### Table A",
            "**KITTI-10** (— samples, metric `paper`)",
            "| model | FDE | training |",
            "| route (follow the map) | 2.11 | — |",
            "| full model | no report yet | not trained yet |",
            "| MTP | no report yet | not trained yet |",
            "### Table C",
            "| full model | no report yet | not trained yet |",
            "### Pointwise",
            "| KITTI-10 | full model | no report yet | |",
            "| KITTI-10 | MTP | no report yet | |",
        ]
    )
    merged, kept = results.keep_rows(block, previous)
    lines = merged.splitlines()
    assert "| route (follow the map) | 2.11 | — |" in lines  # a report replaces the old numbers
    assert lines.count("| full model | 0.46 | 40/40 epochs, 3.4 h |") == 2  # in Table A and in Table C
    assert "**KITTI-10** (355 samples, metric `paper`)" in lines
    assert "| MTP | no report yet | not trained yet |" in lines  # nothing to keep: it still says so
    assert "| KITTI-10 | full model | 1.02 |" in lines and not any("KITTI-10 | MTP" in line for line in lines)
    assert kept == ["Table A · KITTI-10 · full model", "Table C · full model", "Pointwise · KITTI-10 · full model"]
    fresh, none = results.keep_rows(block, "")
    assert none == [] and "| full model | no report yet | not trained yet |" in fresh.splitlines()
