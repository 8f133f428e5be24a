"""The one table of model names (as timm's ``register_model`` / ``create_model``, without importing a model to list it).

Every name ``--model`` / ``model.name`` accepts is one :class:`ModelEntry` here: its one-line description (for
``topotraj train --help`` and docs/training.md), the builder that makes ``(model, criterion)`` and, for models with
fixed trajectories, the function that fits them on the training ground truth before training. Builders are named as
``"module:function"`` inside ``topotraj.models.zoo`` and imported only when a model is built, so listing the names
(the CLI's help, config validation) imports no torch.

Adding a model: its module in ``models/zoo/`` with a builder ``build(cfg, grid, params, buffers, **options) ->
(model, criterion)`` (and a ``fit(cfg, params, fit_data) -> (buffers, note)`` if it needs fitting), one
``register_model(ModelEntry(...))`` line below, and the name in ``schemas/train-config.schema.json``'s
``model.name`` enum (``tests/test_zoo.py`` checks that the two agree). docs/training.md says the same.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from topotraj.toolkit.errors import ConfigError


@dataclass(frozen=True)
class ModelEntry:
    """One model of the zoo.

    ``builder``: ``"module:function"`` in ``topotraj.models.zoo``, called as ``function(cfg, grid, params, buffers,
    **options)`` and returning ``(model, criterion)``. ``fit``: ``"module:function"`` called as ``function(cfg,
    params, fit_data)`` before training, returning ``(buffers, note)`` — the fixed trajectories (anchors, a set) the
    model starts from, kept as buffers in its checkpoint; ``""`` for models that need nothing fitted.
    """

    name: str
    description: str
    builder: str
    fit: str = ""
    options: Mapping[str, Any] = field(default_factory=dict)
    modes: str = "1 mode"  # what it predicts, for the docs table

    @property
    def needs_fit(self) -> bool:
        return bool(self.fit)

    def load_builder(self) -> Callable[..., Any]:
        return _resolve(self.builder)

    def load_fit(self) -> Callable[..., Any] | None:
        return _resolve(self.fit) if self.fit else None


MODELS: dict[str, ModelEntry] = {}
"""Model name → entry, in the order help and docs list them."""


def register_model(entry: ModelEntry) -> ModelEntry:
    """Add ``entry`` to :data:`MODELS`; a name may be registered once."""
    if entry.name in MODELS:
        raise ValueError(f"model {entry.name!r} is registered twice")
    for ref in filter(None, (entry.builder, entry.fit)):
        if ref.count(":") != 1:
            raise ValueError(f"model {entry.name!r}: {ref!r} is not 'module:function'")
    MODELS[entry.name] = entry
    return entry


def _resolve(ref: str) -> Callable[..., Any]:
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(f"{__package__}.{module}"), attr)


def model_entry(name: str) -> ModelEntry:
    """The entry of ``name``; a :class:`ConfigError` naming the choices otherwise."""
    if name not in MODELS:
        raise ConfigError(f"unknown model {name!r}; choose one of {', '.join(MODELS)}")
    return MODELS[name]


def models_help() -> str:
    """One line per model, ``name: description`` (the epilog of ``topotraj train --help``)."""
    return "\n".join(f"{e.name}: {e.description}" for e in MODELS.values())


_PAPER = "topotraj_net:build_topotraj"
for _entry in (
    ModelEntry("topotraj", "the paper's model: FPN, heatmaps + road seg., waypoint transformer", _PAPER),
    ModelEntry(
        "heatmap-only", "waypoint = argmax of each heatmap, no transformer (Table 1)", _PAPER, options={"heatmap_only": True}
    ),
    ModelEntry(
        "topotraj-t0", "Table 1 T0: no road segmentation, no position encoder", _PAPER, options={"road": False, "position": False}
    ),
    ModelEntry("topotraj-t1", "Table 1 T1: no road segmentation", _PAPER, options={"road": False}),
    ModelEntry("topotraj-t2", "Table 1 T2: no position encoder", _PAPER, options={"position": False}),
    ModelEntry("topotraj-t3", "Table 1 T3: no transformer decoder", _PAPER, options={"decoder": False}),
    ModelEntry("mtp", "MTP: M trajectories + mode logits on the baseline head", "mtp:build_mtp", modes="M modes"),
    ModelEntry(
        "multipath",
        "MultiPath: MTP regressing offsets from k-means anchors of the training GT",
        "mtp:build_multipath",
        fit="mtp:fit_anchors",
        modes="M modes",
    ),
    ModelEntry(
        "covernet",
        "CoverNet: classification over a fixed trajectory set (greedy cover of the training GT, or a file)",
        "covernet:build_covernet",
        fit="covernet:fit_trajset",
        modes="top k of the set",
    ),
    ModelEntry(
        "topotraj-diffusion",
        "conditional diffusion over the waypoints (DDIM from noise or noised k-means anchors), K samples clustered",
        "generative:build_generative",
        fit="generative:fit_buffers",
        modes="K samples → ranked modes",
    ),
    ModelEntry(
        "topotraj-flow",
        "the same denoiser trained by flow matching (rectified flow), 1–4 Euler steps, K samples clustered",
        "generative:build_generative",
        fit="generative:fit_buffers",
        modes="K samples → ranked modes",
    ),
):
    register_model(_entry)

MODEL_NAMES: tuple[str, ...] = tuple(MODELS)
"""Every name, in table order (the schema's ``model.name`` enum lists the same)."""

NEEDS_FIT: tuple[str, ...] = tuple(n for n, e in MODELS.items() if e.needs_fit)
"""Models whose fixed trajectories (anchors / set) are fit on the training ground truth before training."""

NONLEARNED: tuple[str, ...] = ("const-vel", "route")
"""The predictors that need no training (``models/nonlearned.py``), which ``eval``/``predict --model`` accept
beside run folders; listed here so the CLI's help names them without importing numpy."""


def check_predictor(spec: str) -> None:
    """Refuse a ``--model`` that is neither a non-learned predictor, a shipped model (``pretrained:NAME``) nor an
    existing path (a run folder or a checkpoint), in one line — without torch, so the CLI can refuse it before loading anything."""
    from pathlib import Path

    from topotraj.models.shipped import is_pretrained, pretrained_checkpoint
    from topotraj.toolkit.errors import StoreError

    if is_pretrained(spec):
        pretrained_checkpoint(spec)  # refuses an unknown name, listing the shipped ones
    elif spec not in NONLEARNED and not Path(spec).exists():
        raise StoreError(
            f"--model {spec!r} is neither a predictor ({', '.join(NONLEARNED)}), a shipped model (pretrained:NAME) "
            "nor an existing run folder or checkpoint"
        )
