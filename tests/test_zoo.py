"""The model zoo on the paper grid: output shapes, and parameter counts against a layer-by-layer formula.

Counts and shapes on the paper grid are taken on torch's ``meta`` device (parameters and activations without
storage: the same modules and the same forward, no arithmetic), so the paper-size models cost no memory or
time. What needs numbers (softmax sums, the decode through the grid, probability order) runs one real forward
under ``no_grad`` on ``SMALL``: the paper's extents at twice the cell size, so the decode formula is the paper's.
"""

from __future__ import annotations

import pytest
import torch

from topotraj.models.config import load_config
from topotraj.models.zoo import FitData, build_model, count_parameters, fit_buffers
from topotraj.models.zoo.backbone import PixorFPN
from topotraj.toolkit.errors import ConfigError
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.labels.samples import LabelParams

GRID, PARAMS = BevGrid(), LabelParams()
SMALL = BevGrid(cell_m=0.32)  # 150 × 200, the paper's 64 m × 48 m
META = torch.device("meta")


def on_meta(build, *args):
    """``build(*args)`` with every tensor it creates on the meta device."""
    with META:
        return build(*args)


def meta_input(*shape: int) -> torch.Tensor:
    return torch.empty(*shape, device=META)


def conv_bn(cin, cout, k=3):  # conv without bias + BN (weight, bias)
    return k * k * cin * cout + 2 * cout


def bottleneck(cin, p, projection):
    n = conv_bn(cin, p, 1) + conv_bn(p, p) + conv_bn(p, 4 * p, 1)
    return n + (conv_bn(cin, 4 * p, 1) if projection else 0)


def backbone_formula(cin=4, stem=32, blocks=(3, 6, 6, 3), planes=(24, 48, 64, 96), fpn=(196, 128, 96)):
    n = conv_bn(cin, stem) + conv_bn(stem, stem)
    c = stem
    for b, p in zip(blocks, planes):
        n += bottleneck(c, p, True) + (b - 1) * bottleneck(4 * p, p, False)
        c = 4 * p
    widths = [stem] + [4 * p for p in planes]
    for w, f in zip(widths[::-1], fpn):
        n += w * f + f  # 1×1 lateral with bias
    for a, b in zip(fpn, fpn[1:]):
        n += 9 * a * b + b  # transposed 3×3 with bias
    return n


def transformer_formula(d=64, ff=128, enc=6, dec=6, queries=10):
    mha = 3 * d * d + 3 * d + d * d + d
    ffn = d * ff + ff + ff * d + d
    ln = 2 * d
    return enc * (mha + ffn + 2 * ln) + dec * (2 * mha + ffn + 3 * ln) + (queries * d if dec else 0)


def token_mlp_formula(l=1900, hidden=(256, 128), d=64):
    sizes = [l, *hidden, d]
    n = sum(a * b + b for a, b in zip(sizes, sizes[1:]))
    return n + sum(2 * h for h in hidden)


def topotraj_formula(road=True, position=True, decoder=True, heatmap_only=False, c=96, t=10):
    n = backbone_formula() + 4 * conv_bn(c, c)  # backbone + trunk
    if road:
        n += 9 * c + 1
    if position or heatmap_only:
        n += (9 * c * t + t) + (9 * t + t)  # heatmap conv + depthwise stride-2
    if heatmap_only:
        return n
    n += 9 * c * t + t + (9 * t + t if road else 0)  # feature encoder
    n += token_mlp_formula() * (2 if position else 1)
    n += transformer_formula(dec=6 if decoder else 0) + 64 * 2 + 2
    return n


@pytest.fixture(scope="module")
def paper():
    return load_config("paper")


def test_backbone_gives_the_paper_feature_maps(paper):
    bb = on_meta(PixorFPN)
    p4, c5 = bb(meta_input(1, 4, *GRID.shape))
    assert tuple(p4.shape) == (1, 96, 75, 100) and tuple(c5.shape) == (1, 384, 19, 25)
    assert bb.stride == 4
    assert count_parameters(bb) == backbone_formula()
    feats = []
    x = bb.stem(meta_input(1, 4, *GRID.shape))
    for st in bb.stages:
        x = st(x)
        feats.append(tuple(x.shape[1:]))
    assert feats == [(96, 150, 200), (192, 75, 100), (256, 38, 50), (384, 19, 25)]  # SPEC §5


@pytest.mark.parametrize(
    "name, parts",
    [
        ("topotraj", {}),
        ("topotraj-t0", {"road": False, "position": False}),
        ("topotraj-t1", {"road": False}),
        ("topotraj-t2", {"position": False}),
        ("topotraj-t3", {"decoder": False}),
        ("heatmap-only", {"heatmap_only": True}),
    ],
)
def test_paper_model_and_ablations(paper, name, parts):
    cfg = paper.with_model(name)
    model, _ = on_meta(build_model, cfg, GRID, PARAMS)
    assert count_parameters(model) == topotraj_formula(**parts)
    model.eval()
    out = model(meta_input(2, 4, *GRID.shape))
    modes, probs = model.modes(out)
    assert tuple(out["uv"].shape) == (2, 10, 2)
    has_heatmap = parts.get("position", True) or parts.get("heatmap_only", False)
    assert (out["heatmap"] is not None) == has_heatmap
    if out["heatmap"] is not None:
        assert tuple(out["heatmap"].shape) == (2, 10, 75, 100)
    assert (out["road_logits"] is not None) == parts.get("road", True)
    assert tuple(modes.shape) == (2, 1, 10, 2) and tuple(probs.shape) == (2, 1)
    # the numbers, from one real forward on the small grid
    torch.manual_seed(0)
    model, _ = build_model(cfg, SMALL, PARAMS)
    model.eval()
    with torch.no_grad():
        out = model(torch.rand(2, 4, *SMALL.shape))
        modes, probs = model.modes(out)
    assert (out["heatmap"] is not None) == has_heatmap and (out["road_logits"] is not None) == parts.get("road", True)
    if out["heatmap"] is not None:
        assert torch.allclose(out["heatmap"].sum(dim=(2, 3)), torch.ones(2, 10), atol=1e-5)  # spatial softmax
    assert tuple(modes.shape) == (2, 1, 10, 2) and torch.all(probs == 1)
    # decoded through the grid: u = (x + 32)/64, v = (32 − y)/48
    uv = out["uv"][0, 3]
    assert torch.allclose(modes[0, 0, 3], torch.stack([64 * uv[0] - 32, 32 - 48 * uv[1]]), atol=1e-4)


def test_baselines_shapes_and_counts(paper):
    head = conv_bn(384, 512) + conv_bn(512, 1024)
    body = backbone_formula() + 4 * conv_bn(96, 96) + (9 * 96 + 1) + head
    fit = FitData(future=torch.randn(200, 10, 2).cumsum(1).numpy(), seed=0)
    torch.manual_seed(0)
    x = torch.rand(2, 4, *SMALL.shape)
    for name, outputs in (("mtp", 3 * 20 + 3), ("multipath", 3 * 20 + 3)):
        cfg = paper.with_model(name)
        buffers = fit_buffers(cfg, PARAMS, fit)[0]
        model, _ = on_meta(build_model, cfg, GRID, PARAMS, buffers)
        assert count_parameters(model) == body + 1024 * 4096 + 4096 + 4096 * outputs + outputs
        modes, probs = model.modes(model(meta_input(2, 4, *GRID.shape)))
        assert tuple(modes.shape) == (2, 3, 10, 2) and tuple(probs.shape) == (2, 3)
        model, _ = build_model(cfg, SMALL, PARAMS, buffers)
        with torch.no_grad():
            modes, probs = model.modes(model(x))
        assert tuple(modes.shape) == (2, 3, 10, 2) and torch.allclose(probs.sum(1), torch.ones(2))
    cfg = paper.with_model("covernet")
    buffers, _ = fit_buffers(cfg, PARAMS, fit)
    model, _ = on_meta(build_model, cfg, GRID, PARAMS, buffers)
    s = len(buffers["trajset"])
    assert count_parameters(model) == body + 1024 * 4096 + 4096 + 4096 * s + s
    modes, probs = model.modes(model(meta_input(2, 4, *GRID.shape)))
    assert modes.shape[1:] == (min(5, s), 10, 2)
    model, _ = build_model(cfg, SMALL, PARAMS, buffers)
    with torch.no_grad():
        modes, probs = model.modes(model(x))
    assert modes.shape[1:] == (min(5, s), 10, 2) and torch.all(probs[:, :-1] >= probs[:, 1:])


def test_lite_profile_reaches_the_target_stride():
    cfg = load_config("lite")
    model, _ = on_meta(build_model, cfg, GRID, PARAMS)
    p, _ = model.backbone(meta_input(1, 4, *GRID.shape))
    assert tuple(p.shape[-2:]) == (75, 100)
    paper_model, _ = on_meta(build_model, load_config("paper"), GRID, PARAMS)
    assert count_parameters(model) < count_parameters(paper_model) / 3


def test_past_channel_takes_five_planes():
    cfg = load_config("lite", ["model.past_channel=true"])
    model, _ = build_model(cfg, GRID, PARAMS)
    with torch.no_grad():
        assert tuple(model(torch.zeros(1, 5, *GRID.shape))["uv"].shape) == (1, 10, 2)


def test_a_stride_that_misses_the_targets_is_refused():
    with pytest.raises(ConfigError, match="stride 8"):
        build_model(load_config("paper", ["model.fpn_channels=[196, 128]"]), GRID, PARAMS)
