"""Shared test fixtures: where the read-only real data lives, and skipping cleanly when it is absent; the CLI run
in this process."""

from __future__ import annotations

import os
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np
import pytest

PROJECT = Path(__file__).resolve().parents[1]
SHARED_DATA = PROJECT.parent / "shared" / "data"


def shared_path(*parts: str) -> Path:
    """Path under ``../shared/data``; skips the calling test with a reason when it is not there."""
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"needs ../shared/data/{'/'.join(parts)} (the project's shared real data), which is absent")
    return p


@pytest.fixture
def shared_data() -> Path:
    return shared_path()


# `make test-fast` runs `pytest -m "not integration"`: the unit tests, for the edit loop. Left out are the tests
# that run the product end to end (CLI pipelines, the demo, training, eval and predict with a trained model, real
# processes sent signals): a test is one of those when its module is listed here, when it uses one of these
# fixtures (each builds trained runs or long recordings), or when it carries @pytest.mark.integration itself.
INTEGRATION_MODULES = frozenset({"test_cli_pipeline", "test_synth_cli", "test_use_model"})
INTEGRATION_FIXTURES = frozenset({"stores", "lidar_pair", "lidar_store"})


# `make test` runs `pytest -n 2 --dist loadfile` (pytest-xdist): two worker processes, one per core, each taking
# whole test files, so a module's fixtures (stores, trained runs, servers) are built once. Each worker computes on one
# thread: torch, OpenMP and BLAS read these before they start their pools, and the processes a test starts inherit
# them (two workers of two threads each on two cores only wait for each other).
XDIST_WORKER = os.environ.get("PYTEST_XDIST_WORKER")
if XDIST_WORKER:
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

# The files that take longest, longest first (from `pytest --durations`; docs/testing.md): under xdist they are handed
# out first, so that the short files fill the end and neither worker is left with a long one while the other idles. A
# file not listed follows in the usual order; a wrong guess here costs time, never a result.
LONG_FILES = (
    "test_use_model",
    "test_training",
    "test_generative",
    "test_synth_cli",
    "test_fleet",
    "test_cli_pipeline",
    "test_ingest_batches",
    "test_train_trust",
    "test_store",
    "test_zoo",
    "test_verdicts",
    "test_bad_outputs",
    "test_history",
    "test_lidar_packets",
    "test_pretrained",
    "test_pictures",
    "test_degenerate",
)


def pytest_configure(config: pytest.Config) -> None:
    torch = sys.modules.get("torch")  # imported before this file by a plugin: its pool is already sized
    if XDIST_WORKER and torch is not None:
        torch.set_num_threads(1)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        module = getattr(item, "module", None)
        name = module.__name__ if module is not None else ""
        if name in INTEGRATION_MODULES or INTEGRATION_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.integration)
    if XDIST_WORKER:  # every worker sorts its collection alike, as xdist requires
        rank = {name: i for i, name in enumerate(LONG_FILES)}
        items.sort(key=lambda item: rank.get(Path(str(item.fspath)).stem, len(rank)))


def make_lidar_drive(root: Path, length_m: float = 400.0, seed: int = 5, points: int = 2000, drive: int = 9000):
    """A KITTI raw drive with OXTS (plain generated geometry) and uniform random Velodyne scans.

    The scans carry no scene; they exercise the real file formats and the BEV path. Returns
    (drive folder, clicks CSV).
    """
    from topotraj.toolkit.synth.plain_drive import write_plain_drive

    drive, clicks = write_plain_drive(root, seed=seed, length_m=length_m, drive=drive)
    rng = np.random.default_rng(seed)
    n = len(list((drive / "oxts" / "data").glob("*.txt")))
    (drive / "velodyne_points" / "data").mkdir(parents=True, exist_ok=True)
    for i in range(n):
        pts = rng.uniform([-40, -40, -3.5, 0], [40, 40, 2, 1], size=(points, 4)).astype("<f4")
        pts.tofile(drive / "velodyne_points" / "data" / f"{i:010d}.bin")
    return drive, clicks


@dataclass(frozen=True)
class CliRun:
    """What one ``topotraj`` run gave, with the fields of :class:`subprocess.CompletedProcess` the tests read."""

    args: list[str]
    returncode: int
    stdout: str
    stderr: str


def run_cli(*args, cwd: Path | None = None, env: Mapping[str, str] | None = None) -> CliRun:
    """``topotraj ARGS`` in this process through Typer's ``CliRunner``: the real app, the arguments parsed as on
    the command line, stdout and stderr apart, the exit code the process would have.

    Where a fresh process differs, this closes the gap: an exception that escapes a command ends a real run with
    its traceback on stderr and exit code 1, so it is written to ``stderr`` here too (a test that a command fails
    in one line without a traceback still sees one); the working directory and torch's thread count, which a
    command may change for its process, are put back afterwards. What needs a real process (signals, a fresh
    interpreter's imports, torchrun) stays a subprocess in its test.
    """
    from typer.testing import CliRunner

    from topotraj.cli.app import app

    argv = [str(a) for a in args]
    torch = sys.modules.get("torch")
    threads = torch.get_num_threads() if torch is not None else None
    old_cwd = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        res = CliRunner().invoke(app, argv, env=env, prog_name="topotraj")
    finally:
        os.chdir(old_cwd)
        torch = sys.modules.get("torch")
        if torch is not None and threads is not None and torch.get_num_threads() != threads:
            torch.set_num_threads(threads)
    stderr = res.stderr
    if res.exception is not None and not isinstance(res.exception, SystemExit) and res.exc_info is not None:
        stderr += "".join(traceback.format_exception(*res.exc_info))
    return CliRun(argv, res.exit_code, res.stdout, stderr)


def topotraj(*args, cwd: Path | None = None, check: bool = True, env: Mapping[str, str] | None = None) -> CliRun:
    """:func:`run_cli`; with ``check`` a non-zero exit fails the test with the command's output."""
    run = run_cli(*args, cwd=cwd, env=env)
    if check and run.returncode != 0:
        raise AssertionError(f"topotraj {' '.join(run.args)} failed ({run.returncode}):\n{run.stdout}\n{run.stderr}")
    return run


def terminal_signals() -> None:
    """``preexec_fn`` for a child that a test will Ctrl-C: SIGINT and SIGQUIT at their defaults and unblocked, as a
    terminal starts a program. The test process can hold them ignored for a moment (likely a C ``system()`` call in some
    thread, which ignores both while its command runs), and a child forked then keeps them ignored (seen: a click server
    with SigIgn 0x81001006, SIGINT included, that no Ctrl-C ended)."""
    import signal

    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGQUIT})
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGQUIT, signal.SIG_DFL)
