"""Training you can trust (issue 20): exact resume after SIGINT / SIGTERM / SIGKILL at any point, best.pt
resumed, non-finite training stopped, checksummed checkpoints, a locked run folder, clean restarts,
and every failure of ``train`` one line with nothing left behind.

The model is tiny (a few thousand weights on a 80 × 80 grid, 41 samples, 6 steps an epoch) so a run
takes seconds. Signals are really sent (``os.kill``) from torch's own global hooks — inside a module's
forward, inside backward (a gradient hook), inside the optimiser step, inside the checkpoint write —
and each resumed run is compared tensor by tensor with an uninterrupted one.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import make_lidar_drive
from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.models.config import dumps_toml, load_config
from topotraj.models.training.run import TrainRequest, train
from topotraj.toolkit.errors import StoreError, TopotrajError
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map

RUNNER = CliRunner()
TINY = [
    "train.batch_size=8",
    "train.threads=1",
    "train.lr=1e-6",  # the loss then wanders: epoch 3 is worse than epoch 2, which best.pt must remember
    "model.stem_channels=8",
    "model.planes=[4, 4, 8, 8]",
    "model.fpn_channels=[8, 8, 8, 8, 8]",
    "model.d_model=8",
    "model.heads=2",
    "model.ff=8",
    "model.encoder_layers=1",
    "model.decoder_layers=1",
    "model.fc_hidden=16",
    "model.token_hidden=[8, 8]",
    "model.regression_widths=[8, 8]",
]
GRID = BevGrid(x_min_m=-12.8, x_max_m=12.8, y_min_m=-6.4, y_max_m=19.2, cell_m=0.32)
TIMING = ("seconds", "samples_per_s", "val_seconds")
TINY_TOML: dict[str, Path] = {}  # written by the stores fixture


def tiny_config(*extra: str, epochs: int = 2):
    cfg = load_config("lite", [*TINY, f"train.epochs={epochs}", *extra])
    return type(cfg)(**{**cfg.__dict__, "grid": None})  # lite states the paper grid; these stores are smaller


def cli_sets(*extra: str, epochs: int = 2) -> list[str]:
    """The CLI's flags for :func:`tiny_config`: a config file without lite's [grid], and ``--set``s."""
    return ["--config", str(TINY_TOML["path"]), *sum((["--set", s] for s in [f"train.epochs={epochs}", *extra]), [])]


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    root = tmp_path_factory.mktemp("trust")
    out = {}
    (root / "tiny.toml").write_text(dumps_toml(tiny_config().to_dict()))
    TINY_TOML["path"] = root / "tiny.toml"
    for name, seed in (("train", 3), ("val", 4)):
        drive, clicks = make_lidar_drive(root / f"rec_{name}", length_m=48, seed=seed, drive=9200 + seed, points=500)
        out[name] = ingest_recording(drive, root / name, load_map(clicks), IngestOptions(grid=GRID)).store
    return out


def run(stores, out: Path, epochs: int = 2, **kw):
    return train(TrainRequest(data=[stores["train"]], out=out, cfg=tiny_config(epochs=epochs), command=["test"], **kw))


@pytest.fixture(scope="module")
def reference(stores, tmp_path_factory):
    """Uninterrupted runs of 2 and 3 epochs, made once."""
    root = tmp_path_factory.mktemp("reference")
    return {n: run(stores, root / f"e{n}", epochs=n).run_dir for n in (2, 3)}


def _same(a, b, where: str = "") -> list[str]:
    """Where two checkpoint values differ (tensors bit for bit); timings and checksums excepted."""
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        ok = isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
        return [] if ok else [where]
    if isinstance(a, dict) and isinstance(b, dict):
        keys = (set(a) | set(b)) - {"checksums", *TIMING}
        return [d for k in sorted(keys, key=str) for d in _same(a.get(k), b.get(k), f"{where}/{k}")]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _same(x, y, f"{where}/{i}")]
    return [] if a == b else [where]


def assert_same_run(a: Path, b: Path) -> None:
    for name in ("last.pt", "best.pt"):
        sa = torch.load(a / "checkpoints" / name, weights_only=True)
        sb = torch.load(b / "checkpoints" / name, weights_only=True)
        diff = _same(sa, sb)
        assert not diff, f"{name}: {len(diff)} entries differ, first {diff[:5]}"
    rows = [[{k: v for k, v in r.items() if k not in TIMING} for r in json.loads(json.dumps(_log(p)))] for p in (a, b)]
    assert rows[0] == rows[1]


def error_line(res, code: int = 1) -> str:
    """The one ``error:`` line of a failed command (the progress bars share stderr), no traceback."""
    assert res.exit_code == code, (res.exit_code, res.output, res.exception)
    assert not isinstance(res.exception, Exception) or isinstance(res.exception, SystemExit), res.exception
    errors = [line for line in res.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in res.output, res.output
    return errors[0]


def _log(run_dir: Path) -> list[dict]:
    import csv

    with open(run_dir / "log.csv") as f:
        return list(csv.DictReader(f))


class Injector:
    """Sends ``sig`` to this process once, at ``phase`` of optimiser step ``step`` (counted from 1 over
    the run), through torch's global hooks: ``forward`` (after the 5th module of the step's forward),
    ``backward`` (a gradient hook of that module's output), ``pre-step`` / ``post-step`` (inside
    ``optimizer.step``, before / after the update), ``checkpoint`` (inside the first checkpoint write
    after ``step``, before torch writes; ``checkpoint-written``: after it wrote the temporary file)."""

    def __init__(self, phase: str, step: int, sig: int):
        self.phase, self.step, self.sig = phase, step, sig
        self.steps_done, self.calls, self.fired = 0, 0, False
        self.handles: list = []

    def fire(self) -> None:
        if not self.fired:
            self.fired = True
            os.kill(os.getpid(), self.sig)

    def _forward(self, module, args, output):
        if not module.training or self.steps_done + 1 != self.step:
            return
        self.calls += 1
        if self.calls == 5 and self.phase == "forward":
            self.fire()
        if self.calls == 5 and self.phase == "backward" and isinstance(output, torch.Tensor) and output.requires_grad:
            output.register_hook(lambda g: self.fire())

    def _pre(self, opt, args, kwargs):
        if self.phase == "pre-step" and self.steps_done + 1 == self.step:
            self.fire()

    def _post(self, opt, args, kwargs):
        self.steps_done += 1
        self.calls = 0
        if self.phase == "post-step" and self.steps_done == self.step:
            self.fire()

    def _save(self, obj, f, *a, **kw):
        if self.phase == "checkpoint" and self.steps_done >= self.step:
            self.fire()
        self.real_save(obj, f, *a, **kw)
        if self.phase == "checkpoint-written" and self.steps_done >= self.step:
            self.fire()

    def __enter__(self) -> Injector:
        from torch.nn.modules.module import register_module_forward_hook
        from torch.optim.optimizer import register_optimizer_step_post_hook, register_optimizer_step_pre_hook

        self.handles = [
            register_module_forward_hook(self._forward),
            register_optimizer_step_pre_hook(self._pre),
            register_optimizer_step_post_hook(self._post),
        ]
        self.real_save = torch.save
        torch.save = self._save  # a call-through wrapper: torch still writes the file
        return self

    def __exit__(self, *exc) -> None:
        torch.save = self.real_save
        for h in self.handles:
            h.remove()


# -- 1. signals, then --resume: bit-identical to one run --------------------------------------------

CASES = [
    ("forward", 2, signal.SIGINT),  # epoch 1, step 2
    ("backward", 4, signal.SIGINT),
    ("pre-step", 8, signal.SIGINT),  # epoch 2, step 2
    ("post-step", 3, signal.SIGINT),
    ("checkpoint", 6, signal.SIGINT),  # the end-of-epoch-1 save
    ("checkpoint-written", 6, signal.SIGINT),  # the temporary file written, not yet renamed
    ("forward", 9, signal.SIGTERM),
    ("backward", 10, signal.SIGTERM),
    ("pre-step", 3, signal.SIGTERM),
    ("post-step", 5, signal.SIGTERM),
    ("checkpoint", 6, signal.SIGTERM),
]


@pytest.mark.parametrize("phase, step, sig", CASES, ids=[f"{signal.Signals(s).name}-{p}-{k}" for p, k, s in CASES])
def test_a_signal_anywhere_then_resume_is_exact(stores, reference, tmp_path, phase, step, sig):
    from topotraj.models.training.run import TrainingInterrupted

    out = tmp_path / "run"
    with Injector(phase, step, sig) as inj, pytest.raises(TrainingInterrupted) as e:
        run(stores, out)
    assert inj.fired and not list(out.rglob("*.tmp-*"))
    run(stores, out, resume=True)
    assert_same_run(reference[2], out)
    assert "--resume" in str(e.value) and signal.Signals(sig).name in str(e.value)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=lambda s: signal.Signals(s).name)
def test_a_signal_inside_the_last_save_lets_the_finished_run_end(stores, reference, tmp_path, sig):
    """Once the last step is done, nothing is left to interrupt: the save in flight completes and the run is whole."""
    out = tmp_path / "run"
    with Injector("checkpoint-written", 12, sig) as inj:
        run(stores, out)
    assert inj.fired and not list(out.rglob("*.tmp-*"))
    assert_same_run(reference[2], out)


def test_the_cli_exits_with_the_signal_code_in_one_line(stores, tmp_path):
    with Injector("post-step", 2, signal.SIGTERM):
        res = RUNNER.invoke(app, ["train", "--data", str(stores["train"]), "--out", str(tmp_path / "r"), *cli_sets()])
    assert res.exit_code == 128 + signal.SIGTERM, res.output
    assert "SIGTERM: stopped in epoch 1 after 2 of 6 batches" in res.output


KILL_SCRIPT = """
import os, signal, sys
sys.path.insert(0, {tests!r})
from test_train_trust import Injector, run
from topotraj.models.training.run import TrainRequest
with Injector({phase!r}, {step}, signal.SIGKILL):
    run({{"train": __import__("pathlib").Path({store!r})}}, __import__("pathlib").Path({out!r}))
"""


def _killed_run(stores, out: Path, phase: str, step: int) -> None:
    code = KILL_SCRIPT.format(tests=str(Path(__file__).parent), phase=phase, step=step, store=str(stores["train"]), out=str(out))
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"}
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]


def test_sigkill_inside_an_optimizer_step_of_epoch_2_resumes_exactly(stores, reference, tmp_path):
    _killed_run(stores, tmp_path / "run", "pre-step", 9)
    run(stores, tmp_path / "run", resume=True)
    assert_same_run(reference[2], tmp_path / "run")


@pytest.mark.parametrize("phase, step", [("forward", 10), ("backward", 11), ("checkpoint", 12), ("checkpoint-written", 12)])
def test_sigkill_anywhere_in_epoch_2_resumes_exactly(stores, reference, tmp_path, phase, step):
    """SIGKILL cannot be caught: the run resumes from the end of epoch 1 and redoes epoch 2 bit for bit, with the
    temporary file of a checkpoint write it cut short removed."""
    _killed_run(stores, tmp_path / "run", phase, step)
    run(stores, tmp_path / "run", resume=True)
    assert not list((tmp_path / "run").rglob("*.tmp-*"))
    assert_same_run(reference[2], tmp_path / "run")


@pytest.mark.parametrize("phase, step", [("forward", 3), ("checkpoint-written", 6)])
def test_a_run_killed_in_epoch_1_starts_again_without_resume(stores, reference, tmp_path, phase, step):
    """Item 7 as the issue found it: killed in epoch 1, the folder holds run.json and no checkpoint. A plain rerun
    (which said "already holds a training run") starts it again and leaves nothing of the killed run: no
    temporary file, no log row, no TensorBoard events (the optional writer's folder)."""
    out = tmp_path / "run"
    _killed_run(stores, out, phase, step)
    assert (out / "run.json").exists() and not (out / "checkpoints/last.pt").exists()
    (out / "tensorboard").mkdir(exist_ok=True)  # where the optional TensorBoard writer would have put its events
    (out / "tensorboard/events.out.tfevents.killed").write_bytes(b"")
    res = RUNNER.invoke(app, ["train", "--data", str(stores["train"]), "--out", str(out), *cli_sets()])
    assert res.exit_code == 0, res.output
    assert "stopped before its first checkpoint; starting it again" in " ".join(res.output.split())
    assert not list(out.rglob("*.tmp-*")) and not (out / "tensorboard/events.out.tfevents.killed").exists()
    assert_same_run(reference[2], out)


def test_sigkill_in_the_first_checkpoint_write_restarts_cleanly(stores, reference, tmp_path):
    """Item 7: killed in epoch 1 with no checkpoint yet (and a temporary file left): --resume and a
    plain rerun both start again, and the temporary file goes."""
    out = tmp_path / "run"
    _killed_run(stores, out, "checkpoint-written", 6)
    assert not (out / "checkpoints/last.pt").exists() and list(out.rglob(".best.pt.tmp-*"))
    res = RUNNER.invoke(app, ["train", "--data", str(stores["train"]), "--out", str(out), "--resume", *cli_sets()])
    assert res.exit_code == 0, res.output
    # the note names the run folder first: rich wraps it at 80 columns where the path is long (xdist's popen-gwN/)
    assert "stopped before its first checkpoint; starting it again" in " ".join(res.output.split())
    assert not list(out.rglob("*.tmp-*"))
    assert_same_run(reference[2], out)


# -- 2. best.pt is part of what resumes ---------------------------------------------------------------


def test_until_then_resume_keeps_the_best_epoch_without_val(stores, reference, tmp_path):
    whole = torch.load(reference[3] / "checkpoints/best.pt", weights_only=True)
    assert whole["epoch"] == 2  # epoch 3's loss is higher: the case that was lost on resume
    run(stores, tmp_path / "split", epochs=3, until_epoch=2)
    run(stores, tmp_path / "split", epochs=3, resume=True)
    assert_same_run(reference[3], tmp_path / "split")


def test_resume_with_no_other_flag_continues_with_the_runs_own_config_and_stores(stores, reference, tmp_path):
    """Issue 22: ``train --out RUN --resume`` alone takes data, config and device from the run; repeating a flag
    with the run's value is fine; the result is the uninterrupted run's, tensor by tensor."""
    out = tmp_path / "r"
    run(stores, out, until_epoch=1)
    res = RUNNER.invoke(app, ["train", "--out", str(out), "--resume"])
    assert res.exit_code == 0, res.output
    assert "resuming" in res.output and " changed " not in res.output, res.output
    assert_same_run(reference[2], out)
    run(stores, tmp_path / "again", until_epoch=1)
    res = RUNNER.invoke(
        app, ["train", "--out", str(tmp_path / "again"), "--resume", "--epochs", "2", "--set", "train.batch_size=8"]
    )
    assert res.exit_code == 0 and " changed " not in res.output, res.output
    assert_same_run(reference[2], tmp_path / "again")


def test_resume_names_a_changed_learning_rate_and_applies_it(stores, tmp_path):
    out = tmp_path / "r"
    run(stores, out, epochs=3, until_epoch=1)
    before = torch.load(out / "checkpoints/last.pt", weights_only=True)["optimizer"]["param_groups"][0]
    res = RUNNER.invoke(app, ["train", "--out", str(out), "--resume", "--until", "2", "--set", "train.lr=5e-7"])
    assert res.exit_code == 0, res.output
    assert "with train.lr changed 1e-06 → 5e-07" in res.output, res.output
    state = torch.load(out / "checkpoints/last.pt", weights_only=True)
    group = state["optimizer"]["param_groups"][0]
    assert group["max_lr"] == pytest.approx(before["max_lr"] / 2) and group["min_lr"] == pytest.approx(before["min_lr"] / 2)
    assert state["config"]["train"]["lr"] == 5e-7 and state["epoch"] == 2
    meta = json.loads((out / "run.json").read_text())
    assert meta["config"]["train"]["lr"] == 5e-7 and meta["resumes"] == [{"epoch": 1, "changed": {"train.lr": [1e-6, 5e-7]}}]
    res = RUNNER.invoke(app, ["train", "--out", str(out), "--resume"])  # the changed value is now the run's own
    assert res.exit_code == 0 and " changed " not in res.output, res.output


@pytest.mark.parametrize(
    "flags, named",
    [
        (["--set", "model.d_model=16"], "model.d_model: 8 → 16 cannot change mid-run (the weights are those of the model"),
        (["--epochs", "5"], "train.epochs: 2 → 5 cannot change mid-run (the one-cycle schedule spans"),
        (["--set", "train.seed=3"], "train.seed: 0 → 3 cannot change mid-run"),
    ],
)
def test_resume_refuses_what_cannot_change_mid_run(stores, tmp_path, flags, named):
    out = tmp_path / "r"
    run(stores, out, until_epoch=1)
    before = (out / "checkpoints/last.pt").read_bytes()
    assert named in error_line(RUNNER.invoke(app, ["train", "--out", str(out), "--resume", *flags]))
    assert (out / "checkpoints/last.pt").read_bytes() == before


def test_resume_of_a_folder_without_a_run_says_so(tmp_path):
    line = error_line(RUNNER.invoke(app, ["train", "--out", str(tmp_path / "none"), "--resume"]))
    assert "holds no training run (no run.json)" in line
    assert "--data is required" in error_line(RUNNER.invoke(app, ["train", "--out", str(tmp_path / "x")]))


# -- 3. non-finite ---------------------------------------------------------------------------------


@pytest.mark.parametrize("setting", ["train.lr=nan", "train.lr=inf", "train.grad_clip=nan", "loss.road=-inf", "model.heads=7"])
def test_impossible_settings_are_refused_up_front(stores, tmp_path, setting):
    res = RUNNER.invoke(app, ["train", "--data", str(stores["train"]), "--out", str(tmp_path / "r"), *cli_sets(setting)])
    assert setting.split("=")[0] in error_line(res) and res.stderr.strip().startswith("error:"), res.output
    assert not (tmp_path / "r").exists()


def test_a_non_finite_loss_stops_with_one_line_and_exit_1(stores, tmp_path):
    res = RUNNER.invoke(
        app, ["train", "--data", str(stores["train"]), "--out", str(tmp_path / "r"), *cli_sets("loss.road=1e39")]
    )  # finite in the config, inf in float32
    assert "error: epoch 1, step 1: loss term 'road' is inf; training stopped" in error_line(res)
    assert not (tmp_path / "r").exists()  # nothing of a run that kept no checkpoint is left


def test_nan_in_epoch_2_keeps_the_epoch_1_checkpoint(stores, tmp_path):
    out = tmp_path / "r"
    run(stores, out, until_epoch=1)
    before = (out / "checkpoints/last.pt").read_bytes()

    def poison(module, args, output):  # one NaN out of a module in the 3rd step of epoch 2
        if module.training and steps[0] == 8 and isinstance(output, torch.Tensor) and output.is_floating_point():
            return output * float("nan")

    steps = [6]
    from torch.nn.modules.module import register_module_forward_hook
    from torch.optim.optimizer import register_optimizer_step_post_hook

    hooks = [
        register_module_forward_hook(poison),
        register_optimizer_step_post_hook(lambda *a: steps.__setitem__(0, steps[0] + 1)),
    ]
    try:
        with pytest.raises(  # TrainingDiverged, a TopotrajError
            TopotrajError, match=r"epoch 2, step 3: loss .* is nan; training stopped and the last good checkpoint"
        ):
            run(stores, out, resume=True)
    finally:
        for h in hooks:
            h.remove()
    assert (out / "checkpoints/last.pt").read_bytes() == before


def _good_run(stores, tmp_path) -> Path:
    out = tmp_path / "good"
    run(stores, out, epochs=1)
    return out


def test_eval_and_predict_refuse_non_finite_weights(stores, tmp_path):
    from topotraj.models.training.checkpoint import save_checkpoint

    out = _good_run(stores, tmp_path)
    state = torch.load(out / "checkpoints/best.pt", weights_only=True)
    name = next(k for k, v in state["model"].items() if v.is_floating_point())
    t = state["model"][name]
    t[(0,) * t.dim()] = float("nan")
    save_checkpoint({k: v for k, v in state.items() if k not in ("format", "format_version", "checksums")}, tmp_path / "nan.pt")
    for args in (
        ["eval", "--model", str(tmp_path / "nan.pt"), "--data", str(stores["val"])],
        ["predict", str(stores["val"]), "--model", str(tmp_path / "nan.pt"), "-o", str(tmp_path / "p.csv")],
    ):
        line = error_line(RUNNER.invoke(app, args))
        assert "non-finite weights" in line and name in line, line


# -- 4. checksums ----------------------------------------------------------------------------------


def _patch_tensor_bytes(path: Path, tensor: torch.Tensor, value: float) -> None:
    """Overwrite the first element of ``tensor``'s bytes where they lie in the checkpoint file."""
    raw = path.read_bytes()
    data = tensor.contiguous().numpy().tobytes()
    at = raw.find(data)
    assert at >= 0 and raw.find(data, at + 1) < 0
    new = torch.tensor([value], dtype=tensor.dtype).numpy().tobytes()
    path.write_bytes(raw[:at] + new + raw[at + len(new) :])


def test_a_patched_weight_is_found_on_every_load(stores, tmp_path):
    out = _good_run(stores, tmp_path)
    best = out / "checkpoints/best.pt"
    state = torch.load(best, weights_only=True)
    contiguous = [k for k, v in state["model"].items() if k.endswith("weight") and v.is_contiguous()]
    name = max(contiguous, key=lambda k: state["model"][k].numel())
    _patch_tensor_bytes(best, state["model"][name], 1234.5)
    res = RUNNER.invoke(app, ["eval", "--model", str(out), "--data", str(stores["val"])])
    assert res.exit_code == 1 and f"tensor model/{name} fails its checksum" in res.output, res.output
    res = RUNNER.invoke(app, ["inspect", str(out), "--verify"])
    assert res.exit_code == 1 and "best.pt: DAMAGED" in res.output and "last.pt: ok" in res.output, res.output


def test_nan_patched_into_the_optimizer_state_is_refused_on_resume(stores, tmp_path):
    out = tmp_path / "r"
    run(stores, out, until_epoch=1)
    last = out / "checkpoints/last.pt"
    state = torch.load(last, weights_only=True)
    moments = {k: v["exp_avg"] for k, v in state["optimizer"]["state"].items() if v["exp_avg"].is_contiguous()}
    key = max(moments, key=lambda k: moments[k].numel())
    _patch_tensor_bytes(last, state["optimizer"]["state"][key]["exp_avg"], float("nan"))
    res = RUNNER.invoke(app, ["train", "--data", str(stores["train"]), "--out", str(out), "--resume", *cli_sets()])
    assert res.exit_code == 1 and f"tensor optimizer/state/{key}/exp_avg fails its checksum" in res.output, res.output


def test_inspect_verify_checks_a_run_folder(stores, tmp_path):
    out = _good_run(stores, tmp_path)
    res = RUNNER.invoke(app, ["inspect", str(out), "--verify"])
    assert res.exit_code == 0, res.output
    for name in ("checkpoints/last.pt: ok", "checkpoints/best.pt: ok", "run.json: ok", "log.csv: ok"):
        assert name in res.output, res.output
    (out / "log.csv").write_text((out / "log.csv").read_text().splitlines()[0] + "\n")  # the epoch row lost
    res = RUNNER.invoke(app, ["inspect", str(out), "--verify"])
    assert res.exit_code == 1 and "log.csv: INCONSISTENT" in res.output, res.output


@pytest.mark.parametrize("command", ["eval", "predict", "resume"])
def test_a_checkpoint_with_the_marker_but_missing_keys(stores, tmp_path, command):
    from topotraj.models.training.checkpoint import save_checkpoint

    out = _good_run(stores, tmp_path)
    state = torch.load(out / "checkpoints/last.pt", weights_only=True)
    for k in ("format", "format_version", "checksums", "optimizer", "grid"):
        state.pop(k, None)
    save_checkpoint(state, out / "checkpoints/last.pt")
    (out / "checkpoints/best.pt").unlink()
    args = {
        "eval": ["eval", "--model", str(out), "--data", str(stores["val"])],
        "predict": ["predict", str(stores["val"]), "--model", str(out), "-o", str(tmp_path / "p.csv")],
        "resume": ["train", "--data", str(stores["train"]), "--out", str(out), "--resume", *cli_sets(epochs=1)],
    }[command]
    line = error_line(RUNNER.invoke(app, args))
    assert "without" in line and "grid" in line, line


# -- 5. the writer lock ------------------------------------------------------------------------------


def test_a_second_train_into_the_same_out_is_refused(stores, tmp_path):
    from topotraj.models.training.run_folder import run_lock

    out = tmp_path / "r"
    with run_lock(out):  # held as a running train holds it (another open file: flock conflicts)
        res = RUNNER.invoke(app, ["train", "--data", str(stores["train"]), "--out", str(out), *cli_sets()])
    assert res.exit_code == 1 and "being written by another topotraj train" in res.output, res.output
    assert not out.exists() or not (out / "run.json").exists()


# -- the train-side tracebacks of issue 20 -----------------------------------------------------------


@pytest.fixture
def small_disk(tmp_path):
    """A 256 KiB tmpfs (root only, where the machine allows mounts)."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root to mount a small tmpfs")
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if proc.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
    yield mnt
    subprocess.run(["umount", str(mnt)], check=True)  # busy if a failed write kept its file open


def test_a_full_disk_is_one_line_and_leaves_no_temporary_file(stores, small_disk):
    out = small_disk / "run"
    line = error_line(RUNNER.invoke(app, ["train", "--data", str(stores["train"]), "--out", str(out), *cli_sets()]))
    assert "cannot write checkpoint" in line and "KiB free on that disk" in line, line
    assert not list(small_disk.rglob("*.tmp-*")) and not (out / "checkpoints/last.pt").exists()


def test_a_read_only_out_is_one_line(stores, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    if os.geteuid() == 0:
        proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(ro)], capture_output=True, text=True)
        if proc.returncode:
            pytest.skip(f"root ignores permissions and cannot mount a read-only tmpfs here: {proc.stderr.strip()}")
    else:
        ro.chmod(0o555)
    try:
        res = RUNNER.invoke(app, ["train", "--data", str(stores["train"]), "--out", str(ro / "run"), *cli_sets()])
    finally:
        if os.geteuid() == 0:
            subprocess.run(["umount", "-l", str(ro)], check=True)
        else:
            ro.chmod(0o755)
    line = error_line(res)
    assert "Read-only file system" in line or "Permission denied" in line, line


def test_val_equal_to_data_warns(stores, tmp_path):
    res = RUNNER.invoke(
        app,
        [
            "train",
            "--data",
            str(stores["train"]),
            "--val",
            str(stores["train"]),
            "--out",
            str(tmp_path / "r"),
            *cli_sets(epochs=1),
        ],
    )
    assert res.exit_code == 0, res.output
    assert f"warning: --val names {stores['train'].name}, which --data trains on too" in res.output


def test_resume_on_changed_data_names_what_changed(stores, tmp_path):
    out = tmp_path / "r"
    run(stores, out, until_epoch=1)
    other = tmp_path / "other" / stores["train"].name  # the same name, other content
    shutil.copytree(stores["val"], other)
    res = RUNNER.invoke(app, ["train", "--data", str(other), "--out", str(out), "--resume", *cli_sets()])
    line = error_line(res)
    assert f"training store {stores['train'].name} (sha256" in line and "changed content" in line, line
    assert line.count(stores["train"].name) == 1


def test_load_model_refuses_damage_as_store_error(stores, tmp_path):
    from topotraj.models.predictor import load_model

    out = _good_run(stores, tmp_path)
    raw = (out / "checkpoints/last.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(StoreError, match="not a readable checkpoint"):
        load_model(tmp_path / "cut.pt")
    assert isinstance(load_model(out).epoch, int)
    assert issubclass(StoreError, TopotrajError)


def test_an_out_that_is_a_file_is_one_line(stores, tmp_path):
    (tmp_path / "f").write_text("not a folder")
    line = error_line(RUNNER.invoke(app, ["train", "--data", str(stores["train"]), "--out", str(tmp_path / "f"), *cli_sets()]))
    assert "is a file; pass a folder" in line and (tmp_path / "f").read_text() == "not a folder"
