"""The CLI's basics: --version, -h, completion, an example in every help, a light start (no heavy imports)."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib.metadata import version

import typer
from conftest import PROJECT
from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.models.zoo.registry import MODEL_NAMES

runner = CliRunner()
HEAVY = ("torch", "zarr", "matplotlib", "cv2", "pyproj", "mcap", "rosbags", "networkx", "jsonschema")


def test_help_imports_nothing_heavy():
    # one fresh interpreter: what `topotraj --help` imports (the in-process tests share a warm sys.modules)
    code = (
        "import json, sys\n"
        "sys.argv = ['topotraj', '--help']\n"
        "from topotraj.cli.app import main\n"
        "try:\n    main()\nexcept SystemExit:\n    pass\n"
        f"print(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.splitlines()[-1]) == [], "imported at start; import it inside the command that needs it"
    assert "Commands:" in proc.stdout


def _commands(group=None, prefix=()):
    """(argv prefix, click command) for every command and sub-command of the app."""
    group = group or typer.main.get_command(app)
    for name, cmd in group.commands.items():
        yield (*prefix, name), cmd
        if hasattr(cmd, "commands"):
            yield from _commands(cmd, (*prefix, name))


def test_version_short_help_and_completion():
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and res.output.strip() == f"topotraj {version('topotraj')}"
    assert f"## {version('topotraj')}" in (PROJECT / "CHANGELOG.md").read_text(), "CHANGELOG.md has no section for this version"
    res = runner.invoke(app, ["-h"])
    assert res.exit_code == 0 and "--install-completion" in res.output and "--version" in res.output


def test_every_command_has_short_help_and_an_example():
    names = []
    for argv, cmd in _commands():
        names.append(" ".join(argv))
        res = runner.invoke(app, [*argv, "-h"])
        assert res.exit_code == 0, (argv, res.output)
        assert "Example" in res.output and f"topotraj {argv[0]}" in res.output.split("Example", 1)[1], argv
        assert cmd.help, argv
    assert {"build-map", "ingest", "label", "train", "eval", "predict", "inspect", "demo", "synth", "synth kitti-sim"} <= set(
        names
    )


def test_help_lists_what_the_code_accepts():
    from topotraj.cli import evaluate, predict
    from topotraj.toolkit.eval import pictures
    from topotraj.toolkit.predict import FORMATS

    assert predict.FORMATS == FORMATS and evaluate.SELECTIONS == pictures.SELECTIONS  # the CLI's light copies
    text = runner.invoke(app, ["train", "-h"]).output
    assert all(f"  {n} " in text for n in MODEL_NAMES)
    text = " ".join(runner.invoke(app, ["predict", "-h"]).output.split())
    assert all(f in text for f in FORMATS)
    text = " ".join(runner.invoke(app, ["eval", "-h"]).output.split())
    assert f"With --pictures: {' | '.join(pictures.SELECTIONS)}" in text


def test_a_missing_path_is_refused_before_any_library_loads(tmp_path):
    for argv in (
        ["ingest", str(tmp_path / "nope.mcap"), "-o", str(tmp_path / "s")],
        ["label", str(tmp_path / "nope"), "--map", str(tmp_path / "m.geojson")],
        ["eval", "--model", "const-vel", "--data", str(tmp_path / "nope")],
        ["inspect", str(tmp_path / "nope.mcap")],
        ["eval", "--model", str(tmp_path / "nope-run"), "--data", str(tmp_path)],
        ["predict", str(tmp_path / "nope.mcap"), "--model", "route", "-o", str(tmp_path / "p.csv")],
    ):
        res = runner.invoke(app, argv)
        assert res.exit_code == 1 and "nope" in res.output, argv
        assert "does not exist" in res.output or "nor an existing run folder" in res.output, res.output
        assert len(res.output.strip().splitlines()) == 1, res.output
