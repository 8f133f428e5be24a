"""The generative decoders (topotraj-diffusion, topotraj-flow): shapes, both losses against a direct computation,
samplers that recover a known two-mode distribution, clustering, deterministic sampling, train → eval through the
CLI in-process, and exact resume."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from conftest import make_lidar_drive
from torch import nn
from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.models.config import load_config
from topotraj.models.predictor import sample_seeds
from topotraj.models.training.run import TrainingInterrupted, TrainRequest, train
from topotraj.models.zoo import FitData, build_model, fit_buffers
from topotraj.models.zoo.denoiser import sinusoidal
from topotraj.models.zoo.diffusion import (
    alpha_bar,
    cluster_modes,
    ddim_sample,
    diffusion_loss,
    euler_sample,
    flow_loss,
)
from topotraj.schemas import errors as schema_errors
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map
from topotraj.toolkit.labels.samples import LabelParams

NAMES = ("topotraj-diffusion", "topotraj-flow")
TINY_GRID = BevGrid(x_min_m=-8.0, y_min_m=-4.0, x_max_m=8.0, y_max_m=12.0, cell_m=0.16)  # 100 × 100 cells
SMALL = ["model.num_samples=6", "model.sample_steps=2", "model.anchors=4", "model.denoiser_layers=1"]
# The CLI runs train on stores of a small grid (51.2 m × 38.4 m at 0.32 m: 160 × 120 cells, a sixth of the paper's),
# which the config states; what is asserted does not depend on it.
STORE_GRID = BevGrid(x_min_m=-25.6, y_min_m=-12.8, x_max_m=25.6, y_max_m=25.6, cell_m=0.32)
ON_STORE_GRID = ["grid.x_min_m=-25.6", "grid.y_min_m=-12.8", "grid.x_max_m=25.6", "grid.y_max_m=25.6", "grid.cell_m=0.32"]
FAST = ["train.batch_size=16", "train.val_batch_size=32", *SMALL, *ON_STORE_GRID]
RUNNER = CliRunner()


def _future(n: int = 64, seed: int = 0) -> np.ndarray:
    """(n, 10, 2) metres: straight-ahead paths at 2 m spacing bending left or right."""
    rng = np.random.default_rng(seed)
    s = np.arange(10) * 2.0
    bend = rng.choice([-0.02, 0.02], n)[:, None] * s**2 + rng.normal(0, 0.1, (n, 1))
    return np.stack([bend, np.broadcast_to(s, (n, 10))], -1)


def _tiny(name: str, extra=()):
    cfg = load_config("lite", [f"model.name={name}", *SMALL, *extra])
    params = LabelParams()
    buffers, _ = fit_buffers(cfg, params, FitData(_future()))
    return build_model(cfg, TINY_GRID, params, buffers)


# -- shapes ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_shapes_losses_and_modes(name):
    torch.manual_seed(0)
    model, crit = _tiny(name)
    x = torch.rand(2, 4, *TINY_GRID.shape)
    out = model(x)
    assert out["memory"].shape == (2, 12 * 16, 64) and out["global"].shape == (2, 64)
    assert out["road_logits"].shape == (2, 1, 25, 25)
    batch = {"future": torch.as_tensor(_future(2), dtype=torch.float32), "traj_mask": torch.zeros(2, 25, 25)}
    terms = crit(out, batch)
    assert set(terms) == {"denoise", "road", "total"} and torch.isfinite(terms["total"])
    terms["total"].backward()
    assert model.denoiser.out.weight.grad is not None and next(model.backbone.parameters()).grad is not None
    model.eval()
    with torch.no_grad():
        samples = model.sample(model(x))
        modes, probs = model.modes(model(x))
    assert samples.shape == (2, 6, 10, 2) and torch.isfinite(samples).all()
    assert modes.shape == (2, 5, 10, 2) and probs.shape == (2, 5)
    assert torch.allclose(probs.sum(1), torch.ones(2)) and (probs[:, :-1] >= probs[:, 1:]).all()
    # inside the grid: the samplers clamp to its box
    assert (samples[..., 0].abs() <= 8.0 + 1e-4).all() and (samples[..., 1] <= 12.0 + 1e-4).all()


def test_the_past_channel_is_a_fifth_input_plane():
    model, _ = _tiny("topotraj-flow", ["model.past_channel=true"])
    model.eval()
    with torch.no_grad():
        modes, probs = model.modes(model(torch.rand(1, 5, *TINY_GRID.shape)))
    assert modes.shape == (1, 5, 10, 2) and torch.isfinite(modes).all()


def test_buffers_are_fit_on_the_ground_truth():
    fut = _future(200)
    bufs = fit_buffers(load_config("lite", ["model.name=topotraj-flow", "model.anchors=4"]), LabelParams(), FitData(fut))[0]
    assert bufs["anchors"].shape == (4, 10, 2)
    np.testing.assert_allclose(bufs["traj_mean"], fut.mean(0))
    np.testing.assert_allclose(bufs["traj_std"], (fut - fut.mean(0)).reshape(-1, 2).std(0).clip(min=0.05))


# -- the losses against a direct computation ---------------------------------------------------------


def _cosine_alpha_bar_direct(n: int) -> np.ndarray:
    s = 0.008
    f = [math.cos(((t / n) + s) / (1 + s) * math.pi / 2) ** 2 for t in range(n + 1)]
    ab, out = 1.0, []
    for t in range(n):
        ab *= 1 - min(1 - f[t + 1] / f[t], 0.999)
        out.append(ab)
    return np.array(out)


def test_schedules():
    ab = alpha_bar("cosine").numpy()
    np.testing.assert_allclose(ab, _cosine_alpha_bar_direct(1000), rtol=1e-9)
    s = 0.008
    closed = [math.cos((t / 1000 + s) / (1 + s) * math.pi / 2) ** 2 / math.cos(s / (1 + s) * math.pi / 2) ** 2 for t in (1, 500)]
    np.testing.assert_allclose(ab[[0, 499]], closed, rtol=1e-9)  # ᾱ_t = f(t+1)/f(0) where no β is clipped
    lin = alpha_bar("linear").numpy()
    np.testing.assert_allclose(lin[-1], np.prod(1 - np.linspace(1e-4, 0.02, 1000)), rtol=1e-9)
    assert np.all(np.diff(ab) < 0) and ab[-1] < 1e-4


def _toy_net(x, tau):
    return 0.5 * x + tau[..., None, None] - 0.1 * x**2


def test_diffusion_loss_matches_a_direct_computation():
    g = torch.Generator().manual_seed(1)
    x0, noise = torch.randn(3, 2, 10, 2, generator=g), torch.randn(3, 2, 10, 2, generator=g)
    t = torch.randint(0, 1000, (3, 2), generator=g)
    ab = alpha_bar("cosine")
    got = float(diffusion_loss(_toy_net, x0, t, noise, ab))
    a = _cosine_alpha_bar_direct(1000)[t.numpy()][..., None, None]
    xt = np.sqrt(a) * x0.numpy() + np.sqrt(1 - a) * noise.numpy()
    pred = 0.5 * xt + (t.numpy() / 1000)[..., None, None] - 0.1 * xt**2
    assert got == pytest.approx(float(np.mean((pred - noise.numpy()) ** 2)), rel=1e-5)


def test_flow_loss_matches_a_direct_computation():
    g = torch.Generator().manual_seed(2)
    x1, noise, t = torch.randn(4, 1, 10, 2, generator=g), torch.randn(4, 1, 10, 2, generator=g), torch.rand(4, 1, generator=g)
    got = float(flow_loss(_toy_net, x1, t, noise))
    tt = t.numpy()[..., None, None]
    xt = (1 - tt) * noise.numpy() + tt * x1.numpy()
    pred = 0.5 * xt + tt - 0.1 * xt**2
    assert got == pytest.approx(float(np.mean((pred - (x1 - noise).numpy()) ** 2)), rel=1e-5)


# -- the samplers on a toy problem ----------------------------------------------------------------------

MEANS, WEIGHTS, STD = np.array([[-1.0, 0.3], [1.0, -0.3]]), np.array([0.3, 0.7]), 0.2  # about whitened
STEPS, BATCH = 500, 512


@pytest.fixture
def one_thread():
    """Tiny matrices: one thread is fastest, and a loaded machine makes two much slower."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


class ToyDenoiser(nn.Module):
    """An MLP on one 2-D point (T = 1) and the step embedding."""

    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(2 + 32, 64), nn.SiLU(), nn.Linear(64, 64), nn.SiLU(), nn.Linear(64, 2))

    def forward(self, x, tau):
        h = torch.cat([x, sinusoidal(tau, 32)[:, :, None].expand(*x.shape[:3], 32)], -1)
        return self.net(h)


def _mixture(n: int, g: torch.Generator) -> torch.Tensor:
    comp = (torch.rand(n, generator=g) < WEIGHTS[1]).long()
    x = torch.as_tensor(MEANS, dtype=torch.float32)[comp] + STD * torch.randn(n, 2, generator=g)
    return x[:, None, None]  # (n, 1, 1, 2): B inputs of one sample of one waypoint


def _train_toy(kind: str) -> ToyDenoiser:
    torch.manual_seed(0)
    net, g, ab = ToyDenoiser(), torch.Generator().manual_seed(0), alpha_bar("cosine")
    opt = torch.optim.Adam(net.parameters(), 1e-2)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 1e-2, total_steps=STEPS)
    for _ in range(STEPS):
        x1 = _mixture(BATCH, g)
        noise = torch.randn(x1.shape, generator=g)
        if kind == "diffusion":
            loss = diffusion_loss(net, x1, torch.randint(0, 1000, (BATCH, 1), generator=g), noise, ab)
        else:
            loss = flow_loss(net, x1, torch.rand(BATCH, 1, generator=g), noise)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    return net


@pytest.mark.parametrize("kind, steps", [("diffusion", 10), ("flow", 10)])
def test_samplers_recover_a_two_mode_mixture(kind, steps, one_thread):
    net = _train_toy(kind)
    noise = torch.randn(1, 2000, 1, 2, generator=torch.Generator().manual_seed(7))
    with torch.no_grad():
        if kind == "diffusion":
            x = ddim_sample(net, noise, alpha_bar("cosine"), steps)
        else:
            x = euler_sample(net, noise, steps)
    modes, probs = cluster_modes(x, radius_m=0.8, max_modes=2)
    order = modes[0, :, 0, 0].argsort()
    got_means, got_w = modes[0, order, 0].numpy(), probs[0, order].numpy()
    np.testing.assert_allclose(got_means, MEANS, atol=0.15)
    np.testing.assert_allclose(got_w, WEIGHTS, atol=0.05)
    right = x[0, :, 0, 0] > 0
    assert abs(float(x[0, right, 0].std(0).mean()) - STD) < 0.08  # each mode is about as wide as the data's


def test_cluster_modes_on_hand_made_samples():
    pts = torch.tensor([[0.0, 0], [0.1, 0], [0.2, 0], [5, 0], [5.1, 0], [9, 9]])
    samples = pts[None, :, None].repeat(1, 1, 3, 1)  # 3 identical waypoints per sample
    modes, probs = cluster_modes(samples, radius_m=0.5, max_modes=4)
    np.testing.assert_allclose(modes[0, :, 0].numpy(), [[0.1, 0], [5.05, 0], [9, 9], [0.1, 0]], atol=1e-6)
    np.testing.assert_allclose(probs[0].numpy(), [0.5, 1 / 3, 1 / 6, 0.0], atol=1e-6)


# -- determinism -------------------------------------------------------------------------------------


@pytest.mark.parametrize("start", ["noise", "anchors"])
def test_sampling_is_deterministic_for_a_seed(start):
    torch.manual_seed(0)
    model, _ = _tiny("topotraj-diffusion", [f"model.sample_start={start}"])
    model.eval()
    x = torch.rand(3, 4, *TINY_GRID.shape)
    seeds = sample_seeds(0, "drive.zarr", np.array([10, 11, 12]))
    with torch.no_grad():
        out = model(x)
        a, b = model.sample(out, seeds), model.sample(out, seeds)
        other = model.sample(out, sample_seeds(1, "drive.zarr", np.array([10, 11, 12])))
        alone = model.sample(model(x[1:2]), seeds[1:2])  # the same row in a batch of its own
    assert torch.equal(a, b) and not torch.equal(a, other)
    torch.testing.assert_close(alone[0], a[1], atol=1e-4, rtol=1e-4)
    assert sample_seeds(0, "drive.zarr", np.array([11]))[0] == seeds[1]


# -- the CLI, train → eval, and resume ---------------------------------------------------------------


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    root = tmp_path_factory.mktemp("gen")
    out = {}
    for name, seed, length in (("train", 3, 120), ("val", 4, 80)):
        drive, clicks = make_lidar_drive(root / f"rec_{name}", length_m=length, seed=seed, drive=9200 + seed, points=500)
        out[name] = ingest_recording(drive, root / name, load_map(clicks), IngestOptions(grid=STORE_GRID)).store
    return out


def _invoke(*args):
    result = RUNNER.invoke(app, [str(a) for a in args])
    return result


def _eval(run, data, report, *extra):
    res = _invoke("eval", "--model", run, "--data", data, "--seed", "3", "--report", report, *extra)
    assert res.exit_code == 0, res.output
    return json.loads(report.read_text())


def test_train_and_eval_through_the_cli_give_k_modes(stores, tmp_path):
    run, name = tmp_path / "diffusion", "topotraj-diffusion"
    sets = sum((["--set", s] for s in FAST), [])
    res = _invoke(
        "train", "--data", stores["train"], "--val", stores["val"], "--out", run, "--model", name, "--epochs", "1", *sets
    )
    assert res.exit_code == 0, res.output
    header = (run / "log.csv").read_text().splitlines()[0].split(",")
    assert {"loss", "loss_denoise", "loss_road", "val_FDE"} <= set(header)
    rep = _eval(run, stores["val"].parent, tmp_path / "a.json")
    assert schema_errors("eval-report", rep) == [] and rep["model"] == name
    assert {"FDE", "minADE_1", "minADE_5", "HitRate_5", "Hausdorff", "minADE_pointwise_5"} <= set(rep["metrics"])
    assert np.isfinite(rep["metrics"]["FDE"])
    # the trained sampling settings given again: the same --seed draws the same samples
    again = _eval(run, stores["val"].parent, tmp_path / "b.json", "--set", "model.sample_steps=2")
    assert again["metrics"] == rep["metrics"]


def test_flow_samples_from_anchors_at_eval_and_refuses_other_settings(stores, tmp_path):
    run, data = tmp_path / "flow", stores["val"].parent
    sets = sum((["--set", s] for s in FAST), [])
    assert (
        _invoke("train", "--data", stores["train"], "--out", run, "--model", "topotraj-flow", "--epochs", "1", *sets).exit_code
        == 0
    )
    rep = _eval(run, data, tmp_path / "a.json", "--set", "model.sample_start=anchors", "--set", "model.num_samples=8")
    model_cfg = rep["model_run"]["config"]["model"]
    assert model_cfg["sample_start"] == "anchors" and model_cfg["num_samples"] == 8 and "minADE_5" in rep["metrics"]
    out = tmp_path / "pred.json"
    res = _invoke("predict", stores["val"], "--model", run, "-o", out, "--seed", "1", "--set", "model.sample_steps=1")
    assert res.exit_code == 0, res.output
    assert out.exists() and out.stat().st_size > 0
    res = _invoke("eval", "--model", run, "--data", data, "--set", "model.d_model=32")
    assert res.exit_code == 1 and "model.sample_steps" in res.output and "Traceback" not in res.output
    res = _invoke("eval", "--model", "const-vel", "--data", data, "--set", "model.sample_steps=2")
    assert res.exit_code == 1 and "generative" in res.output


def test_resume_after_ctrl_c_is_exact(stores, tmp_path):
    """Stopped mid-epoch and resumed: the same weights as one run (the noise and steps come from the saved RNG)."""

    def request(out, **kw):
        cfg = load_config("lite", [*FAST, "model.name=topotraj-diffusion", "train.epochs=1"])
        return TrainRequest(data=[stores["train"]], out=out, cfg=cfg, command=["test"], **kw)

    def interrupt(epoch, done, total, info):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(TrainingInterrupted):
        train(request(tmp_path / "cut"), on_step=interrupt)
    train(request(tmp_path / "cut", resume=True))
    train(request(tmp_path / "whole"))
    a = torch.load(tmp_path / "whole/checkpoints/last.pt", weights_only=True)
    b = torch.load(tmp_path / "cut/checkpoints/last.pt", weights_only=True)
    assert a["epoch"] == b["epoch"] == 1 and a["model"].keys() == b["model"].keys()
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert set(a["buffers"]) == {"anchors", "traj_mean", "traj_std"}
